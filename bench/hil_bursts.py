"""
Force bursts at equilibrium on the HIL rehearsal (docs/seesaw_analysis.md section 7).

Starts the three processes of ``test/test_can_hil.py`` (rig_emulator, can_bridge, controller over the
pty serial link, its ``Rig``), closes the loop from the paper's state and counts, on the emulator's
truth, the samples with |F| > ``--threshold-n`` (issue 8's bar: 2 N) after t = 3 s, and the force's std and
peak there: one wedge count toggling kicks the hitting term, and with the loop's latency that grew into bursts
of +-6-7 N with the gains shipped before issue 8.  ``--config DIR`` runs with the
controller.yaml / can_bridge.yaml of DIR instead of the shipped ones (e.g. another phi1 or
velocity_bandwidth_hz).  ``--window S`` adds the force's std and peak per S seconds after the release (minutes at
rest: does it grow louder).  Localhost-only discovery on a private ROS_DOMAIN_ID.  Not a test.

    python bench/hil_bursts.py [--seconds 25] [--runs 2] [--threshold-n 2] [--config DIR] [--window 60]
"""
from __future__ import annotations

import argparse
import importlib
from pathlib import Path
import sys
import tempfile
import time

import numpy as np

TEST_DIR = Path(__file__).resolve().parents[1] / 'test'
sys.path.insert(0, str(TEST_DIR))
# the test environment first: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, a private domain id, the DDS defaults
importlib.import_module('conftest')
import test_can_hil as hil  # noqa: E402


def one_run(seconds: float, threshold_n: float, window_s: float = 0.0) -> tuple[int, float | None, float, float]:
    """
    Return the samples above the threshold after 3 s, the first after the release, std and max |F| after 3 s.

    With ``window_s`` it also prints the std and max |F| of every window after the release.
    """
    rig = hil.Rig(Path(tempfile.mkdtemp(prefix='hil_bursts_')))
    try:
        t_rel = hil._close_loop(rig)
        time.sleep(seconds)
        rows = rig.truth_rows(t_rel + 3.0)
        force = np.array([r[3] for r in rows])
        big = [r for r in rows if abs(r[3]) > threshold_n]
        if window_s > 0.0:
            t = np.array([r[0] for r in rows]) - t_rel
            for t0 in np.arange(0.0, seconds, window_s):
                f = force[(t >= t0) & (t < t0 + window_s)]
                if f.size:
                    print(f'  {t0:5.0f}-{t0 + window_s:4.0f} s: force std {f.std():.3f} N, max |F| '
                          f'{np.abs(f).max():.2f} N', flush=True)
        return len(big), (big[0][0] - t_rel if big else None), float(force.std()), float(np.abs(force).max())
    finally:
        rig.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--seconds', type=float, default=25.0)
    ap.add_argument('--runs', type=int, default=2)
    ap.add_argument('--threshold-n', type=float, default=2.0, help='|F| counted as a burst, N')
    ap.add_argument('--config', type=Path, help='directory with controller.yaml and can_bridge.yaml')
    ap.add_argument('--window', type=float, default=0.0, help='print std and peak per window of this many s')
    a = ap.parse_args()
    if a.config is not None:
        hil.CONFIG = a.config
    for i in range(a.runs):
        n, first, std, peak = one_run(a.seconds, a.threshold_n, a.window)
        print(f'run {i}: {n} samples with |F| > {a.threshold_n:g} N in {a.seconds - 3:g} s; first burst '
              f'{"none" if first is None else f"{first:.1f} s after the release"}; force std {std:.3f} N, '
              f'max |F| {peak:.2f} N', flush=True)


if __name__ == '__main__':
    main()
