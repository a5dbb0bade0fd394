"""The state estimators (dsmfnnc_ros.control.estimators) alone and in the control loop, ROS-free."""
import math
import time

from dsmfnnc_ros.control import build_controller, estimators
from dsmfnnc_ros.control.estimators import build_estimator, ESTIMATORS, scale_warning
from dsmfnnc_ros.control.loop import ControlLoop, LoopConfig
from dsmfnnc_ros.control.model import own_model_values
from dsmfnnc_ros.experiments.simulate import SimConfig, simulate
from dsmfnnc_ros.models import make_plant
from dsmfnnc_ros.models.seesaw_lagrange import X0_PAPER
from dsmfnnc_ros.models.sensor import CART_COUNTS_PER_M, RIG_MEASUREMENT_LATENCY_S, RigSensor, WEDGE_COUNTS_PER_RAD
from dsmfnnc_ros.params import CONTROLLER_SPECS, ParamError
import numpy as np
import pytest
import scipy.linalg

pytestmark = pytest.mark.offline   # judges nothing by the wall clock (conftest.py)

SEESAW = make_plant('seesaw_lagrange')


def quantise(x: float, counts_per_unit: float) -> float:
    return round(x * counts_per_unit) / counts_per_unit


def estimator(name: str, **kw):
    return build_estimator(LoopConfig(state_estimator=name, **kw), SEESAW.joints)


@pytest.mark.parametrize('name', ['filtered_difference', 'kinematic'])
def test_velocity_of_a_quantised_ramp_is_recovered(name):
    # constant velocities 0.05 m/s and 0.2 rad/s seen through the rig's encoders at 1 kHz (the model-free
    # filters; for the model filter a drift without force is a model error, see the next test)
    est = estimator(name)
    errors = []
    for k in range(3000):
        t = k * 1e-3
        est.update([quantise(0.05 * t, CART_COUNTS_PER_M), 0.0, quantise(0.2 * t, WEDGE_COUNTS_PER_RAD), 0.0], t)
        out = est.output(t)
        if t > 1.0:
            errors.append((out[1] - 0.05, out[3] - 0.2))
    rms = np.sqrt(np.mean(np.square(errors), axis=0))
    assert rms[0] < 0.05 * 0.05 and rms[1] < 0.05 * 0.2, rms


def test_model_filter_predicts_the_plant_from_the_applied_force():
    # the linearised seesaw under a known force, positions quantised: the model filter's wedge velocity is
    # far closer to the truth than the filtered difference's (the force tells it what the counts cannot)
    A, B = SEESAW.linearize()
    x = np.array([0.01, 0.0, 0.005, 0.0])
    model = estimator('model', estimator_accel_psd=(1e-9, 1e-9), estimator_force_psd_n2s=0.1)
    fd = estimator('filtered_difference')
    lqr = build_controller({'law': 'lqr'}, model=SEESAW)          # holds the plant near the origin
    h = 1e-4
    err_model, err_fd = [], []
    for k in range(2000):                       # 0.4 s at 500 Hz
        t = k * 0.002
        y = [quantise(x[0], CART_COUNTS_PER_M), 0.0, quantise(x[2], WEDGE_COUNTS_PER_RAD), 0.0]
        u = 0.5 * math.sin(2 * math.pi * 1.5 * t) + lqr.step(x, 0.002)
        for e in (model, fd):
            e.update(y, t)
        if k > 250:
            err_model.append(model.output(t)[3] - x[3])
            err_fd.append(fd.output(t)[3] - x[3])
        model.command(u, t)
        for _ in range(20):
            x = x + h * (A @ x + B.ravel() * u)
    rms_model, rms_fd = float(np.sqrt(np.mean(np.square(err_model)))), float(np.sqrt(np.mean(np.square(err_fd))))
    assert np.abs(x).max() < 0.05                                  # stayed in the linear region
    assert rms_model < 0.5 * rms_fd, (rms_model, rms_fd)          # measured 0.0036 vs 0.0107 rad/s


