"""
Transport layer: a bus that raises is counted, backed off and re-opened.

Transport layer: a bus that raises (vanished adapter, transmit buffer full, garbled frames,
bus-off) is counted, backed off and re-opened; the link never raises to its user.
"""
import errno
import struct
import threading
import time

import can
from dsmfnnc_ros.can.link import CanLink, is_framing_error
from dsmfnnc_ros.can.ptylink import serial_frame
import pytest
import serial

pytestmark = pytest.mark.timeout(30)


class FlakyBus(can.BusABC):
    """A bus whose receive and send can be told to fail."""

    def __init__(self, channel='flaky', script=None, **kwargs):
        super().__init__(channel=channel)
        self.script = script
        self.channel_info = 'flaky'
        self.sent = []

    def _recv_internal(self, timeout):
        s = self.script
        time.sleep(0.002)
        if s.rx_raise is not None:
            exc = s.rx_raise
            if s.rx_raise_once:
                s.rx_raise = None
            raise exc
        if s.rx_queue:
            return s.rx_queue.pop(0), False
        return None, False

    def send(self, msg, timeout=None):
        if self.script.tx_raise is not None:
            raise self.script.tx_raise
        self.sent.append(msg)

    def shutdown(self):
        self.script.shutdowns += 1
        super().shutdown()


class Script:
    def __init__(self):
        self.rx_raise = None
        self.rx_raise_once = False
        self.tx_raise = None
        self.rx_queue = []
        self.open_fail = 0
        self.opens = 0
        self.shutdowns = 0
        self.lock = threading.Lock()

    def factory(self, **cfg):
        self.opens += 1
        if self.open_fail > 0:
            self.open_fail -= 1
            raise can.CanInitializationError('adapter not found')
        return FlakyBus(script=self, **cfg)


def make(script, interface='flaky', **kw):
    got = []
    kw.setdefault('rx_silence_reopen_s', 0)
    link = CanLink(interface, 'x', None, {}, lambda m, a: got.append(m), reopen_min_s=0.01, reopen_max_s=0.08,
                   bus_factory=script.factory, **kw)
    return link, got


def wait(pred, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.005)
    return False


def test_open_failures_back_off_then_succeed():
    s = Script()
    s.open_fail = 4
    link, _ = make(s)
    t0 = time.monotonic()
    link.start()
    assert link.wait_up(3.0)
    elapsed = time.monotonic() - t0
    # back-off 0.01, 0.02, 0.04, 0.08 (capped) between the 5 attempts
    assert 0.13 <= elapsed < 1.5
    assert link.stats['open_failures'] == 4 and 'adapter not found' in link.last_error
    link.close()


def test_vanished_adapter_reopens_and_frames_flow_again():
    s = Script()
    link, got = make(s)
    link.start()
    assert link.wait_up(2.0)
    s.rx_queue.append(can.Message(arbitration_id=1, data=b'a'))
    assert wait(lambda: len(got) == 1)
    s.rx_raise, s.rx_raise_once = can.CanOperationError('could not read from serial'), True
    assert wait(lambda: link.stats['reconnects'] == 1)
    assert link.stats['rx_errors'] >= 1 and link.stats['link_losses'] == 1 and s.shutdowns >= 1
    s.rx_queue.append(can.Message(arbitration_id=2, data=b'b'))
    assert wait(lambda: len(got) == 2)
    assert link.send(can.Message(arbitration_id=3)) is True
    link.close()


def raised_from(exc, cause):
    """``exc`` as python-can raises it: ``raise exc from cause``."""
    try:
        try:
            raise cause
        except BaseException as c:
            raise exc from c
    except BaseException as e:
        return e


