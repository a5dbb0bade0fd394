"""
Schema of the ``can_bridge`` node (``seesaw_can_bridge``).

The shared bus and frame parameters plus the bridge's own.  ``restart`` parameters are read-only (the bridge is not a
lifecycle node).

``python -m dsmfnnc_ros.params can_bridge`` prints the table of docs/can.md.
"""
from __future__ import annotations

from .can_common import BUS_PARAMS, FRAME_PARAMS
from .schema import double_spec as _d
from .schema import ParamSpec, specs_by_name
from .schema import string_spec as _s

BRIDGE_ONLY: tuple[ParamSpec, ...] = (
    _s('cart_joint', 'cart_joint', 'joint name of the cart in /joint_states (m, m/s)', apply='restart',
       group='ros', kind='joint'),
    _s('wedge_joint', 'wedge_joint', 'joint name of the wedge in /joint_states (rad, rad/s)',
       apply='restart', group='ros', kind='joint'),
    _s('joint_states_topic', '/joint_states', 'JointState output topic', apply='restart', group='ros',
       kind='topic'),
    _s('command_topic', '/effort_controller/commands', 'Float64MultiArray force input, data = [cart_force_N]',
       apply='restart', group='ros', kind='topic'),
    ParamSpec('publish_divider', 'int', 1, 'publish every n-th encoder frame as a joint state '
              '(velocity is filtered on every frame)', min=1, max=100, group='ros'),
    _d('command_rate_hz', 500.0, 'keep-alive rate of DriveCommand frames: a frame goes out as each force command '
       'arrives (at most two per period), and when none came for a period and a half (one period while commands '
       'are stale: force 0 / enable 0); the drive watchdog needs >= 20 Hz', 'Hz',
       min=25.0, max=5000.0, apply='restart', group='safety'),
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
       "the controller then sees no fresh state rather than an old one.  Above an adapter's batching "
       "delay (USB adapters: a few ms), well below the controller's state_timeout_s (0 disables)", 's',
       min=0.0, max=1.0, group='safety'),
    _d('velocity_bandwidth_hz', 40.0, 'bandwidth of the filtered differentiator (counts -> velocity)', 'Hz',
       min=0.1, max=1000.0, apply='restart', group='velocity'),
    _d('velocity_reset_gap_s', 0.1, 'gap between encoder frames beyond which the differentiator restarts',
       's', min=0.0, min_exclusive=True, max=10.0, apply='restart', group='velocity'),
    _d('diagnostics_period_s', 1.0, 'period of /diagnostics', 's', min=0.05, max=60.0, apply='restart',
       group='ros'),
    ParamSpec('realtime_priority', 'int', 0, 'SCHED_FIFO priority of the two threads of the loop path: the '
              'receive thread (encoder frames -> /joint_states) and the command thread (force commands -> '
              "DriveCommand frames); the hardware side of the loop, at the priority of the controller's loop (needs "
              'root, CAP_SYS_NICE or an rtprio limit; if refused: a warning and normal scheduling); 0 = normal '
              "scheduling, the default, as the controller's (README, \"The real-time path\")", min=0, max=99,
              apply='restart', group='ros'),
    ParamSpec('cpu_affinity', 'string', '', "the CPUs every thread of the bridge's process runs on, as taskset -c "
              "writes them ('1', '2-3'); applied as the bridge starts; '' = leave the process as it was started; a "
              'CPU the machine does not have: a warning and no pinning (can_controller, one process: set it on one '
              "of its two nodes; two different lists are refused at start; the controller's changed later applies to "
              'the whole process at its next configure)', apply='restart', group='ros',
              kind='cpu_list'),
)

BRIDGE_PARAMS: tuple[ParamSpec, ...] = BUS_PARAMS + FRAME_PARAMS + BRIDGE_ONLY
BRIDGE_SPECS = specs_by_name(BRIDGE_PARAMS)
