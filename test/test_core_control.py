"""Control laws: FNN and adaptive-law signs, surfaces and their design, input validation, warm start."""
import math

from dsmfnnc_ros.control import build_controller, SIGNAL_NAMES
from dsmfnnc_ros.control.fnn import FuzzyNeuralNetwork
from dsmfnnc_ros.control.model import lqr_sliding_poles
from dsmfnnc_ros.control.surfaces import (
    decoupled_surfaces, design_decoupled_surface, linear_surface_row, lqr_gain, pair_indices, sliding_poles,
)
from dsmfnnc_ros.experiments.presets import preset, PRESETS
from dsmfnnc_ros.models import make_plant, PLANTS
from dsmfnnc_ros.params import defaults, LAWS, ParamError
import numpy as np
import pytest

pytestmark = pytest.mark.offline   # judges nothing by the wall clock (conftest.py)


def test_fnn_rules_are_gaussian_products_bounded_by_one():
    fnn = FuzzyNeuralNetwork(5, 5, 2.0, 10.0, 1.0)
    fnn.theta[:] = np.arange(25.0)
    u = fnn.output(0.5, -3.0)
    c1, c2 = fnn.centres
    w1, w2 = fnn.widths
    mu1 = np.exp(-((0.5 - c1) ** 2) / w1 ** 2)
    mu2 = np.exp(-((-3.0 - c2) ** 2) / w2 ** 2)
    expected = np.outer(mu1, mu2).ravel()
    assert np.allclose(fnn.W, expected)
    assert 0.0 <= fnn.W.min() and fnn.W.max() <= 1.0
    assert u == pytest.approx(float(np.arange(25.0) @ expected))
    assert fnn.W[12] == pytest.approx(math.exp(-0.25 / 1.0) * math.exp(-9.0 / 25.0))  # centre (0, 0)


@pytest.mark.parametrize('b', [2.0, -0.8])
def test_adaptive_law_sign_makes_lyapunov_derivative_nonpositive(b):
    """
    Check the sign of the adaptive law by the Lyapunov function.

    Plant s_dot = b (u_FNN - u*) with u* = Theta*^T W; V = s^2/(2|b|) + |Theta - Theta*|^2/(2 eta).
    With the corrected law Theta_dot = -eta sgn(b) s W, V_dot = 0 (<= 0 with the hitting term); the
    paper's printed + sign gives V_dot = 2 sgn(b) s Theta_tilde^T W > 0 for some states.
    """
    rng = np.random.default_rng(0)
    eta, dt = 50.0, 1e-6
    worst_corrected, worst_printed = -np.inf, -np.inf
    for _ in range(200):
        fnn = FuzzyNeuralNetwork(5, 5, 2.0, 10.0)
        fnn.theta[:] = rng.normal(0, 3, 25)
        theta_star = rng.normal(0, 3, 25)
        s, s_dot = rng.uniform(-2, 2), rng.uniform(-10, 10)
        u = fnn.output(s, s_dot)
        tilde = fnn.theta - theta_star
        s_dot_plant = b * (u - theta_star @ fnn.W)
        before = fnn.theta.copy()
        fnn.adapt(s, math.copysign(1, b), eta, dt, theta_max=1e9)
        theta_dot = (fnn.theta - before) / dt
        v_dot = s * s_dot_plant / abs(b) + tilde @ theta_dot / eta
        worst_corrected = max(worst_corrected, v_dot)
        worst_printed = max(worst_printed, s * s_dot_plant / abs(b) - tilde @ theta_dot / eta)
    assert worst_corrected <= 1e-6
    assert worst_printed > 1.0