def test_output_is_predicted_to_the_tick_from_the_stamp():
    est = estimator('kinematic')
    for k in range(2000):
        t = k * 1e-3
        est.update([quantise(0.1 * t, CART_COUNTS_PER_M), 0.0, 0.0, 0.0], t)
    t_last = 1.999
    ahead = est.output(t_last + 0.003)[0]       # three ms after the last sample
    assert ahead == pytest.approx(0.1 * (t_last + 0.003), abs=2 / CART_COUNTS_PER_M)


@pytest.mark.parametrize('scale, expected', [(1.0, 1.0), (0.5, 0.5), (2.0, 2.0)])
def test_a_wrong_encoder_scale_shows_in_the_smallest_step(scale, expected):
    # the source converts counts with a scale `scale` times the true one: its positions move in steps of scale
    # counts of the estimator's resolution, which the summary reports at once
    est = estimator('kinematic')
    for k in range(500):
        t = k * 2e-3
        counts = round(3 * math.sin(2 * math.pi * 3 * t))      # wanders over a few counts at rest
        est.update([0.0, 0.0, scale * counts / WEDGE_COUNTS_PER_RAD, 0.0], t)
    s = est.summary()
    assert s['smallest_step_counts_wedge'] == pytest.approx(expected, rel=1e-6)
    assert s['samples'] == 500 and s['innovation_rms_counts_wedge'] > 0.0
    warning = scale_warning(s, est.joint_names)
    assert ('wedge positions move in steps of' in warning) == (scale != 1.0), warning
    assert est.summary()['samples'] == 0        # a window: reset by the call


@pytest.mark.parametrize('scale, warned', [(1.0, ''), (2.0, 'wedge positions move in steps of 2 counts, not 1'),
                                           (0.5, 'wedge positions move in steps of 1.5 counts, not 1')])
def test_fast_motion_on_the_right_scale_does_not_warn_and_a_wrong_scale_still_does(scale, warned):
    # a window of fast motion: the wedge moves 2-5 counts between states, never 1; at the right scale its steps
    # still have the common divisor 1 (a false WARN on the smallest step was seen when a report's window held
    # only the start of the transient)
    est = estimator('kinematic')
    for k in range(300):
        t = k * 2e-3
        counts = round(1500 * t + 200 * t * t)                  # 3.0 counts per state, then faster
        est.update([0.0, 0.0, scale * counts / WEDGE_COUNTS_PER_RAD, 0.0], t)
    s = est.summary()
    if scale == 1.0:
        assert s['smallest_step_counts_wedge'] >= 2.0 and s['step_divisor_counts_wedge'] == 1.0, s
    assert scale_warning(s, est.joint_names) == warned


def test_gap_restarts_the_filter():
    est = estimator('model')
    est.update([0.0, 0.0, 0.0, 0.0], 0.0)
    est.update([0.001, 0.0, 0.0, 0.0], 0.002)
    est.update([0.2, 0.0, 0.1, 0.0], 5.0)       # 5 s later (a rig restart): no velocity from the jump
    out = est.output(5.0)
    assert out[0] == 0.2 and out[2] == 0.1 and out[1] == 0.0 and out[3] == 0.0 and est.restarts == 1


def test_bad_estimator_parameters_are_refused_with_their_name():
    with pytest.raises(ParamError, match='state_estimator'):
        CONTROLLER_SPECS['state_estimator'].validate('ukf')
    for name, bad in (('estimator_force_psd_n2s', 0.0), ('estimator_accel_psd', [1e-3, -1.0]),
                      ('cart_counts_per_m', 0.0), ('levant_accel_bound', [0.0, 1.0]),
                      ('estimator_velocity_bandwidth_hz', -5.0)):
        with pytest.raises(ParamError, match=name):
            CONTROLLER_SPECS[name].validate(bad)
    with pytest.raises(ValueError, match='state_estimator'):
        build_estimator(LoopConfig(state_estimator='ukf'), SEESAW.joints)
    assert set(ESTIMATORS) == set(CONTROLLER_SPECS['state_estimator'].choices)


