"""
Four-layer fuzzy-neural network of the paper (eqs. 14-18) and its adaptive law (eq. 28).

Inputs (s1, s1_dot) (eq. 14); Gaussian memberships mu_ij = exp(-(x_i - c_ij)^2 / sigma_ij^2) with
fixed centres evenly spaced on [-range_i, range_i] and widths = width_scale * spacing (eq. 15);
product rules W_k = mu_1a * mu_2b, not normalised, 0 <= W_k <= 1 (eq. 16); output
u_FNN = Theta^T W (eqs. 17-18).  Preallocated buffers: ``output`` and ``adapt`` allocate nothing.
"""
from __future__ import annotations

import math

import numpy as np


class FuzzyNeuralNetwork:
    def __init__(self, terms_s1: int, terms_s1_dot: int, range_s1: float, range_s1_dot: float,
                 width_scale: float = 1.0):
        for name, n in (('fnn_terms_s1', terms_s1), ('fnn_terms_s1_dot', terms_s1_dot)):
            if int(n) != n or n < 2:
                raise ValueError(f'{name} must be an integer >= 2, got {n!r}')
        for name, v in (('fnn_s1_range', range_s1), ('fnn_s1_dot_range', range_s1_dot),
                        ('fnn_width_scale', width_scale)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f'{name} must be finite and > 0, got {v!r}')
        self.shape = (int(terms_s1), int(terms_s1_dot))
        self.ranges = (float(range_s1), float(range_s1_dot))
        self.width_scale = float(width_scale)
        self.centres = [np.linspace(-r, r, n) for n, r in zip(self.shape, self.ranges)]
        self.widths = [np.full(n, width_scale * 2.0 * r / (n - 1)) for n, r in zip(self.shape, self.ranges)]
        n1 = self.shape[0]
        # both inputs' memberships in one buffer: [mu_1j ..., mu_2j ...]
        self._c = np.concatenate(self.centres)
        self._neg_inv_w2 = -1.0 / np.concatenate(self.widths) ** 2
        self._mu = np.zeros(self._c.size)
        self._mu1, self._mu2 = self._mu[:n1], self._mu[n1:]
        self._x = np.zeros(self._c.size)
        self._x1, self._x2 = self._x[:n1], self._x[n1:]
        self.theta = np.zeros(self.shape[0] * self.shape[1])     # Theta, output weights (N)
        self.W = np.zeros_like(self.theta)                         # rule firing strengths
        self._W2 = self.W.reshape(self.shape)
        self._dtheta = np.zeros_like(self.theta)
        self._prod = np.zeros_like(self.theta)

    @property
    def n_rules(self) -> int:
        return self.theta.size

    def output(self, s1: float, s1_dot: float) -> float:
        """Evaluate the rule layer for (s1, s1_dot) into ``W`` and return u_FNN = Theta^T W (eq. 18)."""
        self._x1.fill(s1)
        self._x2.fill(s1_dot)
        mu = self._mu
        np.subtract(self._x, self._c, out=mu)
        np.multiply(mu, mu, out=mu)
        np.multiply(mu, self._neg_inv_w2, out=mu)
        np.exp(mu, out=mu)                                         # eq. 15
        np.multiply.outer(self._mu1, self._mu2, out=self._W2)     # eq. 16
        # an elementwise product and numpy's (pairwise) sum rather than BLAS's dot: the batch simulator sums each
        # row the same way and reproduces this bit for bit
        return float(np.multiply(self.theta, self.W, out=self._prod).sum())

    def leak(self, rate_per_s: float, dt: float, theta0: np.ndarray | None) -> None:
        """Theta_dot = -rate (Theta - Theta0) over dt (sigma-modification; Theta0 = 0 if None)."""
        if rate_per_s > 0.0:
            if theta0 is None:
                self.theta *= 1.0 - rate_per_s * dt
            else:
                np.subtract(self.theta, theta0, out=self._dtheta)
                self._dtheta *= -rate_per_s * dt
                self.theta += self._dtheta

    def adapt(self, s1: float, b1_sign: float, eta_per_s: float, dt: float, theta_max: float) -> None:
        """
        Adapt Theta over one step.

        Theta_dot = -eta * sgn(b1) * s1 * W (eq. 28, sign corrected, see docs/control_law.md section 4.3),
        integrated over dt with W from the last ``output``, then projected onto ||Theta|| <= theta_max.
        """
        np.multiply(self.W, -eta_per_s * b1_sign * s1 * dt, out=self._dtheta)
        self.theta += self._dtheta
        norm = math.sqrt(float(np.multiply(self.theta, self.theta, out=self._prod).sum()))
        if not norm <= theta_max:              # also catches a non-finite norm
            if math.isfinite(norm):
                self.theta *= theta_max / norm
            else:
                self.theta[:] = 0.0

    def reset(self) -> None:
        self.theta[:] = 0.0
