"""
Baseline laws behind the same interface: DSMC, DFSMC, boundary-layer SMC, LQR.

- DSMC (Lo & Kuo's decoupled SMC, eqs. 2-13): u = u_eq - P sgn(b) sat(s1/phi1), with the
  equivalent control from the nominal model: s1_dot = a(x) + b(x) u (z's slope included while
  |s2| < phi_z), u_eq = -(a + r s1)/b (eq. 9).  Model-based.
- DFSMC (decoupled fuzzy SMC, Lo & Kuo 1998): a one-input fuzzy rule table on the decoupled surface,
  IF s1 is PB THEN u is NB ..., seven triangular terms, singleton outputs, centre-of-gravity.
  Model-free.
- SMC: conventional boundary-layer SMC on one linear surface S = C x (the decoupled surface with z
  unsaturated), u = -(C A x + r S)/(C B) - K sgn(CB) sat(S/phi) on the nominal linearisation.
- LQR: u = -K x with K from the continuous Riccati equation on the nominal linearisation.
"""
from __future__ import annotations

import math

import numpy as np

from .base import Controller
from .dsmfnnc import SurfaceState
from .surfaces import equivalent_control, linear_surface_row, lqr_gain, pair_indices, sat
from ..params import ParamError


class _Decoupled(Controller):
    """Common part of the laws on the decoupled surfaces."""

    needs_model = False

    def __init__(self, gains):
        self.surf = SurfaceState()
        super().__init__(gains)

    def _apply_gains(self):
        self.idx = pair_indices(self.gains['main_pair'])

    def reset(self):
        self.surf.reset()

    resume = reset

    def _surfaces(self, state, dt):
        s1, _, s2, z = self.surf.step(state, self.idx, self.gains, dt, self.signals)
        return s1, s2, z

    def _finish(self, u_eq, u_hit):
        u_unsat = u_eq + u_hit
        u = self._saturate(u_unsat)
        sig = self.signals
        sig[4], sig[5], sig[8], sig[9] = u_eq, u_hit, u_unsat, u
        return u


class Dsmc(_Decoupled):
    name = 'dsmc'
    needs_model = True

    def __init__(self, gains, model):
        self.model = model
        super().__init__(gains)

    def _step(self, state, dt):
        g = self.gains
        s1, s2, _ = self._surfaces(state, dt)
        u_eq, beff = equivalent_control(state, self.idx, g, s1, s2, self.model)
        sign_b = 1.0 if abs(beff) < 1e-6 else math.copysign(1.0, beff)
        u_hit = -g['dsmc_gain_n'] * sign_b * sat(s1 / g['phi1'])
        return self._finish(u_eq, u_hit)


# Lo & Kuo style one-input rule table: input terms NB NM NS ZE PS PM PB on s1/phi, output singletons
_DFSMC_IN = np.array([-1.0, -0.6, -0.3, 0.0, 0.3, 0.6, 1.0])
_DFSMC_OUT = np.array([1.0, 0.8, 0.45, 0.0, -0.45, -0.8, -1.0])    # IF s is PB THEN u is NB, ...


def fuzzy_rule_table(v: float) -> float:
    """
    Return the output of the DFSMC rule table for the normalised surface v.

    Triangular terms, COG of singletons; saturates outside [-1, 1].
    """
    if v <= _DFSMC_IN[0]:
        return float(_DFSMC_OUT[0])
    if v >= _DFSMC_IN[-1]:
        return float(_DFSMC_OUT[-1])
    return float(np.interp(v, _DFSMC_IN, _DFSMC_OUT))


class Dfsmc(_Decoupled):
    name = 'dfsmc'

    def _step(self, state, dt):
        g = self.gains
        s1, _, _ = self._surfaces(state, dt)
        u_hit = g['b1_sign'] * g['dfsmc_gain_n'] * fuzzy_rule_table(s1 / g['dfsmc_phi'])
        return self._finish(0.0, u_hit)


class Smc(Controller):
    name = 'smc'
    needs_model = True

    def __init__(self, gains, model):
        self.A, B = model.linearize()
        self.B = B.reshape(4)
        super().__init__(gains)

    def _apply_gains(self):
        g = self.gains
        k = g['z_sign'] * g['z_max'] / g['phi_z']
        self.C = linear_surface_row(g['c1'], g['c2'], k, g['main_pair'])
        self.CA = self.C @ self.A
        self.CB = float(self.C @ self.B)

    def _check(self, g):
        k = g['z_sign'] * g['z_max'] / g['phi_z']
        C = linear_surface_row(g['c1'], g['c2'], k, g['main_pair'])
        if abs(float(C @ self.B)) < 1e-9:
            raise ParamError('c1', 'the linear surface has C B = 0 on this model: no equivalent control')

    def _step(self, state, dt):
        g = self.gains
        x = np.asarray(state, dtype=float)
        s = float(self.C @ x)
        u_eq = -(float(self.CA @ x) + g['reach_rate_per_s'] * s) / self.CB
        u_hit = -g['smc_gain_n'] * math.copysign(1.0, self.CB) * sat(s / g['smc_phi'])
        u_unsat = u_eq + u_hit
        u = self._saturate(u_unsat)
        sig = self.signals
        sig[0] = s
        sig[4], sig[5], sig[8], sig[9] = u_eq, u_hit, u_unsat, u
        return u


class Lqr(Controller):
    name = 'lqr'
    needs_model = True

    def __init__(self, gains, model):
        self.A, self.B = model.linearize()
        super().__init__(gains)

    def _apply_gains(self):
        g = self.gains
        try:
            self.K = lqr_gain(self.A, self.B, g['lqr_q'], g['lqr_r'])
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise ParamError('lqr_q', f'no stabilising LQR solution: {exc}') from None

    def _step(self, state, dt):
        u_unsat = -float(self.K @ np.asarray(state, dtype=float))
        u = self._saturate(u_unsat)
        self.signals[8], self.signals[9] = u_unsat, u
        return u
