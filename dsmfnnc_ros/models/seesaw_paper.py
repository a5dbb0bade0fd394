"""
Seesaw as printed in the paper (eq. 48).

Same state order and sign convention as ``seesaw_lagrange``: (x, x_dot, theta, theta_dot).

    m x'' = u + d + m g sin th - B x'
    I th'' = M g r2 sin th + m g (r1 sin th + x cos th) + r1 (u + d) - mu th'

Kept for reproducing the paper; it treats the drive force as external (b1 = +r1/I) and ignores
the cart's inertia in the wedge equation, which the Lagrangian model does not.
"""
from __future__ import annotations

import math

import numpy as np

from .seesaw_lagrange import SeesawLagrange


class SeesawPaper(SeesawLagrange):
    name = 'seesaw_paper'

    def free_accelerations(self, x, u, d):
        p = self.params
        pos, vel, th, om = x[0], x[1], x[2], x[3]
        s, c = math.sin(th), math.cos(th)
        x_dd = (u + d + p.m * p.g * s - p.B * vel) / p.m
        th_dd = (p.M * p.g * p.r2 * s + p.m * p.g * (p.r1 * s + pos * c) + p.r1 * (u + d) - p.mu * om) / p.I
        return x_dd, th_dd

    def _constrained_accelerations(self, x, u, d, blocked):
        a2, a4 = self.free_accelerations(x, u, d)   # the printed model has no inertial coupling
        return (0.0 if blocked[0] else a2), (0.0 if blocked[1] else a4)

    energy = None

    def _impact(self, x, contact) -> None:      # the printed model has no inertial coupling
        x[contact.velocity_index] = 0.0

    def linearize(self):
        p = self.params
        A = np.array([[0, 1, 0, 0],
                      [0, -p.B / p.m, p.g, 0],
                      [0, 0, 0, 1],
                      [p.m * p.g / p.I, 0, (p.M * p.g * p.r2 + p.m * p.g * p.r1) / p.I, -p.mu / p.I]], dtype=float)
        B = np.array([[0.0], [1.0 / p.m], [0.0], [p.r1 / p.I]])
        return A, B
