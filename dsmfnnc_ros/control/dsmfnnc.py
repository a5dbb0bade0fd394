"""
DSMFNNC: decoupled sliding mode with a fuzzy-neural network (Hung & Chung 2007, eqs. 19-30).

    u     = u_FNN + u_h                                   (eq. 21)
    u_FNN = Theta^T W(s1, s1_dot)                         (eq. 18)
    u_h   = -K_hat sgn(b1) sat(s1 / phi1)                 (eq. 29, boundary layer instead of sgn)
    Theta_dot = -eta1 sgn(b1) s1 W - leak (Theta - Theta(0))   (eq. 28; the paper prints +, which
                                       belongs to the e = x_d - x convention it copied; leakage below)
    K_hat_dot = eta2 |s1| - leak (K_hat - K_hat(0))       (eq. 30 with a small leakage, see below)

Safeguards the paper does not name: leakage of Theta and K_hat toward their initial values
(sigma-modification; without it measurement noise outside the dead-zone makes them drift over a long
run), dead-zone (no adaptation for |s1| <= dead_zone * phi1),
projection (||Theta|| <= theta_max_n, 0 <= K_hat <= k_hat_max_n), conditional anti-windup (no
adaptation step that would push a saturated force further into saturation), learning rates per
second, no adaptation at all while ``adaptation_hold`` is set (drive disabled), and Theta frozen for
``fnn_hold_after_stop_s`` after the wedge touched its tilt stop while s1 is beyond the network's range (the stop's
impulse is not the plant's dynamics; learned, it sustained a +-10 N stop-to-stop cycle).  s1_dot is a
first-order filtered difference of s1.  Model-free: the plant enters only
through the signs b1_sign and z_sign, and the stop hold through the angle of the model's tilt stop (a plant without
one, e.g. the paper's cart-pole, has no stop hold).

With ``equivalent_control: model`` (a rig's own identified model) the law is u = u_eq + u_FNN + u_h, u_eq the
equivalent control on the model (eq. 9, ``surfaces.equivalent_control``): the FNN and K_hat then cover only what the
model misses, and eq. 28's Lyapunov argument holds with a(x) replaced by the model's error.  u_eq is dropped while
``model_trusted`` is False (the loop clears it while the model filter's health check is on its fallback): the law
then runs model-free on ``fallback_gains`` (with ``surface_design: model`` the surfaces of
``fallback_sliding_poles_per_s``), and each switch restarts the law taking over (Theta(0), K_hat(0), s1_dot).
"""
from __future__ import annotations

import math
import os
from typing import Any, Mapping

import numpy as np

from .base import Controller
from .fnn import FuzzyNeuralNetwork
from .model import design_fallback_surface, make_model
from .surfaces import decoupled_surfaces, equivalent_control, pair_indices, sat
from ..params import ParamError

_FNN_KEYS = ('fnn_terms_s1', 'fnn_terms_s1_dot', 'fnn_s1_range', 'fnn_s1_dot_range', 'fnn_width_scale')
#: the model's contact the stop hold watches (seesaw_lagrange: the wedge angle against +-``model_params.tilt_limit``)
STOP_CONTACT = 'tilt_stop'
#: the wedge is at its stop when |theta| is within this of the stop (5 encoder counts), rad
STOP_MARGIN_RAD = 0.002


class SurfaceState:
    """Shared by the decoupled laws: surfaces and the filtered s1 derivative."""

    def __init__(self):
        self.s1_prev = None
        self.s1_dot = 0.0

    def reset(self):
        self.s1_prev = None
        self.s1_dot = 0.0

    def update(self, s1: float, dt: float, tau: float) -> float:
        if self.s1_prev is not None:
            raw = (s1 - self.s1_prev) / dt
            self.s1_dot += (raw - self.s1_dot) * (dt / (tau + dt))
        self.s1_prev = s1
        return self.s1_dot

    def step(self, state, idx, g, dt: float, signals) -> tuple[float, float, float, float]:
        """(s1, s1_dot, s2, z): eqs. 2, 3, 12 and the filtered s1 derivative, also put in signals[0:4]."""
        s1, s2, z = decoupled_surfaces(state, idx, g['c1'], g['c2'], g['phi_z'], g['z_max'], g['z_sign'])
        s1_dot = self.update(s1, dt, g['s1_dot_filter_tau_s'])
        signals[0], signals[1], signals[2], signals[3] = s1, s1_dot, s2, z
        return s1, s1_dot, s2, z


