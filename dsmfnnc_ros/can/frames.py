"""
Protocol layer: the rig's frame map (a DBC file loaded with cantools) and counts <-> SI scaling.

No transport, no ROS.  Frame and signal names come from parameters, so another rig's DBC works
without code changes.  ``FrameMap.decode`` never raises on bad input: it returns a ``Rejected``
with a short reason (``unknown_id``, ``wrong_dlc``, ``out_of_range``, ``error_frame``,
``remote_frame``, ``id_type``, ``malformed``) for the caller to count.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
import os
from pathlib import Path
import struct
import sys
from typing import Any, Mapping, Union

import can
import cantools

from ..params.can_common import FRAME_PARAMS

ENCODER, STATUS, COMMAND = 'encoder', 'status', 'command'

DRIVE_DISABLED, DRIVE_ENABLED, DRIVE_FAULT = 0, 1, 2
DRIVE_STATE_NAMES = {DRIVE_DISABLED: 'disabled', DRIVE_ENABLED: 'enabled', DRIVE_FAULT: 'fault'}
FAULT_NONE, FAULT_COMMAND_TIMEOUT, FAULT_COUNTER_FROZEN = 0, 1, 2
FAULT_NAMES = {FAULT_NONE: 'none', FAULT_COMMAND_TIMEOUT: 'command_timeout',
               FAULT_COUNTER_FROZEN: 'counter_frozen'}

REJECT_REASONS = ('unknown_id', 'wrong_dlc', 'out_of_range', 'error_frame', 'remote_frame', 'id_type',
                  'malformed', 'unexpected_frame')


class FrameMapError(ValueError):
    """The DBC or a frame/signal name parameter does not fit; the message says which."""


@dataclass(frozen=True)
class Rejected:
    reason: str
    detail: str = ''


@dataclass(frozen=True)
class EncoderSample:
    cart_counts: int
    wedge_counts: int
    cart_m: float
    wedge_rad: float
    timestamp: float


@dataclass(frozen=True)
class DriveStatus:
    state: int
    fault_code: int
    current_a: float
    counter: int
    timestamp: float


@dataclass(frozen=True)
class DriveCommand:
    force_n: float
    enable: bool
    counter: int
    timestamp: float


Decoded = Union[EncoderSample, DriveStatus, DriveCommand, Rejected]


def default_dbc_path() -> str:
    """Return the shipped ``config/seesaw_rig.dbc``: from the ament index, the install prefix, or the source tree."""
    candidates = []
    try:  # installed with colcon or pip (data_files under <prefix>/share/dsmfnnc_ros)
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory('dsmfnnc_ros')) / 'config' / 'seesaw_rig.dbc')
    except Exception:  # noqa: BLE001 - not installed in an ament prefix
        pass
    candidates.append(Path(sys.prefix) / 'share' / 'dsmfnnc_ros' / 'config' / 'seesaw_rig.dbc')
    candidates.append(Path(__file__).resolve().parents[2] / 'config' / 'seesaw_rig.dbc')
    for c in candidates:
        if c.is_file():
            return str(c)
    raise FrameMapError('dbc_file is empty and the shipped seesaw_rig.dbc was not found in '
                        + ', '.join(str(c) for c in candidates))


def counter_next(counter: int, modulus: int = 256) -> int:
    return (counter + 1) % modulus


def counter_delta(previous: int, current: int, modulus: int = 256) -> int:
    """Frames from ``previous`` to ``current`` on a wrapping counter (0 = unchanged; 255 -> 0 is 1)."""
    return (current - previous) % modulus


class _Signals:
    def __init__(self, db, frame_param: str, frame_name: str, signal_params: Mapping[str, str]):
        try:
            self.message = db.get_message_by_name(frame_name)
        except KeyError:
            raise FrameMapError(f'{frame_param}: frame {frame_name!r} is not in the DBC '
                                f'(frames: {sorted(m.name for m in db.messages)})') from None
        names = {s.name: s for s in self.message.signals}
        self.names = {}
        for role, (param, signal) in signal_params.items():
            if signal not in names:
                raise FrameMapError(f'{param}: signal {signal!r} is not in frame {frame_name} '
                                    f'(signals: {sorted(names)})')
            self.names[role] = signal
        self.signals = names
        self.frame_id = self.message.frame_id
        self.length = self.message.length
        self.extended = self.message.is_extended_frame
        self._fast = self._fast_layout()

    _INT_CODES = {(8, False): 'B', (8, True): 'b', (16, False): 'H', (16, True): 'h', (32, False): 'I',
                  (32, True): 'i', (64, False): 'Q', (64, True): 'q'}

    def _fast_layout(self):
        """
        One ``struct`` for the whole frame when its layout allows it, else None (cantools decodes it).

        Every signal a little-endian integer of 8/16/32/64 bits at a byte boundary, none overlapping, no
        multiplexing: the rig's DBC.  ``decode_values`` then gives exactly cantools' values (raw * scale + offset).
        """
        if self.message.is_multiplexed():
            return None
        fmt, pos, order = '<', 0, []
        for sig in sorted(self.message.signals, key=lambda x: x.start):
            code = self._INT_CODES.get((sig.length, bool(sig.is_signed)))
            if (code is None or sig.is_float or sig.byte_order != 'little_endian' or sig.start % 8
                    or sig.start // 8 < pos or sig.multiplexer_ids):
                return None
            fmt += 'x' * (sig.start // 8 - pos) + code
            pos = sig.start // 8 + sig.length // 8
            order.append((sig.name, sig.scale, sig.offset))
        if pos > self.length:
            return None
        return struct.Struct(fmt + 'x' * (self.length - pos)), tuple(order)

    def decode_values(self, data: bytes) -> dict:
        """Return the frame's signals, scaled, as ``message.decode(data, decode_choices=False, scaling=True)`` does."""
        if self._fast is None:
            return self.message.decode(data, decode_choices=False, scaling=True)
        layout, order = self._fast
        return {name: raw * scale + offset for (name, scale, offset), raw in zip(order, layout.unpack(data))}

    def modulus(self, role: str) -> int:
        return 1 << self.signals[self.names[role]].length

    def in_range(self, values: Mapping[str, Any]) -> str:
        """'' if every signal is within its DBC [min, max], else the first offending signal."""
        for name, v in values.items():
            s = self.signals[name]
            if isinstance(v, float) and not math.isfinite(v):
                return f'{name}={v}'
            if (s.minimum is not None and v < s.minimum) or (s.maximum is not None and v > s.maximum):
                return f'{name}={v} not in [{s.minimum}, {s.maximum}]'
        return ''


