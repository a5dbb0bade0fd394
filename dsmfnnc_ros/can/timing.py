"""
Timing helpers of the CAN side.

A filtered differentiator on frame timestamps, the map from a frame's own clock to the host clock, and the fixed-rate
pacing of the bridge's command thread and the emulator's tick.  No I/O, no ROS; all times in seconds.
"""
from __future__ import annotations

import math
import threading
import time


class FilteredDifferentiator:
    """
    Velocity from quantised position samples at their own timestamps (non-uniform steps allowed).

    A critically damped alpha-beta tracker (the discrete form of the second-order observer
    p' = v + 2 w e, v' = w^2 e with e = p - p_hat) whose gains are recomputed from each step dt:
    theta = exp(-w dt), alpha = 1 - theta^2, beta = (1 - theta)^2.  It follows a constant velocity
    without error (type 2), low-passes the quantisation noise at about ``bandwidth_hz`` and, in the
    loop's band, delays the velocity by about 2 / (2 pi bandwidth_hz) (8 ms at the default 40 Hz).

    A sample with dt <= 0 (a repeated or reordered timestamp) is ignored; a gap longer than
    ``reset_gap_s``, forward or backward (the rig's clock restarted), restarts the filter at the new sample
    with velocity 0.
    """

    def __init__(self, bandwidth_hz: float, reset_gap_s: float = 0.1):
        if not (math.isfinite(bandwidth_hz) and bandwidth_hz > 0):
            raise ValueError(f'bandwidth_hz must be finite and > 0, got {bandwidth_hz!r}')
        if not (math.isfinite(reset_gap_s) and reset_gap_s > 0):
            raise ValueError(f'reset_gap_s must be finite and > 0, got {reset_gap_s!r}')
        self.omega = 2.0 * math.pi * bandwidth_hz
        self.reset_gap_s = reset_gap_s
        self.reset()

    def reset(self) -> None:
        self.t = None
        self.p = 0.0
        self.v = 0.0
        self.ignored = 0   # samples with dt <= 0
        self.restarts = 0  # gaps > reset_gap_s

    def update(self, t: float, position: float) -> float:
        """Feed one sample, return the velocity estimate (position unit per second)."""
        if self.t is None:
            self.t, self.p, self.v = t, position, 0.0
            return 0.0
        dt = t - self.t
        if abs(dt) > self.reset_gap_s:       # a gap, or the device's clock went back (a rig restart)
            self.restarts += 1
            self.t, self.p, self.v = t, position, 0.0
            return 0.0
        if not dt > 0.0:
            self.ignored += 1
            return self.v
        theta = math.exp(-self.omega * dt)
        alpha = 1.0 - theta * theta
        beta = (1.0 - theta) * (1.0 - theta)
        pred = self.p + self.v * dt
        r = position - pred
        self.p = pred + alpha * r
        self.v = self.v + beta * r / dt
        self.t = t
        return self.v


class ClockMap:
    """
    Map a frame's timestamp (the interface's or the device's clock) onto the host clock.

    offset = min over recent frames of (arrival - frame timestamp): the frame that travelled fastest
    bounds the offset, so the mapped stamp is the measurement time plus the smallest transport
    latency seen, never the arrival time of a delayed frame.  The estimate creeps up slowly
    (``drift_per_frame``) to follow clock drift; a disagreement larger than ``jump_s`` (a device
    restart, a host clock step) restarts it.  Works whether frame timestamps are host epoch times
    (socketcan, virtual) or a device's own clock (serial: milliseconds since the rig started).
    """

    def __init__(self, jump_s: float = 0.5, drift_per_frame: float = 1e-4):
        self.jump_s = jump_s
        self.drift = drift_per_frame
        self.offset = None
        self.restarts = 0

    def stamp(self, frame_ts: float, arrival: float) -> float:
        d = arrival - frame_ts
        if self.offset is None:
            self.offset = d
        elif abs(d - self.offset) > self.jump_s:
            self.offset = d
            self.restarts += 1
        elif d < self.offset:
            self.offset = d
        else:
            self.offset += (d - self.offset) * self.drift
        return frame_ts + self.offset


class FixedRate:
    """
    Deadlines every ``period_s`` on CLOCK_MONOTONIC from ``start`` (default: now).

    ``wait()`` advances the deadline by one period and sleeps until it; it returns False as soon as
    ``stop`` is set.  A loop more than ``max_lag_s`` behind drops the lost time (counted in
    ``overruns``) instead of racing through the missed periods.  ``deadline`` is the time the current
    iteration was due (its lateness is ``time.monotonic() - deadline``).
    """

    def __init__(self, period_s: float, stop: threading.Event, max_lag_s: float = 0.1,
                 start: float | None = None):
        self.period_s = period_s
        self.stop = stop
        self.max_lag_s = max_lag_s
        self.deadline = time.monotonic() if start is None else start
        self.overruns = 0

    def wait(self) -> bool:
        self.deadline += self.period_s
        now = time.monotonic()
        if self.deadline > now:
            if self.stop.wait(self.deadline - now):
                return False
        elif now - self.deadline > self.max_lag_s:
            self.overruns += 1
            self.deadline = now
        return not self.stop.is_set()
