"""
Why one model filter cannot serve the seesaw's whole inertia range (docs/estimators.md, issue 8).

Two measurements, printed:

1. ``--surfaces``: a random scan of linear main surfaces s1 = C x (the decoupled surface in the linear region of
   sat: C = [c1 k c2, c1 k, c1, 1] on (x, x', theta, theta')) on the linearised I x B grid: for each bound on the
   slowest sliding pole, the largest worst-case input gain C B found (the surface's grip on s1 at I = 0.08).
2. ``--inertia``: the ``model`` filter built on a model whose wedge inertia is off (I_model / I_true in 0.9 ... 1.1)
   on the grid's corner plants, on the CAN sensing path: settling time and the force at rest.

    python bench/model_robustness.py --surfaces --draws 200000
    python bench/model_robustness.py --inertia
"""
from __future__ import annotations

import argparse
import math
from multiprocessing import Pool

from dsmfnnc_ros.control import build_controller
from dsmfnnc_ros.control import loop as loop_module
from dsmfnnc_ros.control.estimators import ModelKalman
from dsmfnnc_ros.control.surfaces import sliding_poles
from dsmfnnc_ros.experiments.reproduce import GRID_B, GRID_I
from dsmfnnc_ros.experiments.simulate import SimConfig, simulate
from dsmfnnc_ros.models import make_plant
from dsmfnnc_ros.models.seesaw_lagrange import X0_PAPER
from dsmfnnc_ros.models.sensor import (CART_COUNTS_PER_M, RIG_ACTUATION_DELAY_S, RIG_MEASUREMENT_LATENCY_S,
                                       RigSensor, WEDGE_COUNTS_PER_RAD)
import numpy as np

SHIPPED_SURFACE = (3.51, 8.17, 0.881 / 4.17)       # c1, c2, z_max / phi_z


def surface_figures(C, lin) -> tuple[float, float] | None:
    """(worst C B, slowest sliding pole's real part) over the linearised grid; None if C B <= 0 anywhere."""
    cbs, slowest = [], -math.inf
    for A, B in lin:
        cb = float(C @ B.ravel())
        if cb <= 0.0:
            return None
        cbs.append(cb)
        slowest = max(slowest, float(sliding_poles(A, B, C).real.max()))
    return min(cbs), slowest


def scan_surfaces(draws: int, seed: int) -> None:
    lin = [make_plant('seesaw_lagrange', I=i, B=b).linearize() for i in GRID_I for b in GRID_B]
    c1, c2, k = SHIPPED_SURFACE
    cb, pole = surface_figures(np.array([c1 * k * c2, c1 * k, c1, 1.0]), lin)
    print(f'shipped surface: c1 {c1}, c2 {c2}, slope c1 k {c1 * k:.3f}: worst C B {cb:.3f}, slowest pole {pole:.2f}')
    rng = np.random.default_rng(seed)
    found = []
    for _ in range(draws):
        c1, slope, c2 = 10 ** rng.uniform(-0.5, 1.5), rng.uniform(0.3, 3.0), 10 ** rng.uniform(-0.5, 1.5)
        r = surface_figures(np.array([slope * c2, slope, c1, 1.0]), lin)
        if r is not None:
            found.append((r[0], r[1], c1, c2, slope))
    print('| slowest sliding pole <= | best worst-case C B | c1 | c2 | slope c1 k |\n|---|---|---|---|---|')
    for bound in (-1.0, -1.2, -1.3, -1.5, -1.7, -2.0):
        ok = [f for f in found if f[1] <= bound]
        if ok:
            b = max(ok)
            print(f'| {bound} | {b[0]:.3f} | {b[2]:.2f} | {b[3]:.2f} | {b[4]:.3f} |')


def run_mismatched(job) -> tuple:
    inertia, damping, model_inertia, accel_psd = job
    plant = make_plant('seesaw_lagrange', I=inertia, B=damping)
    model = make_plant('seesaw_lagrange', I=model_inertia, B=damping)
    A, B = model.linearize()
    quanta = (1.0 / CART_COUNTS_PER_M, 1.0 / WEDGE_COUNTS_PER_RAD)
    est = ModelKalman((0, 2), (1, 3), quanta, A, B, 10.0, accel_psd, RIG_ACTUATION_DELAY_S, plant=model)
    original = loop_module.ControlLoop.__init__

    def init(self, *a, **kw):                       # the loop builds none (shipped); hand it the mismatched filter
        original(self, *a, **kw)
        self.set_estimator(est)
    loop_module.ControlLoop.__init__ = init
    try:
        cfg = SimConfig(t_final_s=8.0, sensor=RigSensor.for_plant(plant, latency_s=RIG_MEASUREMENT_LATENCY_S),
                        actuation_delay_s=RIG_ACTUATION_DELAY_S)
        m = simulate(plant, build_controller({}, model=make_plant('seesaw_lagrange')), X0_PAPER, cfg).metrics
    finally:
        loop_module.ControlLoop.__init__ = original
    if not (m['stable'] and m['settling_time_s'] is not None):
        return job, None
    return job, (m['settling_time_s'], m['force_std_at_rest_n'], m['max_abs_force_at_rest_n'])


def inertia_tolerance(jobs_n: int) -> None:
    jobs = [(i, b, i * f, acc) for i, b in ((0.08, 2.0), (0.25, 10.0)) for f in (0.9, 1.0, 1.1, 1.2)
            for acc in ((1e-9, 1e-9), (1e-6, 1e-5))]
    print('| plant I, B | model I / plant I | q_a | settling [s] | at rest std [N] | at rest max [N] |')
    print('|---|---|---|---|---|---|')
    with Pool(jobs_n) as pool:
        for (i, b, mi, acc), r in pool.imap(run_mismatched, jobs):
            figs = 'fail | — | —' if r is None else f'{r[0]:.2f} | {r[1]:.3f} | {r[2]:.2f}'
            print(f'| {i}, {b} | {mi / i:.1f} | {acc[0]:g}, {acc[1]:g} | {figs} |', flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--surfaces', action='store_true')
    ap.add_argument('--inertia', action='store_true')
    ap.add_argument('--draws', type=int, default=200000)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--jobs', type=int, default=2)
    args = ap.parse_args()
    if args.surfaces or not args.inertia:
        scan_surfaces(args.draws, args.seed)
    if args.inertia or not args.surfaces:
        inertia_tolerance(args.jobs)


if __name__ == '__main__':
    main()