class Dsmfnnc(Controller):
    name = 'dsmfnnc'
    needs_model = False

    def __init__(self, gains: Mapping[str, Any]):
        self.fnn: FuzzyNeuralNetwork | None = None
        self._warm_theta = self._warm_k_hat = None
        self.surf = SurfaceState()
        self.k_hat = 0.0
        self.since_stop_s = math.inf                  # time since the wedge last touched a tilt stop, s
        self.on_fallback = False                      # running fallback_gains (model not trusted)
        self.switches = 0                             # switches between the law on the model and its fallback
        super().__init__(gains)
        self.reset()

    # -- parameters ------------------------------------------------------------------------------
    def _check(self, g):
        if g['k_hat_init_n'] > g['k_hat_max_n']:
            raise ParamError('k_hat_init_n', f'{g["k_hat_init_n"]} exceeds k_hat_max_n = {g["k_hat_max_n"]}')

    def _apply_gains(self):
        g = self.gains
        self.idx = pair_indices(g['main_pair'])
        self.model = make_model(g)                   # model_plant on model_params: the stop, and u_eq if asked
        stop = next((c for c in self.model.contacts if c.name == STOP_CONTACT), None)
        # (state index, angle at which the hold starts); a model without the stop: never
        self.stop_at = (stop.position_index, stop.limit - STOP_MARGIN_RAD) if stop is not None else (0, math.inf)
        structure = tuple(g[k] for k in _FNN_KEYS)
        if self.fnn is None or structure != self._structure:
            # structure changes only at construction / reconfigure: a new network starts cold
            self.fnn = FuzzyNeuralNetwork(*structure)
            self._structure = structure
            self.clear_warm_start()            # weights of another structure do not apply
        self.k_hat = min(self.k_hat, g['k_hat_max_n'])
        # the law the controller runs while its model is not trusted: model-free, on fallback_sliding_poles_per_s
        self.fallback_gains = None
        if g['equivalent_control'] == 'model' or g['surface_design'] == 'model':
            designed = design_fallback_surface(g, self.model) if g['surface_design'] == 'model' else {}
            self.fallback_gains = {**g, **designed}

    # -- adaptation state ------------------------------------------------------------------------
    def reset(self) -> None:
        """Reset filters and adaptation back to Theta(0) = 0 (or the loaded warm start), K_hat(0)."""
        self.surf.reset()
        self.since_stop_s = math.inf
        self.on_fallback = False
        self.reset_adaptation()

    def resume(self) -> None:
        self.surf.reset()

    def reset_adaptation(self) -> None:
        self.fnn.reset()
        if self._warm_theta is not None:
            self.fnn.theta[:] = self._warm_theta
        self.k_hat = self.gains['k_hat_init_n'] if self._warm_k_hat is None else self._warm_k_hat

    def save_weights(self, path: str) -> None:
        """Write Theta, K_hat and the FNN structure to ``path`` (.npz), atomically."""
        tmp = f'{path}.tmp.npz'
        np.savez(tmp, theta=self.fnn.theta, k_hat=self.k_hat,
                 structure=np.array([float(v) for v in self._structure]))
        os.replace(tmp, path)

    def load_weights(self, path: str) -> None:
        """
        Warm start from a file written by ``save_weights``.

        The weights apply now and after every ``reset_adaptation``.  Raises ValueError if the file does not fit this
        network.
        """
        try:
            with np.load(path) as data:
                theta = np.array(data['theta'], dtype=float)
                k_hat = float(data['k_hat'])
                structure = tuple(float(v) for v in data['structure'])
        except (OSError, KeyError, ValueError) as exc:
            raise ValueError(f'weights file {path!r} cannot be read: {exc}') from None
        if structure != tuple(float(v) for v in self._structure) or theta.shape != self.fnn.theta.shape:
            raise ValueError(f'weights file {path!r} was saved for FNN structure {structure}, '
                             f'this controller has {self._structure}')
        if not (np.isfinite(theta).all() and math.isfinite(k_hat)):
            raise ValueError(f'weights file {path!r} holds non-finite values')
        self._warm_theta = theta
        self._warm_k_hat = min(max(k_hat, 0.0), self.gains['k_hat_max_n'])
        self.fnn.theta[:] = theta
        self.k_hat = self._warm_k_hat

    def clear_warm_start(self) -> None:
        self._warm_theta = None
        self._warm_k_hat = None

    # -- the law ----------------------------------------------------------------------------------
    def _step(self, state, dt: float) -> float:
        if self.fallback_gains is not None and self.on_fallback == self.model_trusted:
            self.reset()                            # a switch between the laws: the one taking over starts fresh
            self.on_fallback = not self.model_trusted
            self.switches += 1
        g = self.fallback_gains if self.on_fallback else self.gains
        sig = self.signals
        s1, s1_dot, s2, _ = self.surf.step(state, self.idx, g, dt, sig)
        b1_sign = g['b1_sign']
        u_model = 0.0
        if g['equivalent_control'] == 'model' and not self.on_fallback:
            u_model = equivalent_control(state, self.idx, g, s1, s2, self.model)[0]
        u_fnn = self.fnn.output(s1, s1_dot)
        u_hit = -self.k_hat * b1_sign * sat(s1 / g['phi1'])
        u_unsat = u_model + u_fnn + u_hit
        u = self._saturate(u_unsat)
        at_stop = abs(state[self.stop_at[0]]) >= self.stop_at[1]
        self.since_stop_s = 0.0 if at_stop else self.since_stop_s + dt
        if not self.adaptation_hold:               # held: the drive does not apply u, learn nothing
            fnn_frozen = abs(s1) > g['fnn_s1_range'] and self.since_stop_s < g['fnn_hold_after_stop_s']
            self._adapt(g, s1, u, u_unsat, dt, fnn_frozen)
        sig[4], sig[5], sig[6] = u_model + u_fnn, u_hit, self.k_hat
        sig[7] = math.sqrt(float(self.fnn.theta.dot(self.fnn.theta)))
        sig[8], sig[9] = u_unsat, u
        return u

    def _adapt(self, g, s1: float, u: float, u_unsat: float, dt: float, fnn_frozen: bool = False) -> None:
        """Eqs. 28 and 30 with leakage, dead-zone, projection and conditional anti-windup; Theta kept if frozen."""
        b1_sign = g['b1_sign']
        k = self.k_hat - g['k_hat_leak_per_s'] * (self.k_hat - g['k_hat_init_n']) * dt
        if not fnn_frozen:
            self.fnn.leak(g['theta_leak_per_s'], dt, self._warm_theta)
        if abs(s1) > g['dead_zone'] * g['phi1']:
            # both updates move u in the direction -b1_sign * sign(s1)
            pushes_further = u != u_unsat and (u_unsat > 0) == (-b1_sign * s1 > 0)
            if g['adapt_when_saturated'] or not pushes_further:
                if not fnn_frozen:
                    self.fnn.adapt(s1, b1_sign, g['eta_theta_per_s'], dt, g['theta_max_n'])
                k += g['eta_k_per_s'] * abs(s1) * dt
        self.k_hat = min(max(k, 0.0), g['k_hat_max_n'])
