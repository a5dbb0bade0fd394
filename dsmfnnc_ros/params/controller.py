"""
Schema of the ``controller`` node (``dsmfnnc_controller``): the law, the loop and the node.

``CONTROLLER_PARAMS`` are what ``build_controller`` and the ROS-free ``ControlLoop`` read (also
``dsmfnnc-experiment --gain NAME=VALUE``); ``NODE_PARAMS`` are the node's own.  Both are documented in
the README's table (``python -m dsmfnnc_ros.params controller`` prints it).
"""
from __future__ import annotations

import math
from typing import Any, Mapping

from .schema import double_spec, fields_with_prefix, ParamSpec, specs_by_name
from ..models import PLANTS
from ..models.seesaw_lagrange import SeesawParams

_d = double_spec

LAWS = ('dsmfnnc', 'dsmc', 'dfsmc', 'smc', 'lqr')
#: state estimators of ``dsmfnnc_ros.control.estimators`` (docs/estimators.md)
ESTIMATORS = ('none', 'filtered_difference', 'kinematic', 'model', 'levant')
PLANT_NAMES = tuple(PLANTS)

#: the controller's model of the plant: ``model_params.<field>``, the fields (and names) of the seesaw's parameters
#: (``plant_params.<field>`` of sim_plant and the rig emulator); what the ``model`` estimator, the DSMC / SMC / LQR
#: baselines use.  They apply to the seesaw plants; another ``model_plant`` takes its nominal parameters.
MODEL_PARAM_PREFIX = 'model_params.'
SEESAW_PLANTS = ('seesaw_lagrange', 'seesaw_paper')
_MODEL_FIELDS = (  # field, description, unit, min, min_exclusive
    ('m', 'cart mass', 'kg', 0.0, True),
    ('M', 'wedge mass', 'kg', 0.0, True),
    ('r1', 'track height above the pivot', 'm', 0.0, True),
    ('r2', 'wedge centre of mass above the pivot', 'm', None, False),
    ('I', 'wedge inertia about the pivot', 'kg m^2', 0.0, True),
    ('B', 'cart viscous friction', 'N s/m', 0.0, False),
    ('mu', 'pivot viscous friction', 'N m s', 0.0, False),
    ('g', 'gravity', 'm/s^2', 0.0, True),
    ('track_limit', "usable track +- (the model estimator's track ends)", 'm', 0.0, True),
    ('tilt_limit', "tilt stops +- (the model estimator's stops)", 'rad', 0.0, True),
)
MODEL_PARAMS: tuple[ParamSpec, ...] = tuple(
    _d(MODEL_PARAM_PREFIX + name, float(getattr(SeesawParams, name)), f'model: {text}', unit, min=lo,
       min_exclusive=excl, max=1e6, apply='reconfigure', group='model')
    for name, text, unit, lo, excl in _MODEL_FIELDS)


def model_overrides(values: Mapping[str, Any]) -> dict[str, float]:
    """Return {field: value} of the ``model_params.<field>`` entries of ``values`` (for ``make_plant``)."""
    return fields_with_prefix(values, MODEL_PARAM_PREFIX)