def test_loop_rebuilds_the_estimator_when_its_parameters_change():
    loop = ControlLoop(build_controller({}), LoopConfig(), SEESAW.joints)
    assert loop.estimator is None
    loop.configure(LoopConfig(state_estimator='model'))
    first = loop.estimator
    assert first.name == 'model'
    loop.configure(LoopConfig(state_estimator='model', rate_hz=250.0))      # not an estimator parameter
    assert loop.estimator is first
    loop.configure(LoopConfig(state_estimator='model', estimator_force_psd_n2s=100.0))
    assert loop.estimator is not first and loop.estimator.force_psd == 100.0


def test_nonfinite_measurements_never_reach_the_estimator():
    loop = ControlLoop(build_controller({}), LoopConfig(state_estimator='kinematic'), SEESAW.joints)
    assert loop.measure_state([0.0, 0.0, 0.01, 0.0], 0.0, 0.0) == ''
    assert loop.measure_state([math.nan, 0.0, 0.01, 0.0], 2e6, 2e6) == 'nonfinite'
    out = loop.tick(2e6)
    assert math.isfinite(out.force_n) and loop.estimator.stats.count == 1


def test_model_filter_quiets_the_force_at_rest_on_the_nominal_rig():
    # the measured mechanism of docs/estimators.md: on the rig's integer counts the model filter as dsmfnnc-identify
    # writes it (q_a 1e-9, q_F 1e-3: the model is the rig's) holds the nominal seesaw at rest with a force ~9x quieter
    # than the bridge's filter (0.013 against 0.12 N std)
    def at_rest(values):
        r = simulate(SEESAW, build_controller(values, model=SEESAW), X0_PAPER,
                     SimConfig(t_final_s=6.0, sensor=RigSensor.for_plant(SEESAW), delay_samples=1))
        assert r.metrics['stable']
        return r.metrics['force_std_at_rest_n'], r.metrics['max_abs_force_at_rest_n']
    std_model, max_model = at_rest({'state_estimator': 'model', 'estimator_accel_psd': [1e-9, 1e-9],
                                    'estimator_force_psd_n2s': 1e-3})
    std_none, _ = at_rest({})
    assert std_model <= 0.05 and max_model <= 0.5
    assert std_model < std_none / 5


def test_rig_sensor_frames_reach_the_controller_after_their_latency():
    sensor = RigSensor.for_plant(SEESAW, latency_s=RIG_MEASUREMENT_LATENCY_S)
    x = np.array([0.01, 0.0, 0.02, 0.0])
    sensor.observe(0.0, x)
    assert sensor.measure(x) is None                    # the first frame is on its way
    sensor.observe(RIG_MEASUREMENT_LATENCY_S, x)
    assert sensor.measure(x)[0] == quantise(0.01, CART_COUNTS_PER_M) and sensor.stamp_s == 0.0
    sensor.observe(0.0012, x)                           # frame 1 (t = 1 ms) not delivered before 1.3 ms
    assert sensor.stamp_s == 0.0
    sensor.observe(0.0013, x)
    assert sensor.stamp_s == pytest.approx(0.001)


def test_actuation_delay_holds_the_previous_force():
    # a command reaches the plant actuation_delay_s after its tick: with one control period of delay the first
    # period runs without force (the drive had none before), the next one with the first command
    x0 = np.array(X0_PAPER)
    ctrl = build_controller({'law': 'lqr'}, model=SEESAW)
    r = simulate(SEESAW, ctrl, x0, SimConfig(t_final_s=0.01, actuation_delay_s=0.002))
    free = x0.copy()
    for _ in range(4):
        free = SEESAW.rk4_step(free, 0.0, 0.0, 0.0005)
    assert r.u[0] != 0.0 and np.allclose(r.x[1], free, rtol=0, atol=1e-12)
    pushed = r.x[1].copy()
    for _ in range(4):
        pushed = SEESAW.rk4_step(pushed, r.u[0], 0.0, 0.0005)
    assert np.allclose(r.x[2], pushed, rtol=0, atol=1e-12)


