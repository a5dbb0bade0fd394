"""
Ball and beam (the paper's eq. 40).

State (phi, phi_dot, r, r_dot): beam angle (rad), its rate, ball position along the beam (m) and
velocity.  The input u is the beam's angular acceleration (rad/s^2), as in the paper; d (rad/s^2)
adds to it.  B = M/(Jb/R^2 + M) = 0.7143 for a solid ball.

    phi'' = u + d
    r''   = B (r phi'^2 - g sin phi)
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from .base import JointMap, Plant


@dataclass(frozen=True)
class BallBeamParams:
    B: float = 0.7143    # [paper]
    g: float = 9.8       # m/s^2 [paper]
    force_limit: float = 100.0   # |u| limit, rad/s^2 [assumed: the paper states none]
    x0_r: float = 1.0    # initial ball position, m (the paper prints "10" without unit) [assumed]


class BallBeam(Plant):
    name = 'ball_beam'
    state_names = ('phi', 'phi_dot', 'r', 'r_dot')
    state_units = ('rad', 'rad/s', 'm', 'm/s')
    joints = (JointMap('wedge', 0, 1), JointMap('cart', 2, 3))
    disturbance_doc = 'added to the beam angular acceleration, rad/s^2'
    input_unit = 'rad/s^2'
    Params = BallBeamParams
    positive_params = ('B', 'g', 'force_limit')

    def x0_paper(self):
        return np.array([math.radians(60.0), 0.0, self.params.x0_r, 0.0])

    def settle_bands(self):
        return {0: math.radians(0.5), 2: 0.01}

    def free_accelerations(self, x, u, d):
        p = self.params
        return u + d, p.B * (x[2] * x[1] * x[1] - p.g * math.sin(x[0]))
