"""Plant models: energy, linearisation, input signs, contacts."""
import math

from dsmfnnc_ros.models import make_plant, PLANTS
import numpy as np
import pytest

pytestmark = pytest.mark.offline   # judges nothing by the wall clock (conftest.py)


def _integrate(plant, x, seconds, h=5e-4):
    for _ in range(int(seconds / h)):
        x = plant.rk4_step(x, 0.0, 0.0, h)
    return x


def test_lagrangian_seesaw_conserves_energy_without_input_and_friction():
    plant = make_plant('seesaw_lagrange', B=0.0, mu=0.0, tilt_limit=1.5, track_limit=5.0)
    x = np.array([0.1, 0.2, 0.05, -0.3])
    e0 = plant.energy(x)
    x_end = _integrate(plant, x, 0.5)
    assert plant.limit_violations(x_end) == []          # no stop touched: pure dynamics
    assert abs(x_end[2] - x[2]) > 0.1                    # it really moved (unstable wedge)
    assert abs(plant.energy(x_end) - e0) < 1e-8


def test_lagrangian_seesaw_loses_energy_with_friction():
    plant = make_plant('seesaw_lagrange', tilt_limit=1.5, track_limit=5.0)
    x = np.array([0.0, 0.5, 0.0, 0.0])
    x_end = _integrate(plant, x, 0.05)
    assert plant.energy(x_end) < plant.energy(x)


def test_cart_pole_conserves_energy_without_input():
    plant = make_plant('cart_pole')
    x = np.array([0.3, 0.2, 0.0, 0.1])
    x_end = _integrate(plant, x, 0.5)
    assert abs(plant.energy(x_end) - plant.energy(x)) < 1e-8


@pytest.mark.parametrize('name', ['seesaw_lagrange', 'seesaw_paper'])
def test_analytic_linearisation_matches_finite_differences(name):
    plant = make_plant(name)
    A, B = plant.linearize()
    An, Bn = plant.numeric_linearization(eps=1e-6)
    assert np.allclose(A, An, atol=1e-6)
    assert np.allclose(B, Bn, atol=1e-6)
    # and against finite differences of the full derivative (saturation and contacts inactive near 0)
    z = np.zeros(4)
    for j in range(4):
        e = np.zeros(4)
        e[j] = 1e-6
        col = (plant.deriv(z + e, 0.0) - plant.deriv(z - e, 0.0)) / 2e-6
        assert np.allclose(col, A[:, j], atol=1e-5)


def test_lagrangian_input_pushes_cart_forward_and_tips_wedge_back():
    """b1 of the wedge is -r1/(I + m x^2) < 0 (the drive force is internal); the paper's model has +r1/I."""
    lag = make_plant('seesaw_lagrange')
    paper = make_plant('seesaw_paper')
    p = lag.params
    for x in ([0.0, 0, 0, 0], [0.2, 0.1, 0.05, 0.0]):
        b_cart, b_wedge = lag.input_gain(x)
        assert b_cart > 0
        assert b_wedge == pytest.approx(-p.r1 / (p.I + p.m * x[0] ** 2))
    assert paper.input_gain([0, 0, 0, 0])[1] == pytest.approx(p.r1 / p.I)


def test_sign_convention_gravity():
    """
    Check the sign convention of gravity.

    theta > 0 accelerates the cart toward +x; a cart at x > 0 tips the wedge toward +theta.
    """
    plant = make_plant('seesaw_lagrange')
    assert plant.deriv([0.0, 0.0, 0.05, 0.0], 0.0)[1] > 0
    assert plant.deriv([0.1, 0.0, 0.0, 0.0], 0.0)[3] > 0


def test_tilt_stop_holds_the_wedge_and_track_end_holds_the_cart():
    plant = make_plant('seesaw_lagrange')
    lim = plant.params.tilt_limit
    x = np.array([0.3, 0.0, lim - 1e-3, 0.5])        # falling onto the right-hand stop
    for _ in range(400):
        x = plant.rk4_step(x, 0.0, 0.0, 5e-4)
        assert x[2] <= lim + 1e-12
        assert abs(x[0]) <= plant.params.track_limit + 1e-12
    assert x[2] == pytest.approx(lim)
    assert x[3] == pytest.approx(0.0)
    assert 'tilt_stop' in plant.limit_violations(x)


def test_force_is_saturated_by_the_plant():
    plant = make_plant('seesaw_lagrange')
    assert np.allclose(plant.deriv([0, 0, 0, 0], 1e3), plant.deriv([0, 0, 0, 0], plant.force_limit_n))


@pytest.mark.parametrize('name', sorted(PLANTS))
def test_bad_plant_parameters_are_rejected_with_their_name(name):
    with pytest.raises(ValueError, match='no_such'):
        make_plant(name, no_such=1.0)
    with pytest.raises(ValueError, match='force_limit'):
        make_plant(name, force_limit=-1.0)
    with pytest.raises(ValueError, match='finite'):
        make_plant(name, force_limit=math.nan)


def test_unknown_plant_name():
    with pytest.raises(ValueError, match='unknown plant'):
        make_plant('nope')


def test_stop_impacts_conserve_the_momentum_the_stop_does_not_act_on():
    plant = make_plant('seesaw_lagrange')
    p = plant.params

    def p_x(x):
        return p.m * (x[1] + p.r1 * x[3])

    def p_th(x):
        return p.m * p.r1 * x[1] + (p.I + p.m * p.r1 ** 2 + p.m * x[0] ** 2) * x[3]

    hit_tilt = np.array([0.1, 0.3, p.tilt_limit, 0.8])
    after = hit_tilt.copy()
    assert plant.apply_contacts(after) == ['tilt_stop']
    assert after[2] == p.tilt_limit and after[3] == 0.0
    assert p_x(after) == pytest.approx(p_x(hit_tilt))
    hit_end = np.array([-p.track_limit, -1.2, 0.05, 0.3])
    after = hit_end.copy()
    assert plant.apply_contacts(after) == ['track_end']
    assert after[0] == -p.track_limit and after[1] == 0.0
    assert p_th(after) == pytest.approx(p_th(hit_end))
    leaving = np.array([0.0, 0.0, p.tilt_limit, -0.5])        # moving away from the stop: untouched
    after = leaving.copy()
    plant.apply_contacts(after)
    assert after[3] == -0.5
