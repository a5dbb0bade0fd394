"""
Random search of DSMFNNC gains and the state estimator for quiet control on the rig's sensing path.

Like ``tune_seesaw.py`` (surfaces from the pole-placement helper on the nominal linearisation), but every case
runs on ``--sensor can`` (integer encoder counts in 1 kHz frames, 0.3 ms to the controller, 2 ms to the drive)
with the drawn ``state_estimator``, and the score asks for issue 8's targets: settling nominal <= 1.5 s and
<= 3.5 s on the I x B grid and the 0.5 N disturbance (stage 1 runs the hard cases first), then the force at rest
(std and max, nominal and grid worst) against 0.05 N / 0.5 N nominal and 0.1 N / 1 N on the grid.  A score
<= 1 meets them all.  Prints the best draws as JSON.  Not a test.

    python bench/tune_quiet.py --draws 200 --seed 1
    python bench/tune_quiet.py --draws 100 --around '{...a printed draw...}'
"""
from __future__ import annotations

import argparse
import json
import math
from multiprocessing import Pool

from dsmfnnc_ros.control import build_controller
from dsmfnnc_ros.experiments.reproduce import DISTURBANCE
from dsmfnnc_ros.experiments.simulate import SimConfig, simulate
from dsmfnnc_ros.models import make_plant
from dsmfnnc_ros.models.sensor import RIG_ACTUATION_DELAY_S, RIG_MEASUREMENT_LATENCY_S, RigSensor
import numpy as np
from tune_seesaw import gains_from_draw      # bench/: the same surface design from a draw

NOMINAL = ({}, 'none')
HARD = [({'I': 0.08, 'B': 2.0}, 'none'), ({'I': 0.08, 'B': 10.0}, 'none'), ({'I': 0.25, 'B': 2.0}, 'none'),
        ({'I': 0.25, 'B': 10.0}, 'none')]
REST = [({'I': I, 'B': B}, 'none') for I in (0.08, 0.15, 0.25) for B in (2.0, 5.0, 10.0)  # noqa: E741
        if ({'I': I, 'B': B}, 'none') not in HARD and not (I == 0.15 and B == 5.0)] + [({}, DISTURBANCE)]
SETTLE_NOMINAL_S, SETTLE_GRID_S = 1.5, 3.5
FAIL = 10.0
EXACT_TOO = False


def run(gains: dict, case, t_final_s: float = 6.0, exact: bool = False) -> dict:
    overrides, dist = case
    plant = make_plant('seesaw_lagrange', **overrides)
    ctrl = build_controller(gains, model=make_plant('seesaw_lagrange'))
    cfg = SimConfig(t_final_s=t_final_s, disturbance=dist) if exact else SimConfig(
        t_final_s=t_final_s, disturbance=dist, sensor=RigSensor.for_plant(plant, latency_s=RIG_MEASUREMENT_LATENCY_S),
        actuation_delay_s=RIG_ACTUATION_DELAY_S)
    m = simulate(plant, ctrl, plant.x0_paper(), cfg).metrics
    if not (m['stable'] and m['settling_time_s'] is not None):
        return {'ts': FAIL, 'std': math.inf, 'max': math.inf}
    return {'ts': m['settling_time_s'], 'std': m['force_std_at_rest_n'], 'max': m['max_abs_force_at_rest_n']}


def score(draw: dict):
    """(score, figures, draw): score <= 1 meets every target; a missed settling time adds 10 per second."""
    try:
        g = gains_from_draw(draw)
        build_controller(g)
        nominal = run(g, NOMINAL)
    except ValueError:
        return 1e3, None, draw
    hard = [run(g, c) for c in HARD]
    late = max(0.0, nominal['ts'] - SETTLE_NOMINAL_S) + max(0.0, max(h['ts'] for h in hard) - SETTLE_GRID_S)
    if late > 0.0:
        return 10.0 + 10.0 * late, {'nominal': nominal, 'hard': hard}, draw
    rest = [run(g, c) for c in REST]
    grid = hard + rest
    if EXACT_TOO:                                   # the shipped gains must also hold issue 2's bounds on exact states
        exact = [run(g, c, exact=True) for c in [NOMINAL] + HARD + REST]
        late_exact = max(0.0, exact[0]['ts'] - SETTLE_NOMINAL_S) + max(0.0, max(r['ts'] for r in exact) - SETTLE_GRID_S)
        if late_exact > 0.0:
            return 10.0 + 10.0 * late_exact, {'nominal': nominal, 'exact_late_s': late_exact}, draw
    late = max(0.0, max(r['ts'] for r in grid) - SETTLE_GRID_S)
    quiet = grid[:-1]                               # the disturbance case holds a force by design
    ratio = max(nominal['std'] / 0.05, nominal['max'] / 0.5, max(r['std'] for r in quiet) / 0.1,
                max(r['max'] for r in quiet) / 1.0)
    figures = {'nominal': nominal, 'grid_ts': max(r['ts'] for r in grid), 'grid_std': max(r['std'] for r in quiet),
               'grid_max': max(r['max'] for r in quiet)}
    return (10.0 + 10.0 * late if late else ratio), figures, draw


