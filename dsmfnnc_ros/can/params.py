"""Parameter schemas of the CAN side: the ``can_bridge`` node and the ``rig_emulator``.

One definition per parameter (name, type, default, unit, range, description), in the same
``ParamSpec`` form as the controller's schema.  Parameters both sides share (bus, DBC, frame and
signal names, scales) are defined once and appear in both tuples.
``python -m dsmfnnc_ros.can.params`` prints the markdown tables of docs/can.md.
"""
from __future__ import annotations

import math
from typing import Any

import yaml

from sim_plant_node.plants.seesaw_lagrange import X0_PAPER

from ..params import ParamError, ParamSpec, markdown_table
from ..params import double_spec as _d

WEDGE_COUNTS_PER_RAD = 4096 * 4 / (2 * math.pi)


def _s(name, default, description, **kw):
    return ParamSpec(name, 'string', default, description, **kw)


# -- shared: bus, frame map, scales ------------------------------------------------------------------
BUS_PARAMS: tuple[ParamSpec, ...] = (
    _s('interface', 'socketcan', 'python-can interface (socketcan, slcan, serial, pcan, kvaser, virtual, ...)',
       apply='reconfigure', group='bus'),
    _s('channel', 'can0', 'python-can channel (can0, /dev/ttyUSB0, a pty path, a virtual channel name)',
       apply='reconfigure', group='bus'),
    ParamSpec('bitrate', 'int', 1000000, 'CAN bit rate (ignored by interfaces without one: serial, virtual)',
              'bit/s', min=10000, max=8000000, apply='reconfigure', group='bus'),
    _s('bus_kwargs', '{}', 'extra keyword arguments for can.Bus as a YAML/JSON mapping, e.g. '
       '"{baudrate: 115200}" for serial, "{receive_own_messages: false}"', apply='reconfigure', group='bus'),
    _d('reopen_min_s', 0.05, 'first back-off before re-opening the bus after an error', 's', min=0.001,
       max=10.0, apply='reconfigure', group='bus'),
    _d('reopen_max_s', 1.0, 'largest back-off (doubles from reopen_min_s up to this)', 's', min=0.001,
       max=60.0, apply='reconfigure', group='bus'),
    _d('tx_error_reopen_s', 0.2, 'send errors (e.g. transmit buffer full, ENOBUFS) persisting this long '
       '-> re-open the bus', 's', min=0.0, min_exclusive=True, max=10.0, apply='reconfigure', group='bus'),
    _d('rx_silence_reopen_s', 1.0, 'no frame received for this long -> re-open the bus (0 disables)', 's',
       min=0.0, max=60.0, apply='reconfigure', group='bus'),
)

FRAME_PARAMS: tuple[ParamSpec, ...] = (
    _s('dbc_file', '', 'DBC file of the frame map; empty = the shipped config/seesaw_rig.dbc',
       apply='reconfigure', group='frames'),
    _s('encoder_frame', 'EncoderState', 'DBC frame name of the encoder sample (rig -> bridge)',
       apply='reconfigure', group='frames'),
    _s('encoder_cart_signal', 'cart_counts', 'signal: cart position in counts', apply='reconfigure',
       group='frames'),
    _s('encoder_wedge_signal', 'wedge_counts', 'signal: wedge angle in counts', apply='reconfigure',
       group='frames'),
    _s('status_frame', 'DriveStatus', 'DBC frame name of the drive status (rig -> bridge)',
       apply='reconfigure', group='frames'),
    _s('status_state_signal', 'state', 'signal: drive state 0 disabled / 1 enabled / 2 fault',
       apply='reconfigure', group='frames'),
    _s('status_fault_signal', 'fault_code', 'signal: fault code', apply='reconfigure', group='frames'),
    _s('status_current_signal', 'current_mA', 'signal: motor current', apply='reconfigure', group='frames'),
    _s('status_counter_signal', 'counter', 'signal: status frame counter', apply='reconfigure',
       group='frames'),
    _s('command_frame', 'DriveCommand', 'DBC frame name of the force command (bridge -> rig)',
       apply='reconfigure', group='frames'),
    _s('command_force_signal', 'force_mN', 'signal: force', apply='reconfigure', group='frames'),
    _s('command_enable_signal', 'enable', 'signal: enable 1 / disable 0', apply='reconfigure',
       group='frames'),
    _s('command_counter_signal', 'counter', 'signal: command counter (must change every frame)',
       apply='reconfigure', group='frames'),
    _d('force_n_per_unit', 0.001, 'newtons per unit of the force signal (mN -> 0.001)', 'N',
       min=0.0, min_exclusive=True, max=1e6, apply='reconfigure', group='frames'),
    _d('current_a_per_unit', 0.001, 'amperes per unit of the current signal (mA -> 0.001)', 'A',
       min=0.0, min_exclusive=True, max=1e6, apply='reconfigure', group='frames'),
    _d('cart_counts_per_m', 20000.0, 'cart encoder scale', 'counts/m', min=0.0, min_exclusive=True,
       max=1e9, apply='reconfigure', group='frames'),
    _d('wedge_counts_per_rad', WEDGE_COUNTS_PER_RAD, 'wedge encoder scale (4096 lines x4 per turn)',
       'counts/rad', min=0.0, min_exclusive=True, max=1e9, apply='reconfigure', group='frames'),
)