CONTROLLER_PARAMS: tuple[ParamSpec, ...] = (
    # -- loop, wiring, safety -------------------------------------------------------------------------
    ParamSpec('law', 'string', 'dsmfnnc', 'control law', choices=LAWS, apply='reconfigure', group='loop'),
    ParamSpec('model_plant', 'string', 'seesaw_lagrange',
              'plant whose state layout the controller reads and whose nominal model the model-based '
              'baselines (dsmc, smc, lqr) use', choices=PLANT_NAMES, apply='reconfigure', group='loop'),
    _d('rate_hz', 500.0, 'control loop rate', 'Hz', min=1.0, max=2000.0, group='loop'),
    _d('force_limit_n', 10.0, 'saturation of the published force', 'N', min=0.0, min_exclusive=True,
       max=1000.0, group='loop'),
    _d('state_timeout_s', 0.05, 'joint state older than this -> 0 N and ERROR; 0 disables', 's',
       min=0.0, max=10.0, group='safety'),
    ParamSpec('state_abs_limits', 'double_array', [10.0, 100.0, 10.0, 1000.0],
              'a joint state with |state[i]| above limit i (plant state order; seesaw: m, m/s, rad, rad/s) is '
              'rejected as implausible (an encoder glitch, a wrapped counter, a unit mix-up): counted as '
              'rejected_implausible and never stepped, so it cannot saturate the force; no fresh state -> 0 N '
              'after state_timeout_s.  0 disables an entry', 'plant units', length=4, min=0.0, max=1e12,
              group='safety'),
    ParamSpec('state_stamp_check', 'bool', True,
              'judge the freshness of a joint state by its header.stamp (the measurement time) as well as by its '
              'arrival: a state whose stamp is older than state_timeout_s is rejected (rejected_old_stamp), one '
              "stamped more than state_future_tolerance_s ahead of this node's clock is rejected "
              "(rejected_future_stamp).  Needs the source's clock synchronised with this node's (same host, "
              'NTP/PTP, or sim time); false: by arrival only, for a source whose clock is not synchronised',
              group='safety'),
    _d('state_future_tolerance_s', 0.01, "largest lead of a joint state's stamp over this node's clock that "
       'is accepted (clock offsets between hosts); more -> rejected_future_stamp', 's', min=0.0, max=10.0,
       group='safety'),
    # -- the model: the rig's physical parameters (dsmfnnc-identify --out writes them) -------------------
    *MODEL_PARAMS,
    # -- state estimation between the measured positions and the law (docs/estimators.md) -------------
    ParamSpec('state_estimator', 'string', 'none',
              "what the law steps on: none = the joint state as it came (positions and the source's velocities); "
              'filtered_difference, kinematic, model, levant = an estimate from the positions alone at their '
              "header.stamp (the source's velocities are ignored).  A change restarts the estimator",
              choices=ESTIMATORS, group='estimator'),
    _d('cart_counts_per_m', 20000.0, "resolution of the cart (first) joint's encoder the estimator assumes: "
       'measurement noise R = q^2/12 with q = 1/counts; diagnostics report position steps in these counts',
       'counts/m', min=0.0, min_exclusive=True, max=1e9, group='estimator'),
    _d('wedge_counts_per_rad', 16384 / (2 * math.pi), "resolution of the wedge (second) joint's encoder the "
       'estimator assumes (4096 lines x 4 per turn)', 'counts/rad', min=0.0, min_exclusive=True, max=1e9,
       group='estimator'),
    _d('estimator_velocity_bandwidth_hz', 40.0, 'filtered_difference: bandwidth of the differentiator (as the '
       "CAN bridge's velocity_bandwidth_hz)", 'Hz', min=0.0, min_exclusive=True, max=1e4, group='estimator'),
    ParamSpec('estimator_accel_psd', 'double_array', [1e-3, 1e-2],
              'kinematic and model: spectral density of the white acceleration noise per joint (cart (m/s^2)^2 s, '
              'wedge (rad/s^2)^2 s); larger = faster and noisier', '(m/s^2)^2 s, (rad/s^2)^2 s', length=2, min=0.0,
              min_exclusive=True, max=1e9, group='estimator'),
    _d('estimator_force_psd_n2s', 10.0, 'model: spectral density of the white force disturbance that covers the '
       "model's error", 'N^2 s', min=0.0, min_exclusive=True, max=1e9, group='estimator'),
    _d('estimator_actuation_delay_s', 0.0, 'model: time from a command leaving the controller to the drive '
       'applying it', 's', min=0.0, max=0.1, group='estimator'),
    ParamSpec('estimator_disturbance_psd', 'double_array', [0.0, 0.0],
              'model: spectral density of a random-walk acceleration disturbance per joint that the filter estimates '
              '(an extended-state observer for what the model misses: cart (m/s^3)^2 s, wedge (rad/s^3)^2 s); '
              '0 = none', '(m/s^3)^2 s, (rad/s^3)^2 s', length=2, min=0.0, max=1e12, group='estimator'),
    ParamSpec('levant_accel_bound', 'double_array', [50.0, 200.0],
              "levant: Lipschitz constant L of each joint's velocity (a bound of |acceleration|: cart m/s^2, "
              'wedge rad/s^2)', 'm/s^2, rad/s^2', length=2, min=0.0, min_exclusive=True, max=1e9,
              group='estimator'),
    ParamSpec('model_health_check', 'bool', True, "model: check the filter's innovations and, while its model "
              'does not fit (ModelHealth: innovation RMS above model_health_fail_counts near the origin, or the loop '
              'away from it for model_health_region_timeout_s), hand the '
              'law the measured state (as state_estimator none) with a WARN in diagnostics; back to the model after '
              'model_health_recover_s below model_health_recover_counts, each return waiting twice as long',
              group='estimator'),
    _d('model_health_window_s', 1.0, 'model health: averaging time of the squared innovations (inside '
       'model_health_region only)', 's', min=0.0, min_exclusive=True, max=10.0, group='estimator'),
    _d('model_health_fail_counts', 20.0, 'model health: innovation RMS (encoder counts, either joint) above which the '
       'model is taken as wrong, judged inside model_health_region', 'counts', min=0.0, min_exclusive=True, max=1e6,
       group='estimator'),
    _d('model_health_recover_counts', 5.0, 'model health: innovation RMS below which (every joint) the model fits '
       'again (<= model_health_fail_counts), averaged over model_health_recover_window_s', 'counts', min=0.0,
       min_exclusive=True, max=1e6, group='estimator'),
    _d('model_health_recover_window_s', 0.25, 'model health: averaging time of the squared innovations that the '
       'return to the model is judged on (shorter than model_health_window_s: the fallback ends soon after the '
       'model fits again; at the return the long average restarts from this one)', 's', min=0.0,
       min_exclusive=True, max=10.0, group='estimator'),
    _d('model_health_recover_s', 2.0, 'model health: how long the model must fit before the law takes its estimate '
       'again (doubling at each return, at most 64x)', 's', min=0.0, max=600.0, group='estimator'),
    ParamSpec('model_health_region', 'double_array', [0.05, 0.05], 'model health: the check judges only while '
              '|cart| and |wedge| positions are within these (m, rad): farther out a right linear model errs too',
              'm, rad', length=2, min=0.0, min_exclusive=True, max=1e3, group='estimator'),
    _d('model_health_region_timeout_s', 3.0, 'model health: the positions outside model_health_region for this long '
       'on end while the law steps on the model -> the fallback (a loop that does not come back)', 's', min=0.0,
       min_exclusive=True, max=600.0, group='estimator'),
    # -- identification excitation (dsmfnnc_ros/control/excitation.py; started by ~/start_excitation) ----------
    ParamSpec('excitation_signal', 'string', 'multisine', 'signal added to the force while an excitation runs: '
              'multisine (Schroeder-phased sines over the band) or prbs (random +-amplitude, switching at most every '
              '1/(2 f_high))', choices=('multisine', 'prbs'), group='excitation'),
    _d('excitation_amplitude_n', 1.0, 'peak of the excitation (the sum with the law stays within force_limit_n)',
       'N', min=0.0, max=100.0, group='excitation'),
    ParamSpec('excitation_band_hz', 'double_array', [0.2, 3.0], 'band [low, high] of the excitation; '
              'dsmfnnc-identify low-passes at 3 Hz by default', 'Hz', length=2, min=0.0, min_exclusive=True,
              max=50.0, group='excitation'),
    _d('excitation_duration_s', 30.0, 'an excitation stops by itself after this long (and at any fault: stale '
       'state, a failed step, the drive off, deactivate)', 's', min=0.0, min_exclusive=True, max=3600.0,
       group='excitation'),
    ParamSpec('excitation_seed', 'int', 0, 'seed of the prbs sequence', min=0, max=2**31 - 1, group='excitation'),
    ParamSpec('cart_joint', 'string', 'cart_joint', 'joint name of the cart (prismatic, m)', group='wiring',
              kind='joint'),
    ParamSpec('wedge_joint', 'string', 'wedge_joint', 'joint name of the wedge (revolute, rad)', group='wiring',
              kind='joint'),
    ParamSpec('command_topic', 'string', '/effort_controller/commands',
              'Float64MultiArray force command topic, data = [cart_force_N]', apply='reconfigure', group='wiring',
              kind='topic'),
    ParamSpec('actuator_enabled_topic', 'string', '/seesaw_can_bridge/drive_enabled',
              'std_msgs/Bool: whether the drive applies the force (the CAN bridge publishes it, reliable + '
              'transient local).  While it says false the law keeps computing and publishing but learns '
              'nothing (Controller.adaptation_hold).  No publisher or no message yet: assumed true (the '
              'simulated plant has no drive).  Empty: not subscribed', apply='reconfigure', group='wiring',
              kind='topic_or_empty'),
    # -- decoupled sliding surfaces (eqs. 2, 3, 12) -----------------------------------------------------
    ParamSpec('surface_design', 'string', 'manual', "manual: the surfaces' c1, c2, z_max, z_sign, b1_sign as set; "
              'model: designed at configure on the linearisation of the model (model_plant with model_params) for '
              'the sliding poles sliding_poles_per_s (pole placement, dsmfnnc_ros/control/surfaces.py), phi_z as set, '
              "and phi1 (then the nominal seesaw's boundary layer) scaled by the designed surface's C B over the "
              "nominal design's; the five set values are then ignored and a live change of one of the six is refused",
              choices=('manual', 'model'), apply='reconfigure', group='surface'),
    ParamSpec('sliding_poles_per_s', 'double_array', [2.3802, 2.947, 3.4031],
              "surface_design model: the sliding motion's poles -a and -b +- j w as [a, b, w] (default: those of "
              'the shipped gains on the nominal seesaw)', '1/s', length=3, min=0.0, max=1000.0, apply='reconfigure',
              group='surface'),
    ParamSpec('fallback_sliding_poles_per_s', 'double_array', [3.537, 4.58, 0.5948],
              'equivalent_control model with surface_design model: the sliding poles [a, b, w] of the model-free law '
              "the controller runs, restarted fresh, while the model filter's health check says the model does not "
              'fit (designed on the same model, phi1 keeping the hitting loop gain): slow enough to hold the wedge '
              'when the model is far off (default: the issue-8 poles of OWN_MODEL_LAW)', '1/s', length=3, min=0.0,
              max=1000.0, apply='reconfigure', group='surface'),
    ParamSpec('main_pair', 'int', 1, 'which state pair forms the main surface s1: 0 -> (x1, x2), '
              '1 -> (x3, x4) of the plant state vector (seesaw: 0 cart, 1 wedge)', choices=(0, 1),
              apply='live', group='surface'),
    _d('c1', 3.208, 'slope of the main surface s1 = c1 (x_main - z) + x_main_dot (eq. 2)', '1/s', min=0.0,
       min_exclusive=True, max=1000.0, group='surface'),
    _d('c2', 6.154, 'slope of the sub surface s2 = c2 x_sub + x_sub_dot (eq. 3)', '1/s', min=0.0,
       min_exclusive=True, max=1000.0, group='surface'),
    _d('phi_z', 6.122, 'boundary layer of s2 in z = z_sign sat(s2/phi_z) z_max (Phi_z, eq. 12)', 'unit of s2',
       min=0.0, min_exclusive=True, max=1e4, group='surface'),
    _d('z_max', 1.723, 'bound of the intermediate target |z| <= z_max (Z_upper, eq. 11)',
       'unit of the main position', min=0.0, min_exclusive=True, max=100.0, group='surface'),
    ParamSpec('z_sign', 'int', -1, 'sign sigma of z (eq. 12 with sigma = +1); plant and pairing dependent',
              choices=(-1, 1), group='surface'),
    ParamSpec('b1_sign', 'int', 1, 'sign of d(s1_dot)/du for the chosen surfaces (sgn b1)', choices=(-1, 1),
              group='surface'),
    _d('phi1', 0.3971, 'boundary layer of s1 in the hitting control sat(s1/phi1) (Phi_1)', 'unit of s1',
       min=0.0, min_exclusive=True, max=1e4, group='surface'),
    _d('s1_dot_filter_tau_s', 0.02124, 'time constant of the first-order filter on the s1 difference '
       '(0: raw backward difference)', 's', min=0.0, max=1.0, group='surface'),
    _d('reach_rate_per_s', 2.0, 'reaching rate r of the equivalent control (eq. 9: dsmc, smc, and dsmfnnc with '
       'equivalent_control model)', '1/s', min=0.0, max=1000.0, group='surface'),
    ParamSpec('equivalent_control', 'string', 'none',
              "dsmfnnc: none = the paper's model-free law u = u_FNN + u_h (eq. 21); model = u_eq + u_FNN + u_h with "
              'u_eq the equivalent control on model_params (eq. 9, reach_rate_per_s), the FNN and K_hat covering only '
              "what the model misses; while the model filter's health check says the model does not fit, the "
              'model-free law instead (on fallback_sliding_poles_per_s with surface_design model), restarted fresh at '
              'each switch (docs/control_law.md section 4.6)', choices=('none', 'model'), apply='reconfigure',
              group='surface'),
    # -- DSMFNNC adaptation (eqs. 21, 28-30) ------------------------------------------------------------
    _d('eta_theta_per_s', 105.9, 'learning rate of the FNN weights, Theta_dot = -eta b1_sign s1 W (eq. 28)',
       '1/s', min=0.0, max=1e5, group='dsmfnnc'),
    _d('eta_k_per_s', 2.257, 'learning rate of the bound estimate, K_hat_dot = eta |s1| (eq. 30)', '1/s',
       min=0.0, max=1e5, group='dsmfnnc'),
    _d('theta_leak_per_s', 0.02, 'leakage of the FNN weights toward their initial value (0 or the warm start), '
       'Theta_dot = -eta sgn(b1) s1 W - leak (Theta - Theta(0)): bounds their drift on measurement noise at rest '
       '(on encoder counts without it the force at rest grows from 0.18 to 1.7 N std in 7 minutes; 0.02 holds '
       '0.15 N; 0.05 and more slow the light corners of the box: docs/seesaw_analysis.md)',
       '1/s', min=0.0, max=100.0, group='dsmfnnc'),
    _d('fnn_hold_after_stop_s', 0.3, 'the FNN weights neither learn nor leak for this long after the wedge touched '
       "its tilt stop (|theta| within 2 mrad of the model's, model_params.tilt_limit; a model_plant without a "
       "stop has no hold) while |s1| > fnn_s1_range: the stop's "
       'impulse is not the plant, and learned it sustained a +-10 N stop-to-stop cycle on some rigs '
       '(docs/seesaw_analysis.md); 0: off', 's', min=0.0, max=10.0, group='dsmfnnc'),
    _d('k_hat_leak_per_s', 0.01, 'leakage of the bound estimate toward k_hat_init_n, K_hat_dot = eta |s1| - '
       'leak (K_hat - k_hat_init_n): without it sensor noise outside the dead zone makes K_hat creep up for ever',
       '1/s', min=0.0, max=100.0, group='dsmfnnc'),
    _d('k_hat_init_n', 4.1, 'initial bound estimate K_hat(0)', 'N', min=0.0, max=1000.0, apply='reset',
       group='dsmfnnc'),
    _d('k_hat_max_n', 20.0, 'projection bound 0 <= K_hat <= k_hat_max_n', 'N', min=0.0, min_exclusive=True,
       max=1000.0, group='dsmfnnc'),
    _d('theta_max_n', 50.0, 'projection bound on the FNN weights ||Theta||_2 <= theta_max_n', 'N', min=0.0,
       min_exclusive=True, max=1e4, group='dsmfnnc'),
    _d('dead_zone', 0.001303, 'adaptation frozen while |s1| <= dead_zone * phi1', '-', min=0.0, max=1.0,
       group='dsmfnnc'),
    ParamSpec('adapt_when_saturated', 'bool', False, 'keep adapting while the force saturates '
              '(false = anti-windup: freeze)', group='dsmfnnc'),
    ParamSpec('weights_file', 'string', '', 'FNN weights file (.npz) for a warm start: loaded at configure '
              'if it exists, written by the save service; empty = cold start Theta(0) = 0',
              apply='reconfigure', group='dsmfnnc'),
    # -- FNN structure (eqs. 14-18) ---------------------------------------------------------------------
    ParamSpec('fnn_terms_s1', 'int', 5, 'Gaussian terms on input s1', min=2, max=15, apply='reconfigure',
              group='fnn'),
    ParamSpec('fnn_terms_s1_dot', 'int', 5, 'Gaussian terms on input s1_dot', min=2, max=15,
              apply='reconfigure', group='fnn'),
    _d('fnn_s1_range', 0.6397, 'centres on s1 evenly spaced over [-range, range]', 'unit of s1', min=0.0,
       min_exclusive=True, max=1e4, apply='reconfigure', group='fnn'),
    _d('fnn_s1_dot_range', 11.48, 'centres on s1_dot evenly spaced over [-range, range]', 'unit of s1 per s',
       min=0.0, min_exclusive=True, max=1e5, apply='reconfigure', group='fnn'),
    _d('fnn_width_scale', 1.0, 'Gaussian width sigma = scale * centre spacing (eq. 15)', '-', min=0.0,
       min_exclusive=True, max=100.0, apply='reconfigure', group='fnn'),
    # -- baselines ----------------------------------------------------------------------------------------
    _d('dsmc_gain_n', 5.0, 'DSMC hitting gain P (eq. 7)', 'N', min=0.0, max=1000.0, group='dsmc'),
    _d('dfsmc_gain_n', 10.0, 'DFSMC output scale (rule-table singleton at +-1)', 'N', min=0.0,
       min_exclusive=True, max=1000.0, group='dfsmc'),
    _d('dfsmc_phi', 1.0, 'DFSMC normalisation of s1 for the rule table', 'unit of s1', min=0.0,
       min_exclusive=True, max=1e4, group='dfsmc'),
    _d('smc_gain_n', 5.0, 'boundary-layer SMC switching gain', 'N', min=0.0, max=1000.0, group='smc'),
    _d('smc_phi', 0.2, 'boundary-layer SMC layer width', 'unit of s', min=0.0, min_exclusive=True, max=1e4,
       group='smc'),
    ParamSpec('lqr_q', 'double_array', [100.0, 1.0, 100.0, 1.0], 'LQR state weights diag(Q), plant state order',
              min=0.0, length=4, apply='reconfigure', group='lqr'),
    _d('lqr_r', 0.1, 'LQR input weight R', '1/N^2', min=0.0, min_exclusive=True, max=1e6,
       apply='reconfigure', group='lqr'),
)

