"""
The shipped config on a rig not yet identified (issue 19, item 4): every plant of the box settles.

A new rig runs the shipped gains until `dsmfnnc-identify` has its model: the excitation run that identification
needs runs on them.  So they must hold any seesaw of the box (I 0.08-0.25 kg m^2, B 2-10 N s/m, m 0.40-0.55 kg,
mu 0-0.05 N m s) from the paper's initial state on each sensing path, and must not be slower on the nominal plant
than the gains shipped before by more than 10 %.  The batch simulator runs the node's own law and sensing
(test_batch.py: bit for bit the scalar loop's).  The draws here use a seed of their own: the tuning that chose
the gains (docs/seesaw_analysis.md, "The shipped gains since issue 19") never saw these plants.
"""
from __future__ import annotations

import itertools
import math

from dsmfnnc_ros.experiments.batch import simulate_many
from dsmfnnc_ros.experiments.tune import box_cases, surface_margins
from dsmfnnc_ros.models import make_plant
from dsmfnnc_ros.params import defaults
import numpy as np
import pytest

pytestmark = pytest.mark.offline   # judges nothing by the wall clock (conftest.py)

BOX = {'I': (0.08, 0.25), 'B': (2.0, 10.0), 'm': (0.40, 0.55), 'mu': (0.0, 0.05)}
NOMINAL = {'I': 0.15, 'B': 5.0, 'm': 0.46, 'mu': 0.02}
#: the nominal plant's settling time with the gains shipped before issue 19 (their C B changed sign on the light
#: wedge with the heavy cart, I 0.08, m 0.55: 3-6 of these plants never settled), s
NOMINAL_SETTLING_BEFORE_S = {'exact': 1.426, 'rig': 1.412, 'can': 1.448}
DRAWS, SEED = 1000, 2026


def test_the_shipped_surface_keeps_the_sign_of_its_input_gain_over_the_box():
    """C B (d s1_dot / du in the linear region) keeps b1_sign with a margin on every corner and edge midpoint."""
    g = defaults()
    grid = itertools.product(np.linspace(*BOX['I'], 5), BOX['B'], np.linspace(*BOX['m'], 4))
    lins = [make_plant('seesaw_lagrange', I=i, B=b, m=m).linearize() for i, b, m in grid]
    margin, slowest = surface_margins(g, lins)
    nominal_cb, _ = surface_margins(g, [make_plant('seesaw_lagrange').linearize()])
    assert margin > 0.15 * nominal_cb, f'C B margin {margin:.3f} over the box (nominal {nominal_cb:.3f})'
    assert slowest > 0.5, f'slowest sliding pole {slowest:.3f} 1/s over the box'


@pytest.fixture(scope='module')
def box():
    return box_cases(BOX, NOMINAL, DRAWS, SEED, corners=True)


#: the horizon (s); the settling time past which a plant counts as caught, and how many of the box may be (s, count)
HORIZON_S, SLOW_S, SLOW_MAX = 12.0, 5.0, 2


@pytest.mark.parametrize('sensor', ('exact', 'rig', 'can'))
def test_the_shipped_config_settles_every_plant_of_the_box(box, sensor):
    """
    Every plant settles; at most a rare one after a few seconds between the tilt stops.

    Before the stop hold (``fnn_hold_after_stop_s``) an interior plant now and then (I 0.13, B 6.4: one of 1017 here
    on the rig path once the FNN leak came in, 0-3 of 10000 on other seeds) was caught from the start in a +-10 N
    cycle between the stops for 6-9 s; with it 0 of 30000 draws on other seeds settle after 5 s, and near the box's
    hardest corner (I 0.08, B 2, m 0.55, mu 0.05) some still take 5-8 s (docs/seesaw_analysis.md).  The horizon is
    past that; a plant caught for good, or many slow ones, fails.
    """
    res = simulate_many(box, workers=2, gains=defaults(), sensor=sensor, t_final_s=HORIZON_S, keep='metrics')
    lost = [(c.plant_params, m['settling_time_s']) for c, m in zip(box, res.metrics)
            if not (m['stable'] and m['settling_time_s'] is not None)]
    assert not lost, (f'{len(lost)} of {len(box)} plants not settled in {HORIZON_S} s on the {sensor} path, '
                      f'e.g. {lost[:3]}')
    slow = [(c.plant_params, m['settling_time_s']) for c, m in zip(box, res.metrics)
            if m['settling_time_s'] > SLOW_S]
    assert len(slow) <= SLOW_MAX, f'{len(slow)} plants settled after {SLOW_S} s on the {sensor} path: {slow}'
    nominal = res.metrics[0]['settling_time_s']
    assert nominal <= 1.1 * NOMINAL_SETTLING_BEFORE_S[sensor], nominal


