"""
The rig's own configuration released after a hold: states flowing while the drive waits (issue 19).

Starts the HIL rehearsal of ``test/test_can_hil.py`` (rig_emulator, can_bridge, the controller on the shipped files
plus the rig's own configuration: the model filter) with the controller's commands remapped to a relay in this
process that passes them on only ``--hold-s`` after the first non-zero one (the controller has states then).  The
emulator holds x0 until the drive is enabled, so the controller sees the held plant for that long, as when its
commands reach the drive later than its states reach it (a DDS match under load).  Prints, per run, the force at
rest on the emulator's truth (3-9 s after the release: std and max |F|) and whether the controller was told the
drive was off before it was on (the model filter starts afresh at each state until the drive first applies the force:
``ControlLoop.measure_state``; told nothing, it cannot).  Localhost-only discovery on a private ROS_DOMAIN_ID.
Not a test.

    python bench/held_release.py [--hold-s 1.0] [--runs 2]

2026-12-25, --hold-s 1.0, told the drive was off first in every run: before the rule 0.930, 0.949 and 0.957 N max,
0.117-0.128 N std (one 0.6-0.9 N pulse per wedge count step, on the model filter's fallback); with it 0.054-0.061 N
max, 0.014 N std (3 runs).
"""
from __future__ import annotations

import argparse
import importlib
from pathlib import Path
import sys
import tempfile
import threading
import time

import numpy as np

TEST_DIR = Path(__file__).resolve().parents[1] / 'test'
sys.path.insert(0, str(TEST_DIR))
# the test environment first: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, a private domain id, the DDS defaults
importlib.import_module('conftest')
import test_can_hil as hil  # noqa: E402

HELD_TOPIC = '/held_commands'


class HeldRelay:
    """Pass the controller's commands from HELD_TOPIC to the bridge's topic ``hold_s`` after the first non-zero one."""

    def __init__(self, hold_s: float):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import qos_profile_sensor_data
        from std_msgs.msg import Float64MultiArray
        self.hold_s, self.first = hold_s, None
        self._context = rclpy.Context()
        rclpy.init(context=self._context)
        self.node = rclpy.create_node('held_relay', context=self._context)
        self._pub = self.node.create_publisher(Float64MultiArray, '/effort_controller/commands',
                                               qos_profile_sensor_data)
        self.node.create_subscription(Float64MultiArray, HELD_TOPIC, self._on_command, qos_profile_sensor_data)
        self._executor = SingleThreadedExecutor(context=self._context)
        self._executor.add_node(self.node)
        threading.Thread(target=self._executor.spin, daemon=True).start()

    def _on_command(self, msg) -> None:
        now = time.monotonic()
        if self.first is None and msg.data and msg.data[0] != 0.0:
            self.first = now
        if self.first is not None and now - self.first >= self.hold_s:
            self._pub.publish(msg)

    def close(self) -> None:
        self._executor.shutdown()
        self.node.destroy_node()
        self._context.try_shutdown()


def one_run(hold_s: float) -> tuple[float, float, bool]:
    """Return std and max |F| 3-9 s after the release, and whether the controller was told the drive was off first."""
    relay = HeldRelay(hold_s)
    tmp = Path(tempfile.mkdtemp(prefix='held_release_'))
    rig = hil.Rig(tmp, node_nice=0, controller_files=(hil.own_model_file(tmp / 'own.yaml'),))
    rig.controller_files += ['-r', f'/effort_controller/commands:={HELD_TOPIC}']
    try:
        t_rel = hil._close_loop(rig)
        time.sleep(9.5)
        force = np.array([r[3] for r in rig.truth_rows(t_rel + 3.0, t_rel + 9.0)])
        told = 'the drive is not enabled (yet)' in rig.controller.log_path.read_text()
        return float(force.std()), float(np.abs(force).max()), told
    finally:
        rig.close()
        relay.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--hold-s', type=float, default=1.0, help='the first command reaches the drive this late, s')
    ap.add_argument('--runs', type=int, default=2)
    a = ap.parse_args()
    for i in range(a.runs):
        std, peak, told = one_run(a.hold_s)
        print(f'run {i}: held {a.hold_s:g} s; at rest 3-9 s after the release: force std {std:.4f} N, max |F| '
              f'{peak:.3f} N; told the drive was off first: {told}', flush=True)


if __name__ == '__main__':
    main()
