"""
State estimators between the measured joint positions and the control law (ROS-free).

The loop hands every accepted measurement to ``update(state, t_s)`` at its own timestamp (``header.stamp``), every
force it commands to ``command(u, t_s)``, and asks ``output(t_s)`` for the state the law steps on at the tick.
All of them work from the positions alone (the source's velocities are ignored, except by ``none``, and by
``model`` to start its velocities at a restart):

- ``none``: the measurement as it came (the source's own velocities: the CAN bridge's filtered difference).
- ``filtered_difference``: the bridge's differentiator (``can.timing.FilteredDifferentiator``) on the positions.
- ``kinematic``: a steady-state Kalman filter per joint on a constant-velocity model (an alpha-beta tracker)
  with the encoder quantum as measurement noise (R = q^2/12) and white acceleration noise.
- ``model``: a steady-state Kalman filter on the linearised plant driven by the force actually applied (the
  commands, shifted by ``actuation_delay_s``), with a force disturbance as process noise; it predicts the state
  forward to the tick.
- ``levant``: Levant's first-order robust exact differentiator per joint, discretised with its homogeneous
  explicit step.

Gains are the steady-state solutions of the filter Riccati equation (the dual of LQR, as ``control.dlqe``), solved at
construction for a grid of sample intervals (``GainTable``: no solver in the loop), all at once (``_steady_gains``:
doubling, checked against the equation, else ``scipy.linalg.solve_discrete_are``); the per-step code is float
arithmetic on preallocated lists (a new sample interval costs one 5 x 5 matrix exponential, cached).  Each estimator
keeps innovation statistics (``summary()``) so a mis-set encoder scale shows at once.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import scipy.linalg

from .model import make_model
from ..can.timing import FilteredDifferentiator
from ..params import MODEL_PARAM_PREFIX, ParamError
from ..params.controller import ESTIMATORS

__all__ = ['ESTIMATORS', 'StateEstimator', 'PerJointFilter', 'FilteredDifference', 'KinematicKalman', 'ModelKalman',
           'LevantDifferentiator', 'build_estimator', 'scale_warning']

#: sample intervals are rounded to this for the discretisation cache (s)
_DT_RESOLUTION_S = 1e-5
_CACHE_LIMIT = 4096
#: steady-state gains are solved at construction on a geometric grid of sample intervals from _GAIN_DT_MIN_S to
#: the reset gap, _GAIN_STEPS_PER_OCTAVE per factor 2 (a sample interval takes the nearest: within 4.5 %)
_GAIN_DT_MIN_S = 1e-4
_GAIN_STEPS_PER_OCTAVE = 8


class GainTable:
    """Steady-state gains ``solve_all(intervals)`` solved once on a geometric grid; ``at(dt)`` the nearest one's."""

    def __init__(self, solve_all, dt_max_s: float):
        n = max(1, int(math.ceil(math.log2(max(dt_max_s, _GAIN_DT_MIN_S) / _GAIN_DT_MIN_S) * _GAIN_STEPS_PER_OCTAVE)))
        self.intervals = [_GAIN_DT_MIN_S * 2.0 ** (k / _GAIN_STEPS_PER_OCTAVE) for k in range(n + 1)]
        self.gains = list(solve_all(self.intervals))
        self._scale = _GAIN_STEPS_PER_OCTAVE / math.log(2.0)

    def at(self, dt: float):
        k = int(round(math.log(dt / _GAIN_DT_MIN_S) * self._scale)) if dt > _GAIN_DT_MIN_S else 0
        return self.gains[k if k < len(self.gains) else -1]


class InnovationStats:
    """
    Per joint: innovation (measured - predicted position) RMS, the smallest position step, the steps' divisor.

    ``quanta``: per joint, the position unit per count the filter assumes.  ``step_divisor`` is the greatest
    common divisor of the steps in whole counts (0 while none; -1 once a step was not a whole count within
    ``WHOLE_COUNT_TOLERANCE``): an encoder at the assumed scale moves by whole counts with divisor 1, even in a
    window of fast motion whose smallest step is 2 or more counts.
    """

    WHOLE_COUNT_TOLERANCE = 0.1

    def __init__(self, quanta: Sequence[float]):
        self.quanta = tuple(float(q) for q in quanta)
        self.n = len(self.quanta)
        self.reset()

    def reset(self) -> None:
        self.count = 0
        self.sum_sq = [0.0] * self.n
        self.max_abs = [0.0] * self.n
        self.min_step = [math.inf] * self.n
        self.steps = [0] * self.n
        self.step_divisor = [0] * self.n

    def add(self, j: int, innovation: float, step: float) -> None:
        self.sum_sq[j] += innovation * innovation
        a = abs(innovation)
        if a > self.max_abs[j]:
            self.max_abs[j] = a
        s = abs(step)
        if s > 0.0:
            self.steps[j] += 1
            if s < self.min_step[j]:
                self.min_step[j] = s
            g = self.step_divisor[j]
            if g >= 0:
                c = s / self.quanta[j]
                k = round(c)
                if k < 1 or abs(c - k) > self.WHOLE_COUNT_TOLERANCE:
                    self.step_divisor[j] = -1
                elif g != 1:
                    self.step_divisor[j] = math.gcd(g, k)