def test_noise_densities_without_a_steady_state_gain_are_refused_by_name(monkeypatch):
    def no_solution(*args, **kwargs):
        raise np.linalg.LinAlgError('the pencil has eigenvalues on the unit circle')
    monkeypatch.setattr(estimators, '_DARE_RESIDUAL_TOL', -1.0)     # no doubling result meets the equation
    monkeypatch.setattr(scipy.linalg, 'solve_discrete_are', no_solution)
    with pytest.raises(ParamError, match='state_estimator: model: no steady-state Kalman gain'):
        build_estimator(LoopConfig(state_estimator='model'), SEESAW.joints)


@pytest.mark.parametrize('name', ['model', 'kinematic'])
def test_the_gains_solved_all_at_once_are_scipy_s(name, monkeypatch):
    """The doubling solve of the whole grid equals solve_discrete_are per interval (that took 70-130 ms here)."""
    cfg = LoopConfig(state_estimator=name, **({'estimator_force_psd_n2s': 2.0} if name == 'model' else {}))
    t0 = time.perf_counter()
    fast = build_estimator(cfg, SEESAW.joints)
    seconds = time.perf_counter() - t0
    monkeypatch.setattr(estimators, '_DARE_RESIDUAL_TOL', -1.0)     # every interval by solve_discrete_are
    slow = build_estimator(cfg, SEESAW.joints)
    tables = [(fast._table, slow._table)] if name == 'model' else list(zip(fast._tables, slow._tables))
    for a, b in tables:
        assert a.intervals == b.intervals and len(a.intervals) > 50
        for ga, gb in zip(a.gains, b.gains):
            ga, gb = np.array(ga, dtype=float), np.array(gb, dtype=float)
            assert np.abs(ga - gb).max() <= 1e-8 * np.abs(gb).max(), (ga, gb)
    print(f'{name}: the table in {seconds * 1e3:.1f} ms')       # (a figure, not judged: here ~6 ms)


def test_bad_actuation_timing_is_refused():
    for name in ('actuation_delay_s', 'actuation_jitter_s'):
        with pytest.raises(ValueError, match=name):
            SimConfig(**{name: -1e-3}).check()
        with pytest.raises(ValueError, match=name):
            SimConfig(**{name: math.nan}).check()


def test_an_estimator_prepared_for_a_change_is_the_one_the_loop_takes():
    # the node builds the new estimator to refuse a bad one before accepting a live change; the loop then takes
    # that object instead of building it a second time
    loop = ControlLoop(build_controller({}), LoopConfig(), SEESAW.joints)
    config = LoopConfig(state_estimator='kinematic')
    prepared = loop.prepare_estimator(config)
    loop.configure(config, prepared)
    assert loop.estimator is prepared and prepared.name == 'kinematic'
    assert loop.prepare_estimator(config) is None                 # nothing to change any more


# -- the model filter's health check (ModelHealth, issue 19) ---------------------------------------------------
def _health_run(health, counts, positions, seconds, t0=0.0, dt=0.002):
    """Feed ``health`` constant innovations (counts per joint) at ``positions`` for ``seconds``; the end time."""
    t = t0
    for _ in range(int(round(seconds / dt))):
        t += dt
        health.add(t, dt, counts, positions)
    return t


def test_the_health_check_falls_back_on_a_misfit_near_the_origin_and_returns_with_a_growing_wait():
    from dsmfnnc_ros.control.estimators import ModelHealth
    h = ModelHealth(window_s=0.25, fail_counts=20.0, recover_counts=5.0, recover_s=1.0, region=(0.05, 0.05),
                    region_timeout_s=3.0)
    t = _health_run(h, [1.0, 2.0], [0.0, 0.01], 5.0)          # quantisation-sized innovations: the model fits
    assert not h.fallback and h.fallbacks == 0
    t = _health_run(h, [0.0, 200.0], [0.2, 0.01], 2.0, t)     # a transient far out: large, but not judged
    assert not h.fallback
    t_bad = t
    while not h.fallback:                                     # 40 counts on the wedge near the origin
        t = _health_run(h, [1.0, 40.0], [0.0, 0.01], 0.002, t)
    assert t - t_bad < 0.25 and h.fallbacks == 1 and 'joint 1' in h.reason and 'does not fit' in h.reason
    t = _health_run(h, [1.0, 2.0], [0.0, 0.0], 0.9, t)        # fits again, but not yet for recover_s
    assert h.fallback
    t = _health_run(h, [1.0, 2.0], [0.0, 0.0], 1.2, t)
    assert not h.fallback
    t = _health_run(h, [1.0, 40.0], [0.0, 0.0], 0.5, t)       # a second misfit: the next return waits 2 s
    assert h.fallback and h.fallbacks == 2
    t = _health_run(h, [1.0, 1.0], [0.0, 0.0], 2.5, t)
    assert h.fallback
    _health_run(h, [1.0, 1.0], [0.0, 0.0], 1.0, t)
    assert not h.fallback


