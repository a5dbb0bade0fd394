"""Simulator pieces with known answers: metrics, sensor model, delay, disturbance specs."""
import math

from dsmfnnc_ros.control import build_controller
from dsmfnnc_ros.experiments.metrics import at_rest_chatter, compute_metrics, settling_time
from dsmfnnc_ros.experiments.simulate import SimConfig, SimResult, simulate
from dsmfnnc_ros.models import make_plant
from dsmfnnc_ros.models.disturbance import parse_disturbance
from dsmfnnc_ros.models.sensor import SensorModel
import numpy as np
import pytest

pytestmark = pytest.mark.offline   # judges nothing by the wall clock (conftest.py)


def test_settling_time_is_the_last_entry_into_the_band():
    t = np.arange(10) * 0.1
    e = np.array([1.0, 0.5, 0.005, 0.02, 0.004, 0.003, 0.0, 0.001, -0.002, 0.0])
    assert settling_time(t, e, 0.01) == pytest.approx(0.4)       # left the band at 0.3, back at 0.4
    assert settling_time(t, np.zeros(10), 0.01) == 0.0
    e[-1] = 0.5
    assert settling_time(t, e, 0.01) is None                        # ends outside: never settled


def _result(t, x, u):
    n = len(t)
    return SimResult(t=np.asarray(t, float), x=np.asarray(x, float), u=np.asarray(u, float), d=np.zeros(n),
                     signals=np.zeros((n, 10)))


def test_metrics_on_a_made_up_run():
    plant = make_plant('seesaw_lagrange')
    t = np.arange(5) * 0.5
    x = np.zeros((5, 4))
    x[:, 0] = [0.25, 0.1, -0.05, 0.005, 0.0]          # cart overshoots to -5 cm, settles at t = 1.5
    x[:, 2] = [-0.1, 0.0, 0.0, 0.0, 0.0]               # wedge in its band from t = 0.5
    u = [10.0, -10.0, 2.0, 2.0, 0.0]
    m = compute_metrics(plant, _result(t, x, u), 2.0)
    assert m['settling_time_s'] == pytest.approx(1.5) and m['stable']
    assert m['states']['x']['overshoot'] == pytest.approx(0.05 / 0.25)
    assert m['tv_force'] == pytest.approx(20 + 12 + 0 + 2)
    assert m['max_abs_force_n'] == 10.0
    assert m['time_saturated_s'] == pytest.approx(1.0)
    dt = 0.5
    assert m['states']['x']['itae'] == pytest.approx(sum(ti * abs(xi) * dt for ti, xi in zip(t[:-1], x[:-1, 0])))
    assert m['max_abs_cart_m'] == 0.25 and m['max_abs_angle_rad'] == pytest.approx(0.1)
    assert m['force_std_at_rest_n'] is None                 # 2 s run: nothing after 3 s


def test_at_rest_chatter_after_the_settling_time_or_3_s():
    t = np.arange(0, 6.0001, 0.5)
    u = np.where(t >= 3.0, np.where(np.arange(t.size) % 2 == 0, 0.2, -0.2), 5.0)   # +-0.2 N toggling from 3 s
    m = at_rest_chatter(t, u, 1.2)                          # settled at 1.2 s: the window starts at 3 s
    assert m['force_std_at_rest_n'] == pytest.approx(np.std(u[t >= 3.0]))
    assert m['max_abs_force_at_rest_n'] == pytest.approx(0.2)
    assert m['tv_force_per_s_at_rest'] == pytest.approx(0.4 * 6 / 3.0)
    late = at_rest_chatter(t, u, 4.0)                       # settled later: from the settling time
    assert late['tv_force_per_s_at_rest'] == pytest.approx(0.4 * 4 / 2.0)
    assert at_rest_chatter(t, u, None) == dict.fromkeys(late)   # not settled: no figures


def test_sensor_quantises_positions_and_adds_noise():
    s = SensorModel((0.01, 0.0, 0.1, 0.0), (0.0, 0.0, 0.0, 0.0))
    y = s.measure(np.array([0.123, 0.4567, -0.26, 1.0]))
    assert y == pytest.approx([0.12, 0.4567, -0.3, 1.0])
    noisy = SensorModel((0, 0, 0, 0), (0.0, 0.5, 0.0, 0.0), seed=3)
    samples = np.array([noisy.measure(np.zeros(4)) for _ in range(4000)])
    assert samples[:, 1].std() == pytest.approx(0.5, rel=0.05)
    assert not samples[:, [0, 2, 3]].any()
    with pytest.raises(ValueError):
        SensorModel((-1, 0, 0, 0), (0, 0, 0, 0))


class _Recorder:
    """A 'controller' that records what it was given."""

    def __init__(self):
        self.seen = []
        self.signals = np.zeros(10)
        self.gains = {}                  # the loop takes its defaults
        self.adaptation_hold = False

    def reset(self):
        pass

    resume = reset

    def step(self, y, dt):
        self.seen.append(np.array(y))
        return 0.0


def test_one_sample_delay_shifts_the_measurement():
    plant = make_plant('seesaw_lagrange')
    x0 = plant.x0_paper()
    direct, delayed = _Recorder(), _Recorder()
    r0 = simulate(plant, direct, x0, SimConfig(t_final_s=0.05))
    simulate(plant, delayed, x0, SimConfig(t_final_s=0.05, delay_samples=1))
    assert np.allclose(delayed.seen[0], direct.seen[0])
    for k in range(1, len(direct.seen)):
        assert np.allclose(delayed.seen[k], direct.seen[k - 1])
    assert np.allclose(direct.seen[5], r0.x[5])