def test_garbled_frames_are_counted_not_reconnected():
    s = Script()
    link, got = make(s, interface='serial')        # FlakyBus raising what python-can's SerialBus raises
    link.start()
    assert link.wait_up(2.0)
    for exc in (ValueError('received DLC may not exceed 8 bytes'),
                can.CanOperationError('invalid delimiter byte while reading message: 3')):
        s.rx_raise, s.rx_raise_once = exc, True
        assert wait(lambda: s.rx_raise is None)
    assert wait(lambda: link.stats['rx_framing_errors'] == 2)
    time.sleep(0.05)
    assert link.stats['link_losses'] == 0 and link.stats['opens'] == 1
    # SerialBus's read error: a CanOperationError raised from pyserial's SerialException (an OSError)
    s.rx_raise = raised_from(can.CanOperationError('could not read from serial'),
                             serial.SerialException('device reports readiness to read but returned no data'))
    s.rx_raise_once = True
    assert wait(lambda: link.stats['reconnects'] == 1)
    assert link.stats['rx_errors'] >= 1 and link.stats['rx_framing_errors'] == 2
    link.close()


def test_framing_error_classified_by_exception_type_and_cause_not_message_text():
    """
    Check is_framing_error does not depend on the message text.

    Review: is_framing_error matched python-can's message text ('delimiter', 'dlc').  Now: the type,
    what it was raised from, and the interface; the text plays no part.
    """
    serial_io = raised_from(can.CanOperationError('invalid delimiter, dlc'),        # text says framing
                            serial.SerialException('read failed'))
    socket_io = raised_from(can.CanOperationError('Failed to receive: dlc', errno.ENETDOWN),
                            OSError(errno.ENETDOWN, 'Network is down'))
    slcan_undecodable = raised_from(can.CanOperationError('Could not read from serial device'),
                                    UnicodeDecodeError('utf-8', b'\xff', 0, 1, 'invalid start byte'))
    uncaused = can.CanOperationError('could not read from serial')                  # text says I/O
    for iface in ('serial', 'slcan', 'socketcan', 'pcan'):
        assert is_framing_error(ValueError('received DLC may not exceed 8 bytes'), iface)
        assert is_framing_error(struct.error('unpack requires a buffer of 4 bytes'), iface)
        assert is_framing_error(IndexError('string index out of range'), iface)
        assert not is_framing_error(serial_io, iface)
        assert not is_framing_error(socket_io, iface)
        assert not is_framing_error(slcan_undecodable, iface)
        assert not is_framing_error(OSError(errno.EIO, 'Input/output error'), iface)
        assert not is_framing_error(can.CanInitializationError('adapter not found'), iface)
        assert not is_framing_error(RuntimeError('bug'), iface)
        # serial: SerialBus's only uncaused receive error is the bad end delimiter, and a TypeError is
        # ord(b'') on a frame cut short; elsewhere an uncaused CanOperationError is a driver error
        assert is_framing_error(uncaused, iface) is (iface == 'serial')
        assert is_framing_error(TypeError('ord() expected a character'), iface) is (iface == 'serial')


