"""
A rig on its own configuration when the rig drifts from the model: right, off (issue 19's four), far off.

    python bench/own_model_off.py [--t-final 10] [--gain NAME=VALUE ...]

Offline, the rig's CAN sensing path (integer counts, the frame latency, the 2 ms drive), the paper's initial state;
the controller is what ``dsmfnnc-identify --out`` writes for the *model* (``own_model_values``: surfaces on the
LQR's sliding poles, the model's equivalent control, the quiet model filter and its health check, the model-free
fallback law), and the plant is off it: the model's I x 0.85 / 1.15 with B x 0.7 / 1.3, and I x 0.6 / 1.6.  Five
seesaws: light, nominal, heavy and two between (m 0.46 unless given).  Printed per case: settling time and its ratio
to the rig's time on the right model, force std / max at rest, the health check's first fallback (s) and the law's
switches.  Targets (issue 19): off: <= 1.5x, std <= 0.1 N; far off: never lost, WARN within 2 s, settled <= 5 s.
"""
from __future__ import annotations

import argparse
from multiprocessing import Pool

from dsmfnnc_ros.control import build_controller
from dsmfnnc_ros.control.model import own_model_values
from dsmfnnc_ros.experiments.simulate import SimConfig, simulate
from dsmfnnc_ros.models import make_plant
from dsmfnnc_ros.models.sensor import RIG_ACTUATION_DELAY_S, RIG_MEASUREMENT_LATENCY_S, RigSensor
from dsmfnnc_ros.params import parse_gains

RIGS = ({'I': 0.08, 'B': 2.0}, {'I': 0.15, 'B': 5.0}, {'I': 0.25, 'B': 10.0}, {'I': 0.1, 'B': 3.0, 'm': 0.5},
        {'I': 0.2, 'B': 8.0, 'm': 0.42})
MODEL_OFF = ((1.0, 1.0), (0.85, 0.7), (0.85, 1.3), (1.15, 0.7), (1.15, 1.3), (0.6, 1.0), (1.6, 1.0))


def run(args):
    rig, (fi, fb), t_final, extra = args
    plant = make_plant('seesaw_lagrange', **rig)
    model_params = {**rig, 'I': plant.params.I * fi, 'B': plant.params.B * fb}
    model = make_plant('seesaw_lagrange', **model_params)
    values = {**{f'model_params.{k}': v for k, v in model_params.items()}, **own_model_values(model),
              'estimator_actuation_delay_s': RIG_ACTUATION_DELAY_S, **extra}
    ctrl = build_controller(values)
    sensor = RigSensor.for_plant(plant, latency_s=RIG_MEASUREMENT_LATENCY_S)
    cfg = SimConfig(t_final_s=t_final, sensor=sensor, actuation_delay_s=RIG_ACTUATION_DELAY_S)
    r = simulate(plant, ctrl, plant.x0_paper(), cfg)
    return r.metrics, r.estimator.health, ctrl.switches


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--t-final', type=float, default=10.0)
    ap.add_argument('--gain', action='append', default=[], metavar='NAME=VALUE',
                    help='a controller parameter on top (e.g. equivalent_control=none)')
    a = ap.parse_args()
    extra = parse_gains(a.gain)
    jobs = [(rig, off, a.t_final, extra) for rig in RIGS for off in MODEL_OFF]
    with Pool(2) as pool:
        results = pool.map(run, jobs)
    print(f'{"plant I, B, m":>16} {"model I, B x":>13} | {"ts [s]":>6} {"ratio":>5} | {"std [N]":>7} {"max [N]":>7} | '
          f'{"fallback [s]":>12} {"switches":>8}')
    right = {}
    for (rig, (fi, fb), _, _), (m, health, switches) in zip(jobs, results):
        key = tuple(sorted(rig.items()))
        ts = m['settling_time_s'] if m['stable'] else None
        if (fi, fb) == (1.0, 1.0):
            right[key] = ts
        ratio = ts / right[key] if ts and right.get(key) else float('nan')

        def f(v, fmt):
            return format(v, fmt) if v is not None else '-'
        print(f'{rig["I"]:>5g}, {rig["B"]:>4g}, {rig.get("m", 0.46):>4g} {fi:>6g}, {fb:<5g} | '
              f'{f(ts, "6.2f"):>6} {ratio:>5.2f} | {f(m["force_std_at_rest_n"], "7.3f"):>7} '
              f'{f(m["max_abs_force_at_rest_n"], "7.2f"):>7} | {f(health.first_fallback_s, "12.2f"):>12} '
              f'{switches:>8}', flush=True)


if __name__ == '__main__':
    main()