class StateEstimator:
    """
    Base: ``update`` at the measurement's stamp, ``command`` per force sent, ``output`` at the tick.

    ``position_indices``/``velocity_indices``: per joint, into the plant-order state; ``quanta``: per joint, the
    encoder resolution (position unit per count) the filter assumes.
    """

    name = 'none'

    def __init__(self, position_indices: Sequence[int], velocity_indices: Sequence[int], quanta: Sequence[float],
                 reset_gap_s: float = 0.1):
        self.pos_idx = tuple(int(i) for i in position_indices)
        self.vel_idx = tuple(int(i) for i in velocity_indices)
        self.quanta = tuple(float(q) for q in quanta)
        self.reset_gap_s = float(reset_gap_s)
        self.stats = InnovationStats(self.quanta)
        self.joint_names = tuple(str(j) for j in range(len(self.pos_idx)))   # build_estimator: the roles
        self.restarts = 0
        self._out = [0.0, 0.0, 0.0, 0.0]
        self._inn = [0.0] * len(self.pos_idx)      # innovations of the last update (reused)
        self._last_pos = [math.nan] * len(self.pos_idx)
        self.t = None
        self.reset()

    def reset(self) -> None:
        """Forget the state (the next measurement starts the filter)."""
        self.t = None
        self._last_pos = [math.nan] * len(self.pos_idx)

    def command(self, u: float, t_s: float) -> None:
        """Record the force commanded at ``t_s`` (used by the model-based filter)."""

    def update(self, state: Sequence[float], t_s: float) -> None:
        """Take a measurement (plant order, only positions are used except by ``none``) taken at ``t_s``."""
        out = self._out
        for i in range(4):
            out[i] = float(state[i])
        self._record(state, self._inn)
        self.t = t_s

    def output(self, t_s: float) -> list[float]:
        """Return the estimated state (plant order) for time ``t_s`` (a list reused between calls)."""
        return self._out

    def _record(self, state, innovations) -> None:
        st = self.stats
        st.count += 1
        for j, i in enumerate(self.pos_idx):
            p = float(state[i])
            st.add(j, innovations[j], p - self._last_pos[j] if self._last_pos[j] == self._last_pos[j] else 0.0)
            self._last_pos[j] = p

    def _interval(self, t_s: float) -> float | None:
        """Return the time since the last measurement: 0.0 to (re)start at this one, None for a repeated stamp."""
        if self._gap(t_s):
            return 0.0
        dt = t_s - self.t
        return dt if dt > 0.0 else None

    def _gap(self, t_s: float) -> bool:
        """Whether the filter must (re)start at this measurement (first one, a gap, or time going back)."""
        if self.t is None or abs(t_s - self.t) > self.reset_gap_s:
            if self.t is not None:
                self.restarts += 1
            return True
        return False

    def summary(self) -> dict[str, float]:
        """
        Return the statistics since the last call, per joint (``joint_names``), in encoder counts; then reset.

        ``innovation_rms_counts_<joint>`` and ``innovation_max_counts_<joint>``: measured - predicted position;
        ``smallest_step_counts_<joint>``: the smallest change between two positions (1.0 when the source's
        scale and ``*_counts_per_*`` agree and the joint moved slowly once), ``step_divisor_counts_<joint>``: the
        greatest common divisor of the changes in whole counts (1.0 when the scales agree: an encoder moves by
        whole counts; NaN when a change was not a whole count or there was none), ``position_steps_<joint>``: how
        many changes there were.
        """
        st = self.stats
        d: dict[str, float] = {'samples': float(st.count), 'restarts': float(self.restarts)}
        n = max(st.count, 1)
        for j, (name, q) in enumerate(zip(self.joint_names, self.quanta)):
            d[f'innovation_rms_counts_{name}'] = math.sqrt(st.sum_sq[j] / n) / q
            d[f'innovation_max_counts_{name}'] = st.max_abs[j] / q
            d[f'smallest_step_counts_{name}'] = st.min_step[j] / q if math.isfinite(st.min_step[j]) else math.nan
            d[f'step_divisor_counts_{name}'] = float(st.step_divisor[j]) if st.step_divisor[j] > 0 else math.nan
            d[f'position_steps_{name}'] = float(st.steps[j])
        st.reset()
        return d