def test_the_return_to_the_model_is_judged_on_the_short_average_and_restarts_the_long_one():
    """
    Defaults (1 s window, 0.25 s recover window, recover_s 2 s): after a transient's 90 counts, back in ~3.5 s.

    On the 1 s average alone the return took ~6 s more (its 90 counts fall below 5 in 5.8 s): the law stayed on
    the fallback, loud at rest, that long.  At the return the long average restarts from the short one, so the
    old misfit does not send it straight back.
    """
    from dsmfnnc_ros.control.estimators import ModelHealth
    h = ModelHealth()
    t = _health_run(h, [1.0, 90.0], [0.0, 0.0], 1.0)
    assert h.fallback
    t_fit = t
    while h.fallback and t - t_fit < 10.0:
        t = _health_run(h, [1.0, 1.0], [0.0, 0.0], 0.002, t)
    assert 3.0 < t - t_fit < 4.0, t - t_fit
    _health_run(h, [1.0, 1.0], [0.0, 0.0], 1.0, t)
    assert not h.fallback and h.fallbacks == 1 and max(h.rms_counts()) < 5.0


def test_the_health_check_falls_back_when_the_loop_stays_away_from_the_origin():
    from dsmfnnc_ros.control.estimators import ModelHealth
    h = ModelHealth(region_timeout_s=3.0)
    t = _health_run(h, [0.0, 0.0], [0.0, 0.0], 0.1)
    t = _health_run(h, [0.0, 0.0], [0.0, 0.15], 2.9, t)       # at a tilt stop, innovations or not
    assert not h.fallback
    _health_run(h, [0.0, 0.0], [0.0, 0.15], 0.2, t)
    assert h.fallback and 'outside model_health_region for 3 s' in h.reason


def test_bad_health_check_parameters_are_refused_by_name():
    with pytest.raises(ParamError, match='model_health_recover_counts'):
        estimator('model', model_health_recover_counts=30.0, model_health_fail_counts=20.0)


@pytest.mark.parametrize('model_inertia, checked, settles', [(0.15, True, True), (0.24, False, False),
                                                             (0.24, True, True)])
def test_a_model_far_off_never_loses_the_wedge_with_the_health_check(model_inertia, checked, settles):
    """
    Run the quiet model filter on the rig's CAN path: the nominal seesaw, its model's inertia right or x 1.6.

    The filter as identify writes it (q_a 1e-9, q_F 1e-3).

    Right: never a fallback, 0.018 N std at rest.  x 1.6 without the check: the wedge is lost into a cycle between
    its tilt stops (CI once: that cycle inside the bands in the run's last 16 ms, which the settling metric counts
    as settled at 7.98 s); with it: the fallback within 1 s, settled (2.24 s).
    """
    values = {'state_estimator': 'model', 'estimator_accel_psd': [1e-9, 1e-9], 'estimator_force_psd_n2s': 1e-3,
              'estimator_actuation_delay_s': 0.002, 'model_params.I': model_inertia, 'model_health_check': checked}
    r = simulate(SEESAW, build_controller(values), X0_PAPER,
                 SimConfig(t_final_s=8.0, sensor=RigSensor.for_plant(SEESAW, latency_s=RIG_MEASUREMENT_LATENCY_S),
                           actuation_delay_s=0.002))
    health = r.estimator.health
    if settles:
        assert r.metrics['stable'], r.metrics
    else:
        swing = float(np.ptp(r.x[r.t > 5.0, 2]))            # the wedge over the last 3 s, rad
        assert swing > CONTROLLER_SPECS['model_params.tilt_limit'].default, swing
    if model_inertia == 0.15:
        assert health.fallbacks == 0 and r.metrics['force_std_at_rest_n'] <= 0.05
    elif checked:
        assert health.fallbacks >= 1 and 'does not fit' in health.reason