@pytest.mark.parametrize('b', [1.5, -1.5])
def test_fnn_learns_the_equivalent_control_of_an_unknown_first_order_plant(b):
    """s_dot = f + b u with unknown f: the adapted FNN drives s to ~0 and learns u_FNN -> -f/b."""
    ctrl = build_controller({'law': 'dsmfnnc', 'b1_sign': int(math.copysign(1, b)), 'k_hat_init_n': 0.0,
                             'eta_k_per_s': 0.0, 'eta_theta_per_s': 200.0, 'dead_zone': 0.0, 'main_pair': 0,
                             'c1': 1.0, 'c2': 1.0, 'force_limit_n': 100.0})
    f, s, dt = 2.0, 0.0, 1e-3
    # make s1 = x_dot (x = 0, z = 0): state (0, s, 0, 0)
    for _ in range(20000):
        u = ctrl.step([0.0, s, 0.0, 0.0], dt)
        s += (f + b * u) * dt
    assert abs(s) < 0.02
    assert ctrl.signals[SIGNAL_NAMES.index('u_eq')] == pytest.approx(-f / b, rel=0.05)


def test_projection_and_bound_estimator_limits():
    ctrl = build_controller({'theta_max_n': 3.0, 'k_hat_max_n': 7.0, 'eta_theta_per_s': 1e4, 'eta_k_per_s': 1e4,
                             'adapt_when_saturated': True})
    for _ in range(200):
        ctrl.step([0.3, 0.0, -0.2, 0.0], 0.002)
    assert np.linalg.norm(ctrl.fnn.theta) <= 3.0 + 1e-9
    assert 0.0 <= ctrl.k_hat <= 7.0


def test_no_adaptation_that_deepens_saturation_and_none_in_the_dead_zone():
    ctrl = build_controller({'k_hat_init_n': 5.0, 'force_limit_n': 1.0})
    ctrl.step([0.3, 0.0, -0.2, 0.0], 0.002)            # far away: saturated in the adapting direction
    assert ctrl.signals[SIGNAL_NAMES.index('u')] == pytest.approx(-1.0)
    assert np.all(ctrl.fnn.theta == 0.0) and ctrl.k_hat == 5.0
    ctrl = build_controller({'dead_zone': 0.5})
    ctrl.step([0.0, 0.0, 0.0, 0.001], 0.002)             # |s1| = 0.001 < 0.5 * phi1
    assert np.all(ctrl.fnn.theta == 0.0)


def test_surfaces_follow_eqs_2_3_12():
    idx = pair_indices(1)
    s1, s2, z = decoupled_surfaces([0.25, 0.1, -0.17, 0.3], idx, c1=5, c2=0.5, phi_z=15, z_max=0.9425, z_sign=1)
    assert s2 == pytest.approx(0.5 * 0.25 + 0.1)
    assert z == pytest.approx((0.225 / 15) * 0.9425)
    assert s1 == pytest.approx(5 * (-0.17 - z) + 0.3)
    _, _, z_sat = decoupled_surfaces([100.0, 0, 0, 0], idx, 5, 0.5, 15, 0.9425, -1)
    assert z_sat == pytest.approx(-0.9425)


def test_design_helper_places_the_sliding_poles():
    A, B = make_plant('seesaw_lagrange').linearize()
    d = design_decoupled_surface(A, B, [-3.0, -4.0, -5.0], main_pair=1)
    assert d.c1 > 0 and d.c2 > 0
    C = linear_surface_row(d.c1, d.c2, d.k, 1)
    assert np.allclose(sorted(sliding_poles(A, B, C).real), [-5.0, -4.0, -3.0], atol=1e-6)
    assert (d.c1, d.c2, d.k) == pytest.approx((3.50, 8.03, -0.2245), rel=1e-2)   # docs/control_law.md section 3.2


def test_paper_gains_on_the_lagrangian_seesaw_have_unstable_sliding_dynamics():
    """
    Check the paper's theta-main surfaces have a right-half-plane sliding pole.

    docs/control_law.md section 3.3: the paper's theta-main surfaces (c1 = 5, c2 = 0.5, phi_z = 15,
    Z_upper = 0.9425) have a right-half-plane sliding pole on the physical model, for either sigma.
    """
    A, B = make_plant('seesaw_lagrange').linearize()
    for sigma in (-1, 1):
        C = linear_surface_row(5.0, 0.5, sigma * 0.9425 / 15.0, 1)
        assert sliding_poles(A, B, C).real.max() > 0


