"""
Messages of the loop serialised by hand: the 1 kHz joint state, /clock and a one-value force command.

``Publisher.publish(msg)`` converts the Python message to its C struct (strings, arrays) and serialises that, per
message: 15-30 microseconds here, against 8-15 for ``Publisher.publish(bytes)``, which sends bytes as they are.
The loop's messages have a fixed layout, so their CDR (XCDR1, little endian, as Fast DDS writes it) is one template
in which only the values change:

* ``JointStateCdr``: fixed joint names, no effort; ``pack`` writes the stamp, the positions and the velocities at
  their offsets (the bridge's and sim_plant's joint states);
* ``clock_cdr(t_ns)``: ``rosgraph_msgs/Clock`` (sim_plant's lockstep /clock);
* ``force_command_cdr(u)``: ``std_msgs/Float64MultiArray`` with an empty layout and one value (the controller's
  command).

Each has a ``matches_rclpy`` check that rclpy reads the bytes back as the message (rclpy's own bytes differ only in
padding, which it leaves uninitialised); the nodes use the bytes only then (else the message as before).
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


_CLOCK = struct.Struct('<4siI')               # encapsulation, builtin_interfaces/Time (sec int32, nanosec uint32)
# Float64MultiArray: layout.dim (sequence length 0), layout.data_offset 0, data (length 1, aligned to 8, one double)
_FORCE = struct.Struct('<4sIIIId')


def clock_cdr(t_ns: int) -> bytes:
    """Return the CDR of a ``rosgraph_msgs/Clock`` at ``t_ns`` (ns, >= 0)."""
    sec, nanosec = divmod(int(t_ns), 1_000_000_000)
    return _CLOCK.pack(_ENCAPSULATION, sec, nanosec)


def force_command_cdr(force_n: float) -> bytes:
    """Return the CDR of a ``std_msgs/Float64MultiArray`` ``[force_n]`` with an empty layout."""
    return _FORCE.pack(_ENCAPSULATION, 0, 0, 1, 0, force_n)


def clock_matches_rclpy() -> bool:
    """Whether rclpy reads ``clock_cdr`` back as the Clock message (a few times tried)."""
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock
    for t_ns in (0, 1, 1_999_999_999, 1_766_000_000_123_456_789):
        msg = deserialize_message(clock_cdr(t_ns), Clock)
        if (msg.clock.sec, msg.clock.nanosec) != divmod(t_ns, 1_000_000_000):
            return False
    return True


def force_command_matches_rclpy() -> bool:
    """Whether rclpy reads ``force_command_cdr`` back as the command message (a few values tried)."""
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray
    for u in (0.0, -10.0, 1.25e-7, 123.456):
        if deserialize_message(force_command_cdr(u), Float64MultiArray) != Float64MultiArray(data=[u]):
            return False
    return True


_U32X3 = struct.Struct('<III')


def float64_array_values(raw: bytes) -> tuple:
    """
    Return the ``data`` of a serialised ``std_msgs/Float64MultiArray`` (the bridge's command, taken raw).

    An empty layout (the controller's, and ``Float64MultiArray(data=[u])``'s) is read in place; anything else
    (layout dimensions, big endian) by rclpy's deserialisation; bytes that are no such message give ``()``.
    """
    if len(raw) >= 16 and raw[:4] == _ENCAPSULATION:
        dims, _offset, n = _U32X3.unpack_from(raw, 4)
        if dims == 0 and len(raw) == (20 + 8 * n if n else 16):
            return struct.unpack_from(f'<{n}d', raw, 20) if n else ()
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray
    try:
        return tuple(deserialize_message(raw, Float64MultiArray).data)
    except Exception:  # noqa: BLE001 - rclpy raises RMWError; DDS delivers whole messages of the topic's type
        return ()