def own_model_run(plant, model, **over):
    """Run the rig's own configuration (own_model_values on ``model``) on ``plant``'s CAN path, 10 s, paper's start."""
    values = {**{f'model_params.{k}': getattr(model.params, k) for k in ('I', 'B', 'm')}, **own_model_values(model),
              'estimator_actuation_delay_s': 0.002, **over}
    ctrl = build_controller(values)
    r = simulate(plant, ctrl, X0_PAPER,
                 SimConfig(t_final_s=10.0, sensor=RigSensor.for_plant(plant, latency_s=RIG_MEASUREMENT_LATENCY_S),
                           actuation_delay_s=0.002))
    return r, ctrl


def test_the_rig_s_own_configuration_is_fast_and_quiet_on_its_model():
    """
    own_model_values on the rig's exact model: within 1.2x the LQR on the true model with exact states, quiet at rest.

    Nominal seesaw and the heavy, low-friction corner (I 0.25, B 2, m 0.55) on the CAN path: 1.25 / 0.97 s against
    the LQR's 1.14 / 1.08 s, 0.013 / 0.016 N std at rest; no fallback.
    """
    for p in ({}, {'I': 0.25, 'B': 2.0, 'm': 0.55}):
        plant = make_plant('seesaw_lagrange', **p)
        r, ctrl = own_model_run(plant, plant)
        lqr = simulate(plant, build_controller({'law': 'lqr', **{f'model_params.{k}': v for k, v in p.items()}}),
                       X0_PAPER, SimConfig(t_final_s=10.0)).metrics['settling_time_s']
        m = r.metrics
        assert m['stable'] and m['settling_time_s'] <= 1.2 * lqr, (p, m['settling_time_s'], lqr)
        assert m['force_std_at_rest_n'] <= 0.05 and m['max_abs_force_at_rest_n'] <= 0.3, m
        assert r.estimator.health.fallbacks == 0 and ctrl.switches == 0


@pytest.mark.parametrize('fallback_poles, held', [(None, True), ('main', False)])
def test_a_model_far_off_hands_the_light_wedge_to_the_model_free_fallback_law(fallback_poles, held):
    """
    The light wedge (I 0.08, B 2) run on a model with I x 1.6: the health check falls back, the law goes model-free.

    On fallback_sliding_poles_per_s (issue 8's, the default) the wedge is held; with the fast LQR poles of the main
    law kept on the fallback too, the model-free law on the measured state loses it (swings over the tilt stops).
    Held is judged by the swing after 7 s, not by the settling: whether it settles (3.5-3.9 s) or keeps swinging by
    1.0-1.4 deg for the 10 s turned on the gains' last digits (4 of 9 runs with the Kalman gains perturbed by 1e-9
    settled; a doubling solve of the gains instead of solve_discrete_are's took it from settled to swinging).
    """
    plant = make_plant('seesaw_lagrange', I=0.08, B=2.0)
    model = make_plant('seesaw_lagrange', I=0.128, B=2.0)
    main_poles = own_model_values(model)['sliding_poles_per_s']
    over = {} if fallback_poles is None else {'fallback_sliding_poles_per_s': main_poles}
    r, ctrl = own_model_run(plant, model, **over)
    health = r.estimator.health
    assert health.fallbacks >= 1 and 'does not fit' in health.reason and ctrl.switches >= 1
    swing_after_7s = float(np.ptp(r.x[r.t > 7.0, 2]))
    if held:
        assert swing_after_7s < math.radians(2.0), (math.degrees(swing_after_7s), r.metrics)
    else:
        assert swing_after_7s > CONTROLLER_SPECS['model_params.tilt_limit'].default