def test_shipped_default_surfaces_are_the_designed_ones():
    """The shipped surfaces are sliding_poles_per_s placed on the nominal seesaw (test_box_defaults: the box)."""
    from dsmfnnc_ros.control.model import sliding_poles_of
    g = defaults()
    A, B = make_plant('seesaw_lagrange').linearize()
    C = linear_surface_row(g['c1'], g['c2'], g['z_sign'] * g['z_max'] / g['phi_z'], g['main_pair'])
    poles = sorted(sliding_poles(A, B, C), key=lambda p: p.imag)
    assert np.allclose(poles, sorted(sliding_poles_of(g), key=lambda p: p.imag), atol=2e-3), poles
    assert max(p.real for p in poles) < -2.0


@pytest.mark.parametrize('plant_name', sorted(PLANTS))
def test_preset_signs_match_the_plant(plant_name):
    """
    Check b1_sign and the stability of the linearised sliding dynamics.

    b1_sign = sign of d(s1_dot)/du by finite differences of the plant in the linear region, and
    the linearised sliding dynamics of the chosen surfaces are stable.
    """
    plant = make_plant(plant_name)
    g = preset(plant_name, 'dsmfnnc', plant.force_limit_n)
    k = g['z_sign'] * g['z_max'] / g['phi_z']
    C = linear_surface_row(g['c1'], g['c2'], k, g['main_pair'])
    x = np.zeros(4)
    du = 1e-4
    s1_dot = [C @ plant.deriv(x, u) for u in (-du, du)]
    assert math.copysign(1, (s1_dot[1] - s1_dot[0]) / (2 * du)) == g['b1_sign']
    A, B = plant.linearize()
    assert sliding_poles(A, B, C).real.max() < 0


@pytest.mark.parametrize('law', LAWS)
def test_step_rejects_nonfinite_state_and_bad_dt_naming_the_value(law):
    ctrl = build_controller({'law': law})
    with pytest.raises(ValueError, match=r'state\[2\].*nan'):
        ctrl.step([0.0, 0.0, math.nan, 0.0], 0.002)
    with pytest.raises(ValueError, match=r'state\[0\].*inf'):
        ctrl.step([math.inf, 0.0, 0.0, 0.0], 0.002)
    for dt in (0.0, -0.001, math.nan):
        with pytest.raises(ValueError, match='dt'):
            ctrl.step([0.0] * 4, dt)
    with pytest.raises(ValueError, match='4 entries'):
        ctrl.step([0.0] * 3, 0.002)


@pytest.mark.parametrize('name,value', [('c1', 0.0), ('c2', -1.0), ('z_max', 0.0), ('phi_z', 0.0),
                                        ('phi1', -0.1), ('fnn_width_scale', 0.0), ('fnn_terms_s1', 1),
                                        ('eta_theta_per_s', -1.0), ('force_limit_n', 0.0), ('c1', math.inf),
                                        ('z_sign', 0), ('b1_sign', 2), ('c1', 'fast'), ('c1', True),
                                        ('lqr_q', [1.0, 2.0]), ('law', 'pid')])
def test_invalid_gains_are_rejected_at_build_with_the_name(name, value):
    with pytest.raises(ParamError, match=f'parameter {name}'):
        build_controller({'law': 'dsmfnnc', name: value})


def test_inconsistent_gains_are_rejected():
    with pytest.raises(ParamError, match='k_hat_init_n'):
        build_controller({'k_hat_init_n': 30.0, 'k_hat_max_n': 20.0})


