"""
BulkSerialBus: python-can's serial framing read in bulk, on a real pseudo-terminal.

It must give exactly the frames python-can's own SerialBus gives for the same byte stream, raise what SerialBus
raises for garbage (so that CanLink counts it and reads on), wait for a frame cut across reads, and make CanLink
re-open the bus when the device vanishes.
"""
from collections import deque
import os
import random
import time
import tty

import can
from dsmfnnc_ros.can.bulk_serial import BulkSerialBus, make_bus, parse_frames
from dsmfnnc_ros.can.link import CanLink, is_framing_error
from dsmfnnc_ros.can.ptylink import serial_frame
import pytest


def _fields(m):
    return (m.arbitration_id, m.is_extended_id, m.is_error_frame, m.is_remote_frame, m.dlc, bytes(m.data),
            round(m.timestamp, 6))


def _random_frames(rng, n):
    out = []
    for _ in range(n):
        dlc = rng.randint(0, 8)
        arb = rng.choice([rng.randint(0, 0x7FF), rng.randint(0, 0x1FFFFFFF) | 0x80000000])
        out.append(serial_frame(arb, bytes(rng.randint(0, 255) for _ in range(dlc)),
                                timestamp_ms=rng.randint(0, 2 ** 32 - 1)))
    return out


@pytest.fixture
def pty():
    master, slave = os.openpty()
    tty.setraw(slave)
    yield master, os.ttyname(slave)
    for fd in (master, slave):
        try:
            os.close(fd)
        except OSError:
            pass


def test_same_frames_as_python_cans_serial_bus_whatever_the_read_boundaries(pty):
    master, name = pty
    rng = random.Random(4)
    stream = b''.join(_random_frames(rng, 300))
    reference = can.Bus(interface='serial', channel=name, timeout=0.05)
    try:
        os.write(master, stream)
        expected = []
        while (m := reference.recv(0.2)) is not None:
            expected.append(_fields(m))
    finally:
        reference.shutdown()
    assert len(expected) == 300
    bus = BulkSerialBus(name, timeout=0.05)
    try:
        got = []
        pos = 0
        while pos < len(stream):                      # the stream in pieces cut anywhere, frames split across reads
            step = rng.randint(1, 64)
            os.write(master, stream[pos:pos + step])
            pos += step
            time.sleep(0.0005)
            while (m := bus.recv(0)) is not None:
                got.append(_fields(m))
        while (m := bus.recv(0.1)) is not None:
            got.append(_fields(m))
    finally:
        bus.shutdown()
    assert got == expected


def test_garbage_raises_what_serial_bus_raises_then_the_next_frame_is_read():
    good = serial_frame(0x101, bytes(range(8)))
    for garbage, kind in ((serial_frame(0x101, bytes(12)), ValueError),           # DLC > 8
                          (good[:-1] + b'\x03', can.CanOperationError)):          # bad end delimiter
        buf, out = bytearray(b'\x01\x02' + garbage + good), deque()
        err = parse_frames(buf, out)
        assert isinstance(err, kind) and is_framing_error(err, 'serial') and not out
        while err is not None:                       # the reader resynchronises on the next start byte
            err = parse_frames(buf, out)
            assert err is None or is_framing_error(err, 'serial')
        assert [bytes(m.data) for m in out] == [bytes(range(8))] and not buf
    buf, out = bytearray(good[:7]), deque()            # cut short: nothing yet, no error, the bytes kept
    assert parse_frames(buf, out) is None and not out and bytes(buf) == good[:7]
    buf += good[7:]
    assert parse_frames(buf, out) is None and len(out) == 1


def test_link_counts_garbage_reads_on_and_reopens_when_the_device_vanishes(pty):
    master, name = pty
    got = []
    link = CanLink('serial', name, None, {'timeout': 0.02}, lambda m, a: got.append(m),
                   reopen_min_s=0.01, reopen_max_s=0.05, rx_silence_reopen_s=0).start()
    try:
        assert link.wait_up(2.0)
        assert isinstance(link._bus, BulkSerialBus)
        good = serial_frame(0x101, bytes(range(8)))
        os.write(master, good + serial_frame(0x101, bytes(12)) + good[:-1] + b'\x03' + b'\x01' + good)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and (len(got) < 2 or link.stats['rx_framing_errors'] < 2):
            time.sleep(0.01)
        assert len(got) == 2 and link.stats['rx_framing_errors'] == 2, link.snapshot()
        assert link.stats['link_losses'] == 0
        os.close(master)                              # the adapter is gone: EIO / EOF on the slave
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and link.stats['link_losses'] < 1:
            time.sleep(0.01)
        assert link.stats['link_losses'] >= 1 and 'could not read from serial' in link.last_error
    finally:
        link.close()


def test_make_bus_takes_other_interfaces_to_python_can():
    bus = make_bus(interface='virtual', channel=f'bulk_{os.getpid()}')
    try:
        assert not isinstance(bus, BulkSerialBus) and isinstance(bus, can.BusABC)
    finally:
        bus.shutdown()
