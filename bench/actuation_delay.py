"""
What the CAN path's delays do to the loop (not a test): offline, the shipped controller, ``--sensor can``.

    python bench/actuation_delay.py [--delays-ms 0.5,1,2,3] [--latencies-ms 0.3,0.7] [--t-final 10]

The CAN path's model (``dsmfnnc_ros.models.sensor``): an encoder frame reaches the controller
``RIG_MEASUREMENT_LATENCY_S`` after its sample, a command reaches the drive ``RIG_ACTUATION_DELAY_S`` after its
tick.  The state-triggered loop (issue 18) steps when the state arrives, so what a command waits after its state
is the command path alone: ``bench/reaction.py --listener`` splits the measured reaction into those two parts.
For each (latency, delay) pair, this prints the settling time, the force's standard deviation and peak at rest
(after max(settling, 3 s)) and TV(u), with the shipped estimator and with the ``model`` estimator whose
``estimator_actuation_delay_s`` is the same delay (its design assumption), on the nominal plant from the paper's
initial state.  ROS-free.
"""
from __future__ import annotations

import argparse
import sys

from dsmfnnc_ros.experiments.cli import build_parser, configure
from dsmfnnc_ros.experiments.simulate import simulate
from dsmfnnc_ros.models.sensor import RigSensor


def run(latency_s: float, delay_s: float, t_final: float, gains: list[str]) -> dict:
    args = build_parser().parse_args(['--sensor', 'can', '--t-final', str(t_final),
                                      *[a for g in gains for a in ('--gain', g)]])
    plant, controller, x0, cfg = configure(args)
    cfg.sensor = RigSensor.for_plant(plant, latency_s=latency_s)
    cfg.actuation_delay_s = delay_s
    return simulate(plant, controller, x0, cfg).metrics


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--delays-ms', default='0.5,1,2,3', help='command -> drive, ms')
    ap.add_argument('--latencies-ms', default='0.3,0.7', help='encoder sample -> controller, ms')
    ap.add_argument('--t-final', type=float, default=10.0)
    a = ap.parse_args(argv)
    delays = [float(v) * 1e-3 for v in a.delays_ms.split(',')]
    latencies = [float(v) * 1e-3 for v in a.latencies_ms.split(',')]
    print('latency ms  delay ms  estimator                settling s  F std at rest N  |F| max at rest N  TV(u)')
    for lat in latencies:
        for d in delays:
            for label, gains in (('shipped', []),
                                 ('model (delay matched)', ['state_estimator=model',
                                                            f'estimator_actuation_delay_s={d}'])):
                m = run(lat, d, a.t_final, gains)
                settle = m['settling_time_s']
                print(f'{lat * 1e3:10.2f}  {d * 1e3:8.2f}  {label:23s}  '
                      f'{settle if settle is None else round(settle, 3)!s:>10}  {m["force_std_at_rest_n"]:15.4f}  '
                      f'{m["max_abs_force_at_rest_n"]:17.3f}  {m["tv_force"]:6.1f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
