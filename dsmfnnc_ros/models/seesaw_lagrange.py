"""
Seesaw (inverted wedge with a motorised cart), derived by Lagrange from first principles.

State (x, x_dot, theta, theta_dot): cart position along the track (m, + toward the right end),
wedge angle (rad, + when the right end goes down).  The drive force u acts between cart and track
(an internal force), so the wedge feels -r1*u.  Disturbance d (N) adds to the drive force (a
matched force error: cogging, friction the model misses, a push through the drive).

    m(x'' + r1 th'') - m x th'^2 - m g sin th = u + d - B x'
    (I + m r1^2 + m x^2) th'' + m r1 x'' + 2 m x x' th' = M g r2 sin th + m g (r1 sin th + x cos th) - mu th'

Eliminating x'' gives th'' = [M g r2 sin th + m g x cos th - mu th' - 2 m x x' th' - m r1 x th'^2
- r1 (u + d - B x')] / (I + m x^2), so b1 = -r1/(I + m x^2) < 0 for the wedge (the paper's eq. 48
has +r1/I).  See docs/seesaw_analysis.md.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from .base import Contact, JointMap, Plant

#: the paper's experiment (Fig. 17): x = 0.25 m, theta = -10 deg, at rest
X0_PAPER = (0.25, 0.0, math.radians(-10.0), 0.0)


@dataclass(frozen=True)
class SeesawParams:
    m: float = 0.46          # cart mass, kg [paper]
    M: float = 1.41          # wedge mass, kg [paper]
    r1: float = 0.121        # track height above the pivot, m [paper]
    r2: float = 0.095        # wedge CoM height above the pivot, m [paper]
    I: float = 0.15          # wedge inertia about the pivot, kg m^2 [assumed, 0.08-0.25]
    B: float = 5.0           # cart viscous friction, N s/m [assumed, 2-10]
    mu: float = 0.02         # pivot viscous friction, N m s [assumed]
    g: float = 9.81          # m/s^2
    force_limit: float = 10.0    # |u| <= force_limit, N
    track_limit: float = 0.40    # usable track +-, m
    tilt_limit: float = math.radians(12.0)   # tilt stops +-, rad


class SeesawLagrange(Plant):
    name = 'seesaw_lagrange'
    state_names = ('x', 'x_dot', 'theta', 'theta_dot')
    state_units = ('m', 'm/s', 'rad', 'rad/s')
    joints = (JointMap('cart', 0, 1), JointMap('wedge', 2, 3))
    disturbance_doc = 'force error added to the drive force, N'
    Params = SeesawParams
    positive_params = ('m', 'M', 'r1', 'I', 'g', 'force_limit', 'track_limit', 'tilt_limit')
    nonnegative_params = ('B', 'mu', 'r2')
    #: contacts that are part of normal operation (reported, not counted as limit violations)
    benign_contacts = ('tilt_stop',)

    def _contacts(self):
        p = self.params
        return (Contact('track_end', 0, 1, p.track_limit), Contact('tilt_stop', 2, 3, p.tilt_limit))

    def x0_paper(self) -> np.ndarray:
        return np.array(X0_PAPER)

    def settle_bands(self) -> dict[int, float]:
        return {0: 0.01, 2: math.radians(0.5)}

    def free_accelerations(self, x, u, d):
        p = self.params
        pos, vel, th, om = x[0], x[1], x[2], x[3]
        s, c = math.sin(th), math.cos(th)
        q = u + d - p.B * vel                           # generalised force on the cart coordinate
        th_dd = (p.M * p.g * p.r2 * s + p.m * p.g * pos * c - p.mu * om
                 - 2.0 * p.m * pos * vel * om - p.m * p.r1 * pos * om * om - p.r1 * q) / (p.I + p.m * pos * pos)
        x_dd = (q + p.m * pos * om * om + p.m * p.g * s) / p.m - p.r1 * th_dd
        return x_dd, th_dd

    def _constrained_accelerations(self, x, u, d, blocked):
        p = self.params
        pos, vel, th, om = x[0], x[1], x[2], x[3]
        s, c = math.sin(th), math.cos(th)
        q = u + d - p.B * vel
        if blocked[0] and blocked[1]:
            return 0.0, 0.0
        if blocked[1]:          # wedge resting on its stop: th'' = 0 (th' = 0), cart slides on a fixed incline
            return (q + p.m * pos * om * om + p.m * p.g * s) / p.m, 0.0
        # cart against a track end: x'' = 0, the wedge turns with the cart as a point mass fixed on it
        th_dd = (p.M * p.g * p.r2 * s + p.m * p.g * (p.r1 * s + pos * c) - p.mu * om
                 - 2.0 * p.m * pos * vel * om) / (p.I + p.m * p.r1 ** 2 + p.m * pos * pos)
        return 0.0, th_dd

    def _impact(self, x, contact) -> None:
        """
        Plastic impact that conserves the generalised momentum the stop does not act on.

        Tilt stop (impulse on theta only): p_x = m (x' + r1 th') is conserved, so x'+ = x'- + r1 th'-.
        Track end (impulse on x only): p_th = m r1 x' + (I + m r1^2 + m x^2) th' is conserved, so
        th'+ = th'- + m r1 x'- / (I + m r1^2 + m x^2).
        """
        p = self.params
        if contact.position_index == 2:
            x[1] += p.r1 * x[3]
            x[3] = 0.0
        else:
            x[3] += p.m * p.r1 * x[1] / (p.I + p.m * p.r1 ** 2 + p.m * x[0] ** 2)
            x[1] = 0.0

    def energy(self, x) -> float:
        """Return the total mechanical energy in J; conserved when u = d = B = mu = 0 and no stop is touched."""
        p = self.params
        pos, vel, th, om = x
        kinetic = 0.5 * p.m * ((vel + p.r1 * om) ** 2 + (pos * om) ** 2) + 0.5 * p.I * om * om
        potential = p.m * p.g * (p.r1 * math.cos(th) - pos * math.sin(th)) + p.M * p.g * p.r2 * math.cos(th)
        return kinetic + potential

    def linearize(self):
        p = self.params
        # th'' = (m g x + r1 B x' + (M g r2) th - mu th' - r1 u) / I ;  x'' = (u - B x' + m g th)/m - r1 th''
        row_th = np.array([p.m * p.g, p.r1 * p.B, p.M * p.g * p.r2, -p.mu]) / p.I
        b_th = -p.r1 / p.I
        row_x = np.array([0.0, -p.B / p.m, p.g, 0.0]) - p.r1 * row_th
        b_x = 1.0 / p.m - p.r1 * b_th
        A = np.array([[0, 1, 0, 0], row_x, [0, 0, 0, 1], row_th], dtype=float)
        B = np.array([[0.0], [b_x], [0.0], [b_th]])
        return A, B