# -- can_bridge only --------------------------------------------------------------------------------
BRIDGE_ONLY: tuple[ParamSpec, ...] = (
    _s('cart_joint', 'cart_joint', 'joint name of the cart in /joint_states (m, m/s)', apply='reconfigure',
       group='ros'),
    _s('wedge_joint', 'wedge_joint', 'joint name of the wedge in /joint_states (rad, rad/s)',
       apply='reconfigure', group='ros'),
    _s('joint_states_topic', '/joint_states', 'JointState output topic', apply='reconfigure', group='ros'),
    _s('command_topic', '/effort_controller/commands', 'Float64MultiArray force input, data = [cart_force_N]',
       apply='reconfigure', group='ros'),
    ParamSpec('publish_divider', 'int', 1, 'publish every n-th encoder frame as a joint state '
              '(velocity is filtered on every frame)', min=1, max=100, group='ros'),
    _d('command_rate_hz', 500.0, 'rate of DriveCommand frames (the drive watchdog needs >= 20 Hz)', 'Hz',
       min=25.0, max=5000.0, apply='reconfigure', group='safety'),
    _d('command_timeout_s', 0.05, 'force command older than this -> send force 0, enable 0', 's', min=0.0,
       min_exclusive=True, max=10.0, group='safety'),
    _d('force_limit_n', 10.0, 'saturation of the force sent to the drive', 'N', min=0.0, min_exclusive=True,
       max=1000.0, group='safety'),
    ParamSpec('auto_rearm', 'bool', True, 'after the drive latched a fault (watchdog), enable it again by '
              'itself once commands are fresh and the fault has cleared; false: force 0 / enable 0 until '
              'the ~/rearm service (std_srvs/Trigger) is called (docs/can.md, safety checklist)', group='safety'),
    _d('tx_stall_warn_s', 0.02, 'a gap between two DriveCommand frames longer than this is counted '
       '(tx_stalls in /diagnostics) and logged with its CLOCK_MONOTONIC end time: the bridge itself '
       'was stalled', 's', min=0.001, max=10.0, group='safety'),
    ParamSpec('shutdown_frames', 'int', 3, 'force 0 / enable 0 frames sent on shutdown before the bus closes',
              min=1, max=100, group='safety'),
    _d('encoder_timeout_s', 0.05, 'no encoder frame for this long -> diagnostics ERROR', 's', min=0.0,
       min_exclusive=True, max=10.0, group='safety'),
    _d('max_sample_age_s', 0.03, 'an encoder sample that reached the bridge more than this after it was '
       'measured (age = arrival - stamp on the host clock: a backlog in the adapter or the tty after a '
       'reconnect, a stalled bridge) is not published on /joint_states and counted as encoder_samples_late; '
       'the controller then sees no fresh state rather than an old one.  Above an adapter\'s batching '
       'delay (USB adapters: a few ms), well below the controller\'s state_timeout_s (0 disables)', 's', min=0.0, max=1.0,
       group='safety'),
    _d('velocity_bandwidth_hz', 40.0, 'bandwidth of the filtered differentiator (counts -> velocity)', 'Hz',
       min=0.1, max=1000.0, apply='reconfigure', group='velocity'),
    _d('velocity_reset_gap_s', 0.1, 'gap between encoder frames beyond which the differentiator restarts',
       's', min=0.0, min_exclusive=True, max=10.0, apply='reconfigure', group='velocity'),
    _d('diagnostics_period_s', 1.0, 'period of /diagnostics', 's', min=0.05, max=60.0, apply='reconfigure',
       group='ros'),
)