def scale_warning(summary: dict[str, float], joint_names, min_steps: int = 20,
                  tolerance: float = InnovationStats.WHOLE_COUNT_TOLERANCE) -> str:
    """
    Say which joint's positions do not move in whole counts of the assumed resolution ('' if all do).

    A joint with at least ``min_steps`` position changes in the window whose changes are not whole counts with
    a common divisor of 1: its smallest change is below one count or not a whole count (off by more than
    ``tolerance``), or every change is a multiple of the same 2 or more counts.  The source's encoder scale and
    ``cart_counts_per_m``/``wedge_counts_per_rad`` disagree (a factor 2 shows as steps of 0.5 counts, or
    multiples of 2).  Fast motion alone does not warn: its steps of 2, 3, 4 counts have the divisor 1.
    """
    bad = []
    for name in joint_names:
        if summary.get(f'position_steps_{name}', 0.0) < min_steps:
            continue
        step = summary.get(f'smallest_step_counts_{name}', math.nan)
        divisor = summary.get(f'step_divisor_counts_{name}', math.nan)
        if not math.isfinite(divisor):
            if step < 1.0 - tolerance or abs(step - round(step)) > tolerance:
                bad.append(f'{name} positions move in steps of {step:.3g} counts, not 1')
            else:
                bad.append(f'{name} positions move in steps of fractions of a count (smallest {step:.3g}), not 1')
        elif divisor > 1.0:
            bad.append(f'{name} positions move in steps of {divisor:.3g} counts, not 1')
    return '; '.join(bad)


class FilteredDifference(StateEstimator):
    """The CAN bridge's velocity filter on the positions (``FilteredDifferentiator``, ``bandwidth_hz``)."""

    name = 'filtered_difference'

    def __init__(self, position_indices, velocity_indices, quanta, bandwidth_hz: float = 40.0, reset_gap_s=0.1):
        self.diff = [FilteredDifferentiator(bandwidth_hz, reset_gap_s) for _ in position_indices]
        super().__init__(position_indices, velocity_indices, quanta, reset_gap_s)

    def reset(self) -> None:
        super().reset()
        for d in self.diff:
            d.reset()

    def update(self, state, t_s):
        out, inn = self._out, self._inn
        for j, (i, iv) in enumerate(zip(self.pos_idx, self.vel_idx)):
            d = self.diff[j]
            p = float(state[i])
            inn[j] = p - (d.p + d.v * (t_s - d.t)) if d.t is not None else 0.0
            out[i] = p
            out[iv] = d.update(t_s, p)
        self._record(state, inn)
        self.t = t_s


