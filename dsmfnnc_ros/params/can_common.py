"""
The parameters both ends of the CAN link share (``can_bridge`` and ``rig_emulator``).

Bus, DBC frame map, signal names and scales, defined once; the two schemas (``can_bridge.py``, ``rig_emulator.py``) add
their own.  All apply at the next start of the process (``restart``: read-only on the bridge).
"""
from __future__ import annotations

from typing import Any

import yaml

from .schema import double_spec as _d
from .schema import ParamError, ParamSpec
from .schema import string_spec as _s
from ..models.sensor import CART_COUNTS_PER_M, WEDGE_COUNTS_PER_RAD


# -- shared: bus, frame map, scales ------------------------------------------------------------------
BUS_PARAMS: tuple[ParamSpec, ...] = (
    _s('interface', 'socketcan', 'python-can interface (socketcan, slcan, serial, pcan, kvaser, virtual, ...)',
       apply='restart', group='bus'),
    _s('channel', 'can0', 'python-can channel (can0, /dev/ttyUSB0, a pty path, a virtual channel name)',
       apply='restart', group='bus'),
    ParamSpec('bitrate', 'int', 1000000, 'CAN bit rate (ignored by interfaces without one: serial, virtual)',
              'bit/s', min=10000, max=8000000, apply='restart', group='bus'),
    _s('bus_kwargs', '{}', 'extra keyword arguments for can.Bus as a YAML/JSON mapping, e.g. '
       '"{baudrate: 115200}" for serial, "{receive_own_messages: false}"', apply='restart', group='bus'),
    _d('reopen_min_s', 0.05, 'first back-off before re-opening the bus after an error', 's', min=0.001,
       max=10.0, apply='restart', group='bus'),
    _d('reopen_max_s', 1.0, 'largest back-off (doubles from reopen_min_s up to this)', 's', min=0.001,
       max=60.0, apply='restart', group='bus'),
    _d('tx_error_reopen_s', 0.2, 'send errors (e.g. transmit buffer full, ENOBUFS) persisting this long '
       '-> re-open the bus', 's', min=0.0, min_exclusive=True, max=10.0, apply='restart', group='bus'),
    _d('rx_silence_reopen_s', 1.0, 'no frame received for this long -> re-open the bus (0 disables)', 's',
       min=0.0, max=60.0, apply='restart', group='bus'),
)

FRAME_PARAMS: tuple[ParamSpec, ...] = (
    _s('dbc_file', '', 'DBC file of the frame map; empty = the shipped config/seesaw_rig.dbc',
       apply='restart', group='frames'),
    _s('encoder_frame', 'EncoderState', 'DBC frame name of the encoder sample (rig -> bridge)',
       apply='restart', group='frames'),
    _s('encoder_cart_signal', 'cart_counts', 'signal: cart position in counts', apply='restart',
       group='frames'),
    _s('encoder_wedge_signal', 'wedge_counts', 'signal: wedge angle in counts', apply='restart',
       group='frames'),
    _s('status_frame', 'DriveStatus', 'DBC frame name of the drive status (rig -> bridge)',
       apply='restart', group='frames'),
    _s('status_state_signal', 'state', 'signal: drive state 0 disabled / 1 enabled / 2 fault',
       apply='restart', group='frames'),
    _s('status_fault_signal', 'fault_code', 'signal: fault code', apply='restart', group='frames'),
    _s('status_current_signal', 'current_mA', 'signal: motor current', apply='restart', group='frames'),
    _s('status_counter_signal', 'counter', 'signal: status frame counter', apply='restart',
       group='frames'),
    _s('command_frame', 'DriveCommand', 'DBC frame name of the force command (bridge -> rig)',
       apply='restart', group='frames'),
    _s('command_force_signal', 'force_mN', 'signal: force', apply='restart', group='frames'),
    _s('command_enable_signal', 'enable', 'signal: enable 1 / disable 0', apply='restart',
       group='frames'),
    _s('command_counter_signal', 'counter', 'signal: command counter (must change every frame)',
       apply='restart', group='frames'),
    _d('force_n_per_unit', 0.001, 'newtons per unit of the force signal (mN -> 0.001)', 'N',
       min=0.0, min_exclusive=True, max=1e6, apply='restart', group='frames'),
    _d('current_a_per_unit', 0.001, 'amperes per unit of the current signal (mA -> 0.001)', 'A',
       min=0.0, min_exclusive=True, max=1e6, apply='restart', group='frames'),
    _d('cart_counts_per_m', CART_COUNTS_PER_M, 'cart encoder scale', 'counts/m', min=0.0, min_exclusive=True,
       max=1e9, apply='restart', group='frames'),
    _d('wedge_counts_per_rad', WEDGE_COUNTS_PER_RAD, 'wedge encoder scale (4096 lines x4 per turn)',
       'counts/rad', min=0.0, min_exclusive=True, max=1e9, apply='restart', group='frames'),
)


def parse_mapping(name: str, text: str) -> dict[str, Any]:
    """Parse a YAML/JSON mapping given as a string parameter (``bus_kwargs``, ``plant_params``)."""
    if text is None or str(text).strip() == '':
        return {}
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ParamError(name, f'not a YAML/JSON mapping: {text!r} ({exc.__class__.__name__})') from None
    if value is None:
        return {}
    if not isinstance(value, dict) or not all(isinstance(k, str) for k in value):
        raise ParamError(name, f'expected a mapping of names to values, got {text!r}')
    return value


def check_consistency(values: dict[str, Any]) -> None:
    """Cross-parameter rules (single values are checked by their spec)."""
    if 'reopen_min_s' in values and 'reopen_max_s' in values and values['reopen_min_s'] > values['reopen_max_s']:
        raise ParamError('reopen_max_s', f'must be >= reopen_min_s ({values["reopen_min_s"]})')
    if 'physics_rate_hz' in values and 'encoder_rate_hz' in values:
        ratio = values['physics_rate_hz'] / values['encoder_rate_hz']
        if ratio < 1 or abs(ratio - round(ratio)) > 1e-9:
            raise ParamError('physics_rate_hz', f'must be an integer multiple of encoder_rate_hz '
                             f'({values["encoder_rate_hz"]:g}), got {values["physics_rate_hz"]:g}')
    if 'command_rate_hz' in values and 'command_timeout_s' in values:
        if values['command_timeout_s'] < 1.0 / values['command_rate_hz']:
            raise ParamError('command_timeout_s', 'must be at least one command period')
    if 'bus_kwargs' in values:
        parse_mapping('bus_kwargs', values['bus_kwargs'])
