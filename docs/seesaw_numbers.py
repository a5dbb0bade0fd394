"""
Print the numbers of docs/seesaw_analysis.md sections 1-3.

Print the numbers of docs/seesaw_analysis.md sections 1-3 (open-loop poles, u->theta zeros, the
sliding poles of the paper's gains on both models, the design helper's reference case and the shipped
surfaces).   python docs/seesaw_numbers.py
"""
from dsmfnnc_ros.control.surfaces import design_decoupled_surface, linear_surface_row, sliding_poles
from dsmfnnc_ros.models import make_plant
from dsmfnnc_ros.params import defaults
import numpy as np
import scipy.signal


def main():
    np.set_printoptions(precision=3, suppress=True)
    for name in ('seesaw_paper', 'seesaw_lagrange'):
        A, B = make_plant(name).linearize()
        print(f'{name}: open-loop poles {np.sort_complex(np.linalg.eigvals(A))}')
        num, _ = scipy.signal.ss2tf(A, B, np.array([[0.0, 0, 1, 0]]), np.zeros((1, 1)))
        zeros = np.roots(np.trim_zeros(np.where(np.abs(num[0]) < 1e-9, 0.0, num[0]), 'f'))
        print(f'  u -> theta zeros {zeros}')
        for sigma in (-1, 1):
            C = linear_surface_row(5.0, 0.5, sigma * 0.9425 / 15.0, 1)
            print(f'  paper gains, sigma {sigma:+d}: sliding poles {sliding_poles(A, B, C)}')
    A, B = make_plant('seesaw_lagrange').linearize()
    d = design_decoupled_surface(A, B, [-3.0, -4.0, -5.0], main_pair=1)
    print(f'design helper, poles -3 -4 -5: c1 {d.c1:.3f} c2 {d.c2:.3f} k {d.k:.4f} b1_sign {d.b1_sign}')
    g = defaults()
    k = g['z_sign'] * g['z_max'] / g['phi_z']
    C = linear_surface_row(g['c1'], g['c2'], k, g['main_pair'])
    print(f'shipped: c1 {g["c1"]} c2 {g["c2"]} k {k:.4f}: sliding poles {sliding_poles(A, B, C)}, '
          f'CB {float(C @ B.ravel()):.3f}')


if __name__ == '__main__':
    main()
