"""
A ``sensor_msgs/JointState`` serialised by hand: the bridge's 1 kHz message without rclpy's conversion.

``Publisher.publish(msg)`` converts the Python message to its C struct (two strings, three arrays) and serialises
that, per message.  The bridge's joint state has fixed joint names and no effort, so its CDR (XCDR1, little
endian, as Fast DDS writes it) is one template in which only the stamp, the positions and the velocities change:
``JointStateCdr.pack`` writes them at their offsets and ``Publisher.publish(bytes)`` sends the bytes as they are.
``JointStateCdr.matches_rclpy`` checks that rclpy reads the bytes back as the message (rclpy's own bytes differ only
in padding, which it leaves uninitialised); the bridge uses them only then (else the message as before).
"""
from __future__ import annotations

import struct

_ENCAPSULATION = b'\x00\x01\x00\x00'        # CDR_LE, options 0


class _Cdr:
    """Append-only CDR (XCDR1) writer; alignment is relative to the end of the encapsulation header."""

    def __init__(self):
        self.buf = bytearray()

    def align(self, n: int) -> None:
        self.buf += b'\x00' * (-len(self.buf) % n)

    def u32(self, v: int) -> int:
        self.align(4)
        at = len(self.buf)
        self.buf += struct.pack('<I', v)
        return at

    def string(self, s: str) -> None:
        data = s.encode() + b'\x00'
        self.u32(len(data))
        self.buf += data

    def doubles(self, values) -> int:
        self.u32(len(values))
        if values:
            self.align(8)
        at = len(self.buf)
        self.buf += struct.pack(f'<{len(values)}d', *values)
        return at


class JointStateCdr:
    """The serialised JointState of fixed ``names`` (and ``frame_id``) with positions and velocities, no effort."""

    def __init__(self, names, frame_id: str = ''):
        self.names = [str(n) for n in names]
        self.frame_id = frame_id
        n = len(self.names)
        w = _Cdr()
        self._stamp_at = w.u32(0)
        w.u32(0)
        w.string(frame_id)
        w.u32(n)
        for name in self.names:
            w.string(name)
        self._position_at = w.doubles([0.0] * n)
        self._velocity_at = w.doubles([0.0] * n)
        w.u32(0)                                    # effort: none
        self._template = bytearray(_ENCAPSULATION) + w.buf
        h = len(_ENCAPSULATION)
        self._stamp_at += h
        self._position_at += h
        self._velocity_at += h
        self._stamp = struct.Struct('<iI')
        self._vector = struct.Struct(f'<{n}d')

    def pack(self, sec: int, nanosec: int, positions, velocities) -> bytes:
        """Return the message's CDR with this stamp (s, ns), positions and velocities (joint order of ``names``)."""
        buf = self._template
        self._stamp.pack_into(buf, self._stamp_at, sec, nanosec)
        self._vector.pack_into(buf, self._position_at, *positions)
        self._vector.pack_into(buf, self._velocity_at, *velocities)
        return bytes(buf)

    def matches_rclpy(self) -> bool:
        """Whether rclpy reads these bytes back as the message it would have sent (a few stamps and values tried)."""
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import JointState
        n = len(self.names)
        for k, (sec, nanosec) in enumerate(((0, 0), (1_766_000_000, 999_999_999), (-5, 123))):
            pos = [0.1 * (k + 1) * (j + 1) for j in range(n)]
            vel = [-1.5e-3 * (k + 1) * (j + 2) for j in range(n)]
            msg = JointState(name=self.names, position=pos, velocity=vel)
            msg.header.frame_id = self.frame_id
            msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
            if deserialize_message(self.pack(sec, nanosec, pos, vel), JointState) != msg:
                return False
        return True
