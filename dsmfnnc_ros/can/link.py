"""
Transport layer: one python-can bus that stays up.

``CanLink`` opens a bus from (interface, channel, bitrate, extra kwargs), receives on a
``can.Notifier`` thread, sends without ever raising, and supervises the bus from its own thread:
error frames and bus-off are counted, a receive error that is not just a garbled frame (a vanished
adapter or pty, an OSError), send errors that persist (transmit buffer full, ENOBUFS), a bus-off
or a silent bus make it close the bus and re-open it after an exponential, bounded back-off.
Nothing here knows about frames or ROS; any python-can interface works.
"""
from __future__ import annotations

from collections import Counter
import logging
import struct
import threading
import time
from typing import Any, Callable, Mapping, Optional

import can

from .bulk_serial import make_bus

CAN_ERR_BUSOFF = 0x00000040      # socketcan error class bit in an error frame's id
SEND_TIMEOUT_S = 0.005

_log = logging.getLogger('dsmfnnc_ros.can.link')


#: what python-can's byte-stream readers raise for bytes that are not a frame, after which they read on
#: from the next start byte: serial (DLC > 8: ValueError; timestamp or id cut short by the read timeout:
#: struct.error) and slcan (a bad hex digit: ValueError; a line too short for its id/DLC: IndexError)
_GARBLED_FRAME_TYPES = (ValueError, struct.error, IndexError)
#: interfaces whose uncaused CanOperationError / TypeError on receive can only come from a bad frame
_SERIAL_INTERFACES = frozenset({'serial'})


def _causes(exc: BaseException):
    """Return the exceptions ``exc`` was raised from (``raise ... from``, or while handling), innermost last."""
    seen = {id(exc)}
    e = exc.__cause__ or exc.__context__
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        yield e
        e = e.__cause__ or e.__context__


def is_framing_error(exc: BaseException, interface: str = '') -> bool:
    """
    Tell whether ``exc`` is a garbled frame on a byte-stream interface.

    A garbled frame on a byte-stream interface: count it and keep the bus (the reader resynchronises
    on the next frame); anything else means the device failed and the bus is re-opened.

    Decided on the exception's type and what it was raised from, as python-can (4.x) raises them:

    * ValueError, struct.error, IndexError: a bad frame (see ``_GARBLED_FRAME_TYPES``).
    * CanOperationError raised from an OSError (pyserial's SerialException is one; socketcan's socket
      errors): the device failed.  Raised from anything else (slcan's UnicodeDecodeError for a non-ASCII
      byte: slcan keeps those bytes in its buffer, so every later read fails the same way until the bus
      is re-opened; a driver's own error): not a framing error either.
    * CanOperationError raised from nothing, on the ``serial`` interface: the only one SerialBus raises
      on receive is the bad end delimiter of a frame.  On other interfaces it is a driver error.
    * TypeError on the ``serial`` interface: a frame cut short by the read timeout where SerialBus reads
      a single byte (DLC, end delimiter) and calls ``ord(b'')`` on the empty read.
    """
    if isinstance(exc, _GARBLED_FRAME_TYPES):
        return True
    serial_like = interface in _SERIAL_INTERFACES
    if isinstance(exc, can.CanOperationError):
        return serial_like and next(_causes(exc), None) is None
    return serial_like and isinstance(exc, TypeError)


class _Listener(can.Listener):
    def __init__(self, link: 'CanLink', generation: int):
        self.link = link
        self.generation = generation

    def on_message_received(self, msg: can.Message) -> None:
        self.link._on_rx(msg, self.generation)

    def on_error(self, exc: Exception) -> None:
        self.link._on_rx_error(exc, self.generation)


