"""
The bridge's logic without ROS and without a bus (unit-tested directly).

``CommandGate``: the latest force command from ROS -> what each DriveCommand frame carries
(force 0 / enable 0 when the command is stale; after the drive latched a fault, enable 0 until the
drive has cleared it, then enable 1 again by itself (``auto_rearm``) or only after ``rearm()``).
``EncoderPipeline``: EncoderState samples -> (stamp on the host clock, positions, velocities), and
whether a sample is too old to publish.
"""
from __future__ import annotations

import math
from typing import Sequence

from .frames import counter_next, DRIVE_FAULT, EncoderSample
from .timing import ClockMap, FilteredDifferentiator


class CommandGate:
    """
    Times are seconds on one monotonic clock.

    A drive that reports a latched fault (watchdog) gets enable 0 frames, which clear its latch.
    ``auto_rearm`` True: once the drive no longer reports the fault and commands are fresh, frames
    carry enable 1 again (the loop recovers by itself after a link loss).  False: the gate latches the
    fault itself (``rearm_required``) and sends force 0 / enable 0 until ``rearm()`` is called.
    """

    def __init__(self, timeout_s: float, force_limit_n: float, counter_modulus: int = 256,
                 auto_rearm: bool = True):
        self.timeout_s = timeout_s
        self.force_limit_n = force_limit_n
        self.counter_modulus = counter_modulus
        self.auto_rearm = auto_rearm
        self.rearm_required = False
        self.counter = 0
        self.force = 0.0
        self.received_t: float | None = None
        self.was_fresh = False
        self.counters = dict.fromkeys(('commands_accepted', 'rejected_wrong_length', 'rejected_nonfinite',
                                       'commands_clamped', 'stale_events', 'rearm_frames', 'faults_seen',
                                       'rearms'), 0)
        self._fault_seen = False

    def accept(self, data: Sequence[float], now: float) -> str:
        """Take a ROS command ``data = [cart_force_N]``: '' if taken, else the rejection reason (counted)."""
        if len(data) != 1:
            self.counters['rejected_wrong_length'] += 1
            return f'expected 1 value [cart_force_N], got {len(data)}'
        f = float(data[0])
        if not math.isfinite(f):
            self.counters['rejected_nonfinite'] += 1
            return f'non-finite force {f!r}'
        if abs(f) > self.force_limit_n:
            self.counters['commands_clamped'] += 1
            f = math.copysign(self.force_limit_n, f)
        self.force = f
        self.received_t = now
        self.counters['commands_accepted'] += 1
        return ''

    def fresh(self, now: float) -> bool:
        return self.received_t is not None and now - self.received_t <= self.timeout_s

    def next_frame(self, now: float, drive_state: int | None = None) -> tuple[float, bool, int]:
        """(force_N, enable, counter) of the next DriveCommand; the counter advances every call."""
        fresh = self.fresh(now)
        if self.was_fresh and not fresh:
            self.counters['stale_events'] += 1
        self.was_fresh = fresh
        self.counter = counter_next(self.counter, self.counter_modulus)
        if drive_state == DRIVE_FAULT:
            if not self._fault_seen:               # one count per fault episode
                self._fault_seen = True
                self.counters['faults_seen'] += 1
                if not self.auto_rearm:
                    self.rearm_required = True
        elif drive_state is not None:              # the drive says no fault (a stale status proves nothing)
            self._fault_seen = False
        if not fresh or self.rearm_required:
            return 0.0, False, self.counter
        if drive_state == DRIVE_FAULT:             # a latched fault clears only with enable = 0
            self.counters['rearm_frames'] += 1
            return 0.0, False, self.counter
        return self.force, True, self.counter

    def rearm(self) -> str:
        """Operator re-arm after a latched fault (``auto_rearm`` False): a message saying what happens."""
        if not self.rearm_required:
            return 'no latched fault: nothing to re-arm'
        self.rearm_required = False
        self.counters['rearms'] += 1
        return 're-armed: the drive is enabled again by the next fresh command once it reports no fault'

    def zero_frame(self) -> tuple[float, bool, int]:
        self.counter = counter_next(self.counter, self.counter_modulus)
        return 0.0, False, self.counter


class EncoderPipeline:
    """
    EncoderState samples to stamped positions and velocities.

    ``max_age_s``: a sample whose age at arrival (arrival - its stamp on the host clock) exceeds this
    is *late*: it still feeds the differentiators (velocity stays continuous) but must not be
    published as the current state.  The stamp is the measurement time plus the smallest transport
    latency seen (``ClockMap``), so the age is the extra delay of this frame: ~0 in steady flow, the
    backlog's length for frames that queued in an adapter or a tty during a reconnect.  0 disables.
    """

    def __init__(self, bandwidth_hz: float, reset_gap_s: float, max_age_s: float = 0.0):
        self.clock = ClockMap()
        self.cart = FilteredDifferentiator(bandwidth_hz, reset_gap_s)
        self.wedge = FilteredDifferentiator(bandwidth_hz, reset_gap_s)
        self.max_age_s = max_age_s
        self.late = 0
        self.last_age_s = 0.0         # age of the sample of the last ``update``
        self.age_max_s = 0.0          # largest age since the last ``take_age_max``

    def update(self, s: EncoderSample, arrival: float) -> tuple[float, float, float, float, float]:
        """(stamp_s on the host clock, cart_m, cart_m_per_s, wedge_rad, wedge_rad_per_s)."""
        stamp = self.clock.stamp(s.timestamp, arrival)
        self.last_age_s = arrival - stamp
        if self.last_age_s > self.age_max_s:
            self.age_max_s = self.last_age_s
        return (stamp, s.cart_m, self.cart.update(s.timestamp, s.cart_m),
                s.wedge_rad, self.wedge.update(s.timestamp, s.wedge_rad))

    def is_late(self) -> bool:
        """Whether the sample of the last ``update`` is too old to publish (counted in ``late``)."""
        late = self.max_age_s > 0.0 and self.last_age_s > self.max_age_s
        self.late += late
        return late

    def restart_counters(self) -> dict[str, int]:
        """
        Return the restart counters for /diagnostics.

        For /diagnostics: ``encoder_clock_restarts`` (the frame-clock -> host-clock map restarted on
        a jump larger than its ``jump_s``: the rig restarted or a clock stepped),
        ``velocity_restarts`` (a gap longer than ``reset_gap_s`` between two samples restarted the
        velocity filter at 0) and ``velocity_samples_ignored`` (a sample with a repeated or older
        timestamp).  The cart and wedge filters see the same timestamps, so they count alike; the
        larger count is reported.
        """
        return {'encoder_clock_restarts': self.clock.restarts,
                'velocity_restarts': max(self.cart.restarts, self.wedge.restarts),
                'velocity_samples_ignored': max(self.cart.ignored, self.wedge.ignored)}

    def take_age_max(self) -> float:
        """Return the largest sample age since the previous call (for a diagnostics window), then reset."""
        a, self.age_max_s = self.age_max_s, 0.0
        return a