class FrameMap:
    """
    Encode/decode of the three frames of the rig, from a DBC and the names in ``params``.

    ``params`` holds (at least) the frame/signal-name and scale parameters of
    :mod:`dsmfnnc_ros.params.can_common` (``FRAME_PARAMS``); missing ones take their defaults.
    """

    def __init__(self, params: Mapping[str, Any] | None = None):
        p = {s.name: s.default for s in FRAME_PARAMS}
        p.update(params or {})
        path = p['dbc_file'] or default_dbc_path()
        if not os.path.isfile(path):
            raise FrameMapError(f'dbc_file: {path!r} does not exist')
        try:
            db = cantools.database.load_file(path, strict=True)
        except Exception as exc:  # noqa: BLE001 - cantools raises many kinds
            raise FrameMapError(f'dbc_file: cannot load {path!r}: {exc}') from None
        self.dbc_path = path
        self.cart_counts_per_m = float(p['cart_counts_per_m'])
        self.wedge_counts_per_rad = float(p['wedge_counts_per_rad'])
        self.force_n_per_unit = float(p['force_n_per_unit'])
        self.current_a_per_unit = float(p['current_a_per_unit'])
        self.encoder = _Signals(db, 'encoder_frame', p['encoder_frame'], {
            'cart': ('encoder_cart_signal', p['encoder_cart_signal']),
            'wedge': ('encoder_wedge_signal', p['encoder_wedge_signal'])})
        self.status = _Signals(db, 'status_frame', p['status_frame'], {
            'state': ('status_state_signal', p['status_state_signal']),
            'fault': ('status_fault_signal', p['status_fault_signal']),
            'current': ('status_current_signal', p['status_current_signal']),
            'counter': ('status_counter_signal', p['status_counter_signal'])})
        self.command = _Signals(db, 'command_frame', p['command_frame'], {
            'force': ('command_force_signal', p['command_force_signal']),
            'enable': ('command_enable_signal', p['command_enable_signal']),
            'counter': ('command_counter_signal', p['command_counter_signal'])})
        ids = [self.encoder.frame_id, self.status.frame_id, self.command.frame_id]
        if len(set(ids)) != 3:
            raise FrameMapError(f'encoder_frame, status_frame and command_frame must be three different '
                                f'frames, got ids {[hex(i) for i in ids]}')
        self._by_id = {self.encoder.frame_id: (ENCODER, self.encoder),
                       self.status.frame_id: (STATUS, self.status),
                       self.command.frame_id: (COMMAND, self.command)}
        self.command_counter_modulus = self.command.modulus('counter')
        self.status_counter_modulus = self.status.modulus('counter')

    # -- scaling --------------------------------------------------------------------------------------
    def cart_to_counts(self, x_m: float) -> int:
        return int(round(x_m * self.cart_counts_per_m))

    def wedge_to_counts(self, theta_rad: float) -> int:
        return int(round(theta_rad * self.wedge_counts_per_rad))

    # -- decode ---------------------------------------------------------------------------------------
    def decode(self, msg: can.Message) -> Decoded:
        if msg.is_error_frame:
            return Rejected('error_frame')
        if msg.is_remote_frame:
            return Rejected('remote_frame', hex(msg.arbitration_id))
        entry = self._by_id.get(msg.arbitration_id)
        if entry is None:
            return Rejected('unknown_id', hex(msg.arbitration_id))
        role, sig = entry
        if bool(msg.is_extended_id) != bool(sig.extended):
            return Rejected('id_type', hex(msg.arbitration_id))
        data = bytes(msg.data)
        if len(data) != sig.length or msg.dlc != sig.length:
            return Rejected('wrong_dlc', f'{sig.message.name}: {len(data)} bytes, expected {sig.length}')
        try:
            values = sig.decode_values(data)
        except Exception as exc:  # noqa: BLE001
            return Rejected('malformed', f'{sig.message.name}: {exc}')
        bad = sig.in_range(values)
        if bad:
            return Rejected('out_of_range', f'{sig.message.name}: {bad}')
        n = sig.names
        ts = float(msg.timestamp)
        if role == ENCODER:
            c, w = int(values[n['cart']]), int(values[n['wedge']])
            return EncoderSample(c, w, c / self.cart_counts_per_m, w / self.wedge_counts_per_rad, ts)
        if role == STATUS:
            return DriveStatus(int(values[n['state']]), int(values[n['fault']]),
                               values[n['current']] * self.current_a_per_unit, int(values[n['counter']]), ts)
        return DriveCommand(values[n['force']] * self.force_n_per_unit, bool(values[n['enable']]),
                            int(values[n['counter']]), ts)

    # -- encode ---------------------------------------------------------------------------------------
    def _encode(self, sig: _Signals, values: dict, timestamp: float | None) -> can.Message:
        data = sig.message.encode(values, scaling=True, strict=True)
        kw = {} if timestamp is None else {'timestamp': timestamp}
        return can.Message(arbitration_id=sig.frame_id, is_extended_id=sig.extended, data=data,
                           dlc=sig.length, **kw)

    def encode_command(self, force_n: float, enable: bool, counter: int,
                       timestamp: float | None = None) -> can.Message:
        """DriveCommand; the force is clipped into the DBC range of its signal, NaN refused."""
        if not math.isfinite(force_n):
            raise ValueError(f'force must be finite, got {force_n!r}')
        s = self.command
        units = self._clip(s, 'force', int(round(force_n / self.force_n_per_unit)))
        return self._encode(s, {s.names['force']: units, s.names['enable']: 1 if enable else 0,
                                s.names['counter']: counter % self.command_counter_modulus}, timestamp)

    def encode_encoder(self, cart_m: float, wedge_rad: float, timestamp: float | None = None) -> can.Message:
        s = self.encoder
        return self._encode(s, {s.names['cart']: self._clip(s, 'cart', self.cart_to_counts(cart_m)),
                                s.names['wedge']: self._clip(s, 'wedge', self.wedge_to_counts(wedge_rad))},
                            timestamp)

    def encode_status(self, state: int, fault_code: int, current_a: float, counter: int,
                      timestamp: float | None = None) -> can.Message:
        s = self.status
        cur = self._clip(s, 'current', int(round(current_a / self.current_a_per_unit)))
        return self._encode(s, {s.names['state']: state, s.names['fault']: fault_code, s.names['current']: cur,
                                s.names['counter']: counter % self.status_counter_modulus}, timestamp)

    @staticmethod
    def _clip(sig: _Signals, role: str, v: int) -> int:
        s = sig.signals[sig.names[role]]
        if s.minimum is not None:
            v = max(v, int(math.ceil(s.minimum)))
        if s.maximum is not None:
            v = min(v, int(math.floor(s.maximum)))
        return v