class CanLink:
    """
    A self-healing python-can bus.

    ``on_message(msg, arrival)`` is called on the receive thread for every data frame
    (``arrival`` = ``time.time()`` at reception); error frames are counted, not forwarded.
    ``on_state(up)`` is called on the supervisor thread when the bus goes up or down.
    ``bus_factory(**config)`` replaces ``can.Bus`` (tests).
    """

    #: the bus parameters both nodes share (dsmfnnc_ros.params.can_common.BUS_PARAMS) that CanLink takes by name
    TIMING_PARAMS = ('reopen_min_s', 'reopen_max_s', 'tx_error_reopen_s', 'rx_silence_reopen_s')

    @classmethod
    def from_params(cls, values: Mapping[str, Any], bus_kwargs: Mapping[str, Any],
                    on_message: Callable[[can.Message, float], None], **kw) -> 'CanLink':
        """
        Make a link from a node's validated parameter values.

        The values give interface, channel, bitrate and the re-open timings; ``bus_kwargs`` are
        the parsed ``bus_kwargs``; ``kw`` as for the constructor.
        """
        return cls(values['interface'], values['channel'], values['bitrate'], bus_kwargs, on_message,
                   **{k: values[k] for k in cls.TIMING_PARAMS}, **kw)

    def __init__(self, interface: str, channel: str, bitrate: int | None = None,
                 bus_kwargs: Optional[Mapping[str, Any]] = None,
                 on_message: Callable[[can.Message, float], None] | None = None, *,
                 reopen_min_s: float = 0.05, reopen_max_s: float = 1.0, tx_error_reopen_s: float = 0.2,
                 rx_silence_reopen_s: float = 1.0, on_state: Callable[[bool], None] | None = None,
                 bus_factory: Callable[..., can.BusABC] | None = None,
                 log: Callable[[int, str], None] | None = None):
        self.config = {'interface': interface, 'channel': channel}
        if bitrate:
            self.config['bitrate'] = int(bitrate)
        self.config.update(dict(bus_kwargs or {}))
        self.on_message = on_message or (lambda msg, arrival: None)
        self.on_state = on_state or (lambda up: None)
        self.reopen_min_s = reopen_min_s
        self.reopen_max_s = max(reopen_max_s, reopen_min_s)
        self.tx_error_reopen_s = tx_error_reopen_s
        self.rx_silence_reopen_s = rx_silence_reopen_s
        self.bus_factory = bus_factory or make_bus
        self._user_log = log or (lambda level, text: _log.log(level, text))
        self.stats: Counter = Counter()
        self.last_error = ''
        self._bus: can.BusABC | None = None
        self._notifier: can.Notifier | None = None
        self._generation = 0
        self._lock = threading.Lock()               # guards _bus for send vs. teardown
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._lost_reason = ''
        self._tx_error_since: float | None = None
        self._last_rx = 0.0
        self._thread: threading.Thread | None = None
        self._backoff = reopen_min_s

    def _log(self, level: int, text: str) -> None:
        try:
            self._user_log(level, text)
        except Exception:  # noqa: BLE001 - a logging problem must not stop the supervisor
            self.stats['log_errors'] += 1

    def _notify_state(self, up: bool) -> None:
        try:
            self.on_state(up)
        except Exception:  # noqa: BLE001
            self.stats['callback_errors'] += 1

    # -- public -------------------------------------------------------------------------------------
    @property
    def is_up(self) -> bool:
        return self._bus is not None

    def start(self) -> 'CanLink':
        self._thread = threading.Thread(target=self._supervise, name='can-link', daemon=True)
        self._thread.start()
        return self

    def wait_up(self, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.is_up:
                return True
            time.sleep(0.01)
        return self.is_up

    def send(self, msg: can.Message) -> bool:
        """Send one frame; False (counted, never raised) when the bus is down or the send failed."""
        with self._lock:
            bus = self._bus
            if bus is None:
                self.stats['tx_dropped_link_down'] += 1
                return False
            try:
                bus.send(msg, timeout=SEND_TIMEOUT_S)
            except (can.CanError, OSError, ValueError) as exc:
                self.stats['tx_errors'] += 1
                self.last_error = f'send: {exc.__class__.__name__}: {exc}'
                now = time.monotonic()
                if self._tx_error_since is None:
                    self._tx_error_since = now
                if isinstance(exc, OSError) and not _is_transient_oserror(exc):
                    self._mark_lost(self.last_error)
                return False
            except Exception as exc:  # noqa: BLE001 - an interface bug must not kill the caller
                self.stats['tx_errors'] += 1
                self.last_error = f'send: {exc.__class__.__name__}: {exc}'
                self._mark_lost(self.last_error)
                return False
            self._tx_error_since = None
            self.stats['tx_frames'] += 1
            return True

    def close(self, final_messages: tuple[can.Message, ...] = ()) -> None:
        """Stop supervising; send ``final_messages`` if the bus is up, then shut the bus down."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for m in final_messages:
            self.send(m)
        self._teardown()

    def snapshot(self) -> dict[str, Any]:
        out = dict(self.stats)
        out['up'] = self.is_up
        out['last_error'] = self.last_error
        return out

    # -- receive thread -----------------------------------------------------------------------------
    def _on_rx(self, msg: can.Message, generation: int) -> None:
        if generation != self._generation:
            return
        self._last_rx = time.monotonic()
        if msg.is_error_frame:
            self.stats['bus_error_frames'] += 1
            if msg.arbitration_id & CAN_ERR_BUSOFF:
                self.stats['bus_off'] += 1
                self._mark_lost('bus-off')
            return
        self.stats['rx_frames'] += 1
        try:
            self.on_message(msg, time.time())
        except Exception as exc:  # noqa: BLE001 - a handler bug must not stop reception
            self.stats['rx_handler_errors'] += 1
            self.last_error = f'rx handler: {exc.__class__.__name__}: {exc}'

    def _on_rx_error(self, exc: Exception, generation: int) -> None:
        if generation != self._generation:
            time.sleep(0.01)
            return
        if is_framing_error(exc, self.config['interface']):
            self.stats['rx_framing_errors'] += 1
            self.last_error = f'receive: {exc.__class__.__name__}: {exc}'
            return
        self.stats['rx_errors'] += 1
        self.last_error = f'receive: {exc.__class__.__name__}: {exc}'
        self._mark_lost(self.last_error)
        time.sleep(0.05)        # the supervisor tears this bus down; do not spin on a dead port

    # -- supervisor ---------------------------------------------------------------------------------
    def _mark_lost(self, reason: str) -> None:
        if not self._lost_reason:
            self._lost_reason = reason
        self._wake.set()

    def _open(self) -> bool:
        try:
            bus = self.bus_factory(**self.config)
        except Exception as exc:  # noqa: BLE001 - every interface raises its own kind
            self.stats['open_failures'] += 1
            self.last_error = f'open: {exc.__class__.__name__}: {exc}'
            return False
        self._generation += 1
        self._lost_reason = ''
        self._tx_error_since = None
        self._last_rx = time.monotonic()
        try:
            notifier = can.Notifier(bus, [_Listener(self, self._generation)], timeout=0.05)
        except Exception as exc:  # noqa: BLE001
            self.stats['open_failures'] += 1
            self.last_error = f'notifier: {exc.__class__.__name__}: {exc}'
            _quiet_shutdown(bus)
            return False
        with self._lock:
            self._bus, self._notifier = bus, notifier
        self.stats['opens'] += 1
        if self.stats['opens'] > 1:
            self.stats['reconnects'] += 1
        self._log(logging.INFO, f'CAN bus up: {self._describe()}')
        self._notify_state(True)
        return True

    def _teardown(self) -> None:
        with self._lock:
            bus, notifier = self._bus, self._notifier
            self._bus = self._notifier = None
            self._generation += 1
        if notifier is not None:
            try:
                notifier.stop(timeout=0.5)
            except Exception:  # noqa: BLE001
                pass
        if bus is not None:
            _quiet_shutdown(bus)

    def _describe(self) -> str:
        return ', '.join(f'{k}={v}' for k, v in self.config.items())

    def _supervise(self) -> None:
        while not self._stop.is_set():
            try:
                self._supervise_once()
            except Exception as exc:  # noqa: BLE001 - the supervisor must outlive any bug below it
                self.stats['supervisor_errors'] += 1
                self.last_error = f'supervisor: {exc.__class__.__name__}: {exc}'
                self._stop.wait(self.reopen_min_s)

    def _supervise_once(self) -> None:
        if self._bus is None:
            if self._open():
                self._backoff = self.reopen_min_s
            else:
                self._sleep_backoff()
            return
        self._wake.wait(0.02)
        self._wake.clear()
        if self._stop.is_set():
            return
        now = time.monotonic()
        reason = self._lost_reason
        if not reason and self._tx_error_since is not None and now - self._tx_error_since > self.tx_error_reopen_s:
            reason = f'send errors for {now - self._tx_error_since:.2f} s ({self.last_error})'
        if not reason and self.rx_silence_reopen_s > 0 and now - self._last_rx > self.rx_silence_reopen_s:
            reason = f'no frame received for {now - self._last_rx:.2f} s'
            self.stats['rx_silence'] += 1
        if reason:
            self.stats['link_losses'] += 1
            self._log(logging.WARNING, f'CAN bus down ({reason}); re-opening in {self._backoff:.3f} s')
            self._teardown()
            self._notify_state(False)
            self._sleep_backoff()

    def _sleep_backoff(self) -> None:
        self._stop.wait(self._backoff)
        self._backoff = min(self._backoff * 2.0, self.reopen_max_s)


def _is_transient_oserror(exc: OSError) -> bool:
    import errno
    return getattr(exc, 'errno', None) in (errno.ENOBUFS, errno.EAGAIN, errno.EINTR)


def _quiet_shutdown(bus: can.BusABC) -> None:
    try:
        bus.shutdown()
    except Exception:  # noqa: BLE001 - a vanished adapter may fail to close
        pass
