"""
Sensor models shared by the offline simulator and the sim_plant node.

``SensorModel``: additive Gaussian noise and quantisation on the position states, velocities by the plant
(noise only).  ``RigSensor``: the seesaw rig's sensing path - integer encoder counts sampled at the encoder
frame rate, velocities by the CAN bridge's own differentiator.  ``ReplaySensor``: recorded samples.
"""
from __future__ import annotations

from collections import deque
import math

import numpy as np

from ..can.timing import FilteredDifferentiator

#: the CAN path measured end to end over the pty link (docs/can.md): an encoder step reaches the drive's command
#: 2.3-3.3 ms later.  Split as frame -> controller (bridge + one DDS hop) and tick -> drive (one DDS hop and the
#: bridge's 500 Hz command phase); with 1 kHz frames and 500 Hz ticks the newest frame is 0.3-1.3 ms old at a tick,
#: which with the 2 ms actuation gives the measured 2.3-3.3 ms.
RIG_MEASUREMENT_LATENCY_S = 0.0003
RIG_ACTUATION_DELAY_S = 0.002

#: the rig's encoders: cart 20000 counts/m (50 um), wedge 4096 lines x4 per turn (0.022 deg)
CART_COUNTS_PER_M = 20000.0
WEDGE_COUNTS_PER_RAD = 4096 * 4 / (2 * math.pi)


class SensorModel:
    """
    ``measure(x)`` -> what a sensor reports for the true state x (plant order).

    position_quantum: per-state quantum (0 = none), e.g. 1/20000 m for the cart encoder;
    noise_std: per-state standard deviation of additive white noise (0 = none).
    """

    def __init__(self, position_quantum=(0.0, 0.0, 0.0, 0.0), noise_std=(0.0, 0.0, 0.0, 0.0), seed: int = 0):
        self.quantum = np.asarray(position_quantum, dtype=float)
        self.noise_std = np.asarray(noise_std, dtype=float)
        if self.quantum.shape != (4,) or self.noise_std.shape != (4,):
            raise ValueError('position_quantum and noise_std need 4 entries (plant state order)')
        if (self.quantum < 0).any() or (self.noise_std < 0).any() or not np.isfinite(
                np.r_[self.quantum, self.noise_std]).all():
            raise ValueError('position_quantum and noise_std must be finite and >= 0')
        self.rng = np.random.default_rng(seed)
        self.active = bool(self.quantum.any() or self.noise_std.any())

    def measure(self, x: np.ndarray) -> np.ndarray:
        if not self.active:
            return x.copy()
        y = x + self.noise_std * self.rng.standard_normal(4) if self.noise_std.any() else x.copy()
        q = self.quantum
        for i in range(4):
            if q[i] > 0:
                y[i] = np.round(y[i] / q[i]) * q[i]
        return y


class ReplaySensor:
    """
    Recorded measurements instead of a sensor.

    ``measure(x)`` ignores the true state and returns the next recorded sample (plant order), or None where the record
    has none (a gap: the loop gets no state then). Replays a recorded run offline, faults and all, through
    ``simulate()``'s loop.
    """

    def __init__(self, samples):
        self.samples = list(samples)
        self.k = 0

    def measure(self, x):
        if self.k >= len(self.samples):
            raise IndexError(f'ReplaySensor: only {len(self.samples)} samples recorded')
        y = self.samples[self.k]
        self.k += 1
        return None if y is None else np.array(y, dtype=float)


class RigSensor:
    """
    The rig's sensing path, as the controller sees it through the CAN bridge (seesaw plant order).

    Every ``1 / encoder_rate_hz`` of simulated time (``observe``, called by ``simulate()`` at every physics
    step) the positions become integer counts the way the rig's frames carry them (``FrameMap``: counts =
    round(position * counts per unit), position = counts / counts per unit) and the velocities come from the
    bridge's ``FilteredDifferentiator`` (``velocity_bandwidth_hz``, ``velocity_reset_gap_s``) on those counts,
    one update per encoder frame.  ``measure`` returns the newest frame that has reached the controller:
    frames arrive ``latency_s`` after their sample time (the bridge and one DDS hop; ``RIG_MEASUREMENT_LATENCY_S``
    by the measurement over the pty link), and ``stamp_s`` is that frame's sample time (the bridge stamps a joint
    state with its frame's time).  No noise is added: a real encoder has none.  The other half of the CAN path,
    command -> drive, is ``SimConfig.actuation_delay_s``.
    """

    def __init__(self, cart_counts_per_m: float = CART_COUNTS_PER_M, wedge_counts_per_rad: float = WEDGE_COUNTS_PER_RAD,
                 encoder_rate_hz: float = 1000.0, velocity_bandwidth_hz: float = 40.0,
                 velocity_reset_gap_s: float = 0.1, position_indices: tuple[int, int] = (0, 2),
                 latency_s: float = 0.0):
        if not (math.isfinite(latency_s) and 0.0 <= latency_s <= 1.0):
            raise ValueError(f'latency_s must be in [0, 1] s, got {latency_s!r}')
        for name, v in (('cart_counts_per_m', cart_counts_per_m), ('wedge_counts_per_rad', wedge_counts_per_rad),
                        ('encoder_rate_hz', encoder_rate_hz)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f'{name} must be finite and > 0, got {v!r}')
        self.scales = (float(cart_counts_per_m), float(wedge_counts_per_rad))
        self.period_s = 1.0 / encoder_rate_hz
        self.position_indices = tuple(position_indices)
        self.velocity = tuple(FilteredDifferentiator(velocity_bandwidth_hz, velocity_reset_gap_s) for _ in range(2))
        self.latency_s = float(latency_s)
        self.samples = 0              # index of the next frame due
        self.latest: np.ndarray | None = None
        self.stamp_s: float | None = None            # sample time of ``latest``
        self._in_flight: deque = deque()             # (sample time, frame) not yet delivered
        self.t = 0.0

    @classmethod
    def for_plant(cls, plant, **kw) -> 'RigSensor':
        """Build the rig sensor on a seesaw plant's cart and wedge states; raise ValueError for another plant."""
        if not plant.name.startswith('seesaw'):
            raise ValueError(f"it models the seesaw rig's encoders, not a {plant.name}")
        roles = {jm.role: jm.position_index for jm in plant.joints}
        return cls(position_indices=(roles['cart'], roles['wedge']), **kw)

    def observe(self, t: float, x) -> None:
        """Take an encoder sample if one is due at simulated time ``t`` (s) for the true state ``x``; deliver frames."""
        self.t = t
        n = math.floor(t / self.period_s + 1e-9)       # the latest frame due by t
        if n < self.samples:
            self._deliver(t)
            return
        t_sample = n * self.period_s                   # (observed late, e.g. a lagging node: frames were lost)
        self.samples = n + 1
        y = np.zeros(4)
        for k, i in enumerate(self.position_indices):
            scale = self.scales[k]
            position = int(round(x[i] * scale)) / scale
            y[i] = position
            y[i + 1] = self.velocity[k].update(t_sample, position)
        self._in_flight.append((t_sample, y))
        self._deliver(t)

    def _deliver(self, t: float) -> None:
        q = self._in_flight
        while q and q[0][0] + self.latency_s <= t + 1e-12:
            self.stamp_s, self.latest = q.popleft()

    def measure(self, x) -> np.ndarray:
        """Return the latest encoder sample (the first ``observe`` takes one at once)."""
        if self.latest is None:
            if not self._in_flight:
                raise RuntimeError('RigSensor: measure before any observe (simulate() observes first)')
            return None                 # the first frame is still on its way
        return self.latest.copy()
