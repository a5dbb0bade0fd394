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

from dsmfnnc_ros.experiments.batch import simulate_many
from dsmfnnc_ros.experiments.tune import box_cases, surface_margins
from dsmfnnc_ros.models import make_plant
from dsmfnnc_ros.params import defaults
import numpy as np
import pytest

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


@pytest.mark.parametrize('sensor', ('exact', 'rig', 'can'))
def test_the_shipped_config_settles_every_plant_of_the_box(box, sensor):
    res = simulate_many(box, workers=2, gains=defaults(), sensor=sensor, t_final_s=8.0, keep='metrics')
    lost = [(c.plant_params, m['settling_time_s']) for c, m in zip(box, res.metrics)
            if not (m['stable'] and m['settling_time_s'] is not None)]
    assert not lost, f'{len(lost)} of {len(box)} plants not settled in 8 s on the {sensor} path, e.g. {lost[:3]}'
    nominal = res.metrics[0]['settling_time_s']
    assert nominal <= 1.1 * NOMINAL_SETTLING_BEFORE_S[sensor], nominal