def _steady_gain(F: np.ndarray, H: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Steady-state Kalman gain (measurement update form, K = P H' (H P H' + R)^-1) for x+ = F x + w, y = H x + v."""
    P = None
    for balanced in (True, False):          # the balancing that helps usually was seen to fail on some intervals
        try:
            P = scipy.linalg.solve_discrete_are(F.T, H.T, Q, R, balanced=balanced)
            break
        except (ValueError, np.linalg.LinAlgError) as exc:
            error = exc
    if P is None:
        raise ValueError(f'no steady-state Kalman gain for these noise densities ({error})')
    try:
        K = np.linalg.solve(H @ P @ H.T + R, H @ P).T
    except np.linalg.LinAlgError as exc:
        raise ValueError(f'no steady-state Kalman gain for these noise densities ({exc})') from None
    if not np.isfinite(K).all():
        raise ValueError('no steady-state Kalman gain for these noise densities (non-finite gain)')
    return K


#: the doubling iteration's stop (relative change of P) and the Riccati residual its result must meet
_SDA_TOL = 1e-13
_SDA_MAX_ITER = 80
_DARE_RESIDUAL_TOL = 1e-9


def _steady_gains(F: np.ndarray, H: np.ndarray, Q: np.ndarray, R: np.ndarray) -> list[np.ndarray]:
    """
    ``_steady_gain`` for a stack of systems at once: F, Q (N, n, n), one H (m, n) and R (m, m).

    The filter Riccati equation P = F P F' - F P H' (H P H' + R)^-1 H P F' + Q of every interval at once by the
    structure-preserving doubling algorithm (Chu, Fan, Lin & Wang 2004: quadratic convergence; stacked numpy
    solves, 6-7 ms for a whole table here where one ``solve_discrete_are`` per interval took 70-130 ms and kept the
    law off that long at every configure).  A result whose Riccati residual is not small (no convergence, a pencil
    near the unit circle) is solved again by ``solve_discrete_are``, which refuses what has no solution.
    """
    N, n = F.shape[0], F.shape[1]
    eye = np.eye(n)
    Ht = H.T
    A = np.swapaxes(F, 1, 2).copy()                                  # the control form: a = F', b = H'
    G = np.broadcast_to(Ht @ np.linalg.solve(R, H), (N, n, n)).copy()
    X = Q.copy()
    with np.errstate(all='ignore'):
        for _ in range(_SDA_MAX_ITER):
            W = eye + G @ X
            try:
                WiA = np.linalg.solve(W, A)
                WiG = np.linalg.solve(W, G)
            except np.linalg.LinAlgError:
                break
            X_next = X + np.swapaxes(A, 1, 2) @ X @ WiA
            G = G + A @ WiG @ np.swapaxes(A, 1, 2)
            A = A @ WiA
            change = np.abs(X_next - X).max(axis=(1, 2))
            X = X_next
            if np.all(change <= _SDA_TOL * np.abs(X).max(axis=(1, 2))):
                break
        X = 0.5 * (X + np.swapaxes(X, 1, 2))
        S = H @ X @ Ht + R                                           # (N, m, m)
        FX = F @ X
        try:
            resid = FX @ np.swapaxes(F, 1, 2) - FX @ Ht @ np.linalg.solve(S, H @ X @ np.swapaxes(F, 1, 2)) + Q - X
            scale = np.maximum(np.abs(X).max(axis=(1, 2)), 1e-300)
            good = np.isfinite(resid).all(axis=(1, 2)) & (np.abs(resid).max(axis=(1, 2)) <= _DARE_RESIDUAL_TOL * scale)
            K = np.swapaxes(np.linalg.solve(S, H @ X), 1, 2)
        except np.linalg.LinAlgError:                                # a singular H P H' + R: each one by scipy
            good, K = np.zeros(N, dtype=bool), None
    out = []
    for k in range(N):
        if good[k] and np.isfinite(K[k]).all():
            out.append(K[k])
        else:
            out.append(_steady_gain(F[k], H, Q[k], R))
    return out


class PerJointFilter(StateEstimator):
    """
    Base of the filters that treat each joint on its own: ``update`` (re)starts or steps every joint.

    Subclasses give ``_start(j, y)`` (restart joint j at position y), ``_step(j, y, dt)`` (one step, returns the
    innovation) and ``_value(j)`` ((position, velocity) estimate of joint j).
    """

    def update(self, state, t_s):
        dt = self._interval(t_s)
        if dt is None:
            return                                   # a repeated or reordered stamp: nothing new
        out, inn = self._out, self._inn
        for j, (i, iv) in enumerate(zip(self.pos_idx, self.vel_idx)):
            y = float(state[i])
            if dt == 0.0:
                self._start(j, y)
                inn[j] = 0.0
            else:
                inn[j] = self._step(j, y, dt)
            out[i], out[iv] = self._value(j)
        self._record(state, inn)
        self.t = t_s


class KinematicKalman(PerJointFilter):
    """
    Per joint a constant-velocity steady-state Kalman filter (alpha-beta tracker).

    Model p' = v, v' = w with white acceleration noise of spectral density ``accel_psd[j]`` ((unit/s^2)^2 s);
    measurement noise R = q^2/12 (the encoder quantum as uniform noise).  The gain is solved per sample
    interval (``GainTable``).  ``output`` extrapolates to the tick: p + v (t - t_meas).
    """

    name = 'kinematic'

    def __init__(self, position_indices, velocity_indices, quanta, accel_psd: Sequence[float], reset_gap_s=0.1):
        self.accel_psd = tuple(float(a) for a in accel_psd)
        super().__init__(position_indices, velocity_indices, quanta, reset_gap_s)
        n = len(self.pos_idx)
        self._tables = [GainTable(lambda hs, j=j: self._solve_all(j, hs), self.reset_gap_s) for j in range(n)]
        self.p = [0.0] * n
        self.v = [0.0] * n

    def _solve_all(self, j: int, intervals) -> list[tuple[float, float]]:
        h = np.asarray(intervals, dtype=float)
        F = np.zeros((h.size, 2, 2))
        F[:, 0, 0] = F[:, 1, 1] = 1.0
        F[:, 0, 1] = h
        Q = np.empty((h.size, 2, 2))
        Q[:, 0, 0] = h ** 3 / 3
        Q[:, 0, 1] = Q[:, 1, 0] = h ** 2 / 2
        Q[:, 1, 1] = h
        Q *= self.accel_psd[j]
        R = np.array([[self.quanta[j] ** 2 / 12.0]])
        return [(float(K[0, 0]), float(K[1, 0])) for K in _steady_gains(F, np.array([[1.0, 0.0]]), Q, R)]

    def gains(self, j: int, dt: float) -> tuple[float, float]:
        """(position gain, velocity gain 1/s) for a sample interval dt."""
        return self._tables[j].at(dt)

    def _start(self, j, y):
        self.p[j], self.v[j] = y, 0.0

    def _step(self, j, y, dt):
        k_p, k_v = self.gains(j, dt)
        pred = self.p[j] + self.v[j] * dt
        r = y - pred
        self.p[j] = pred + k_p * r
        self.v[j] += k_v * r
        return r

    def _value(self, j):
        return self.p[j], self.v[j]

    def output(self, t_s):
        out = self._out
        if self.t is not None:
            dt = t_s - self.t
            if 0.0 < dt < self.reset_gap_s:
                for j, (i, iv) in enumerate(zip(self.pos_idx, self.vel_idx)):
                    out[i] = self.p[j] + self.v[j] * dt
        return out


class ModelHealth:
    """
    Whether the model filter's model fits the plant, from its innovations (issue 19): a fallback with hysteresis.

    Per joint, the innovation in encoder counts, squared, averaged exponentially over ``window_s`` while the
    measured positions are inside ``region`` (|cart| <= region[0], |wedge| <= region[1], plant units; outside, the
    average holds: out there a correct linear model errs too, by its linearisation and the stops).  An RMS above
    ``fail_counts`` on a joint, or the positions outside the region for ``region_timeout_s`` on end -> ``fallback``:
    the law takes the measured state (as with state_estimator none).  Below ``recover_counts`` on every joint for
    ``recover_s`` -> back to the model, the next return waiting twice as long (at most 64 x ``recover_s``); the
    return is judged on the same innovations averaged over the shorter ``recover_window_s`` (the 1 s average of a
    transient's 90 counts takes 5.8 s to fall below 5 counts, the 0.25 s one 1.5 s: that long on the fallback at
    rest), and at the return the long average restarts from the short one.
    Measured (bench/model_health.py, --sensor can, q_a 1e-9): after the paper's transient a model that settles
    stays below 10 counts, one that does not (I x 0.6, x 1.6) holds 30-110.
    """

    def __init__(self, window_s: float = 1.0, fail_counts: float = 20.0, recover_counts: float = 5.0,
                 recover_s: float = 2.0, region=(0.05, 0.05), region_timeout_s: float = 3.0,
                 recover_window_s: float = 0.25):
        if not (window_s > 0 and recover_window_s > 0 and recover_s >= 0 and 0 < recover_counts <= fail_counts):
            raise ParamError('model_health_recover_counts', f'needs 0 < recover_counts ({recover_counts:g}) <= '
                             f'fail_counts ({fail_counts:g}), window_s > 0 and recover_s >= 0')
        self.window_s = float(window_s)
        self.fail_counts = float(fail_counts)
        self.recover_counts = float(recover_counts)
        self.recover_s = float(recover_s)
        self.region = tuple(float(r) for r in region)
        self.region_timeout_s = float(region_timeout_s)
        self.recover_window_s = float(recover_window_s)
        self.fallbacks = 0                      # entries into the fallback since the start
        self.first_fallback_s = None            # time (the measurements' clock, s) of the first entry
        self.reason = ''                        # why the last fallback began
        self.reset()

    def reset(self) -> None:
        self.ms = [0.0, 0.0]                    # mean square innovation per joint, counts^2
        self.ms_recover = [0.0, 0.0]            # the same over recover_window_s: what the return is judged on
        self.fallback = False
        self._good_since = None                 # time the innovations were last found above recover_counts
        self._inside_at = None                  # time the positions were last inside the region
        self._wait_s = self.recover_s

    def add(self, t_s: float, dt: float, counts, positions) -> bool:
        """Take one update's innovations (counts, per joint) and measured positions; return whether on the fallback."""
        ms = self.ms
        inside = all(abs(p) <= r for p, r in zip(positions, self.region))
        if self._inside_at is None or inside:
            self._inside_at = t_s
        msr = self.ms_recover
        if inside:                                  # outside, the average holds: a right model errs there too
            a = min(1.0, dt / self.window_s) if dt > 0 else 0.0
            ar = min(1.0, dt / self.recover_window_s) if dt > 0 else 0.0
            for j, c in enumerate(counts):
                ms[j] += a * (c * c - ms[j])
                msr[j] += ar * (c * c - msr[j])
        worst = max(ms)
        if not self.fallback:
            why = ''
            if inside and worst > self.fail_counts * self.fail_counts:
                why = (f'innovation RMS {math.sqrt(worst):.0f} counts on joint {ms.index(worst)} > '
                       f'{self.fail_counts:g} near the origin')
            elif t_s - self._inside_at > self.region_timeout_s:
                why = f'the positions stayed outside model_health_region for {self.region_timeout_s:g} s'
            if why:
                self.fallback = True
                self.fallbacks += 1
                if self.first_fallback_s is None:
                    self.first_fallback_s = t_s
                self.reason = why + ': the model does not fit'
                self._good_since = t_s
                self._inside_at = t_s
        elif max(msr) > self.recover_counts * self.recover_counts:
            self._good_since = t_s
        elif inside and t_s - self._good_since >= self._wait_s:
            self.fallback = False
            for j in range(len(ms)):                # judged afresh from what fits now, not from before the return
                ms[j] = msr[j]
            self._inside_at = t_s
            self._wait_s = min(2.0 * self._wait_s, 64.0 * self.recover_s)
        return self.fallback

    def rms_counts(self) -> tuple[float, ...]:
        return tuple(math.sqrt(v) for v in self.ms)


class ModelKalman(StateEstimator):
    """
    Steady-state Kalman filter on the linearised plant x' = A x + B (u + w) + E d, driven by the applied force.

    The force applied at time t is the command sent at t - ``actuation_delay_s`` (zero-order hold; 0 before any
    command); w is a white force disturbance of spectral density ``force_psd`` (N^2 s) that covers the model's
    error, plus white accelerations ``accel_psd`` per joint.  With ``disturbance_psd[j]`` > 0 the filter also
    estimates a random-walk acceleration d_j on joint j (an extended-state observer: what the model misses, e.g.
    the wedge inertia off by a factor 2).  Measurement: the positions, R = q^2/12.  Between samples the state is
    propagated exactly for the piecewise-constant force (matrix exponentials per interval, cached); ``output(t)``
    predicts to the tick.  When the estimate reaches one of ``plant``'s stops (within one count) moving into it,
    the plant's own plastic impact applies (the linear model does not know the stops).
    """

    name = 'model'

    def __init__(self, position_indices, velocity_indices, quanta, A, B, force_psd: float,
                 accel_psd: Sequence[float], actuation_delay_s: float = 0.0, reset_gap_s=0.1, plant=None,
                 disturbance_psd: Sequence[float] = (), health: ModelHealth | None = None):
        self.health = health
        self._measured = [0.0, 0.0, 0.0, 0.0]           # the last measurement: the fallback's output
        A = np.asarray(A, dtype=float).reshape(4, 4)
        B = np.asarray(B, dtype=float).reshape(4)
        self.force_psd = float(force_psd)
        self.accel_psd = tuple(float(a) for a in accel_psd)
        self.delay_s = float(actuation_delay_s)
        self._disc: dict[int, tuple[tuple, tuple]] = {}
        self._cmd_t = [-math.inf] * 16                  # ring of (apply time, force)
        self._cmd_u = [0.0] * 16
        self._cmd_n = 0
        super().__init__(position_indices, velocity_indices, quanta, reset_gap_s)
        dist = [(iv, float(q)) for iv, q in zip(self.vel_idx, disturbance_psd) if float(q) > 0.0]
        n = self.n = 4 + len(dist)
        self.A = np.zeros((n, n))
        self.A[:4, :4] = A
        self.B = np.zeros(n)
        self.B[:4] = B
        qc = np.zeros((n, n))
        qc[:4, :4] = self.force_psd * np.outer(B, B)
        for j, iv in enumerate(self.vel_idx):
            qc[iv, iv] += self.accel_psd[j]
        for k, (iv, q) in enumerate(dist):
            self.A[iv, 4 + k] = 1.0
            qc[4 + k, 4 + k] = q
        self.Qc = qc
        self.H = np.zeros((len(self.pos_idx), n))
        for j, i in enumerate(self.pos_idx):
            self.H[j, i] = 1.0
        self.x = [0.0] * n
        self._tmp = [0.0] * n
        self._pred = [0.0] * n
        self._table = GainTable(self._solve_all, self.reset_gap_s)
        self.plant = plant
        q_of = dict(zip(self.pos_idx, self.quanta))
        self._stops = [(c, q_of.get(c.position_index, 0.0)) for c in (plant.contacts if plant is not None else ())]
        self._xa = np.zeros(4)
        self.impacts = 0

    def reset(self) -> None:
        super().reset()
        self._cmd_t = [-math.inf] * 16
        self._cmd_u = [0.0] * 16
        self._cmd_n = 0
        if self.health is not None:
            self.health.reset()

    def summary(self) -> dict[str, float]:
        d = super().summary()
        if self.health is not None:
            d['model_fallback'] = float(self.health.fallback)
            d['model_fallbacks'] = float(self.health.fallbacks)
            d['model_innovation_rms_counts'] = max(self.health.rms_counts())
        return d

    @property
    def on_fallback(self) -> bool:
        """Return whether the health check hands the law the measured state instead of the model's estimate."""
        return self.health is not None and self.health.fallback

    def command(self, u, t_s):
        k = self._cmd_n % 16
        self._cmd_t[k] = t_s + self.delay_s
        self._cmd_u[k] = float(u)
        self._cmd_n += 1

    def _discrete(self, dt: float):
        key = int(round(dt / _DT_RESOLUTION_S))
        d = self._disc.get(key)
        if d is None:
            h = key * _DT_RESOLUTION_S
            n = self.n
            M = np.zeros((n + 1, n + 1))
            M[:n, :n] = self.A * h
            M[:n, n] = self.B * h
            E = scipy.linalg.expm(M)
            d = (tuple(tuple(float(v) for v in row) for row in E[:n, :n]), tuple(float(v) for v in E[:n, n]))
            if len(self._disc) > _CACHE_LIMIT:
                self._disc.clear()
            self._disc[key] = d
        return d

    def _solve_all(self, intervals):
        n = self.n
        h = np.asarray(intervals, dtype=float)[:, None, None]
        F = scipy.linalg.expm(self.A * h)
        # Q = int_0^h e^(A s) Qc e^(A' s) ds by Van Loan's method
        M = np.zeros((h.shape[0], 2 * n, 2 * n))
        M[:, :n, :n] = -self.A * h
        M[:, :n, n:] = self.Qc * h
        M[:, n:, n:] = self.A.T * h
        E = scipy.linalg.expm(M)
        Q = np.swapaxes(E[:, n:, n:], 1, 2) @ E[:, :n, n:]
        Q = 0.5 * (Q + np.swapaxes(Q, 1, 2))
        R = np.diag([q * q / 12.0 for q in self.quanta])
        return [tuple(tuple(float(v) for v in row) for row in K) for K in _steady_gains(F, self.H, Q, R)]

    def gain(self, dt: float):
        """Return the Kalman gain matrix (one row per state, one column per joint) for a sample interval dt."""
        return self._table.at(dt)

    def _force_at(self, t: float) -> tuple[float, float]:
        """(force applied at t, the time the next command takes effect after t or inf)."""
        u, t_u, t_next = 0.0, -math.inf, math.inf
        for k in range(min(self._cmd_n, 16)):
            tk = self._cmd_t[k]
            if tk <= t:
                if tk >= t_u:
                    t_u, u = tk, self._cmd_u[k]
            elif tk < t_next:
                t_next = tk
        return u, t_next

    def _propagate(self, x, t0: float, t1: float, out) -> None:
        """Write into ``out`` (n states) the state at t1 from ``x`` at t0 under the applied forces."""
        tmp = self._tmp
        n = self.n
        for i in range(n):
            out[i] = x[i]
        t = t0
        while t < t1:
            u, t_next = self._force_at(t)
            seg_end = t_next if t_next < t1 else t1
            F, G = self._discrete(seg_end - t)
            for i in range(n):
                row = F[i]
                acc = G[i] * u
                for k in range(n):
                    acc += row[k] * out[k]
                tmp[i] = acc
            for i in range(n):
                out[i] = tmp[i]
            t = seg_end

    def update(self, state, t_s):
        dt = self._interval(t_s)
        if dt is None:
            return                                   # a repeated or reordered stamp: nothing new
        nj = len(self.pos_idx)
        inn = self._inn
        x = self.x
        if dt == 0.0:
            # (re)start on the measurement; the velocities from the source's (the bridge's filtered difference): a
            # restart while the plant moves (the drive's first 'on' comes a DDS hop after the release) starts near
            # the truth, not at rest (0 from a source without velocities, as before)
            for j in range(nj):
                inn[j] = 0.0
            for i in range(self.n):
                x[i] = 0.0
            for i in self.pos_idx:
                x[i] = float(state[i])
            for i in self.vel_idx:
                x[i] = float(state[i])
        else:
            self._propagate(x, self.t, t_s, x)
            K = self.gain(dt)
            for j, i in enumerate(self.pos_idx):
                inn[j] = float(state[i]) - x[i]
            for i in range(self.n):
                row = K[i]
                c = 0.0
                for j in range(nj):
                    c += row[j] * inn[j]
                x[i] += c
            self._contacts(x)
            if self.health is not None:
                self.health.add(t_s, dt, [inn[j] / q for j, q in enumerate(self.quanta)],
                                [float(state[i]) for i in self.pos_idx])
        if self.health is not None:
            for i in range(4):
                self._measured[i] = float(state[i])
        self._record(state, inn)
        self.t = t_s

    def _contacts(self, x) -> None:
        """On a stop (within one count) and moving into it: the model's plastic impact, as the plant has it."""
        for c, margin in self._stops:
            p = x[c.position_index]
            side = 1.0 if p > 0.0 else -1.0
            if abs(p) >= c.limit - margin and side * x[c.velocity_index] > 0.0:
                xa = self._xa
                for i in range(4):
                    xa[i] = x[i]
                self.plant._impact(xa, c)
                for i in range(4):
                    x[i] = float(xa[i])
                self.impacts += 1

    def output(self, t_s):
        out = self._out
        if self.t is None:
            return out
        if self.on_fallback:
            for i in range(4):
                out[i] = self._measured[i]
            return out
        dt = t_s - self.t
        src = self.x
        if 0.0 < dt < self.reset_gap_s:
            self._propagate(self.x, self.t, t_s, self._pred)
            src = self._pred
        for i in range(4):
            out[i] = src[i]
        return out


class LevantDifferentiator(PerJointFilter):
    """
    Levant's robust exact differentiator (first order) per joint, explicit homogeneous discretisation.

        z0' = -l1 L^(1/2) |z0 - p|^(1/2) sgn(z0 - p) + z1,   z1' = -l0 L sgn(z0 - p)

    with l1 = 1.5, l0 = 1.1 (Levant 2003) and ``lipschitz[j]`` = L, the bound of the joint's acceleration.
    Between samples z0 is advanced by z1 dt.
    """

    name = 'levant'

    def __init__(self, position_indices, velocity_indices, quanta, lipschitz: Sequence[float], reset_gap_s=0.1):
        self.L = tuple(float(v) for v in lipschitz)
        super().__init__(position_indices, velocity_indices, quanta, reset_gap_s)
        n = len(self.pos_idx)
        self.z0 = [0.0] * n
        self.z1 = [0.0] * n

    def _start(self, j, y):
        self.z0[j], self.z1[j] = y, 0.0

    def _step(self, j, y, dt):
        e = self.z0[j] - y
        L = self.L[j]
        sg = 1.0 if e > 0 else (-1.0 if e < 0 else 0.0)
        self.z0[j] += dt * (-1.5 * math.sqrt(L * abs(e)) * sg + self.z1[j])
        self.z1[j] += dt * (-1.1 * L * sg)
        return -e

    def _value(self, j):
        return self.z0[j], self.z1[j]


def build_estimator(config, joint_maps) -> StateEstimator | None:
    """
    Build ``config.state_estimator`` (a ``LoopConfig``) for the plant's ``joint_maps``; None for ``none``.

    The joint with role 'cart' takes ``cart_counts_per_m``, the other ``wedge_counts_per_rad``; ``model`` uses
    the linearisation of ``model_plant`` with its ``model_params`` at the origin.  Raises ValueError
    for an unknown name and ParamError (a ValueError) naming ``state_estimator`` when its parameters give no
    steady-state gain (e.g. noise densities 15 decades apart).
    """
    try:
        return _build(config, joint_maps)
    except ParamError:
        raise
    except ValueError as exc:
        raise ParamError('state_estimator', f'{config.state_estimator}: {exc}') from None


def _build(config, joint_maps) -> StateEstimator | None:
    kind = config.state_estimator
    if kind not in ESTIMATORS:
        raise ValueError(f'state_estimator: {kind!r} is not one of {list(ESTIMATORS)}')
    if kind == 'none':
        return None
    joint_maps = tuple(joint_maps)
    pos = [jm.position_index for jm in joint_maps]
    vel = [jm.velocity_index for jm in joint_maps]
    quanta = [1.0 / (config.cart_counts_per_m if jm.role == 'cart' else config.wedge_counts_per_rad)
              for jm in joint_maps]
    per_joint = [0 if jm.role == 'cart' else 1 for jm in joint_maps]
    accel = [config.estimator_accel_psd[k] for k in per_joint]
    if kind == 'filtered_difference':
        est: StateEstimator = FilteredDifference(pos, vel, quanta, config.estimator_velocity_bandwidth_hz)
    elif kind == 'kinematic':
        est = KinematicKalman(pos, vel, quanta, accel)
    elif kind == 'model':
        model = make_model({'model_plant': config.model_plant,
                            **{MODEL_PARAM_PREFIX + k: v for k, v in config.model_params.items()}})
        A, B = model.linearize()
        health = None
        if config.model_health_check:
            health = ModelHealth(config.model_health_window_s, config.model_health_fail_counts,
                                 config.model_health_recover_counts, config.model_health_recover_s,
                                 [config.model_health_region[k] for k in per_joint],
                                 config.model_health_region_timeout_s, config.model_health_recover_window_s)
        est = ModelKalman(pos, vel, quanta, A, B, config.estimator_force_psd_n2s, accel,
                          config.estimator_actuation_delay_s, plant=model,
                          disturbance_psd=[config.estimator_disturbance_psd[k] for k in per_joint], health=health)
    else:
        est = LevantDifferentiator(pos, vel, quanta, [config.levant_accel_bound[k] for k in per_joint])
    est.joint_names = tuple(jm.role for jm in joint_maps)
    return est
