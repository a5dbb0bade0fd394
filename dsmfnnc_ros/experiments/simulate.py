"""
Closed-loop simulator.

Fixed-step RK4 physics with sub-steps, zero-order-hold control at the controller rate, optional sensor
noise/quantisation, a one-sample measurement delay and an actuator outage (a tripped drive: no force applied while the
controller keeps stepping).

The same plant models and control laws as the ROS nodes; no ROS.  ``simulate`` returns the
trajectory and the metrics of docs/control_law.md section 8.1 (see ``metrics.py``).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
import math

import numpy as np

from .metrics import compute_metrics
from ..control.loop import ControlLoop, LoopConfig
from ..models.disturbance import parse_disturbance
from ..models.sensor import SensorModel


class SetupError(ValueError):
    """A run that cannot start or go on as configured (the excitation's settings, its refusal): the reason."""


@dataclass
class SimConfig:
    t_final_s: float = 5.0
    control_rate_hz: float = 500.0
    physics_substeps: int = 4          # physics step = 1/(control_rate_hz * physics_substeps)
    disturbance: str = 'none'          # spec of dsmfnnc_ros.models.disturbance
    sensor: SensorModel | None = None  # measure(x) -> measured state or None (no sample); optional observe(t, x)
    delay_samples: int = 0             # 0 or 1: the controller sees the previous sample's measurement
    actuation_delay_s: float = 0.0     # a command is applied this long after its tick (the drive's path), >= 0
    actuation_jitter_s: float = 0.0    # plus a uniform random [0, jitter) per command (seeded: jitter_seed)
    jitter_seed: int = 0
    actuator_off: tuple[float, float] | None = None   # [t0, t1) s: the drive applies no force
    # meanwhile Controller.adaptation_hold, as the node does when the CAN bridge reports the drive disabled
    hold_adaptation_when_off: bool = True
    # identification excitation (loop config excitation_*) requested at this time, s (None: never)
    excitation_at_s: float | None = None

    def check(self) -> None:
        if not (math.isfinite(self.t_final_s) and self.t_final_s > 0):
            raise ValueError(f't_final_s must be > 0, got {self.t_final_s!r}')
        if not (math.isfinite(self.control_rate_hz) and self.control_rate_hz > 0):
            raise ValueError(f'control_rate_hz must be > 0, got {self.control_rate_hz!r}')
        if int(self.physics_substeps) != self.physics_substeps or self.physics_substeps < 1:
            raise ValueError(f'physics_substeps must be an integer >= 1, got {self.physics_substeps!r}')
        if self.t_final_s * self.control_rate_hz * self.physics_substeps > 5e7:
            raise ValueError(f't_final_s * control_rate_hz * physics_substeps = '
                             f'{self.t_final_s * self.control_rate_hz * self.physics_substeps:.3g} physics steps: '
                             'more than 5e7, shorten the run')
        for name in ('actuation_delay_s', 'actuation_jitter_s'):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f'{name} must be in [0, 1] s, got {v!r}')
        if self.excitation_at_s is not None and not (math.isfinite(self.excitation_at_s) and self.excitation_at_s >= 0):
            raise ValueError(f'excitation_at_s must be >= 0 s, got {self.excitation_at_s!r}')
        if self.delay_samples not in (0, 1):
            raise ValueError(f'delay_samples must be 0 or 1, got {self.delay_samples!r}')
        if self.actuator_off is not None:
            t0, t1 = self.actuator_off
            if not (math.isfinite(t0) and math.isfinite(t1) and 0.0 <= t0 < t1):
                raise ValueError(f'actuator_off must be [t0, t1) with 0 <= t0 < t1, got {self.actuator_off!r}')


@dataclass
class SimResult:
    t: np.ndarray                 # (N,) s, sample times of the controller
    x: np.ndarray                 # (N, 4) true state at the sample times, plant order
    u: np.ndarray                 # (N,) force commanded at t_k, applied over [t_k, t_k+1) + actuation_delay_s
    d: np.ndarray                 # (N,) disturbance at t_k
    signals: np.ndarray           # (N, len(SIGNAL_NAMES))
    loop_counters: dict = field(default_factory=dict)   # ControlLoop.counters at the end
    contacts: list = field(default_factory=list)   # (time, contact name) when a stop is first touched
    diverged: bool = False
    metrics: dict = field(default_factory=dict)
    estimator: object = None      # the loop's state estimator at the end (its health check, statistics)


