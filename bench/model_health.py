"""
The model filter's health check (ModelHealth) against a model right, off and far off: what it costs, what it saves.

    python bench/model_health.py [--t-final 10] [--no-check] [--gain NAME=VALUE ...]

Offline, dsmfnnc-experiment's loop with the rig's CAN sensing path (integer counts, the frame latency, the 2 ms
drive), the paper's initial state, the shipped gains with the quiet model filter (state_estimator model, q_a 1e-9,
the 2 ms actuation delay); three seesaws (light, nominal, heavy), each with its model's I and B x (1, 1), (0.85, 0.7),
(1.15, 1.3), (0.6, 1), (1.6, 1).  Prints per case: settled, settling time, force std / max at rest, the first
fallback and the fraction of updates on the fallback, with and (unless --no-check) without the check.
"""
from __future__ import annotations

import argparse

from dsmfnnc_ros.experiments.cli import configure, parse_args
from dsmfnnc_ros.experiments.simulate import simulate
import numpy as np

RIGS = ((0.08, 2.0), (0.15, 5.0), (0.25, 10.0))
MODEL_OFF = ((1.0, 1.0), (0.85, 0.7), (1.15, 1.3), (0.6, 1.0), (1.6, 1.0))


def run(plant_i, plant_b, model_i, model_b, checked, t_final, gains=()):
    args = parse_args(['--sensor', 'can', '--param', f'I={plant_i}', '--param', f'B={plant_b}',
                       '--gain', 'state_estimator=model', '--gain', 'estimator_accel_psd=1e-9,1e-9',
                       '--gain', 'estimator_actuation_delay_s=0.002',
                       '--gain', f'model_health_check={str(checked).lower()}',
                       '--gain', f'model_params.I={model_i}', '--gain', f'model_params.B={model_b}',
                       '--t-final', str(t_final), *[a for g in gains for a in ('--gain', g)]])
    plant, ctrl, x0, cfg = configure(args)
    result = simulate(plant, ctrl, x0, cfg)
    return result.metrics, getattr(result.estimator, 'health', None)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--t-final', type=float, default=10.0)
    ap.add_argument('--no-check', action='store_true', help='only the runs with the check')
    ap.add_argument('--gain', action='append', default=[], metavar='NAME=VALUE',
                    help="a controller parameter on top, as dsmfnnc-experiment's --gain (e.g. surface_design=model)")
    a = ap.parse_args()
    print(f'{"plant I, B":>12} {"model/plant I, B":>17} {"check":>6} {"settled":>8} {"ts [s]":>7} '
          f'{"std [N]":>8} {"max [N]":>8} {"fallbacks":>9}  reason')
    for plant_i, plant_b in RIGS:
        for ri, rb in MODEL_OFF:
            for checked in ((True,) if a.no_check else (True, False)):
                m, health = run(plant_i, plant_b, plant_i * ri, plant_b * rb, checked, a.t_final, a.gain)

                def f(v, fmt):
                    return format(v, fmt) if v is not None and np.isfinite(v) else '-'
                print(f'{plant_i:>5g}, {plant_b:<5g} {ri:>8g}, {rb:<7g} {str(checked):>6} {str(m["stable"]):>8} '
                      f'{f(m["settling_time_s"], ".2f"):>7} {f(m["force_std_at_rest_n"], ".3f"):>8} '
                      f'{f(m["max_abs_force_at_rest_n"], ".2f"):>8} {health.fallbacks if health else 0:>9}  '
                      f'{health.reason if health and health.fallbacks else ""}', flush=True)


if __name__ == '__main__':
    main()
