"""
python-can's ``serial`` interface with a bulk read path (the rehearsal link's reader, and any serial adapter).

``can.interfaces.serial.SerialBus`` reads a frame in six ``read()`` calls of pyserial (start byte, timestamp, DLC,
id, data, end byte), each a ``select`` and a ``read`` system call with pyserial's timeout bookkeeping: a few tens
of microseconds of Python per frame, most of a 1 kHz receive thread's cost.  ``BulkSerialBus`` is the same bus
(same framing, same ``send``, same ``BusABC``) whose ``_recv_internal`` waits once (``select`` up to the channel's
timeout), reads every byte that is there in one ``os.read`` and keeps the frames it parsed for the next calls.

Errors as python-can raises them, so that ``CanLink`` classifies them alike (``link.is_framing_error``): a DLC
above 8 -> ValueError, a bad end byte -> CanOperationError raised from nothing (a garbled frame: the reader drops
the start byte and resynchronises on the next 0xAA); a device that vanished (EOF after readiness, EIO) ->
CanOperationError raised from an OSError (the link re-opens the bus).  Bytes between frames that are not a start
byte are skipped, as SerialBus does.  A frame cut short waits for the rest of its bytes instead of failing at the
read timeout.
"""
from __future__ import annotations

from collections import deque
import errno
import os
import select
import struct
from typing import Optional

import can
from can.interfaces.serial.serial_can import (CAN_EFF_FLAG, CAN_ERR_FLAG, CAN_ID_MASK_EXT, CAN_ID_MASK_STD,
                                              CAN_RTR_FLAG, SerialBus)

START, END = 0xAA, 0xBB
_HEADER = struct.Struct('<IBI')        # timestamp (ms), DLC, arbitration id (with the EFF/ERR/RTR flags)
_READ_SIZE = 4096


def parse_frames(buf: bytearray, out: deque) -> Optional[Exception]:
    """
    Parse whole frames from the front of ``buf`` into ``out`` (consuming them); stop at an incomplete one.

    Returns the error of the first garbled frame met (its start byte consumed, what follows kept), else None.
    """
    pos, n = 0, len(buf)
    err: Optional[Exception] = None
    while pos < n:
        if buf[pos] != START:
            pos += 1                              # noise between frames: skipped
            continue
        if n - pos < 1 + _HEADER.size:
            break                                 # header incomplete: wait for more
        timestamp, dlc, arb = _HEADER.unpack_from(buf, pos + 1)
        if dlc > 8:
            pos += 1
            err = ValueError('received DLC may not exceed 8 bytes')
            break
        end = pos + 1 + _HEADER.size + dlc
        if end >= n:
            break                                 # data or end byte not here yet
        if buf[end] != END:
            pos += 1
            err = can.CanOperationError(f'invalid delimiter byte while reading message: {buf[end]}')
            break
        extended = bool(arb & CAN_EFF_FLAG)
        mask = CAN_ID_MASK_EXT if extended else CAN_ID_MASK_STD
        out.append(can.Message(timestamp=timestamp / 1000, arbitration_id=arb & mask, dlc=dlc,
                               data=bytes(buf[end - dlc:end]), is_extended_id=extended,
                               is_error_frame=bool(arb & CAN_ERR_FLAG), is_remote_frame=bool(arb & CAN_RTR_FLAG)))
        pos = end + 1
    del buf[:pos]
    return err


class BulkSerialBus(SerialBus):
    """
    ``SerialBus`` reading in bulk (see the module docstring); constructor arguments as SerialBus's.

    A port without a file descriptor (pyserial URLs such as ``loop://``) is read by SerialBus's own code.
    """

    def __init__(self, channel: str, *args, **kwargs):
        super().__init__(channel, *args, **kwargs)
        self._buf = bytearray()
        self._frames: deque = deque()
        self._error: Optional[Exception] = None
        try:
            self._fd = self._ser.fileno()
        except Exception:  # noqa: BLE001 - a URL port (loop://, rfc2217://...): SerialBus's own reads
            self._fd = None
        self._wait_s = self._ser.timeout if self._ser.timeout is not None else 0.1

    def _recv_internal(self, timeout: Optional[float]) -> tuple[Optional[can.Message], bool]:
        if self._fd is None:
            return super()._recv_internal(timeout)
        frames = self._frames
        if not frames:
            if self._error is not None:          # a garbled frame met after the frames just returned
                err, self._error = self._error, None
                raise err
            err = parse_frames(self._buf, frames)
            if err is None and not frames:
                self._read()
                err = parse_frames(self._buf, frames)
            if err is not None:
                if not frames:
                    raise err
                self._error = err
        return (frames.popleft() if frames else None), False

    def _read(self) -> None:
        """Wait up to the channel's timeout for bytes, then take all there are."""
        try:
            ready, _, _ = select.select([self._fd], [], [], self._wait_s)
            if ready:
                data = os.read(self._fd, _READ_SIZE)
                if not data:
                    raise OSError(errno.EIO, 'device reports readiness to read but returned no data '
                                             '(device disconnected?)')
                self._buf += data
        except OSError as exc:
            raise can.CanOperationError('could not read from serial') from exc


def make_bus(**config) -> can.BusABC:
    """``can.Bus(**config)``, with ``BulkSerialBus`` for the ``serial`` interface."""
    if config.get('interface') == 'serial':
        kwargs = {k: v for k, v in config.items() if k not in ('interface', 'bitrate')}
        return BulkSerialBus(**kwargs)
    return can.Bus(**config)
