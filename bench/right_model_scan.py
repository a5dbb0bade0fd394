"""
Issue 19's at-rest figures on many rigs: each rig with its right model, flagged when it misses a per-rig target.

    python bench/right_model_scan.py [--rigs 60] [--seed 7] [--t-final 8] [--workers 2]

Random rigs from the box (I 0.08-0.25, B 2-10, m 0.40-0.55), each run offline on the CAN path from the paper's
start with the shipped config plus ``own_model_values`` of its own truth (what ``dsmfnnc-identify --out`` writes for
an exact identification), as ``bench/per_rig.py`` runs them but without the LQR and exact-state references.  Printed:
each rig that does not settle, settles after 3.0 s, is louder at rest than 0.05 N std or 0.3 N, or whose health
check fell back (a false alarm: the model is right), then the counts.
"""
from __future__ import annotations

import argparse
from multiprocessing import Pool

from dsmfnnc_ros.control.model import own_model_values
from dsmfnnc_ros.models import make_plant
from dsmfnnc_ros.models.sensor import RIG_ACTUATION_DELAY_S
from per_rig import random_rigs, run


def one(args):
    rig, t_final = args
    plant = make_plant('seesaw_lagrange', **rig)
    values = {**{f'model_params.{k}': v for k, v in rig.items()}, **own_model_values(plant),
              'estimator_actuation_delay_s': RIG_ACTUATION_DELAY_S}
    m, health = run(plant, values, 'can', t_final)
    return rig, m, health.fallbacks, health.first_fallback_s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--rigs', type=int, default=60)
    ap.add_argument('--seed', type=int, default=7)
    ap.add_argument('--t-final', type=float, default=8.0)
    ap.add_argument('--workers', type=int, default=2)
    a = ap.parse_args()
    rigs = random_rigs(a.seed, a.rigs)
    with Pool(a.workers) as pool:
        results = pool.map(one, [(r, a.t_final) for r in rigs])
    flagged = fell_back = 0
    for rig, m, fallbacks, first in results:
        ts, std, fmax = m['settling_time_s'], m['force_std_at_rest_n'], m['max_abs_force_at_rest_n']
        settled = m['stable'] and ts is not None
        if not settled or ts > 3.0 or std > 0.05 or fmax > 0.3 or fallbacks:
            flagged += 1
            fell_back += bool(fallbacks)
            print(f'I {rig["I"]:.3f} B {rig["B"]:5.2f} m {rig["m"]:.3f}: '
                  + (f'settled {ts:.2f} s, at rest std {std:.3f} N, max {fmax:.2f} N' if settled else 'not settled')
                  + (f', health check fell back at {first:.2f} s' if fallbacks else ''))
    print(f'{a.rigs} rigs (seed {a.seed}): {flagged} flagged, {fell_back} of them on a fallback with the right model '
          '(targets: settled <= 3.0 s, at rest <= 0.05 N std, <= 0.3 N)')


if __name__ == '__main__':
    main()
