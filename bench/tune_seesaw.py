"""
Random search of DSMFNNC gains on the Lagrangian seesaw (how the shipped defaults were chosen).

Surfaces come from the pole-placement design helper (``design_decoupled_surface`` on the nominal
linearisation); the search draws the three sliding poles, phi_z (z_max follows from the designed
slope) and the adaptation gains, and scores each draw by the worst settling time over the nominal
case, the I x B robustness grid and the 0.5 N disturbance case (a failure counts as 10 s).
Prints the best draws.  Not a test.

    python bench/tune_seesaw.py --draws 200 --seed 1
"""
from __future__ import annotations

import argparse
import json
from multiprocessing import Pool

from dsmfnnc_ros.control import build_controller
from dsmfnnc_ros.control.surfaces import design_decoupled_surface
from dsmfnnc_ros.experiments.simulate import SimConfig, simulate
from dsmfnnc_ros.models import make_plant
import numpy as np

NOMINAL = {}
HARD = [{'I': 0.08, 'B': 2.0}, {'I': 0.25, 'B': 10.0}, {'I': 0.08, 'B': 10.0}]
GRID = [{'I': I, 'B': B} for I in (0.08, 0.15, 0.25) for B in (2.0, 5.0, 10.0)]  # noqa: E741
FAIL = 10.0


def settle(gains, case, disturbance='none', t_final=5.0):
    plant = make_plant('seesaw_lagrange', **case)
    ctrl = build_controller(gains)
    m = simulate(plant, ctrl, plant.x0_paper(), SimConfig(t_final_s=t_final, disturbance=disturbance)).metrics
    return m['settling_time_s'] if m['stable'] else FAIL


def gains_from_draw(draw):
    A, B = make_plant('seesaw_lagrange').linearize()
    d = design_decoupled_surface(A, B, draw['poles'], main_pair=1)
    g = {'law': 'dsmfnnc', 'c1': d.c1, 'c2': d.c2, 'z_sign': d.z_sign, 'b1_sign': d.b1_sign,
         'phi_z': draw['phi_z'], 'z_max': d.z_max_for(draw['phi_z'])}
    g.update({k: v for k, v in draw.items() if k not in ('poles', 'phi_z')})
    return g


def score(draw):
    try:
        g = gains_from_draw(draw)
        build_controller(g)
    except ValueError:
        return FAIL * 2, None, draw
    first = [settle(g, NOMINAL)] + [settle(g, c) for c in HARD]
    if max(first) >= FAIL:
        return max(first) + sum(first) / 10, first, draw
    rest = [settle(g, c) for c in GRID if c not in HARD and c != {'I': 0.15, 'B': 5.0}]
    rest.append(settle(g, NOMINAL, 'sin:0.5,3'))
    allv = first + rest
    return max(allv) + 0.3 * first[0], allv, draw


def random_draw(rng):
    poles = -np.sort(rng.uniform(1.5, 8.0, 3))
    return {'poles': poles.tolist(), 'phi_z': float(rng.uniform(0.5, 4.0)),
            'k_hat_init_n': float(rng.uniform(0.0, 8.0)), 'eta_k_per_s': float(rng.uniform(0.0, 20.0)),
            'eta_theta_per_s': float(10 ** rng.uniform(1.3, 2.7)), 'phi1': float(10 ** rng.uniform(-1.3, 0.0)),
            'fnn_s1_range': float(rng.uniform(0.5, 4.0)), 'fnn_s1_dot_range': float(rng.uniform(2.0, 20.0))}


def main():
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--draws', type=int, default=100)
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--jobs', type=int, default=2)
    ap.add_argument('--around', help='JSON draw to perturb instead of drawing freely')
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    if args.around:
        base = json.loads(args.around)
        draws = [base]
        for _ in range(args.draws - 1):
            d = dict(base)
            d['poles'] = (np.array(base['poles']) * rng.uniform(0.85, 1.15, 3)).tolist()
            for k in ('phi_z', 'k_hat_init_n', 'eta_k_per_s', 'eta_theta_per_s', 'phi1', 'fnn_s1_range',
                      'fnn_s1_dot_range'):
                d[k] = float(base[k] * rng.uniform(0.8, 1.25))
            draws.append(d)
    else:
        draws = [random_draw(rng) for _ in range(args.draws)]
    with Pool(args.jobs) as pool:
        results = sorted(pool.map(score, draws), key=lambda r: r[0])
    for s, allv, draw in results[:8]:
        print(f'score {s:.3f}  settle {allv}')
        print('   ', json.dumps(draw))


if __name__ == '__main__':
    main()
