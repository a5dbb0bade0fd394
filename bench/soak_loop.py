"""
Soak (not a test): sim_plant + controller in closed loop for a long run, every diagnostics window kept.

    python bench/soak_loop.py [--seconds 480]

Prints the number of windows, the controller's stale events against the windows that reported one
(``stale_events_in_window``: a window in which the state went stale must say so), the rejection counters,
the lowest achieved loop rate and the law steps.  Localhost-only discovery on a private ROS_DOMAIN_ID.
"""
from __future__ import annotations

import os
import random

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = os.environ.get('DSMFNNC_DOMAIN_ID') or str(random.randint(1, 100))
from dsmfnnc_ros.dds import apply_transport_defaults  # noqa: E402

apply_transport_defaults()

import argparse  # noqa: E402, I100
from pathlib import Path  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from dsmfnnc_ros.proc import stop_processes  # noqa: E402
import rclpy  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--seconds', type=float, default=480.0)
    a = ap.parse_args()
    rclpy.init()
    node = rclpy.create_node('soak_probe')
    windows = []

    def on_diag(msg):
        for st in msg.status:
            if st.name.startswith('dsmfnnc_controller'):
                windows.append((st.level, st.message, {kv.key: kv.value for kv in st.values}))
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 50)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO)] + [os.environ.get('PYTHONPATH', '')]))
    logs = [open(f'/tmp/soak_{name}.log', 'w') for name in ('sim_plant', 'controller')]
    procs = [subprocess.Popen([sys.executable, '-m', module, '--ros-args', '--params-file', str(REPO / 'config' / cfg)],
                              env=env, stdout=log, stderr=subprocess.STDOUT)
             for (module, cfg), log in zip((('sim_plant_node.node', 'sim_plant.yaml'),
                                            ('dsmfnnc_ros.controller_node', 'controller.yaml')), logs)]
    t_end = time.monotonic() + a.seconds
    try:
        while time.monotonic() < t_end:
            rclpy.spin_once(node, timeout_sec=0.1)
    finally:
        stop_processes(procs[::-1])
    node.destroy_node()
    rclpy.shutdown()
    if not windows:
        print('no diagnostics from the controller')
        return 1
    last = windows[-1][2]
    in_window = sum(int(w[2].get('stale_events_in_window', 0)) for w in windows)
    saying = sum(1 for w in windows if 'stale' in w[1])
    levels = sorted({int.from_bytes(w[0], 'little') for w in windows})
    print(f'{a.seconds:g} s: {len(windows)} windows, levels {levels}')
    print(f'stale_events {last["stale_events"]}, sum of stale_events_in_window {in_window}, windows saying stale '
          f'{saying}; steps {last["steps"]}, core_errors {last["core_errors"]}')
    print('rejected: ' + ', '.join(f'{k} {v}' for k, v in last.items() if k.startswith('rejected')))
    print(f'lowest achieved rate {min(float(w[2]["rate_hz_achieved"]) for w in windows[3:]):.0f} Hz')
    return 0


if __name__ == '__main__':
    sys.exit(main())