def simulate(plant, controller, x0, cfg: SimConfig | None = None, loop_config: LoopConfig | None = None) -> SimResult:
    """
    Simulate the closed loop of ``plant`` and ``controller`` from ``x0``.

    Stepped by the ``ControlLoop`` the controller node uses.  Sample k is measured at t_k = k / control_rate_hz and
    handed to the loop with stamp and arrival t_k (with ``delay_samples`` = 1: sample k-1 at tick k, stamp and arrival
    t_(k-1)); a sensor with a ``stamp_s`` (``RigSensor``: its newest delivered frame) gives the stamp itself.  The
    loop then ticks at t_k; its force reaches the plant ``actuation_delay_s`` later.  The loop's parameters:
    ``loop_config``, by default from the controller's gains at ``control_rate_hz``.
    """
    cfg = cfg or SimConfig()
    cfg.check()
    x = np.array(x0, dtype=float)
    if x.shape != (4,) or not np.isfinite(x).all():
        raise ValueError(f'x0 must be 4 finite numbers in plant order {plant.state_names}, got {x0!r}')
    dist = parse_disturbance(cfg.disturbance)
    ts = 1.0 / cfg.control_rate_hz
    h = ts / cfg.physics_substeps
    n = int(round(cfg.t_final_s * cfg.control_rate_hz)) + 1
    T = np.arange(n) * ts
    X = np.full((n, 4), np.nan)
    U = np.zeros(n)
    D = np.zeros(n)
    S = np.zeros((n, controller.signals.size))
    controller.reset()
    if loop_config is None:
        loop_config = LoopConfig.from_values(controller.gains, rate_hz=cfg.control_rate_hz)
    if cfg.excitation_at_s is not None:
        try:
            loop_config.check()
        except ValueError as exc:
            raise SetupError(str(exc)) from None
    loop = ControlLoop(controller, loop_config, plant.joints)
    period_ns = 1e9 / cfg.control_rate_hz
    plant.apply_contacts(x)
    touched: set[str] = set()
    contacts = []
    prev = None                                      # (sample, its time) one period ago
    observe = getattr(cfg.sensor, 'observe', None)
    delay_s = cfg.actuation_delay_s
    jitter_s = cfg.actuation_jitter_s
    rng = np.random.default_rng(cfg.jitter_seed)
    pending: deque = deque()                         # (apply time, force) of commands still on their way
    u_applied = 0.0
    diverged = False
    excitation_at = cfg.excitation_at_s
    for k in range(n):
        t = T[k]
        t_ns = k * period_ns
        X[k] = x
        if observe is not None:
            observe(t, x)
        y = cfg.sensor.measure(x) if cfg.sensor is not None else x
        stamp_s = getattr(cfg.sensor, 'stamp_s', None)    # a sensor that stamps its samples (RigSensor)
        sample = (y, t_ns if stamp_s is None else stamp_s * 1e9)
        if cfg.delay_samples:                        # the previous sample (the first one at the first tick)
            sample, prev = prev or sample, sample
        if sample[0] is not None:
            loop.measure_state(sample[0], sample[1], max(sample[1], t_ns - period_ns if cfg.delay_samples else t_ns))
        off = cfg.actuator_off is not None and cfg.actuator_off[0] <= t < cfg.actuator_off[1]
        if cfg.hold_adaptation_when_off:
            loop.set_actuator_enabled(not off)
        if excitation_at is not None and t >= excitation_at - 1e-12:
            excitation_at = None
            refused = loop.start_excitation(t_ns)
            if refused:
                raise SetupError(f'excitation at {t:g} s refused: {refused}')
        u = loop.tick(t_ns).force_n
        if off:
            u = 0.0
        U[k] = u
        if delay_s > 0.0 or jitter_s > 0.0:
            t_apply = t + delay_s + (jitter_s * rng.random() if jitter_s > 0.0 else 0.0)
            if pending and t_apply < pending[-1][0]:
                t_apply = pending[-1][0]            # a drive applies commands in order
            pending.append((t_apply, u))
        else:
            u_applied = u
        S[k] = controller.signals
        D[k] = dist(t)
        if k == n - 1:
            break
        for j in range(cfg.physics_substeps):
            while pending and pending[0][0] <= t + j * h + 1e-12:
                u_applied = pending.popleft()[1]
            x = plant.rk4_step(x, u_applied, dist(t + j * h), h)
            if observe is not None:              # a sensor with its own sample rate (RigSensor's encoder frames)
                observe(t + (j + 1) * h, x)
            for name in plant.active_contacts:        # checked every physics step: a bounce is short
                if name not in touched:
                    touched.add(name)
                    contacts.append((float(t + (j + 1) * h), name))
        if not np.isfinite(x).all() or np.abs(x).max() > 1e6:
            diverged = True
            X = X[:k + 1]
            U = U[:k + 1]
            D = D[:k + 1]
            S = S[:k + 1]
            T = T[:k + 1]
            break
    result = SimResult(t=T, x=X, u=U, d=D, signals=S, contacts=contacts, diverged=diverged,
                       loop_counters=dict(loop.counters), estimator=loop.estimator)
    result.metrics = compute_metrics(plant, result, cfg.t_final_s)
    return result