def random_estimator(rng) -> dict:
    kind = rng.choice(['none', 'kinematic', 'model', 'model'])
    if kind == 'none':
        return {'state_estimator': 'none'}
    if kind == 'kinematic':
        return {'state_estimator': 'kinematic',
                'estimator_accel_psd': [float(10 ** rng.uniform(-6, 0)), float(10 ** rng.uniform(-5, 1))]}
    return {'state_estimator': 'model', 'estimator_force_psd_n2s': float(10 ** rng.uniform(-1, 3)),
            'estimator_accel_psd': [float(10 ** rng.uniform(-9, -2)), float(10 ** rng.uniform(-9, -1))],
            'estimator_disturbance_psd': [0.0, float(rng.choice([0.0, 10 ** rng.uniform(-2, 2)]))],
            'estimator_actuation_delay_s': RIG_ACTUATION_DELAY_S}


def random_draw(rng) -> dict:
    poles = -np.sort(rng.uniform(1.5, 8.0, 3))
    d = {'poles': poles.tolist(), 'phi_z': float(rng.uniform(0.5, 4.0)),
         'k_hat_init_n': float(rng.uniform(0.0, 8.0)), 'eta_k_per_s': float(rng.uniform(0.0, 20.0)),
         'eta_theta_per_s': float(10 ** rng.uniform(1.3, 2.7)), 'phi1': float(10 ** rng.uniform(-1.3, 0.0)),
         'fnn_s1_range': float(rng.uniform(0.5, 4.0)), 'fnn_s1_dot_range': float(rng.uniform(2.0, 20.0)),
         'dead_zone': float(rng.uniform(0.0, 0.3)), 's1_dot_filter_tau_s': float(10 ** rng.uniform(-2.3, -1.3))}
    d.update(random_estimator(rng))
    return d


PERTURBED = ('phi_z', 'k_hat_init_n', 'eta_k_per_s', 'eta_theta_per_s', 'phi1', 'fnn_s1_range', 'fnn_s1_dot_range',
             'dead_zone', 's1_dot_filter_tau_s', 'estimator_force_psd_n2s')


def around(base: dict, rng) -> dict:
    d = dict(base)
    d['poles'] = (np.array(base['poles']) * rng.uniform(0.85, 1.15, 3)).tolist()
    for k in PERTURBED:
        if k in base:
            d[k] = float(base[k] * rng.uniform(0.8, 1.25))
    for k in ('estimator_accel_psd', 'estimator_disturbance_psd'):
        if k in base:
            d[k] = [float(v * 10 ** rng.uniform(-0.5, 0.5)) for v in base[k]]
    return d


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--draws', type=int, default=100)
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--jobs', type=int, default=2)
    ap.add_argument('--around', help='JSON draw to perturb instead of drawing freely')
    ap.add_argument('--exact-too', action='store_true', help='also require the settling bounds on exact states')
    args = ap.parse_args()
    global EXACT_TOO
    EXACT_TOO = args.exact_too
    rng = np.random.default_rng(args.seed)
    if args.around:
        base = json.loads(args.around)
        draws = [base] + [around(base, rng) for _ in range(args.draws - 1)]
    else:
        draws = [random_draw(rng) for _ in range(args.draws)]
    with Pool(args.jobs) as pool:
        results = []
        for r in pool.imap_unordered(score, draws):
            results.append(r)
            if r[0] < 10.0:
                print(f'score {r[0]:.3f} {json.dumps(r[1])}\n    {json.dumps(r[2])}', flush=True)
    results.sort(key=lambda r: r[0])
    print('best:')
    for s, figures, draw in results[:5]:
        print(f'score {s:.3f} {json.dumps(figures)}\n    {json.dumps(draw)}')


if __name__ == '__main__':
    main()
