"""
Batch closed-loop simulation: N seesaw plants x one DSMFNNC law, stepped together, vectorised with numpy.

Each case has its own plant parameters, initial state and disturbance; the law's gains, the sensor path (exact, or
the rig's encoders) and the timing are shared.  Every operation is the scalar one of ``simulate()`` applied to arrays
in the same order: the plant (``SeesawLagrange``: RK4 with sub-steps, saturation, tilt stops and track ends with
their plastic impacts), the rig sensor (``RigSensor``: integer counts at the encoder frame rate, the bridge's
``FilteredDifferentiator``, the CAN latency), the loop (state estimator ``none``, or ``model``: ``_batch_estimator``,
the same filter and health check on arrays; the first tick of the rig path has no frame yet: 0 N), the law
(``Dsmfnnc``: surfaces, filtered s1 derivative, FNN, hitting control, saturation, the
adaptation with leakage, dead zone, anti-windup and projection) and the drive's delay.  ``test/test_batch.py`` runs
cases both ways and compares the trajectories and the metrics.

    res = simulate_batch([BatchCase(plant_params={'I': 0.1}), ...], gains={}, sensor='rig', t_final_s=8.0)
    res.x[i], res.u[i], res.metrics[i]

Memory: with ``keep='trajectories'`` (default) x and u of every case are kept (N x samples x 5 doubles); with
``keep='metrics'`` they are dropped once the metrics are computed (what a worker sends back); with ``keep='none'``
only the final state (for throughput studies).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
import math
from typing import Any, Mapping, Sequence

import numpy as np

from ._batch_estimator import BatchModelFilter
from .metrics import compute_metrics
from .simulate import SimResult
from ..control import build_controller
from ..control.estimators import build_estimator
from ..control.loop import LoopConfig
from ..control.model import DESIGNED
from ..models import make_plant
from ..models.disturbance import parse_disturbance
from ..models.sensor import (CART_COUNTS_PER_M, RIG_ACTUATION_DELAY_S, RIG_MEASUREMENT_LATENCY_S,
                             WEDGE_COUNTS_PER_RAD)

SENSORS = ('exact', 'rig', 'can')
BACKENDS = ('auto', 'numpy', 'numba')
KEEP = ('trajectories', 'metrics', 'none')
try:                                   # the optional 'fast' extra: numba
    from . import _batch_numba
    HAVE_NUMBA = True
except ImportError:
    _batch_numba = None
    HAVE_NUMBA = False
PLANT_FIELDS = ('m', 'M', 'r1', 'r2', 'I', 'B', 'mu', 'g', 'force_limit', 'track_limit', 'tilt_limit')


@dataclass
class BatchCase:
    """One plant of the batch: parameter overrides (seesaw_lagrange names), initial state, disturbance spec."""

    plant_params: Mapping[str, float] = field(default_factory=dict)
    x0: Sequence[float] | None = None           # default: the paper's initial state
    disturbance: str = 'none'


@dataclass
class BatchResult:
    t: np.ndarray                                # (K,) s, sample times
    x: np.ndarray | None                         # (N, K, 4) true states at the samples (keep='trajectories')
    u: np.ndarray | None                         # (N, K) force commanded at each sample
    x_final: np.ndarray                          # (N, 4)
    diverged: np.ndarray                         # (N,) bool
    contacts: list                               # per case [(time, contact name)] first touches
    metrics: list                                # per case compute_metrics() (keep='trajectories')
    steps: int = 0                               # closed-loop control steps simulated (N x ticks)


class _Plants:
    """
    seesaw_lagrange on arrays of parameters (SeesawLagrange's equations, vectorised), states as (4, N) rows.

    Products of parameters are formed once, in the order the scalar expressions multiply them (left to right), so
    every result is the scalar one bit for bit.
    """

    def __init__(self, cases: Sequence[BatchCase]):
        plants = [make_plant('seesaw_lagrange', **dict(c.plant_params)) for c in cases]   # validates each
        self.plants = plants
        for name in PLANT_FIELDS:
            setattr(self, name, np.array([getattr(p.params, name) for p in plants]))
        self.Mgr2 = self.M * self.g * self.r2
        self.mg = self.m * self.g
        self.two_m = 2.0 * self.m
        self.mr1 = self.m * self.r1

    def free(self, pos, vel, th, om, u, d):
        s, c = np.sin(th), np.cos(th)
        q = u + d - self.B * vel
        m_pos = self.m * pos
        th_dd = (self.Mgr2 * s + self.mg * pos * c - self.mu * om
                 - self.two_m * pos * vel * om - self.mr1 * pos * om * om - self.r1 * q) / (self.I + m_pos * pos)
        x_dd = (q + m_pos * om * om + self.mg * s) / self.m - self.r1 * th_dd
        return x_dd, th_dd, s, c, q

    def deriv(self, x, u, d):
        """dx/dt (4, N) with saturation and the stops, as Plant.deriv."""
        lim = self.force_limit
        u = np.minimum(np.maximum(u, -lim), lim)
        pos, vel, th, om = x
        a2, a4, s, c, q = self.free(pos, vel, th, om, u, d)
        near = (np.abs(pos) >= self.track_limit) | (np.abs(th) >= self.tilt_limit)
        if near.any():
            i = np.nonzero(near)[0]
            blocked = []
            for pi, vi, limit, acc in ((0, 1, self.track_limit[i], a2[i]), (2, 3, self.tilt_limit[i], a4[i])):
                p = x[pi, i]
                side = np.where(p >= limit, 1.0, np.where(p <= -limit, -1.0, 0.0))
                blocked.append((side != 0.0) & (side * x[vi, i] >= 0.0) & (side * acc >= 0.0))
            cart_b, wedge_b = blocked
            m, g, r1 = self.m[i], self.g[i], self.r1[i]
            P, V, OM, S, C, Q = pos[i], vel[i], om[i], s[i], c[i], q[i]
            a2_wedge = (Q + m * P * OM * OM + m * g * S) / m
            th_cart = (self.M[i] * g * self.r2[i] * S + m * g * (r1 * S + P * C) - self.mu[i] * OM
                       - 2.0 * m * P * V * OM) / (self.I[i] + m * r1 ** 2 + m * P * P)
            both = cart_b & wedge_b
            a2[i] = np.where(cart_b, 0.0, np.where(wedge_b, a2_wedge, a2[i]))
            a4[i] = np.where(wedge_b, 0.0, np.where(cart_b & ~both, th_cart, a4[i]))
        out = np.empty_like(x)
        out[0], out[1], out[2], out[3] = vel, a2, om, a4
        return out

    def apply_contacts(self, x):
        """Plastic impacts on the stops (in place); returns (track_end_active, tilt_stop_active) masks or None."""
        active = []
        for pi, vi, limit in ((0, 1, self.track_limit), (2, 3, self.tilt_limit)):
            p = x[pi]
            hit = np.abs(p) >= limit
            if not hit.any():
                active.append(None)
                continue
            side = np.where(p > 0, 1.0, -1.0)
            x[pi] = np.where(hit, side * limit, p)
            into = hit & (side * x[vi] > 0.0)
            if into.any():
                if pi == 2:      # tilt stop: x' += r1 th', th' = 0
                    x[1] = np.where(into, x[1] + self.r1 * x[3], x[1])
                    x[3] = np.where(into, 0.0, x[3])
                else:            # track end: th' += m r1 x' / (I + m r1^2 + m x^2), x' = 0
                    x[3] = np.where(into, x[3] + self.m * self.r1 * x[1] / (
                        self.I + self.m * self.r1 ** 2 + self.m * x[0] ** 2), x[3])
                    x[1] = np.where(into, 0.0, x[1])
            active.append(hit)
        return active

    def use_numba(self) -> None:
        """Step with the compiled kernel (``_batch_numba``): the same numbers, faster."""
        _batch_numba.warm_up()
        n = self.m.size
        self._kernel = _batch_numba.rk4_step
        self._hits = (np.zeros(n, dtype=np.bool_), np.zeros(n, dtype=np.bool_))
        self._d = np.zeros(n)

    _kernel = None

    def rk4_step(self, x, u, d, h):
        if self._kernel is not None:
            out = np.empty_like(x)
            if np.ndim(d) == 0:
                self._d.fill(d)
                d = self._d
            track, tilt = self._hits
            self._kernel(x, np.ascontiguousarray(u, dtype=float), d, h, self.m, self.M, self.r1, self.r2, self.I,
                         self.B, self.mu, self.g, self.force_limit, self.track_limit, self.tilt_limit, out, track,
                         tilt)
            return out, [track if track.any() else None, tilt if tilt.any() else None]
        k1 = self.deriv(x, u, d)
        k2 = self.deriv(x + 0.5 * h * k1, u, d)
        k3 = self.deriv(x + 0.5 * h * k2, u, d)
        k4 = self.deriv(x + h * k3, u, d)
        out = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return out, self.apply_contacts(out)


class _RigSensor:
    """RigSensor on arrays: the frame timing is the same for every case, the values are per case."""

    def __init__(self, n: int, latency_s: float, encoder_rate_hz: float = 1000.0, bandwidth_hz: float = 40.0,
                 reset_gap_s: float = 0.1):
        self.period_s = 1.0 / encoder_rate_hz
        self.scales = (CART_COUNTS_PER_M, WEDGE_COUNTS_PER_RAD)
        self.omega = 2.0 * math.pi * bandwidth_hz
        self.reset_gap_s = reset_gap_s
        self.latency_s = latency_s
        self.samples = 0
        self.latest = None
        self.latest_t = None
        self.flight: deque = deque()
        self.t_last = None                     # the differentiator's last sample time (shared)
        self.p = np.zeros((2, n))
        self.v = np.zeros((2, n))

    def observe(self, t: float, x) -> None:
        n_due = math.floor(t / self.period_s + 1e-9)
        if n_due >= self.samples:
            t_sample = n_due * self.period_s
            self.samples = n_due + 1
            y = np.zeros_like(x)
            advance = True
            for k, i in enumerate((0, 2)):
                scale = self.scales[k]
                position = np.round(x[i] * scale) / scale
                y[i] = position
                y[i + 1], advance = self._velocity(k, t_sample, position)
            if advance:
                self.t_last = t_sample
            self.flight.append((t_sample, y))
        while self.flight and self.flight[0][0] + self.latency_s <= t + 1e-12:
            self.latest_t, self.latest = self.flight.popleft()    # its sample time: the model filter's stamp

    def _velocity(self, k: int, t: float, position):
        """FilteredDifferentiator.update (the same sample time for all cases); (velocity, sample time taken)."""
        if self.t_last is None:
            self.p[k], self.v[k] = position, 0.0
            return np.zeros_like(position), True
        dt = t - self.t_last
        if abs(dt) > self.reset_gap_s:
            self.p[k], self.v[k] = position, 0.0
            return np.zeros_like(position), True
        if not dt > 0.0:
            return self.v[k].copy(), False
        theta = math.exp(-self.omega * dt)
        alpha = 1.0 - theta * theta
        beta = (1.0 - theta) * (1.0 - theta)
        pred = self.p[k] + self.v[k] * dt
        r = position - pred
        self.p[k] = pred + alpha * r
        self.v[k] = self.v[k] + beta * r / dt
        return self.v[k].copy(), True


class _Law:
    """Dsmfnnc on arrays of states: one gain set, per-case surfaces, FNN weights and K_hat."""

    def __init__(self, gains: Mapping[str, Any], n: int):
        ctrl = build_controller({**gains, 'law': 'dsmfnnc'})        # validates the gains, gives the FNN layout
        self.g = g = ctrl.gains
        if g['main_pair'] not in (0, 1):
            raise ValueError(f'main_pair {g["main_pair"]!r}')
        self.idx = ctrl.idx
        fnn = ctrl.fnn
        self.c1_, self.c2_ = fnn.centres
        self.w1 = -1.0 / fnn.widths[0] ** 2
        self.w2 = -1.0 / fnn.widths[1] ** 2
        n1, n2 = fnn.shape
        self.theta = np.zeros((n, n1 * n2))
        self.k_hat = np.full(n, float(g['k_hat_init_n']))
        self.s1_prev = None
        self.s1_dot = np.zeros(n)
        self.since_stop_s = np.full(n, np.inf)
        self.stop_at = ctrl.stop_at
        self.kernel = None
        self.n_rules = n1 * n2
        self.model = None                               # the law's model on arrays (equivalent_control: model)
        if g['equivalent_control'] == 'model':
            if ctrl.model.name != 'seesaw_lagrange':
                raise ValueError('the batch simulator adds the equivalent control of model_plant seesaw_lagrange only')
            self.model = _Plants([BatchCase(plant_params={f: getattr(ctrl.model.params, f) for f in PLANT_FIELDS})])
        self.fb = ctrl.fallback_gains                   # the law while the model is not trusted, or None
        self.on_fallback = np.zeros(n, dtype=bool)
        self.switches = np.zeros(n, dtype=int)

    def equivalent_control(self, state, s1, s2):
        """surfaces.equivalent_control on arrays, with the model's free dynamics as Plant.affine_terms forms them."""
        g = self.g
        _, vm, _, vs = self.idx
        pos, vel, th, om = state
        zero = np.zeros_like(s1)
        f = self.model.free(pos, vel, th, om, zero, zero)[:2]
        f1 = self.model.free(pos, vel, th, om, zero + 1.0, zero)[:2]
        b = (f1[0] - f[0], f1[1] - f[1])
        fm, fs = (f[0], f[1]) if g['main_pair'] == 0 else (f[1], f[0])
        bm, bs = (b[0], b[1]) if g['main_pair'] == 0 else (b[1], b[0])
        kz = np.where(np.abs(s2) < g['phi_z'], g['z_sign'] * g['z_max'] / g['phi_z'], 0.0)
        a = g['c1'] * (state[vm] - kz * (g['c2'] * state[vs] + fs)) + fm
        beff = bm - g['c1'] * kz * bs
        grip = np.abs(beff) >= 1e-6
        return np.where(grip, -(a + g['reach_rate_per_s'] * s1) / np.where(grip, beff, 1.0), 0.0)

    def _surface_gains(self):
        """c1, c2, z_max, z_sign, b1_sign, phi1 per case: the law's, or its fallback's where it runs."""
        g, fb, on = self.g, self.fb, self.on_fallback
        if fb is None or not on.any():
            return tuple(float(g[k]) for k in DESIGNED)
        return tuple(np.where(on, float(fb[k]), float(g[k])) for k in DESIGNED)

    def step(self, state, dt: float, trusted=None):
        """One Dsmfnnc._step per case; ``trusted``: per case whether the model is trusted (None: all are)."""
        g = self.g
        i0, i1, i2, i3 = self.idx
        fresh = None
        if self.fb is not None:
            want = np.zeros_like(self.on_fallback) if trusted is None else ~trusted
            fresh = want != self.on_fallback                # Dsmfnnc._step: a switch restarts the law taking over
            if fresh.any():
                self.theta[fresh] = 0.0
                self.k_hat[fresh] = float(g['k_hat_init_n'])
                self.s1_dot[fresh] = 0.0
                self.since_stop_s[fresh] = np.inf
                self.on_fallback = want
                self.switches += fresh
        c1, c2, z_max, z_sign, b1_sign, phi1 = self._surface_gains()
        s2 = c2 * state[i2] + state[i3]
        z = z_sign * np.clip(s2 / g['phi_z'], -1.0, 1.0) * z_max
        s1 = c1 * (state[i0] - z) + state[i1]
        u_model = np.zeros_like(s1)
        if self.model is not None:
            u_model = np.where(self.on_fallback, 0.0, self.equivalent_control(state, s1, s2))
        if self.s1_prev is not None:
            raw = (s1 - self.s1_prev) / dt
            tau = g['s1_dot_filter_tau_s']
            s1_dot = self.s1_dot + (raw - self.s1_dot) * (dt / (tau + dt))
            self.s1_dot = s1_dot if fresh is None else np.where(fresh, 0.0, s1_dot)   # restarted: no derivative
        self.s1_prev = s1
        s1_dot = self.s1_dot
        mu1 = np.exp((s1[:, None] - self.c1_) ** 2 * self.w1)
        mu2 = np.exp((s1_dot[:, None] - self.c2_) ** 2 * self.w2)
        # Dsmfnnc._step's stop hold: Theta frozen a while after the wedge touched its stop, s1 beyond the FNN's range
        at_stop = np.abs(state[self.stop_at[0]]) >= self.stop_at[1]
        self.since_stop_s = np.where(at_stop, 0.0, self.since_stop_s + dt)
        frozen = (np.abs(s1) > g['fnn_s1_range']) & (self.since_stop_s < g['fnn_hold_after_stop_s'])
        if self.kernel is not None:                    # the rest compiled: the same arithmetic
            u = np.empty_like(s1)
            per_case = [np.ascontiguousarray(np.broadcast_to(v, s1.shape), dtype=float) for v in (b1_sign, phi1)]
            self.kernel(s1, mu1, mu2, self.theta, self.k_hat, u_model, u, *per_case, g['force_limit_n'],
                        g['k_hat_leak_per_s'], g['k_hat_init_n'], g['theta_leak_per_s'], g['dead_zone'],
                        g['eta_theta_per_s'], g['eta_k_per_s'], g['theta_max_n'], g['k_hat_max_n'],
                        bool(g['adapt_when_saturated']), frozen, dt)
            return u
        W = (mu1[:, :, None] * mu2[:, None, :]).reshape(len(s1), -1)
        u_fnn = (self.theta * W).sum(axis=1)              # FuzzyNeuralNetwork.output sums the same way
        u_hit = -self.k_hat * b1_sign * np.clip(s1 / phi1, -1.0, 1.0)
        u_unsat = u_model + u_fnn + u_hit
        lim = g['force_limit_n']
        u = np.where(u_unsat < -lim, -lim, np.where(u_unsat > lim, lim, u_unsat))
        # adaptation (Dsmfnnc._adapt), never held offline
        k = self.k_hat - g['k_hat_leak_per_s'] * (self.k_hat - g['k_hat_init_n']) * dt
        if g['theta_leak_per_s'] > 0.0:
            self.theta[~frozen] *= 1.0 - g['theta_leak_per_s'] * dt
        active = np.abs(s1) > g['dead_zone'] * phi1
        if not g['adapt_when_saturated']:
            pushes = (u != u_unsat) & ((u_unsat > 0) == (-b1_sign * s1 > 0))
            active &= ~pushes
        if active.any():
            learns = active & ~frozen
            step = np.where(learns, -g['eta_theta_per_s'] * b1_sign * s1 * dt, 0.0)
            self.theta += W * step[:, None]
            norm = np.sqrt((self.theta * self.theta).sum(axis=1))
            over = learns & ~(norm <= g['theta_max_n'])      # only a case that adapted is projected
            if over.any():
                finite = np.isfinite(norm)
                scale = np.where(over & finite, g['theta_max_n'] / np.where(norm > 0, norm, 1.0), 1.0)
                self.theta *= scale[:, None]
                self.theta[over & ~finite] = 0.0
            k = k + np.where(active, g['eta_k_per_s'] * np.abs(s1) * dt, 0.0)
        self.k_hat = np.minimum(np.maximum(k, 0.0), g['k_hat_max_n'])
        return u


def simulate_batch(cases: Sequence[BatchCase], gains: Mapping[str, Any] | None = None, sensor: str = 'exact',
                   t_final_s: float = 5.0, control_rate_hz: float = 500.0, physics_substeps: int = 4,
                   keep: str = 'trajectories', backend: str = 'auto') -> BatchResult:
    """
    Simulate every case's closed loop from its x0 (module docstring).

    ``sensor``: 'exact', 'rig' (the encoders) or 'can' (the encoders, the CAN latency and the 2 ms drive delay), as
    ``dsmfnnc-experiment --sensor``.  ``backend``: 'numpy', 'numba' (the plant step compiled; needs the ``fast``
    extra) or 'auto' (numba when it is installed); the results are the same.
    """
    if backend not in BACKENDS:
        raise ValueError(f'backend {backend!r}: one of {", ".join(BACKENDS)}')
    if backend == 'numba' and not HAVE_NUMBA:
        raise ValueError("backend 'numba' needs numba (pip install 'dsmfnnc_ros[fast]')")
    if sensor not in SENSORS:
        raise ValueError(f'sensor {sensor!r}: one of {", ".join(SENSORS)}')
    if keep not in KEEP:
        raise ValueError(f'keep {keep!r}: one of {", ".join(KEEP)}')
    if not cases:
        raise ValueError('no cases')
    gains = dict(gains or {})
    if gains.get('law', 'dsmfnnc') != 'dsmfnnc' or gains.get('state_estimator', 'none') not in ('none', 'model'):
        raise ValueError('the batch simulator runs law dsmfnnc with state_estimator none or model')
    n = len(cases)
    plants = _Plants(cases)
    law = _Law(gains, n)
    if backend == 'numba' and law.n_rules > 128:
        raise ValueError(f"backend 'numba' sums at most 128 FNN rules as numpy does, this law has {law.n_rules}")
    if backend == 'numba' or (backend == 'auto' and HAVE_NUMBA and law.n_rules <= 128):
        plants.use_numba()
        law.kernel = _batch_numba.law_step
    estimator = None
    if law.g['state_estimator'] == 'model':             # the model filter of the loop, on arrays
        scalar = build_estimator(LoopConfig.from_values(law.g, rate_hz=control_rate_hz), plants.plants[0].joints)
        estimator = BatchModelFilter(scalar, n)
    x = np.array([np.asarray(c.x0 if c.x0 is not None else plants.plants[0].x0_paper(), dtype=float)
                  for c in cases])
    if x.shape != (n, 4) or not np.isfinite(x).all():
        raise ValueError('every x0 must be 4 finite numbers')
    x = np.ascontiguousarray(x.T)                      # (4, N): one contiguous row per state
    plants.apply_contacts(x)
    specs = [c.disturbance or 'none' for c in cases]
    groups = {spec: (parse_disturbance(spec), np.array([s == spec for s in specs])) for spec in set(specs)}
    single = len(groups) == 1

    def dist(t):
        if single:
            return next(iter(groups.values()))[0](t)
        d = np.zeros(n)
        for f, mask in groups.values():
            d[mask] = f(t)
        return d

    ts = 1.0 / control_rate_hz
    h = ts / physics_substeps
    steps = int(round(t_final_s * control_rate_hz)) + 1
    T = np.arange(steps) * ts
    X = np.full((n, steps, 4), np.nan) if keep != 'none' else None
    U = np.zeros((n, steps)) if keep != 'none' else None
    rig = _RigSensor(n, RIG_MEASUREMENT_LATENCY_S if sensor == 'can' else 0.0) if sensor != 'exact' else None
    delay_s = RIG_ACTUATION_DELAY_S if sensor == 'can' else 0.0
    pending: deque = deque()
    u_applied = np.zeros(n)
    lim = float(law.g['force_limit_n'])
    diverged = np.zeros(n, dtype=bool)
    first_touch = {name: np.full(n, np.nan) for name in ('track_end', 'tilt_stop')}
    have_state = False
    period_ns = 1e9 / control_rate_hz
    last_step_ns = None
    with np.errstate(invalid='ignore', over='ignore'):        # a diverged case carries NaN to its end
        for k in range(steps):
            t = T[k]
            if X is not None:
                X[:, k] = x.T
            now_ns = k * period_ns
            if rig is not None:
                rig.observe(t, x)
                y, stamp_ns = rig.latest, rig.latest_t * 1e9 if rig.latest is not None else None
            else:
                y, stamp_ns = x, now_ns
            if y is not None:
                have_state = True
                state = y
                if estimator is not None:
                    estimator.update(y, stamp_ns * 1e-9)
            if have_state:
                # dt as ControlLoop.tick takes it: between the loop clock's ticks (k periods, in ns), one period first
                dt_ns = period_ns if last_step_ns is None else now_ns - last_step_ns
                if not 0 < dt_ns < 10 * period_ns:
                    dt_ns = period_ns
                last_step_ns = now_ns
                if estimator is not None:
                    state = estimator.output(now_ns * 1e-9)
                trusted = None
                if estimator is not None and estimator.health is not None:
                    trusted = ~estimator.fallback          # ControlLoop.tick: the model dropped on the fallback
                u = law.step(state, dt_ns / 1e9, trusted)
            else:
                u = np.zeros(n)
            u = np.where(np.isfinite(u), u, 0.0)
            u = np.where(u > lim, lim, np.where(u < -lim, -lim, u))
            if estimator is not None:
                estimator.command(u, now_ns * 1e-9)
            if U is not None:
                U[:, k] = u
            if delay_s > 0.0:
                pending.append((t + delay_s, u))
            else:
                u_applied = u
            if k == steps - 1:
                break
            for j in range(physics_substeps):
                while pending and pending[0][0] <= t + j * h + 1e-12:
                    u_applied = pending.popleft()[1]
                x, (track, tilt) = plants.rk4_step(x, u_applied, dist(t + j * h), h)
                if rig is not None:
                    rig.observe(t + (j + 1) * h, x)
                for name, mask in (('track_end', track), ('tilt_stop', tilt)):
                    if mask is not None:
                        ft = first_touch[name]
                        ft[mask & np.isnan(ft)] = float(t + (j + 1) * h)
            bad = ~np.isfinite(x).all(axis=0) | (np.abs(x).max(axis=0) > 1e6)
            if bad.any():                       # as simulate(): the run of that case ends at its last good sample
                diverged |= bad
                x[:, bad] = np.nan
    contacts = [sorted(((float(ft[i]), name) for name, ft in first_touch.items() if not np.isnan(ft[i])),
                       key=lambda c: c[0]) for i in range(n)]
    metrics = []
    if keep != 'none':
        for i, p in enumerate(plants.plants):
            res = SimResult(t=T, x=X[i], u=U[i], d=np.zeros(steps), signals=np.zeros((steps, 1)),
                            contacts=contacts[i], diverged=bool(diverged[i]))
            if res.diverged:              # as simulate(): the trajectory up to the first non-finite sample
                last = int(np.argmax(~np.isfinite(X[i]).all(axis=1)))
                res.t, res.x, res.u = T[:last], X[i][:last], U[i][:last]
            metrics.append(compute_metrics(p, res, t_final_s))
    if keep == 'metrics':
        X = U = None
    return BatchResult(t=T, x=X, u=U, x_final=x.T.copy(), diverged=diverged, contacts=contacts, metrics=metrics,
                       steps=n * steps)


# -- more than one process, more than one machine --------------------------------------------------------
def _run_chunk(args):
    """Worker side of ``simulate_many``: one chunk of cases through ``simulate_batch`` (picklable in and out)."""
    cases, kw = args
    return simulate_batch(cases, **kw)


def _merge(parts: list[BatchResult]) -> BatchResult:
    keep = parts[0].x is not None
    return BatchResult(
        t=parts[0].t,
        x=np.concatenate([p.x for p in parts]) if keep else None,
        u=np.concatenate([p.u for p in parts]) if keep else None,
        x_final=np.concatenate([p.x_final for p in parts]),
        diverged=np.concatenate([p.diverged for p in parts]),
        contacts=[c for p in parts for c in p.contacts],
        metrics=[m for p in parts for m in p.metrics],
        steps=sum(p.steps for p in parts))


class BatchRunner:
    """
    Where batches run: this process, a pool of ``workers`` spawned processes, or a Dask scheduler (``dask``).

    The pool (or the Dask client) is made once and reused by every ``run`` until ``close``: a tuning study runs
    hundreds of batches, and a spawned worker needs about a second to import numpy and load the compiled kernels.
    ``run(cases, chunk=None, **kw)`` cuts the cases into chunks (``chunk`` cases each; by default one per worker, at
    most 2000), runs each through ``simulate_batch(chunk, **kw)`` and puts the results back in the order of
    ``cases``: the same numbers as one call (every case is simulated independently).  ``dask`` needs the optional
    ``cluster`` extra (``dask[distributed]``); the scheduler's workers need this package installed.
    """

    def __init__(self, workers: int = 1, dask: str | None = None):
        if isinstance(workers, bool) or int(workers) != workers or workers < 1:
            raise ValueError(f'workers must be an integer >= 1, got {workers!r}')
        self.workers = int(workers)
        self.dask = dask
        self._pool = self._client = None
        if dask is not None:
            try:
                from distributed import Client
            except ImportError:
                raise ValueError("--dask needs dask.distributed (pip install 'dsmfnnc_ros[cluster]')") from None
            try:
                self._client = Client(dask, timeout=10)
            except (OSError, TimeoutError) as exc:
                raise ValueError(f'dask scheduler {dask}: not reachable ({exc})') from None
            self.workers = max(1, len(self._client.scheduler_info().get('workers', {})))
        elif self.workers > 1:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor
            # spawn: a fresh interpreter per worker (no fork of a process that may hold ROS or numba threads)
            self._pool = ProcessPoolExecutor(max_workers=self.workers,
                                             mp_context=multiprocessing.get_context('spawn'))

    def run(self, cases: Sequence[BatchCase], chunk: int | None = None, **kw) -> BatchResult:
        if not cases:
            raise ValueError('no cases')
        size = chunk or max(1, min(2000, -(-len(cases) // self.workers)))
        jobs = [(list(cases[i:i + size]), kw) for i in range(0, len(cases), size)]
        if self._client is not None:
            parts = self._client.gather(self._client.map(_run_chunk, jobs, pure=False))
        elif self._pool is not None and len(jobs) > 1:
            parts = list(self._pool.map(_run_chunk, jobs))
        else:
            parts = [_run_chunk(job) for job in jobs]
        return _merge(parts)

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def simulate_many(cases: Sequence[BatchCase], workers: int = 1, dask: str | None = None, chunk: int | None = None,
                  **kw) -> BatchResult:
    """
    ``simulate_batch`` over several processes (``workers``) or a Dask cluster (``dask``: a scheduler address).

    One ``BatchRunner`` for one call: the same numbers as ``simulate_batch(cases, **kw)``.
    """
    if not cases:
        raise ValueError('no cases')
    with BatchRunner(workers, dask) as runner:
        return runner.run(cases, chunk=chunk, **kw)