BRIDGE_PARAMS: tuple[ParamSpec, ...] = BUS_PARAMS + FRAME_PARAMS + BRIDGE_ONLY
BRIDGE_SPECS = {p.name: p for p in BRIDGE_PARAMS}

# -- rig_emulator only ------------------------------------------------------------------------------
EMULATOR_ONLY: tuple[ParamSpec, ...] = (
    _s('plant', 'seesaw_lagrange', 'plant model of the rig (sim_plant_node.plants)', group='plant'),
    ParamSpec('plant_params', 'string', '{}', 'plant parameter overrides as a YAML/JSON mapping, e.g. '
              '"{I: 0.1, B: 3}"', group='plant'),
    ParamSpec('x0', 'double_array', list(X0_PAPER),
              'initial state (x, x_dot, theta, theta_dot), default the paper\'s x = 0.25 m, theta = -10 deg',
              'm, m/s, rad, rad/s', length=4, group='plant'),
    ParamSpec('hold_until_enabled', 'bool', True, 'hold the plant at x0 (an operator holding the wedge) '
              'until the drive is enabled for the first time, so a run starts from x0 when the loop closes',
              group='plant'),
    _d('physics_rate_hz', 2000.0, 'RK4 physics rate (an integer multiple of encoder_rate_hz)', 'Hz',
       min=100.0, max=20000.0, group='plant'),
    _d('encoder_rate_hz', 1000.0, 'EncoderState frame rate (the rig sample rate)', 'Hz', min=10.0,
       max=5000.0, group='rig'),
    _d('status_rate_hz', 100.0, 'DriveStatus frame rate', 'Hz', min=1.0, max=1000.0, group='rig'),
    _d('watchdog_s', 0.05, 'drive watchdog: no DriveCommand, or no change of its counter, for this long '
       '-> disable (fault)', 's', min=0.001, max=10.0, group='rig'),
    _d('drive_force_limit_n', 10.0, 'force saturation of the drive', 'N', min=0.0, min_exclusive=True,
       max=1000.0, group='rig'),
    _d('force_constant_n_per_a', 5.0, 'motor force constant (DriveStatus current = force / constant)', 'N/A',
       min=0.0, min_exclusive=True, max=1000.0, group='rig'),
    _d('duration_s', 0.0, 'stop after this long (0 = run until SIGINT/SIGTERM)', 's', min=0.0, max=1e6,
       group='run'),
    _s('log_csv', '', 'write the true state to this CSV (t_mono_s, x, x_dot, theta, theta_dot, force_n, '
       'drive_state); empty = none', group='run'),
    ParamSpec('log_every', 'int', 5, 'CSV row every n encoder samples', min=1, max=100000, group='run'),
)

EMULATOR_PARAMS: tuple[ParamSpec, ...] = BUS_PARAMS + FRAME_PARAMS + EMULATOR_ONLY
EMULATOR_SPECS = {p.name: p for p in EMULATOR_PARAMS}


def parse_mapping(name: str, text: str) -> dict[str, Any]:
    """A YAML/JSON mapping given as a string parameter (``bus_kwargs``, ``plant_params``)."""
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
    for key in ('bus_kwargs', 'plant_params'):
        if key in values:
            parse_mapping(key, values[key])


if __name__ == '__main__':  # pragma: no cover
    print('### can_bridge\n')
    print(markdown_table(BRIDGE_PARAMS))
    print('\n### rig_emulator\n')
    print(markdown_table(EMULATOR_PARAMS))
