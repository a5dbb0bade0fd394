"""
Run the law at rest for minutes on the rig's sensing path: does it stay as quiet as it settled.

    python bench/rest_drift.py [--t-final 420] [--window 30] [--config FILE ...] [--param I=0.1 ...]
                               [--gain dead_zone=0.035 ...]

The shipped controller.yaml (or the ``--config`` files, loaded in order as ``--params-file`` does; ``--gain``
overrides), the Lagrangian seesaw (``--param`` overrides the truth) from
the paper's initial state, integer encoder counts (RigSensor): printed per window, the force std and peak, and at
the end K-hat and the FNN weights' norm.  Offline, no ROS.
"""
import argparse

from dsmfnnc_ros.control import build_controller
from dsmfnnc_ros.experiments.simulate import SimConfig, simulate
from dsmfnnc_ros.models import make_plant
from dsmfnnc_ros.models.sensor import RigSensor
from dsmfnnc_ros.params import parse_gains
from dsmfnnc_ros.params.files import controller_values_from_files
import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--t-final', type=float, default=420.0)
    ap.add_argument('--window', type=float, default=30.0)
    ap.add_argument('--config', action='append', default=[],
                    help='controller parameter file, loaded in order (default config/controller.yaml)')
    ap.add_argument('--param', action='append', default=[], help='plant parameter NAME=VALUE (the truth)')
    ap.add_argument('--gain', action='append', default=[], help='controller parameter NAME=VALUE')
    a = ap.parse_args()
    law = controller_values_from_files(a.config or ['config/controller.yaml'])
    law.update(parse_gains(a.gain))
    plant = make_plant('seesaw_lagrange', **{k: float(v) for k, v in (p.split('=', 1) for p in a.param)})
    ctl = build_controller(law)
    r = simulate(plant, ctl, plant.x0_paper(), SimConfig(t_final_s=a.t_final, sensor=RigSensor.for_plant(plant)))
    t, u = np.asarray(r.t), np.asarray(r.u)
    for t0 in np.arange(0.0, a.t_final, a.window):
        m = (t >= t0) & (t < t0 + a.window)
        print(f'{t0:6.0f}-{t0 + a.window:4.0f} s: force std {np.std(u[m]):.3f} N, peak {np.abs(u[m]).max():.2f} N')
    print(f'at the end: K-hat {ctl.k_hat:.3f} N, |Theta| {float(np.linalg.norm(ctl.fnn.theta)):.2f} N')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
