"""
The ``model`` state estimator on arrays (``ModelKalman`` and its ``ModelHealth``, vectorised over the batch's cases).

Every case has the same model (``model_params``), noise densities and sample times, so the filter's matrices, gains
and force segments are shared and only the states differ: each operation is the scalar filter's, elementwise over
the cases and in the scalar code's order of summation, so every number is the scalar one bit for bit
(``test/test_batch.py`` compares them).  States are (n, N) rows.
"""
from __future__ import annotations

import math

import numpy as np

from ..control.estimators import ModelKalman


class BatchModelFilter:
    """``ModelKalman`` (``scalar``, built by ``build_estimator``; its matrices and caches are used) for N cases."""

    def __init__(self, scalar: ModelKalman, n_cases: int):
        self.f = scalar
        self.N = n_cases
        self.n = scalar.n
        self.x = np.zeros((self.n, n_cases))
        self.t = None
        self._cmd_t: list[float] = []                 # apply times, in order (the ring of the scalar filter)
        self._cmd_u: list[np.ndarray] = []
        self.measured = np.zeros((4, n_cases))
        self._stops = list(scalar._stops)
        self.impacts = 0                              # estimates put through a stop's impact, all cases
        h = scalar.health
        self.health = h
        if h is not None:
            self.ms = np.zeros((2, n_cases))
            self.ms_recover = np.zeros((2, n_cases))
            self.fallback = np.zeros(n_cases, dtype=bool)
            self.fallbacks = np.zeros(n_cases, dtype=int)
            self._good_since = np.full(n_cases, np.nan)
            self._inside_at = None                 # None until the first update, then (N,)
            self._wait_s = np.full(n_cases, h.recover_s)

    def command(self, u: np.ndarray, t_s: float) -> None:
        self._cmd_t.append(t_s + self.f.delay_s)
        self._cmd_u.append(np.array(u, dtype=float))
        if len(self._cmd_t) > 16:                     # the scalar ring keeps the last 16
            del self._cmd_t[0], self._cmd_u[0]

    def _force_at(self, t: float):
        """Return (the forces applied at t (N,), the time the next command takes effect after t or inf)."""
        u, t_u, t_next = None, -math.inf, math.inf
        for tk, uk in zip(self._cmd_t, self._cmd_u):
            if tk <= t:
                if tk >= t_u:
                    t_u, u = tk, uk
            elif tk < t_next:
                t_next = tk
        return (u if u is not None else np.zeros(self.N)), t_next

    def _propagate(self, x: np.ndarray, t0: float, t1: float) -> np.ndarray:
        out = x.copy()
        n = self.n
        t = t0
        while t < t1:
            u, t_next = self._force_at(t)
            seg_end = t_next if t_next < t1 else t1
            F, G = self.f._discrete(seg_end - t)
            tmp = np.empty_like(out)
            for i in range(n):
                row = F[i]
                acc = G[i] * u
                for k in range(n):
                    acc = acc + row[k] * out[k]
                tmp[i] = acc
            out = tmp
            t = seg_end
        return out

    def update(self, y: np.ndarray, t_s: float) -> None:
        """Take the measured states (4, N) sampled at ``t_s`` (ModelKalman.update)."""
        f = self.f
        if self.t is None or abs(t_s - self.t) > f.reset_gap_s:
            dt = 0.0
        else:
            dt = t_s - self.t
            if not dt > 0.0:
                return                                # a repeated stamp: nothing new
        if dt == 0.0:
            self.x = np.zeros((self.n, self.N))
            for i in f.pos_idx + f.vel_idx:           # the velocities from the source's, as ModelKalman
                self.x[i] = y[i]
        else:
            x = self._propagate(self.x, self.t, t_s)
            K = f.gain(dt)
            inn = [y[i] - x[i] for i in f.pos_idx]
            for i in range(self.n):
                row = K[i]
                c = np.zeros(self.N)
                for j in range(len(inn)):
                    c = c + row[j] * inn[j]
                x[i] = x[i] + c
            self._contacts(x)
            self.x = x
            if self.health is not None:
                self._health_add(t_s, dt, [inn[j] / q for j, q in enumerate(f.quanta)], [y[i] for i in f.pos_idx])
        self.measured = np.array(y[:4], dtype=float)
        self.t = t_s

    def _contacts(self, x: np.ndarray) -> None:
        """ModelKalman._contacts: the model's plastic impact where an estimate reaches a stop moving into it."""
        for c, margin in self._stops:
            pos = x[c.position_index]
            side = np.where(pos > 0.0, 1.0, -1.0)
            hit = (np.abs(pos) >= c.limit - margin) & (side * x[c.velocity_index] > 0.0)
            for i in np.nonzero(hit)[0]:              # rare: the model's own impact on that case's estimate
                xa = x[:4, i].copy()
                self.f.plant._impact(xa, c)
                x[:4, i] = xa
                self.impacts += 1

    def _health_add(self, t_s: float, dt: float, counts, positions) -> None:
        """ModelHealth.add per case."""
        h = self.health
        ms = self.ms
        inside = np.ones(self.N, dtype=bool)
        for pos, r in zip(positions, h.region):
            inside &= np.abs(pos) <= r
        if self._inside_at is None:
            self._inside_at = np.full(self.N, t_s)
        self._inside_at = np.where(inside, t_s, self._inside_at)
        msr = self.ms_recover
        a = min(1.0, dt / h.window_s) if dt > 0 else 0.0
        ar = min(1.0, dt / h.recover_window_s) if dt > 0 else 0.0
        for j, c in enumerate(counts):
            ms[j] = np.where(inside, ms[j] + a * (c * c - ms[j]), ms[j])
            msr[j] = np.where(inside, msr[j] + ar * (c * c - msr[j]), msr[j])
        worst = np.maximum(ms[0], ms[1]) if len(counts) == 2 else ms[0]
        worst_recover = np.maximum(msr[0], msr[1]) if len(counts) == 2 else msr[0]
        fail2 = h.fail_counts * h.fail_counts
        enter = ~self.fallback & ((inside & (worst > fail2)) | (t_s - self._inside_at > h.region_timeout_s))
        on = self.fallback
        bad = on & (worst_recover > h.recover_counts * h.recover_counts)
        leave = on & ~bad & inside & (t_s - self._good_since >= self._wait_s)
        for j in range(len(counts)):
            ms[j] = np.where(leave, msr[j], ms[j])
        self._good_since = np.where(enter | bad, t_s, self._good_since)
        self._inside_at = np.where(enter | leave, t_s, self._inside_at)
        self.fallbacks = self.fallbacks + enter
        self._wait_s = np.where(leave, np.minimum(2.0 * self._wait_s, 64.0 * h.recover_s), self._wait_s)
        self.fallback = (on & ~leave) | enter

    def output(self, t_s: float) -> np.ndarray:
        """Return the states (4, N) the law steps on at ``t_s`` (ModelKalman.output)."""
        if self.t is None:
            return np.zeros((4, self.N))
        dt = t_s - self.t
        src = self.x
        if 0.0 < dt < self.f.reset_gap_s:
            src = self._propagate(self.x, self.t, t_s)
        out = src[:4]
        if self.health is not None and self.fallback.any():
            out = np.where(self.fallback, self.measured, out)
        return np.ascontiguousarray(out)
