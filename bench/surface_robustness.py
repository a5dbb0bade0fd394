"""
Measure how fast one linear sliding surface can be over a whole parameter box (the limit dsmfnnc-tune meets).

In the linear region of sat (eq. 12) the decoupled surface is s1 = C x (surfaces.linear_surface_row); on a plant
(A, B) its sliding motion has the poles ``sliding_poles(A, B, C)`` and needs C B > 0 (b1_sign = +1) to be held.
This scans random surfaces (c1, c2, k = z_sign z_max / phi_z) on the linearisations of the box's corners and the
nominal plant and prints the trade-off: for each floor on the nominal plant's slowest sliding pole, the best
slowest pole over the corners.  Settling to the 1 cm band from x = 0.25 m takes at least ln(25) / speed.
Not a test.

    python bench/surface_robustness.py --surfaces 30000 [--box I=0.08:0.25 B=2:10 m=0.4:0.55]
"""
from __future__ import annotations

import argparse
import math

from dsmfnnc_ros.control.surfaces import linear_surface_row, sliding_poles
from dsmfnnc_ros.experiments.tune import parse_box
from dsmfnnc_ros.models import make_plant
import numpy as np


def main():
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--surfaces', type=int, default=30000)
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--box', nargs='+', default=['I=0.08:0.25', 'B=2:10', 'm=0.4:0.55'])
    ap.add_argument('--min-cb', type=float, default=0.1,
                    help='smallest C B accepted on a corner (the control authority there; shipped nominal 0.88)')
    ap.add_argument('--gains', nargs=3, type=float, action='append', default=[], metavar=('C1', 'C2', 'K'),
                    help='also report these surfaces (k = z_sign z_max / phi_z)')
    args = ap.parse_args()
    box = parse_box(args.box)
    names = sorted(box)
    corners = []
    for bits in range(2 ** len(names)):
        corners.append({n: box[n][(bits >> j) & 1] for j, n in enumerate(names)})
    lin = [make_plant('seesaw_lagrange', **c).linearize() for c in corners]
    A_n, B_n = make_plant('seesaw_lagrange').linearize()

    def measure(c1, c2, k):
        C = linear_surface_row(c1, c2, k, 1)
        cb = min(float(C @ B.reshape(4)) for _A, B in lin)
        if cb <= args.min_cb:
            return None
        box_speed = min(-sliding_poles(A, B, C).real.max() for A, B in lin)
        return -sliding_poles(A_n, B_n, C).real.max(), box_speed, cb

    rng = np.random.default_rng(args.seed)
    rows = []
    for _ in range(args.surfaces):
        c1, c2, k = 10 ** rng.uniform(-0.5, 1.5), 10 ** rng.uniform(-0.5, 1.5), -10 ** rng.uniform(-2.0, 0.5)
        m = measure(c1, c2, k)
        if m is not None:
            rows.append((*m, c1, c2, k))
    rows = np.array(rows)
    print(f'{len(rows)} of {args.surfaces} surfaces keep C B > {args.min_cb:g} on every corner of '
          + ', '.join(f'{n} [{lo:g}, {hi:g}]' for n, (lo, hi) in sorted(box.items())))
    print(f'{"nominal slowest >=":>20} {"box slowest":>12} {"ln(25)/box":>11} {"min C B":>8}   c1, c2, k')
    for floor in (3.5, 3.0, 2.5, 2.0, 1.5, 1.0):
        sel = rows[rows[:, 0] >= floor]
        if not len(sel):
            continue
        r = sel[int(np.argmax(sel[:, 1]))]
        print(f'{floor:>20.1f} {r[1]:>12.3f} {math.log(25) / r[1]:>10.2f}s {r[2]:>8.3f}   '
              f'{r[3]:.3f}, {r[4]:.3f}, {r[5]:.3f}   (nominal {r[0]:.2f})')
    from scipy.optimize import differential_evolution
    print('optimised (scipy differential_evolution over log c1, log c2, log -k):')
    for floor in (3.0, 2.5, 2.0, 1.5, 0.5):

        def cost(v, floor=floor):
            m = measure(10 ** v[0], 10 ** v[1], -10 ** v[2])
            if m is None:
                return 10.0
            return -m[1] + 10.0 * max(0.0, floor - m[0])
        res = differential_evolution(cost, [(-0.5, 1.5), (-0.5, 1.5), (-2.0, 0.5)], seed=args.seed, tol=1e-8,
                                     maxiter=300, polish=True)
        c1, c2, k = 10 ** res.x[0], 10 ** res.x[1], -10 ** res.x[2]
        m = measure(c1, c2, k)
        if m is not None and m[0] >= floor - 1e-6:
            print(f'{floor:>20.1f} {m[1]:>12.3f} {math.log(25) / m[1]:>10.2f}s {m[2]:>8.3f}   '
                  f'{c1:.3f}, {c2:.3f}, {k:.3f}   (nominal {m[0]:.2f})')
    for c1, c2, k in args.gains:
        m = measure(c1, c2, k)
        print(f'surface {c1:g}, {c2:g}, {k:g}: ' + ('C B <= 0 on a corner' if m is None else
                                                    f'nominal slowest {m[0]:.3f}, box slowest {m[1]:.3f}, '
                                                    f'min C B {m[2]:.3f}'))


if __name__ == '__main__':
    main()
