"""
Issue 19's per-rig figures, offline: the controller built on each rig's own model against the LQR on its true model.

    python bench/per_rig.py [--sensor can] [--t-final 8] [--seed 0] [--estimator model|none] [--pole-scale 1.0]
                            [--gain NAME=VALUE]

Rigs: the nominal seesaw, the 8 corners of the box (I 0.08-0.25, B 2-10, m 0.40-0.55; mu 0.02) and 10 seeded random
interior ones (``--seed 1`` for rigs the tests do not use).  Each runs from the paper's initial state, |u| <= 10 N,
500 Hz, on the chosen sensing path, with the shipped config plus what ``dsmfnnc-identify --out`` gives a rig whose
model is exact: ``model_params`` = its truth and ``own_model_values`` (surfaces on the LQR's sliding poles, the
model's equivalent control, the quiet model filter with its health check; ``--estimator none`` drops the filter).
Printed per rig: settling time and its ratio to the LQR designed on the rig's true model with exact states, force
std / max at rest, TV(u) over the same rig's exact-state run (both from the force at rest before the run, 0 N: the
CAN path's first command comes a frame later, the exact run's at t = 0), health-check fallbacks.
"""
from __future__ import annotations

import argparse

from dsmfnnc_ros.control import build_controller
from dsmfnnc_ros.control.model import OWN_MODEL_FILTER, own_model_values
from dsmfnnc_ros.experiments.simulate import SimConfig, simulate
from dsmfnnc_ros.models import make_plant
from dsmfnnc_ros.models.sensor import RIG_ACTUATION_DELAY_S, RIG_MEASUREMENT_LATENCY_S, RigSensor
from dsmfnnc_ros.params import parse_gains
import numpy as np

BOX = {'I': (0.08, 0.25), 'B': (2.0, 10.0), 'm': (0.40, 0.55)}


def rigs(seed: int, n_random: int = 10) -> list[dict]:
    out = [{'I': 0.15, 'B': 5.0, 'm': 0.46}]
    names = sorted(BOX)
    for bits in range(2 ** len(names)):
        out.append({n: BOX[n][(bits >> j) & 1] for j, n in enumerate(names)})
    return out + random_rigs(seed, n_random)


def random_rigs(seed: int, n: int) -> list[dict]:
    """Return ``n`` rigs drawn uniformly from the box (seeded)."""
    rng = np.random.default_rng(seed)
    return [{k: float(rng.uniform(*BOX[k])) for k in sorted(BOX)} for _ in range(n)]


def run(plant, values, sensor: str, t_final: float):
    rig = None
    if sensor != 'exact':
        rig = RigSensor.for_plant(plant, latency_s=RIG_MEASUREMENT_LATENCY_S if sensor == 'can' else 0.0)
    cfg = SimConfig(t_final_s=t_final, sensor=rig, actuation_delay_s=RIG_ACTUATION_DELAY_S if sensor == 'can' else 0.0)
    r = simulate(plant, build_controller(values), plant.x0_paper(), cfg)
    m = dict(r.metrics, tv_from_rest=float(np.abs(np.diff(r.u, prepend=0.0)).sum()))
    return m, getattr(r.estimator, 'health', None)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--sensor', choices=('exact', 'rig', 'can'), default='can')
    ap.add_argument('--t-final', type=float, default=8.0)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--estimator', choices=('model', 'none'), default='model')
    ap.add_argument('--surface', choices=('model', 'manual'), default='model')
    ap.add_argument('--pole-scale', type=float, default=1.0,
                    help="the sliding poles this many times the LQR's (own_model_values'; 1.2 tried 2026-12-25)")
    ap.add_argument('--gain', action='append', default=[], metavar='NAME=VALUE',
                    help="a controller parameter on top, as dsmfnnc-experiment's --gain (e.g. "
                         'sliding_poles_per_s=4.5,5.8,0.75)')
    a = ap.parse_args()
    extra = parse_gains(a.gain)
    print(f'sensor {a.sensor}, estimator {a.estimator}, surface_design {a.surface}, {extra or "no other gain"}')
    print(f'{"I":>6} {"B":>6} {"m":>6} | {"ts [s]":>7} {"LQR":>6} {"ratio":>6} | {"std [N]":>8} {"max [N]":>8} | '
          f'{"TV/exact":>8} | fallbacks')
    worst = {'ratio': 0.0, 'std': 0.0, 'max': 0.0, 'tv': 0.0, 'ts': 0.0}
    fails = 0
    for p in rigs(a.seed):
        plant = make_plant('seesaw_lagrange', **p)
        values = {**{f'model_params.{k}': v for k, v in p.items()}, **own_model_values(plant),
                  'surface_design': a.surface}
        values['sliding_poles_per_s'] = [v * a.pole_scale for v in values['sliding_poles_per_s']]
        if a.estimator == 'model':
            values['estimator_actuation_delay_s'] = RIG_ACTUATION_DELAY_S if a.sensor == 'can' else 0.0
        else:
            values = {k: v for k, v in values.items() if k not in OWN_MODEL_FILTER}
        values.update(extra)
        m, health = run(plant, values, a.sensor, a.t_final)
        exact, _ = run(plant, {k: v for k, v in values.items() if not k.startswith('estimator')
                               and k != 'state_estimator'}, 'exact', a.t_final)
        lqr, _ = run(plant, {'law': 'lqr', **{f'model_params.{k}': v for k, v in p.items()}}, 'exact', a.t_final)
        ts, ts_lqr = m['settling_time_s'], lqr['settling_time_s']
        ok = m['stable'] and ts is not None
        fails += not ok
        ratio = ts / ts_lqr if ok and ts_lqr else float('nan')
        tv = m['tv_from_rest'] / exact['tv_from_rest'] if exact['tv_from_rest'] else float('nan')
        std, fmax = (m['force_std_at_rest_n'], m['max_abs_force_at_rest_n']) if ok else (float('nan'),) * 2
        if ok:
            for k, v in (('ratio', ratio), ('std', std), ('max', fmax), ('tv', tv), ('ts', ts)):
                worst[k] = max(worst[k], v)
        print(f'{p["I"]:>6.3f} {p["B"]:>6.2f} {p["m"]:>6.3f} | {ts if ok else float("nan"):>7.2f} '
              f'{ts_lqr or float("nan"):>6.2f} {ratio:>6.2f} | {std:>8.3f} {fmax:>8.2f} | {tv:>8.2f} | '
              f'{health.fallbacks if health is not None else "-"}', flush=True)
    print(f'not settled: {fails}; worst of the settled: ts {worst["ts"]:.2f} s, {worst["ratio"]:.2f}x the LQR, '
          f'std {worst["std"]:.3f} N, max {worst["max"]:.2f} N, TV {worst["tv"]:.2f}x exact '
          '(targets: <= 3.0 s, <= 1.2x, <= 0.05 N, <= 0.3 N, <= 2x)')


if __name__ == '__main__':
    main()
