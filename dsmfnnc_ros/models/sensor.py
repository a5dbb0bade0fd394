"""
Sensor model shared by the offline simulator and the sim_plant node.

Additive Gaussian noise and encoder quantisation on the position states, velocities by the plant (noise only).
"""
from __future__ import annotations

import numpy as np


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
