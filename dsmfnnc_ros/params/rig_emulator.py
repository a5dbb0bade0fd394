"""
Schema of the ``rig_emulator``.

Not a ROS node; it reads ROS-style params files and ``-p`` overrides:
the shared bus and frame parameters plus the emulated rig's own.  Everything applies at start.  The
plant's parameters are ``plant_params.<field>`` (``sim_plant.plant_param_specs``).

``python -m dsmfnnc_ros.params rig_emulator`` prints the table of docs/can.md.
"""
from __future__ import annotations

from .can_common import BUS_PARAMS, FRAME_PARAMS
from .controller import PLANT_NAMES
from .schema import double_spec as _d
from .schema import ParamSpec, specs_by_name
from .schema import string_spec as _s
from ..models.seesaw_lagrange import X0_PAPER

EMULATOR_ONLY: tuple[ParamSpec, ...] = (
    _s('plant', 'seesaw_lagrange', 'plant model of the rig (dsmfnnc_ros.models); its parameters are '
       'plant_params.<field> as in sim_plant (-p plant_params.I:=0.1, YAML plant_params: {I: 0.1})',
       choices=PLANT_NAMES, group='plant', apply='restart'),
    ParamSpec('x0', 'double_array', list(X0_PAPER),
              "initial state (x, x_dot, theta, theta_dot), default the paper's x = 0.25 m, theta = -10 deg",
              'm, m/s, rad, rad/s', length=4, group='plant', apply='restart'),
    ParamSpec('hold_until_enabled', 'bool', True, 'hold the plant at x0 (an operator holding the wedge) '
              'until the drive is enabled for the first time, so a run starts from x0 when the loop closes',
              group='plant', apply='restart'),
    _d('physics_rate_hz', 2000.0, 'RK4 physics rate (an integer multiple of encoder_rate_hz)', 'Hz',
       min=100.0, max=20000.0, group='plant', apply='restart'),
    _d('encoder_rate_hz', 1000.0, 'EncoderState frame rate (the rig sample rate)', 'Hz', min=10.0,
       max=5000.0, group='rig', apply='restart'),
    _d('status_rate_hz', 100.0, 'DriveStatus frame rate', 'Hz', min=1.0, max=1000.0, group='rig', apply='restart'),
    _d('watchdog_s', 0.05, 'drive watchdog: no DriveCommand, or no change of its counter, for this long '
       '-> disable (fault)', 's', min=0.001, max=10.0, group='rig', apply='restart'),
    _d('drive_force_limit_n', 10.0, 'force saturation of the drive', 'N', min=0.0, min_exclusive=True,
       max=1000.0, group='rig', apply='restart'),
    _d('force_constant_n_per_a', 5.0, 'motor force constant (DriveStatus current = force / constant)', 'N/A',
       min=0.0, min_exclusive=True, max=1000.0, group='rig', apply='restart'),
    _d('duration_s', 0.0, 'stop after this long (0 = run until SIGINT/SIGTERM)', 's', min=0.0, max=1e6,
       group='run', apply='restart'),
    _s('log_csv', '', 'write the true state to this CSV (t_mono_s, x, x_dot, theta, theta_dot, force_n, '
       'drive_state); empty = none', group='run', apply='restart'),
    ParamSpec('log_every', 'int', 5, 'CSV row every n encoder samples', min=1, max=100000, group='run',
              apply='restart'),
)

EMULATOR_PARAMS: tuple[ParamSpec, ...] = BUS_PARAMS + FRAME_PARAMS + EMULATOR_ONLY
EMULATOR_SPECS = specs_by_name(EMULATOR_PARAMS)