CONTROLLER_SPECS: dict[str, ParamSpec] = specs_by_name(CONTROLLER_PARAMS)

#: parameters of the node itself (not of the law or the loop)
NODE_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec('autostart', 'bool', True, 'configure and activate at start (false: wait for the lifecycle '
              'services, the way an operator arms a rig)', apply='reconfigure', group='node'),
    ParamSpec('signals_every_n', 'int', 5, 'publish ~/signals every n-th control step (0 = never)', min=0,
              max=100000, group='node'),
    _d('diagnostics_period_s', 1.0, 'period of the /diagnostics status', 's', min=0.05, max=60.0,
       apply='reconfigure', group='node'),
    _d('lockstep_state_wait_s', 0.0, 'with use_sim_time: a tick due at sim time t waits up to this long (wall '
       'clock) for a joint state stamped t or later before it runs, so that it steps on the state of its own time '
       "(sim_plant's lockstep publishes it right after its /clock); 0 = tick at once", 's', min=0.0, max=10.0,
       group='node'),
    ParamSpec('realtime_priority', 'int', 0, "SCHED_FIFO priority of the control loop's own thread (control-loop) "
              "and of the middleware's receive threads that deliver its joint states (dds.udp*), as ros2_control's "
              'thread_priority (needs root, CAP_SYS_NICE or an rtprio limit; if refused: a warning and normal '
              'scheduling); applied when the loop starts (activate); 0 = normal scheduling, the default: on two '
              'shared cores SCHED_FIFO starved the processes beside it (README, "The real-time path"); opt in on '
              'a machine with a core for the loop', min=0, max=99,
              apply='reconfigure', group='node'),
    ParamSpec('cpu_affinity', 'string', '', "the CPUs every thread of the controller's process runs on, as taskset "
              "-c writes them ('1', '2-3', '0,2'), as ros2_control's cpu_affinity; applied when the loop starts "
              "(activate; a change: after the next configure); '' = as the process was started (pinned before: put "
              'back); a CPU the machine does not have: a warning and no pinning.  With realtime_priority: the loop on '
              'a core of its own, where its '
              'SCHED_FIFO cannot starve the rest of the machine (keep other processes off that core: README, "The '
              'real-time path")',
              apply='reconfigure', group='node', kind='cpu_list'),
)
NODE_SPECS: dict[str, ParamSpec] = specs_by_name(NODE_PARAMS)
#: everything the node declares
ALL_SPECS: dict[str, ParamSpec] = specs_by_name(CONTROLLER_PARAMS + NODE_PARAMS)

#: what the controller's live switch (``~/switch_parameters``) cannot change: the loop's wiring and its thread
#: (deactivate, cleanup, configure, activate for those)
NOT_SWITCHED_LIVE = ('command_topic', 'actuator_enabled_topic', 'realtime_priority', 'cpu_affinity')