def test_real_serial_bus_garbage_is_counted_and_a_read_error_reopens():
    """
    Check python-can's SerialBus over loop:// with garbage and a closed port.

    python-can's own SerialBus over pyserial's loop:// (bytes written come back as received): what it
    raises for garbage (DLC 12, bad end delimiter, frames cut short by the read timeout) is counted and
    skipped; closing its port (what a vanished adapter looks like to it) re-opens the bus.
    """
    got = []
    link = CanLink('serial', 'loop://', None, {'timeout': 0.02}, lambda m, a: got.append(m),
                   reopen_min_s=0.01, reopen_max_s=0.05, rx_silence_reopen_s=0).start()
    try:
        assert link.wait_up(2.0)
        good = serial_frame(0x101, bytes(range(8)))
        garbage = [serial_frame(0x101, bytes(12)),                 # ValueError (DLC > 8)
                   good[:-1] + b'\x03',                             # CanOperationError (delimiter)
                   good[:3],                                        # struct.error (timestamp cut short)
                   good[:5],                                        # TypeError: ord(b'') (no DLC byte)
                   good[:-1]]                                       # TypeError: ord(b'') (no delimiter)
        for n, data in enumerate(garbage, 1):
            link._bus._ser.write(data)
            assert wait(lambda: link.stats['rx_framing_errors'] == n), (n, link.snapshot())
        link._bus._ser.write(b'\x01\x02' + good)                    # non-frame bytes: skipped, not counted
        assert wait(lambda: len(got) == 1)
        assert bytes(got[0].data) == bytes(range(8)) and got[0].arbitration_id == 0x101
        assert link.stats['rx_framing_errors'] == 5 and link.stats['rx_errors'] == 0
        assert link.stats['link_losses'] == 0 and link.stats['opens'] == 1
        link._bus._ser.close()                                      # CanOperationError from PortNotOpenError
        assert wait(lambda: link.stats['reconnects'] == 1 and link.is_up)
        assert link.stats['rx_errors'] >= 1 and 'could not read from serial' in link.last_error
        link._bus._ser.write(good)                                  # the new bus receives again
        assert wait(lambda: len(got) == 2)
        assert link.stats['rx_framing_errors'] == 5
    finally:
        link.close()


def test_real_slcan_bus_bad_line_is_counted_and_undecodable_bytes_reopen():
    """
    Check python-can's slcanBus over loop:// with bad lines and non-ASCII bytes.

    python-can's slcanBus over loop://: a line with a bad hex digit or too short is skipped (the next
    line is read); a non-ASCII byte stays in slcan's buffer and fails every later read, so it must
    re-open the bus (a fresh buffer) rather than be counted and skipped forever.
    """
    got = []
    link = CanLink('slcan', 'loop://', None, {'sleep_after_open': 0}, lambda m, a: got.append(m),
                   reopen_min_s=0.01, reopen_max_s=0.05, rx_silence_reopen_s=0).start()
    try:
        assert link.wait_up(2.0)
        for n, line in enumerate((b't10Z2aabb\r', b't1\r', b't1012aab\r'), 1):   # ValueError, IndexError, ValueError
            link._bus.serialPortOrig.write(line)
            assert wait(lambda: link.stats['rx_framing_errors'] == n), (n, link.snapshot())
        link._bus.serialPortOrig.write(b't1012aabb\r')
        assert wait(lambda: len(got) == 1) and bytes(got[0].data) == b'\xaa\xbb'
        assert link.stats['link_losses'] == 0
        link._bus.serialPortOrig.write(b'\xff\xfe\r')
        assert wait(lambda: link.stats['reconnects'] == 1 and link.is_up)
        assert link.stats['rx_errors'] >= 1 and link.stats['rx_framing_errors'] == 3
        link._bus.serialPortOrig.write(b't1012ccdd\r')
        assert wait(lambda: len(got) == 2) and bytes(got[1].data) == b'\xcc\xdd'
    finally:
        link.close()


def test_transmit_buffer_full_is_counted_and_persisting_errors_reopen():
    s = Script()
    link, _ = make(s, tx_error_reopen_s=0.1)
    link.start()
    assert link.wait_up(2.0)
    s.tx_raise = can.CanOperationError('Failed to transmit: [Errno 105] No buffer space available',
                                       error_code=errno.ENOBUFS)
    assert link.send(can.Message(arbitration_id=1)) is False          # never raises
    assert link.stats['tx_errors'] == 1 and link.stats['link_losses'] == 0   # a single one: keep the bus
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.3:
        link.send(can.Message(arbitration_id=1))
        time.sleep(0.005)
    assert link.stats['link_losses'] >= 1
    s.tx_raise = None
    assert wait(lambda: link.is_up and link.send(can.Message(arbitration_id=2)))
    link.close()