def test_set_gains_is_atomic():
    ctrl = build_controller({})
    before = dict(ctrl.gains)
    with pytest.raises(ParamError):
        ctrl.set_gains({'c1': 4.0, 'c2': -1.0})
    assert ctrl.gains == before
    ctrl.set_gains({'c1': 4.0})
    assert ctrl.gains['c1'] == 4.0


def test_warm_start_round_trip(tmp_path):
    ctrl = build_controller({})
    for _ in range(300):
        ctrl.step([0.2, 0.0, -0.1, 0.0], 0.002)
    assert np.abs(ctrl.fnn.theta).max() > 0
    path = str(tmp_path / 'w.npz')
    ctrl.save_weights(path)
    fresh = build_controller({})
    fresh.load_weights(path)
    assert np.array_equal(fresh.fnn.theta, ctrl.fnn.theta) and fresh.k_hat == ctrl.k_hat
    fresh.reset_adaptation()                        # the warm start survives a reset
    assert np.array_equal(fresh.fnn.theta, ctrl.fnn.theta)
    other = build_controller({'fnn_terms_s1': 7})
    with pytest.raises(ValueError, match='structure'):
        other.load_weights(path)
    with pytest.raises(ValueError, match='cannot be read'):
        fresh.load_weights(str(tmp_path / 'missing.npz'))


def test_presets_only_use_schema_names():
    from dsmfnnc_ros.params import CONTROLLER_SPECS
    for plant_name, values in PRESETS.items():
        assert set(values) <= set(CONTROLLER_SPECS), plant_name


