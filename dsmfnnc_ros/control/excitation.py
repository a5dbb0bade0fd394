"""
Identification excitation: a small known force added to the law's, for ``dsmfnnc-identify``.

Off unless asked for (``ControlLoop.start_excitation``; the node's ``~/start_excitation`` service).  Two signals, one
period of each tabulated at 1 kHz and repeated (no arithmetic per tick beyond an index):

- ``multisine``: equal-amplitude sines on every multiple of 1/``period_s`` inside [f_lo, f_hi] (the band), with
  Schroeder phases (a low crest factor: more power for the same peak), scaled to peak ``amplitude_n``;
- ``prbs``: a seeded random binary sequence of +-``amplitude_n`` switching at most every 1 / (2 f_hi) s (its power
  spreads from 0 to about f_hi).

The loop adds it before saturation, so the force on the wire stays within ``force_limit_n``.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

SIGNALS = ('multisine', 'prbs')
TABLE_RATE_HZ = 1000.0
MAX_BAND_HZ = 50.0          # well below the loop's Nyquist rate at the shipped 500 Hz (the table is read per tick)


def check(signal: str, amplitude_n: float, band_hz: Sequence[float], period_s: float = 10.0) -> None:
    """Raise ValueError with the reason for settings no excitation can be built from (arithmetic only)."""
    if signal not in SIGNALS:
        raise ValueError(f'excitation_signal {signal!r}: one of {", ".join(SIGNALS)}')
    lo, hi = float(band_hz[0]), float(band_hz[1])
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi <= MAX_BAND_HZ):
        raise ValueError(f'excitation_band_hz [{lo:g}, {hi:g}]: needs 0 < low < high <= {MAX_BAND_HZ:g} Hz')
    if not (math.isfinite(amplitude_n) and amplitude_n >= 0.0):
        raise ValueError(f'excitation_amplitude_n must be >= 0, got {amplitude_n!r}')
    if signal == 'multisine' and math.floor(hi * period_s) < max(1, math.ceil(lo * period_s)):
        raise ValueError(f'excitation_band_hz [{lo:g}, {hi:g}] holds no multiple of 1/{period_s:g} Hz')


class Excitation:
    """One period of the signal; ``value(t_s)`` for the time since the start (s)."""

    def __init__(self, signal: str, amplitude_n: float, band_hz: Sequence[float], period_s: float = 10.0,
                 seed: int = 0):
        check(signal, amplitude_n, band_hz, period_s)
        lo, hi = float(band_hz[0]), float(band_hz[1])
        n = int(round(period_s * TABLE_RATE_HZ))
        t = np.arange(n) / TABLE_RATE_HZ
        if signal == 'multisine':
            k = np.arange(max(1, math.ceil(lo * period_s)), math.floor(hi * period_s) + 1)
            phases = -math.pi * k * (k - 1) / k.size          # Schroeder
            wave = np.zeros(n)
            for kk, ph in zip(k, phases):                     # one period of each line (no n x K array)
                wave += np.sin(2 * math.pi * kk / period_s * t + ph)
        else:
            hold = max(1, int(TABLE_RATE_HZ / (2.0 * hi)))
            bits = np.random.default_rng(seed).integers(0, 2, size=-(-n // hold)) * 2.0 - 1.0
            wave = np.repeat(bits, hold)[:n]
        peak = float(np.max(np.abs(wave)))
        self.table = (wave / peak * amplitude_n if peak > 0 else wave * 0.0).tolist()
        self.signal = signal
        self.amplitude_n = float(amplitude_n)
        self.band_hz = (lo, hi)

    def value(self, t_s: float) -> float:
        if t_s < 0.0:
            return 0.0
        return self.table[int(t_s * TABLE_RATE_HZ) % len(self.table)]
