"""
Force bursts at equilibrium on the HIL rehearsal (docs/seesaw_analysis.md section 7).

Starts the three processes of ``test/test_can_hil.py`` (rig_emulator, can_bridge, controller over the
pty serial link, its ``Rig``), closes the loop from the paper's state and counts, on the emulator's
truth, the samples with |F| > 4 N after t = 3 s: one wedge count toggling kicks the hitting term, and
with the loop's latency that can grow into a burst of +-6-7 N.  ``--config DIR`` runs with the
controller.yaml / can_bridge.yaml of DIR instead of the shipped ones (e.g. another phi1 or
velocity_bandwidth_hz).  Localhost-only discovery on a private ROS_DOMAIN_ID.  Not a test.

    python bench/hil_bursts.py [--seconds 25] [--runs 2] [--config DIR]
"""
from __future__ import annotations

import argparse
import importlib
from pathlib import Path
import sys
import tempfile
import time

TEST_DIR = Path(__file__).resolve().parents[1] / 'test'
sys.path.insert(0, str(TEST_DIR))
# the test environment first: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, a private domain id, the DDS defaults
importlib.import_module('conftest')
import test_can_hil as hil  # noqa: E402

FORCE_BURST_N = 4.0


def one_run(seconds: float) -> tuple[int, float | None]:
    rig = hil.Rig(Path(tempfile.mkdtemp(prefix='hil_bursts_')))
    try:
        t_rel = hil._close_loop(rig)
        time.sleep(seconds)
        big = [r for r in rig.truth_rows(t_rel + 3.0) if abs(r[3]) > FORCE_BURST_N]
        return len(big), (big[0][0] - t_rel if big else None)
    finally:
        rig.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--seconds', type=float, default=25.0)
    ap.add_argument('--runs', type=int, default=2)
    ap.add_argument('--config', type=Path, help='directory with controller.yaml and can_bridge.yaml')
    a = ap.parse_args()
    if a.config is not None:
        hil.CONFIG = a.config
    for i in range(a.runs):
        n, first = one_run(a.seconds)
        print(f'run {i}: {n} samples with |F| > {FORCE_BURST_N:g} N in {a.seconds - 3:g} s; first burst '
              f'{"none" if first is None else f"{first:.1f} s after the release"}', flush=True)


if __name__ == '__main__':
    main()