def test_readme_parameter_tables_match_the_schemas():
    import subprocess
    import sys
    from pathlib import Path
    script = Path(__file__).resolve().parents[1] / 'scripts' / 'gen_docs_tables.py'
    p = subprocess.run([sys.executable, str(script), '--check'], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stdout + p.stderr


@pytest.mark.parametrize('law', LAWS)
def test_huge_finite_state_never_yields_nan_and_resets_the_law(law):
    """
    Check a finite but absurd state gives a finite force or ValueError, then normal answers.

    A finite but absurd state may overflow a law: it must answer a finite force or raise ValueError
    (the node then publishes 0 N), and the next normal state gets a normal answer.
    """
    ctrl = build_controller({'law': law})
    ctrl.step([0.1, 0.0, -0.05, 0.0], 0.002)
    for x in ([1e300, 0.0, 1e300, 0.0], [1e307, 1e307, 1e307, 1e307]):
        try:
            u = ctrl.step(x, 0.002)
        except ValueError as exc:
            assert 'non-finite' in str(exc)
        else:
            assert math.isfinite(u)
        assert np.isfinite(ctrl.signals).all()
    u = ctrl.step([0.1, 0.0, -0.05, 0.0], 0.002)
    assert math.isfinite(u) and abs(u) <= 10.0
    if law == 'dsmfnnc':
        assert np.isfinite(ctrl.fnn.theta).all() and math.isfinite(ctrl.k_hat)


def test_state_timeout_must_cover_two_control_periods():
    with pytest.raises(ParamError, match='state_timeout_s'):
        build_controller({'state_timeout_s': 0.003, 'rate_hz': 500.0})
    build_controller({'state_timeout_s': 0.0, 'rate_hz': 500.0})       # 0 = off
    build_controller({'state_timeout_s': 0.004, 'rate_hz': 500.0})
    ctrl = build_controller({})
    with pytest.raises(ParamError, match='state_timeout_s'):
        ctrl.set_gains({'rate_hz': 100.0, 'state_timeout_s': 0.015})


def test_adaptation_hold_freezes_what_was_learned_and_leaves_the_force_law_running():
    ctrl = build_controller({'theta_leak_per_s': 0.5})
    for _ in range(100):
        ctrl.step([0.2, 0.0, -0.1, 0.0], 0.002)
    theta, k_hat = ctrl.fnn.theta.copy(), ctrl.k_hat
    ctrl.adaptation_hold = True                               # drive disabled: no update, no leakage
    forces = [ctrl.step([0.3 - 0.001 * i, 0.0, -0.15, 0.0], 0.002) for i in range(200)]
    assert np.array_equal(ctrl.fnn.theta, theta) and ctrl.k_hat == k_hat
    assert all(math.isfinite(f) and f != 0.0 for f in forces)    # it still computes a force to publish
    ctrl.adaptation_hold = False
    for _ in range(50):
        ctrl.step([0.3, 0.0, -0.15, 0.0], 0.002)
    assert not np.array_equal(ctrl.fnn.theta, theta) and ctrl.k_hat != k_hat
    for law in ('dsmc', 'dfsmc', 'smc', 'lqr'):                # laws without adaptation: no effect
        model = make_plant('seesaw_lagrange')
        a, b = build_controller({'law': law}, model=model), build_controller({'law': law}, model=model)
        b.adaptation_hold = True
        assert a.step([0.1, 0.0, -0.05, 0.0], 0.002) == b.step([0.1, 0.0, -0.05, 0.0], 0.002)


def test_the_equivalent_control_on_the_model_gives_the_reaching_law_and_is_dropped_when_not_trusted():
    """
    equivalent_control model: with the FNN and K_hat at 0, the force makes s1_dot = -r s1 on the model (eq. 9).

    s1 is differentiated along the model's own dynamics under that force; with model_trusted cleared (the loop does
    it on the health check's fallback) the force is the model-free law's.
    """
    values = {'equivalent_control': 'model', 'reach_rate_per_s': 5.0, 'k_hat_init_n': 0.0, 'eta_k_per_s': 0.0,
              'eta_theta_per_s': 0.0, 'model_params.I': 0.12, 'model_params.B': 7.0}
    model = make_plant('seesaw_lagrange', I=0.12, B=7.0)
    ctrl = build_controller(values)
    g = ctrl.gains
    for x in ([0.02, -0.05, 0.005, 0.02], [-0.05, 0.1, -0.01, -0.05], [0.01, 0.0, 0.0, 0.1]):
        u = ctrl.step(x, 0.002)
        s1, s2, _ = decoupled_surfaces(x, ctrl.idx, g['c1'], g['c2'], g['phi_z'], g['z_max'], g['z_sign'])
        assert abs(s2) < g['phi_z'] and abs(u) < g['force_limit_n']
        h = 1e-6
        x_dd, th_dd = model.free_accelerations(x, u, 0.0)
        x_next = np.array(x) + h * np.array([x[1], x_dd, x[3], th_dd])
        s1_next = decoupled_surfaces(x_next, ctrl.idx, g['c1'], g['c2'], g['phi_z'], g['z_max'], g['z_sign'])[0]
        assert (s1_next - s1) / h == pytest.approx(-5.0 * s1, rel=1e-4, abs=1e-6)
        assert ctrl.signals[SIGNAL_NAMES.index('u_eq')] == pytest.approx(u)
    learning = {k: v for k, v in values.items() if k not in ('k_hat_init_n', 'eta_k_per_s', 'eta_theta_per_s')}
    free = build_controller({**learning, 'equivalent_control': 'none'})
    untrusted, trusted = build_controller(learning), build_controller(learning)
    untrusted.model_trusted = False
    for i in range(50):
        x = [0.05 - 0.001 * i, 0.0, -0.01, 0.02]
        u_free, u_untrusted, u_trusted = free.step(x, 0.002), untrusted.step(x, 0.002), trusted.step(x, 0.002)
        assert u_untrusted == u_free and u_trusted != u_free


def test_the_fnn_does_not_learn_the_tilt_stop():
    """
    After the wedge touched its stop, Theta is frozen for fnn_hold_after_stop_s while s1 is beyond the FNN's range.

    K-hat adapts on; once the hold has run out, or with s1 back inside the range, Theta learns again; 0 turns it off.
    """
    tilt = defaults()['model_params.tilt_limit']
    ctrl = build_controller({'fnn_hold_after_stop_s': 0.3})
    g = ctrl.gains
    at_stop, off_stop = [0.2, 0.0, -tilt, 1.0], [0.2, 0.0, -tilt + 0.01, 1.0]    # s1 = c1 (th - z) + th_dot: 1.4
    for _ in range(50):                                         # learn something first, away from the stop
        ctrl.step(off_stop, 0.002)
    assert abs(ctrl.signals[SIGNAL_NAMES.index('s1')]) > g['fnn_s1_range']
    theta, k_hat = ctrl.fnn.theta.copy(), ctrl.k_hat
    ctrl.step(at_stop, 0.002)                                   # the touch
    for _ in range(140):                                        # 0.28 s after it, s1 still beyond the range
        ctrl.step(off_stop, 0.002)
    assert np.array_equal(ctrl.fnn.theta, theta) and ctrl.k_hat != k_hat
    for _ in range(20):                                         # past 0.3 s: learning again
        ctrl.step(off_stop, 0.002)
    assert not np.array_equal(ctrl.fnn.theta, theta)
    inside = build_controller({'fnn_hold_after_stop_s': 0.3})  # s1 inside the range: the hold does not apply
    near = [0.0, 0.0, -tilt, 0.05]
    inside.step(near, 0.002)
    assert abs(inside.signals[SIGNAL_NAMES.index('s1')]) < g['fnn_s1_range']
    before = inside.fnn.theta.copy()
    inside.step(near, 0.002)
    assert not np.array_equal(inside.fnn.theta, before)
    off = build_controller({'fnn_hold_after_stop_s': 0.0})
    off.step(at_stop, 0.002)
    before = off.fnn.theta.copy()
    off.step(at_stop, 0.002)
    assert not np.array_equal(off.fnn.theta, before)


def test_resume_forgets_the_derivative_but_keeps_what_was_learned():
    ctrl = build_controller({'theta_leak_per_s': 0.0})
    for _ in range(200):
        ctrl.step([0.2, 0.0, -0.1, 0.0], 0.002)
    theta = ctrl.fnn.theta.copy()
    ctrl.resume()
    ctrl.step([0.0, 0.0, 0.0, 0.0], 0.002)                  # a jump across the gap
    assert ctrl.signals[SIGNAL_NAMES.index('s1_dot')] == 0.0
    assert np.linalg.norm(ctrl.fnn.theta - theta) < 1e-9 * max(1.0, np.linalg.norm(theta)) + 1e-6


def test_changing_the_fnn_structure_drops_a_loaded_warm_start(tmp_path):
    ctrl = build_controller({})
    for _ in range(100):
        ctrl.step([0.2, 0.0, -0.1, 0.0], 0.002)
    path = str(tmp_path / 'w.npz')
    ctrl.save_weights(path)
    ctrl.load_weights(path)
    ctrl.set_gains({'fnn_terms_s1': 7})
    ctrl.reset_adaptation()
    assert ctrl.fnn.theta.shape == (35,) and not ctrl.fnn.theta.any()


def test_leakage_bounds_the_drift_of_the_adaptation_on_noise():
    """
    Check leakage holds K_hat and ||Theta|| under noise outside the dead zone.

    Noise just outside the dead zone for 100 s at 500 Hz: without leakage (the paper's eqs. 28, 30)
    K_hat and ||Theta|| keep growing; leakage holds them near their initial values.
    """
    rng = np.random.default_rng(1)
    noise = rng.normal(0.0, 0.01, (50000, 4)) * np.array([0.0, 1.0, 0.0, 1.0])
    k0 = build_controller({}).gains['k_hat_init_n']
    drift = {}
    for leak in (0.0, 0.05):
        ctrl = build_controller({'k_hat_leak_per_s': leak, 'theta_leak_per_s': leak})
        for x in noise:
            ctrl.step(x, 0.002)
        drift[leak] = (ctrl.k_hat - k0, np.linalg.norm(ctrl.fnn.theta))
    assert drift[0.0][0] > 1.0 and drift[0.0][1] > 10.0
    assert drift[0.05][0] < 0.5 * drift[0.0][0] and drift[0.05][1] < 0.5 * drift[0.0][1]


# -- surface_design: model (issue 19) ---------------------------------------------------------------------------
def test_surface_design_model_on_the_nominal_seesaw_gives_the_shipped_surfaces():
    designed = build_controller({'surface_design': 'model'}).gains
    shipped = build_controller({}).gains
    for name in ('c1', 'c2', 'z_max'):
        assert designed[name] == pytest.approx(shipped[name], rel=1e-4), name
    assert (designed['z_sign'], designed['b1_sign']) == (shipped['z_sign'], shipped['b1_sign'])


def test_surface_design_model_places_the_shipped_poles_on_the_rig_s_own_model_and_settles_faster():
    """
    Settle a heavy, lightly damped rig much faster with the poles placed on its own model.

    I 0.25, B 2, m 0.55, exact states: the shipped surfaces (held over the whole box) leave its sliding motion slow;
    the same poles placed on its model settle it in 1.50 s against 2.58 s.
    """
    from dsmfnnc_ros.control.model import sliding_poles_of
    from dsmfnnc_ros.control.surfaces import linear_surface_row, sliding_poles
    from dsmfnnc_ros.experiments.simulate import SimConfig, simulate
    from dsmfnnc_ros.params import defaults
    rig = make_plant('seesaw_lagrange', I=0.25, B=2.0, m=0.55)
    model = {'model_params.I': 0.25, 'model_params.B': 2.0, 'model_params.m': 0.55}
    g = build_controller({**model, 'surface_design': 'model'}).gains
    A, B = rig.linearize()
    k = g['z_sign'] * g['z_max'] / g['phi_z']
    placed = sorted(sliding_poles(A, B, linear_surface_row(g['c1'], g['c2'], k, g['main_pair'])), key=lambda p: p.imag)
    wanted = sorted(sliding_poles_of(defaults()), key=lambda p: p.imag)
    assert np.allclose(placed, wanted, atol=1e-3), (placed, wanted)
    ts = {}
    for name, values in (('manual', model), ('model', {**model, 'surface_design': 'model'})):
        r = simulate(rig, build_controller(values), rig.x0_paper(), SimConfig(t_final_s=6.0))
        assert r.metrics['stable'], name
        ts[name] = r.metrics['settling_time_s']
    assert ts['model'] < 0.65 * ts['manual'], ts


def test_surface_design_model_scales_phi1_so_every_rig_has_the_nominal_hitting_gain_and_is_quiet_at_rest():
    """
    phi1 under surface_design model: the nominal's boundary layer scaled by the designed C B over the nominal's.

    The hitting loop's gain C B / phi1 is then the nominal's on every rig; on a light wedge (I 0.08, B 2, m 0.55)
    with its own model and the identified file's quiet filter, on the CAN path, the force at rest is within issue
    19's 0.05 N and quieter than with the unscaled phi1 (measured 0.039 against 0.048 N).
    """
    from dsmfnnc_ros.experiments.simulate import SimConfig, simulate
    from dsmfnnc_ros.control.surfaces import linear_surface_row
    from dsmfnnc_ros.models.sensor import RIG_ACTUATION_DELAY_S, RIG_MEASUREMENT_LATENCY_S, RigSensor

    def hitting_gain(values):
        g = build_controller({**values, 'surface_design': 'model'}).gains
        A, B = make_plant('seesaw_lagrange', **{k.split('.')[1]: v for k, v in values.items()}).linearize()
        C = linear_surface_row(g['c1'], g['c2'], g['z_sign'] * g['z_max'] / g['phi_z'], g['main_pair'])
        return float(C @ np.asarray(B).reshape(4)) / g['phi1'], g['phi1']
    shipped_phi1 = defaults()['phi1']
    nominal, phi1 = hitting_gain({})
    assert phi1 == pytest.approx(shipped_phi1)
    light = {'model_params.I': 0.08, 'model_params.B': 2.0, 'model_params.m': 0.55}
    for values, wider in ((light, True), ({'model_params.I': 0.25, 'model_params.B': 10.0}, False)):
        gain, phi1 = hitting_gain(values)
        assert gain == pytest.approx(nominal, rel=1e-4) and (phi1 > shipped_phi1) == wider
    rig = make_plant('seesaw_lagrange', I=0.08, B=2.0, m=0.55)
    quiet = {**light, 'surface_design': 'model', 'state_estimator': 'model', 'estimator_accel_psd': [1e-9, 1e-9],
             'estimator_force_psd_n2s': 1e-3, 'estimator_actuation_delay_s': RIG_ACTUATION_DELAY_S}
    std = {}
    for name, extra in (('scaled', {}), ('unscaled', {'phi1': shipped_phi1 / hitting_gain(light)[1] * shipped_phi1})):
        ctrl = build_controller({**quiet, **extra})
        cfg = SimConfig(t_final_s=8.0, sensor=RigSensor.for_plant(rig, latency_s=RIG_MEASUREMENT_LATENCY_S),
                        actuation_delay_s=RIG_ACTUATION_DELAY_S)
        m = simulate(rig, ctrl, rig.x0_paper(), cfg).metrics
        assert m['stable'], name
        std[name] = m['force_std_at_rest_n']
    assert std['scaled'] <= 0.05 and std['scaled'] < std['unscaled'], std


def test_lqr_sliding_poles_are_the_lqr_s_slowest_closed_loop_poles_and_the_surface_slides_on_them():
    """lqr_sliding_poles: the LQR's slowest pair -b +- jw and -a of the slowest pole left; placed by the design."""
    for p in ({}, {'I': 0.08, 'B': 2.0}, {'I': 0.25, 'B': 10.0}):
        model = make_plant('seesaw_lagrange', **p)
        a, b, w = lqr_sliding_poles(model, [100.0, 1.0, 100.0, 1.0], 0.1)
        A, B = model.linearize()
        closed = np.linalg.eigvals(A - B.reshape(4, 1) @ lqr_gain(A, B, [100.0, 1.0, 100.0, 1.0], 0.1).reshape(1, 4))
        assert -b == pytest.approx(closed.real.max(), abs=1e-3) and w > 0
        assert np.min(np.abs(closed - complex(-b, w))) < 1e-3
        rest = [e for e in closed if abs(e.real + b) > 1e-3 or abs(abs(e.imag) - w) > 1e-3]   # without the pair
        assert -a == pytest.approx(max(e.real for e in rest), abs=1e-3)
        ctrl = build_controller({'surface_design': 'model', 'sliding_poles_per_s': [a, b, w],
                                 **{f'model_params.{k}': v for k, v in p.items()}})
        g = ctrl.gains
        row = linear_surface_row(g['c1'], g['c2'], g['z_sign'] * g['z_max'] / g['phi_z'], g['main_pair'])
        got = np.sort_complex(sliding_poles(A, B, row))
        np.testing.assert_allclose(got, np.sort_complex([-a, complex(-b, -w), complex(-b, w)]), atol=1e-3)
    assert lqr_sliding_poles(make_plant('seesaw_lagrange'), [100.0, 1.0, 100.0, 1.0], 0.1) == [6.449, 4.6179, 3.0288]


def test_sliding_poles_that_cannot_be_placed_are_refused_by_name():
    with pytest.raises(ParamError, match='sliding_poles_per_s'):
        build_controller({'surface_design': 'model', 'sliding_poles_per_s': [0.0, 4.0, 0.5]})
