"""
Schema of the ``sim_plant`` node (``seesaw_sim``), and the plant parameters it shares.

The plant parameters are shared with the rig emulator: every field of the chosen plant's parameter dataclass is
``plant_params.<field>``.

``python -m dsmfnnc_ros.params sim_plant`` prints the README's table.
"""
from __future__ import annotations

import dataclasses

from .controller import PLANT_NAMES
from .schema import fields_with_prefix, ParamSpec, specs_by_name
from ..models import PLANTS
from ..models.seesaw_lagrange import X0_PAPER

PLANT_PARAM_PREFIX = 'plant_params.'


def plant_overrides(values) -> dict:
    """Return {field: value} of the ``plant_params.<field>`` entries of ``values`` (for ``make_plant``)."""
    return fields_with_prefix(values, PLANT_PARAM_PREFIX)


def plant_param_specs(plant: str, apply: str) -> tuple[ParamSpec, ...]:
    """
    Make one double spec ``plant_params.<field>`` per field of ``plant``'s parameter dataclass.

    Each defaults to the nominal value; the plant's own constructor checks the physics (e.g. I > 0).
    """
    cls = PLANTS[plant]
    return tuple(ParamSpec(PLANT_PARAM_PREFIX + f.name, 'double', float(f.default), f'{plant} parameter {f.name} '
                           f'(applies: {apply})', apply=apply, group='plant')
                 for f in dataclasses.fields(cls.Params))


SIM_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec('plant', 'string', 'seesaw_lagrange', 'plant model (read-only: restart to change)',
              choices=PLANT_NAMES, apply='restart'),
    ParamSpec('publish_rate_hz', 'double', 1000.0, 'joint state publish rate (= physics tick)', 'Hz', min=1.0,
              max=5000.0),
    ParamSpec('physics_substeps', 'int', 2, 'RK4 steps per publish period', min=1, max=100),
    ParamSpec('max_catchup_s', 'double', 0.1, 'largest lag behind the wall clock that is caught up; more is '
              'dropped and counted as an overrun', 's', min=0.0, min_exclusive=True, max=10.0),
    ParamSpec('command_topic', 'string', '/effort_controller/commands',
              'Float64MultiArray force command, data = [cart_force_N] (read-only)', apply='restart', kind='topic'),
    ParamSpec('command_timeout_s', 'double', 0.1, 'commands older than this -> 0 N applied; 0 disables', 's',
              min=0.0, max=10.0),
    ParamSpec('cart_joint', 'string', 'cart_joint', 'joint name published for the cart role', kind='joint'),
    ParamSpec('wedge_joint', 'string', 'wedge_joint', 'joint name published for the wedge role', kind='joint'),
    ParamSpec('x0', 'double_array', list(X0_PAPER), "initial state in the plant order, SI (default: the paper's "
              'x = 0.25 m, theta = -10 deg); applied at the next ~/reset', 'SI', length=4, apply='reset'),
    ParamSpec('disturbance', 'string', 'none', 'disturbance d(t) spec, e.g. sin:0.5,3 (see '
              'dsmfnnc_ros/models/disturbance.py); t counts from the last reset', apply='reset'),
    ParamSpec('sensor_model', 'string', 'exact', "'exact': the true state through sensor_position_quantum and "
              "sensor_noise_std; 'rig' (seesaw plants): the rig's encoders as integer counts sampled at "
              "publish_rate_hz and velocities by the CAN bridge's 40 Hz filter (RigSensor, as dsmfnnc-experiment "
              '--sensor rig; quantum and noise must then be 0)', choices=('exact', 'rig'), apply='reset'),
    ParamSpec('sensor_position_quantum', 'double_array', [0.0, 0.0, 0.0, 0.0],
              'measurement quantum per state (plant order), 0 = none', 'SI', length=4, min=0.0, apply='reset'),
    ParamSpec('sensor_noise_std', 'double_array', [0.0, 0.0, 0.0, 0.0],
              'measurement noise standard deviation per state (plant order)', 'SI', length=4, min=0.0,
              apply='reset'),
    ParamSpec('sensor_seed', 'int', 0, 'seed of the measurement noise', min=0, max=2**31 - 1, apply='reset'),
    ParamSpec('start_on_command', 'bool', True, 'hold x0 (and keep publishing it) until the first non-zero force '
              'command, then start the clock: the loop starts from exactly x0, as the offline simulation and a '
              'rig released by its operator; false: integrate from the start (0 N until commands arrive)',
              apply='reset'),
    ParamSpec('trajectory_file', 'string', '', 'if set, CSV of the true state and applied force at every '
              'publish tick, written on exit (t_s, state..., u_N = the mean force over the period to t_s, d)',
              apply='restart'),
    ParamSpec('lockstep', 'bool', False, 'the node owns the clock: it publishes /clock and advances one period '
              "of the controller's tick per force command, with no wall-clock pacing; step k publishes its /clock "
              '(sim time (k + 1) periods), then its joint state with that stamp; the period is 1/lockstep_rate_hz, '
              'integrated in RK4 steps no longer than 1/(publish_rate_hz * physics_substeps); run the controller '
              'with use_sim_time and lockstep_state_wait_s > 0 (docs/ros_nodes.md, "Lockstep")', apply='restart'),
    ParamSpec('lockstep_rate_hz', 'double', 0.0, "lockstep: the controller's tick rate, one step per tick; 0 = "
              'read at the start from the rate_hz parameter of the node publishing command_topic; a value other '
              "than that node's rate_hz is refused at the start, naming both", 'Hz', min=0.0, max=10000.0,
              apply='restart'),
    ParamSpec('lockstep_timeout_s', 'double', 1.0, 'lockstep: no command for this long (wall clock) -> the '
              'controller is taken as gone: the simulation holds, says so (log, diagnostics) and resends /clock '
              'until a command comes', 's', min=0.0, min_exclusive=True, max=60.0),
    ParamSpec('lockstep_start_delay_s', 'double', 3.5, 'lockstep: step 0 comes this long (wall clock) after a '
              'controller is seen (subscribers on /clock and /joint_states, a publisher on command_topic), so that '
              'its endpoints and those of a recorder started before it are matched (longer than the 3 s '
              'participant announcement period of Fast DDS: one lost announcement under load delays a match by '
              'that much)', 's', min=0.0, max=60.0, apply='restart'),
    ParamSpec('realtime_priority', 'int', 0, 'real time: SCHED_FIFO priority of the thread that ticks the '
              "plant (its own, sim-tick), below the controller's loop so that the plant's ticks preempt normal "
              'work but never the loop that answers them; 0 = normal scheduling; lockstep always runs at normal '
              'scheduling; '
              'needs root, CAP_SYS_NICE or an rtprio limit (else one WARN and normal scheduling)', min=0, max=99,
              apply='restart'),
    ParamSpec('cpu_affinity', 'string', '', "the CPUs every thread of sim_plant's process runs on, as taskset -c "
              "writes them ('0', '2-3'); applied as the plant starts; '' = leave the process as it was started; a "
              'CPU the machine does not have: a warning and no pinning', apply='restart', kind='cpu_list'),
    ParamSpec('duration_s', 'double', 0.0, 'end the run (the node exits, 0) after this much simulated time; '
              '0 = run until stopped', 's', min=0.0, max=1e6, apply='restart'),
)
SIM_SPECS = specs_by_name(SIM_PARAMS)