def test_disturbance_specs():
    assert parse_disturbance('none')(3.0) == 0.0
    assert parse_disturbance('const:0.2')(5.0) == 0.2
    f = parse_disturbance('sin:0.5,3')
    assert f(0.1) == pytest.approx(0.5 * math.sin(0.3))
    g = parse_disturbance('step:1,2+pulse:0.5,1,1.5')
    assert (g(0.5), g(1.2), g(1.7), g(2.5)) == (0.0, 0.5, 0.0, 1.0)
    for bad in ('sin:1', 'ramp:1', 'const:x', 'const:inf', 'pulse:1,2'):
        with pytest.raises(ValueError):
            parse_disturbance(bad)


def test_disturbance_reaches_the_plant():
    plant = make_plant('seesaw_lagrange')
    ctrl = build_controller({'law': 'lqr'})
    quiet = simulate(plant, ctrl, np.zeros(4), SimConfig(t_final_s=0.5))
    pushed = simulate(plant, ctrl, np.zeros(4), SimConfig(t_final_s=0.5, disturbance='const:0.5'))
    assert np.abs(quiet.x).max() == 0.0
    assert np.abs(pushed.x[:, 0]).max() > 1e-4 and pushed.d[0] == 0.5


def test_actuator_outage_applies_no_force_and_holds_the_adaptation_meanwhile():
    from dsmfnnc_ros.control import SIGNAL_NAMES
    plant = make_plant('seesaw_lagrange')
    r = simulate(plant, build_controller({}, model=plant), (0.25, 0.0, math.radians(-10), 0.0),
                 SimConfig(t_final_s=1.0, actuator_off=(0.2, 0.6)))
    off = (r.t >= 0.2) & (r.t < 0.6)
    assert not r.u[off].any() and r.u[~off].any()
    k_hat = r.signals[:, SIGNAL_NAMES.index('k_hat')]
    assert len(set(k_hat[off])) == 1 and len(set(k_hat[~off])) > 1
    for bad in ((0.5, 0.2), (-1.0, 0.1), (0.1, math.inf)):
        with pytest.raises(ValueError):
            SimConfig(actuator_off=bad).check()


def test_rig_sensor_integer_counts_at_the_encoder_rate():
    from dsmfnnc_ros.models.sensor import CART_COUNTS_PER_M, WEDGE_COUNTS_PER_RAD, RigSensor
    s = RigSensor(encoder_rate_hz=1000.0)
    x = np.array([0.123456, 0.0, -0.0123456, 0.0])
    s.observe(0.0, x)
    y = s.measure(x)
    assert y[0] * CART_COUNTS_PER_M == pytest.approx(round(0.123456 * CART_COUNTS_PER_M), abs=1e-9)
    assert y[2] * WEDGE_COUNTS_PER_RAD == pytest.approx(round(-0.0123456 * WEDGE_COUNTS_PER_RAD), abs=1e-9)
    assert s.samples == 1
    s.observe(0.0005, x)                                   # between frames: no new sample
    assert s.samples == 1
    for k in range(1, 400):                                # the cart moving at 0.1 m/s
        s.observe(k * 1e-3, np.array([0.123456 + 0.1 * k * 1e-3, 0.1, -0.0123456, 0.0]))
    assert s.samples == 400 and s.measure(x)[1] == pytest.approx(0.1, rel=0.05) and s.measure(x)[3] == 0.0


def test_simulate_with_the_rig_sensor_matches_a_reference_loop_of_the_rig_path():
    """
    Check simulate() with RigSensor against a reference loop of the rig path.

    RigSensor (1 kHz frames, the bridge's differentiator, 500 Hz control) in simulate() against the loop the
    chatter benchmark used before: the same forces.
    """
    import math as m

    from dsmfnnc_ros.can.timing import FilteredDifferentiator
    from dsmfnnc_ros.control import build_controller
    from dsmfnnc_ros.models.sensor import CART_COUNTS_PER_M, WEDGE_COUNTS_PER_RAD, RigSensor
    plant = make_plant('seesaw_lagrange')
    x = plant.x0_paper()
    ctrl = build_controller({}, model=plant)
    fx, fth = FilteredDifferentiator(40.0), FilteredDifferentiator(40.0)
    u, ref = 0.0, []
    for k in range(4000):                                  # 4 s of 1 ms encoder frames
        t = k * 1e-3
        qx = round(x[0] * CART_COUNTS_PER_M) / CART_COUNTS_PER_M
        qth = round(x[2] * WEDGE_COUNTS_PER_RAD) / WEDGE_COUNTS_PER_RAD
        y = (qx, fx.update(t, qx), qth, fth.update(t, qth))
        if k % 2 == 0:
            u = ctrl.step(y, 0.002)
            ref.append(u)
        for _ in range(2):
            x = plant.rk4_step(x, u, 0.0, 0.5e-3)
    res = simulate(make_plant('seesaw_lagrange'), build_controller({}), make_plant('seesaw_lagrange').x0_paper(),
                   SimConfig(t_final_s=3.998, control_rate_hz=500.0, physics_substeps=4, sensor=RigSensor()))
    assert len(res.u) == len(ref) and m.isclose(np.abs(res.u - np.array(ref)).max(), 0.0, abs_tol=1e-12)
    assert res.metrics['force_std_at_rest_n'] is not None