#: minutes at rest: the windows compared (s) and the rigs (the nominal one and draws of the test's own seed)
REST_S, EARLY, LATE, REST_DRAWS, REST_SEED = 240.0, (60.0, 120.0), (180.0, 240.0), 4, 4711


def test_the_shipped_config_does_not_grow_louder_at_rest_for_minutes():
    """
    Four minutes at rest on the CAN path (integer counts, the frame's delay): the force stays as quiet as it settled.

    Without the FNN weights' leak (``theta_leak_per_s`` 0, shipped until stop 28) they drift on the counts' noise
    and by the fourth minute 3 of these 5 rigs were in a +-10 N cycle (force std 4.4-7.8 N over 180-240 s), the other
    two at 0.44-0.64 N; with the shipped 0.02 the last minute is 0.12-0.17 N std, at most 1.13 N, as in the second
    (bench/rest_drift.py has the scalar loop's view).
    """
    cases = box_cases(BOX, NOMINAL, REST_DRAWS, REST_SEED, corners=False)
    res = simulate_many(cases, workers=2, gains=defaults(), sensor='can', t_final_s=REST_S, keep='trajectories')
    rate = 1.0 / (res.t[1] - res.t[0])

    def window(i, span):
        return res.u[i, int(span[0] * rate):int(span[1] * rate)]
    for i, case in enumerate(cases):
        early, late = window(i, EARLY), window(i, LATE)
        what = f'{case.plant_params}: std {early.std():.3f} N over {EARLY} s, {late.std():.3f} N over {LATE} s'
        assert late.std() <= 1.5 * early.std() + 0.02, what
        assert np.abs(late).max() <= 3.0, f'{what}, max |F| {np.abs(late).max():.2f} N'
    assert window(0, LATE).std() <= 0.2, window(0, LATE).std()


#: an interior plant of the box the stop-to-stop cycle caught (the box test's draw 894 before the stop hold), and
#: the neighbourhood around it drawn here (relative half-width), s
CAUGHT = {'I': 0.1321, 'B': 6.4469, 'm': 0.5298, 'mu': 0.0389}
CAUGHT_SPREAD, CAUGHT_DRAWS, CAUGHT_SEED = 0.03, 300, 31


@pytest.mark.parametrize('sensor', ('rig', 'can'))
def test_no_plant_near_the_caught_one_is_held_between_the_tilt_stops(sensor):
    """
    The FNN does not learn the stop's impulse: no plant around the one once caught takes more than 4.5 s.

    Before ``fnn_hold_after_stop_s`` (0 turns it off) 3-4 % of this neighbourhood settled after 5 s and 0.2-0.4 %
    never within 8 s: the weights learned at each impact and the loop banged +-10 N between the stops for 6-9 s.
    """
    box = {k: (v * (1 - CAUGHT_SPREAD), v * (1 + CAUGHT_SPREAD)) for k, v in CAUGHT.items()}
    cases = box_cases(box, CAUGHT, CAUGHT_DRAWS, CAUGHT_SEED, corners=False)
    res = simulate_many(cases, workers=2, gains=defaults(), sensor=sensor, t_final_s=8.0, keep='metrics')
    times = [m['settling_time_s'] if m['stable'] and m['settling_time_s'] is not None else math.inf
             for m in res.metrics]
    slow = [(c.plant_params, t) for c, t in zip(cases, times) if t > 4.5]
    assert not slow, f'{len(slow)} of {len(cases)} plants settled after 4.5 s or not at all: {slow[:3]}'
