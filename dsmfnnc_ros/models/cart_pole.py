"""
Cart-pole (the paper's eq. 36), re-derived by Lagrange.

State (theta, theta_dot, x, x_dot) as in the paper: pole angle from upright (rad, + leaning toward
+x), its rate, cart position (m) and velocity.  Pole of half length L, uniform (inertia about the
CoM mp L^2/3).  Disturbance d (rad/s^2) adds to the pole's angular acceleration as in eq. 36.

    th'' = [g sin th - cos th (u + mp L th'^2 sin th)/(mc + mp)] / [L (4/3 - mp cos^2 th/(mc + mp))] + d
    x''  = [(4/3)(u + mp L th'^2 sin th) - mp g sin th cos th] / [(4/3)(mc + mp) - mp cos^2 th]

The centripetal term in x'' comes out +(4/3) mp L th'^2 sin th with this sign convention (the note
in docs/control_law.md section 6.2: the paper's minus is the opposite angle convention).  Energy check in tests.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from .base import JointMap, Plant


@dataclass(frozen=True)
class CartPoleParams:
    mc: float = 1.0      # cart mass, kg [paper]
    mp: float = 0.05     # pole mass, kg [paper]
    L: float = 0.5       # pole half length, m [paper]
    g: float = 9.8       # m/s^2 [paper]
    force_limit: float = 50.0   # N [assumed: the paper states none]


class CartPole(Plant):
    name = 'cart_pole'
    state_names = ('theta', 'theta_dot', 'x', 'x_dot')
    state_units = ('rad', 'rad/s', 'm', 'm/s')
    joints = (JointMap('wedge', 0, 1), JointMap('cart', 2, 3))
    disturbance_doc = 'added to the pole angular acceleration, rad/s^2 (eq. 36)'
    Params = CartPoleParams
    positive_params = ('mc', 'mp', 'L', 'g', 'force_limit')

    def x0_paper(self):
        return np.array([math.radians(60.0), 0.0, 0.0, 0.0])

    def settle_bands(self):
        return {0: math.radians(0.5), 2: 0.01}

    def free_accelerations(self, x, u, d):
        p = self.params
        th, om = x[0], x[1]
        s, c = math.sin(th), math.cos(th)
        mt = p.mc + p.mp
        th_dd = (p.g * s - c * (u + p.mp * p.L * om * om * s) / mt) / (p.L * (4.0 / 3.0 - p.mp * c * c / mt)) + d
        x_dd = ((4.0 / 3.0) * (u + p.mp * p.L * om * om * s) - p.mp * p.g * s * c) / ((4.0 / 3.0) * mt - p.mp * c * c)
        return th_dd, x_dd

    def energy(self, x) -> float:
        """Return the mechanical energy in J for u = d = 0 (pole CoM at x + L sin th, height L cos th)."""
        p = self.params
        th, om, _, v = x
        vx = v + p.L * om * math.cos(th)
        vy = -p.L * om * math.sin(th)
        return (0.5 * p.mc * v * v + 0.5 * p.mp * (vx * vx + vy * vy) + 0.5 * (p.mp * p.L ** 2 / 3.0) * om * om
                + p.mp * p.g * p.L * math.cos(th))