def test_oserror_on_send_reopens_at_once():
    s = Script()
    link, _ = make(s)
    link.start()
    assert link.wait_up(2.0)
    s.tx_raise = OSError(errno.ENODEV, 'No such device')
    assert link.send(can.Message(arbitration_id=1)) is False
    s.tx_raise = None
    assert wait(lambda: link.stats['reconnects'] == 1)
    link.close()


def test_bus_off_error_frame_reopens_and_error_frames_are_not_forwarded():
    s = Script()
    link, got = make(s)
    link.start()
    assert link.wait_up(2.0)
    s.rx_queue.append(can.Message(arbitration_id=0x20000004, is_error_frame=True, data=bytes(8)))  # ctrl error
    assert wait(lambda: link.stats['bus_error_frames'] == 1)
    assert link.stats['link_losses'] == 0
    s.rx_queue.append(can.Message(arbitration_id=0x20000040, is_error_frame=True, data=bytes(8)))  # bus-off
    assert wait(lambda: link.stats['reconnects'] == 1)
    assert link.stats['bus_off'] == 1 and got == []
    link.close()


def test_silent_bus_reopens():
    s = Script()
    link, _ = make(s, rx_silence_reopen_s=0.1)
    link.start()
    assert link.wait_up(2.0)
    assert wait(lambda: link.stats['reconnects'] >= 1, 3.0)
    assert link.stats['rx_silence'] >= 1
    link.close()


def test_handler_exception_does_not_stop_reception():
    s = Script()
    calls = []

    def handler(m, a):
        calls.append(m)
        if len(calls) == 1:
            raise RuntimeError('bug')
    link = CanLink('flaky', 'x', on_message=handler, reopen_min_s=0.01, rx_silence_reopen_s=0,
                   bus_factory=s.factory).start()
    assert link.wait_up(2.0)
    s.rx_queue += [can.Message(arbitration_id=1), can.Message(arbitration_id=2)]
    assert wait(lambda: len(calls) == 2)
    assert link.stats['rx_handler_errors'] == 1
    link.close()


def test_close_sends_final_frames_and_send_when_down_is_counted():
    s = Script()
    link, _ = make(s)
    link.start()
    assert link.wait_up(2.0)
    bus = link._bus
    link.close(final_messages=(can.Message(arbitration_id=0x201, data=bytes(6)),))
    assert [m.arbitration_id for m in bus.sent] == [0x201]
    assert link.send(can.Message(arbitration_id=1)) is False
    assert link.stats['tx_dropped_link_down'] == 1


def test_virtual_bus_end_to_end():
    got = []
    rx = CanLink('virtual', 'link_test', None, {}, lambda m, a: got.append((m, a)), rx_silence_reopen_s=0).start()
    tx = CanLink('virtual', 'link_test', None, {}, None, rx_silence_reopen_s=0).start()
    assert rx.wait_up(2.0) and tx.wait_up(2.0)
    for k in range(100):
        assert tx.send(can.Message(arbitration_id=0x101, is_extended_id=False, data=k.to_bytes(8, 'little')))
    assert wait(lambda: len(got) == 100)
    assert [int.from_bytes(m.data, 'little') for m, _ in got] == list(range(100))
    tx.close()
    rx.close()


def test_failing_log_and_state_callbacks_do_not_stop_the_supervisor():
    """
    Check failing log and state callbacks do not stop the supervisor.

    rclpy's logger raised 'Logger severity cannot be changed between calls' from the link thread.
    """
    s = Script()

    def bad(*a):
        raise ValueError('Logger severity cannot be changed between calls.')
    link = CanLink('flaky', 'x', on_message=None, reopen_min_s=0.01, rx_silence_reopen_s=0, bus_factory=s.factory,
                   log=bad, on_state=bad).start()
    assert link.wait_up(2.0)
    s.rx_raise, s.rx_raise_once = can.CanOperationError('could not read from serial'), True
    assert wait(lambda: link.stats['reconnects'] == 1)
    assert link.stats['log_errors'] >= 2 and link.stats['callback_errors'] >= 2
    link.close()
