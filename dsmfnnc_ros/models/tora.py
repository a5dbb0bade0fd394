"""
TORA, translational oscillator with a rotational actuator (the paper's eqs. 41-44), normalised.

State (x1, x2, x3, x4) as in the paper: x1 = xi + eps sin(theta), x2 = its rate (xi the normalised
cart position), x3 = theta (rotor angle, rad), x4 = its rate.  Input u: normalised rotor torque;
disturbance d: normalised force on the cart.

    x2' = -x1 + eps sin x3 + d
    x4' = [u + eps cos x3 (x1 - eps (1 + x4^2) sin x3 - d)] / (1 - eps^2 cos^2 x3)

(derived from xi'' + xi = eps (th'^2 sin th - th'' cos th) + d, th'' = -eps xi'' cos th + u; the
extracted text shows a leading minus that the derivation does not give.)
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from .base import JointMap, Plant


@dataclass(frozen=True)
class ToraParams:
    eps: float = 0.1     # coupling, 0 < eps < 1 [paper]
    force_limit: float = 10.0   # |u| limit, normalised torque [assumed]
    x0_x1: float = 1.0   # initial cart state, normalised [assumed: the paper states none]


class Tora(Plant):
    name = 'tora'
    state_names = ('x1', 'x2', 'x3', 'x4')
    state_units = ('-', '-', 'rad', 'rad/s')
    joints = (JointMap('cart', 0, 1), JointMap('wedge', 2, 3))
    disturbance_doc = 'normalised force on the cart'
    input_unit = '-'
    Params = ToraParams

    def _check_params(self):
        super()._check_params()
        if not 0.0 < self.params.eps < 1.0:
            raise ValueError(f'{self.name}: plant parameter eps must be in (0, 1), got {self.params.eps}')

    def x0_paper(self):
        return np.array([self.params.x0_x1, 0.0, 0.0, 0.0])

    def settle_bands(self):
        return {0: 0.01, 2: math.radians(2.0)}

    def free_accelerations(self, x, u, d):
        e = self.params.eps
        x1, x3, x4 = x[0], x[2], x[3]
        c = math.cos(x3)
        a2 = -x1 + e * math.sin(x3) + d
        a4 = (u + e * c * (x1 - e * (1.0 + x4 * x4) * math.sin(x3) - d)) / (1.0 - e * e * c * c)
        return a2, a4
