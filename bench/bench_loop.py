"""
Loop benchmark (not a test): the controller at rate_hz 1000 against a bare rclpy node, same load.

    python bench/bench_loop.py [--seconds 10] [--rate 1000]

Phase A: feeder (1 kHz joint states) + BARE node: subscribes the joint states, republishes the latest
one as a Float64MultiArray on a 1 kHz steady timer, nothing else.  Phase B: feeder + the real
``controller`` executable (shipped config, rate_hz = --rate).  Both measure their own loop with the
same ``LoopStats`` and report it on /diagnostics (1 s windows); CPU share by psutil on the measured
process.  Prints each and the ratios controller/bare, then one DSMFNNC step (5x5 rules) timed
in-process.  Runs with localhost-only discovery on a private ROS_DOMAIN_ID.
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path
import statistics
import tempfile
import threading
import time

import benchlib  # noqa: I100 - the network rule and the DDS defaults, before anything imports rclpy

from dsmfnnc_ros.proc import stop_processes

REPO = benchlib.REPO

FEEDER = r"""
import sys, rclpy
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
rclpy.init()
n = Node('bench_feeder')
pub = n.create_publisher(JointState, '/joint_states', 10)
m = JointState(name=['cart_joint', 'wedge_joint'], position=[0.01, 0.005], velocity=[0.0, 0.0])
def tick():
    m.header.stamp = n.get_clock().now().to_msg()
    pub.publish(m)
n.create_timer(1.0 / float(sys.argv[1]), tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
try:
    rclpy.spin(n)
except BaseException:
    pass
"""

BARE = r"""
import sys, time, rclpy
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from dsmfnnc_ros.node_common import LoopStats
rclpy.init()
n = Node('bench_bare')
rate = float(sys.argv[1])
stats = LoopStats(1.0 / rate)
latest = [0.0]
def on_js(msg):
    latest[0] = msg.position[0]
n.create_subscription(JointState, '/joint_states', on_js, qos_profile_sensor_data)
pub = n.create_publisher(Float64MultiArray, '/bench_bare/out', 10)
out = Float64MultiArray()
def tick():
    stats.tick(time.monotonic_ns())
    out.data = [latest[0]]
    pub.publish(out)
steady = Clock(clock_type=ClockType.STEADY_TIME)
n.create_timer(1.0 / rate, tick, clock=steady)
dpub = n.create_publisher(DiagnosticArray, '/diagnostics', 10)
def diag():
    w = stats.window()
    st = DiagnosticStatus(name='bench_bare: loop', values=[KeyValue(key='rate_hz_achieved', value=str(w['rate_hz'])),
        KeyValue(key='period_error_p99_ms', value=str(w['period_error_p99_ms']))])
    dpub.publish(DiagnosticArray(status=[st]))
n.create_timer(1.0, diag, clock=steady)
try:
    rclpy.spin(n)
except BaseException:
    pass
"""


class DiagListener:
    def __init__(self):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        rclpy.init()
        self.node = rclpy.create_node('bench_listener')
        self.items = []          # (t, name, {key: value})
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._cb, 10)
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)
        self._run = True
        self.th = threading.Thread(target=self._spin, daemon=True)
        self.th.start()

    def _spin(self):
        while self._run:
            self.ex.spin_once(timeout_sec=0.05)

    def _cb(self, msg):
        for st in msg.status:
            self.items.append((time.monotonic(), st.name, {kv.key: kv.value for kv in st.values}))

    def windows(self, prefix, t0, t1):
        return [v for t, name, v in self.items if name.startswith(prefix) and t0 <= t <= t1]

    def close(self):
        import rclpy
        self._run = False
        self.th.join(2)
        self.node.destroy_node()
        rclpy.shutdown()


def measure(proc, listener, prefix, seconds, warmup=3.0):
    import psutil
    ps = psutil.Process(proc.pid)
    time.sleep(warmup)
    if proc.poll() is not None:
        raise SystemExit(f'{prefix} exited early')
    c0 = ps.cpu_times()
    t0 = time.monotonic()
    time.sleep(seconds)
    c1 = ps.cpu_times()
    t1 = time.monotonic()
    cpu = ((c1.user - c0.user) + (c1.system - c0.system)) / (t1 - t0) * 100.0
    ws = listener.windows(prefix, t0 + 1.0, t1)
    if not ws:
        raise SystemExit(f'no diagnostics from {prefix}')
    rates = [float(w['rate_hz_achieved']) for w in ws]
    p99 = [float(w['period_error_p99_ms']) for w in ws]
    return {'rate_hz': statistics.median(rates), 'p99_ms': statistics.median(p99), 'cpu_pct': cpu,
            'windows': len(ws)}


def step_time_us(n=20000):
    import math

    from dsmfnnc_ros.control import build_controller
    from dsmfnnc_ros.params import defaults
    vals = defaults()
    assert vals['fnn_terms_s1'] == 5 and vals['fnn_terms_s1_dot'] == 5
    c = build_controller(vals)
    states = [(0.1 * math.sin(k * 1e-3), 0.05 * math.cos(k * 1e-3), 0.05 * math.sin(2e-3 * k), 0.1) for k in range(n)]
    for s in states[:500]:
        c.step(s, 0.001)
    per = []
    for s in states:
        t = time.perf_counter_ns()
        c.step(s, 0.001)
        per.append(time.perf_counter_ns() - t)
    per.sort()
    return per[len(per) // 2] * 1e-3, sum(per) / len(per) * 1e-3, per[int(0.99 * len(per))] * 1e-3


def main(argv=None):
    ap = argparse.ArgumentParser(description='controller vs bare rclpy node at 1 kHz')
    ap.add_argument('--seconds', type=float, default=10.0)
    ap.add_argument('--rate', type=float, default=1000.0)
    a = ap.parse_args(argv)
    print(f'ROS_DOMAIN_ID={os.environ["ROS_DOMAIN_ID"]} (localhost only); cores: {os.cpu_count()}')
    logdir = Path(tempfile.mkdtemp(prefix='bench_loop-'))
    listener = DiagListener()
    results = {}
    try:
        for label, args in (('bare', ['-c', BARE, str(a.rate)]),
                            ('controller', ['-m', 'dsmfnnc_ros.controller_node', '--ros-args', '--params-file',
                                            str(REPO / 'config' / 'controller.yaml'), '-p', f'rate_hz:={a.rate}'])):
            feeder = benchlib.spawn(['-c', FEEDER, '1000'], open(logdir / f'feeder-{label}.log', 'w'))
            proc = benchlib.spawn(args, open(logdir / f'{label}.log', 'w'))
            try:
                prefix = 'bench_bare' if label == 'bare' else 'dsmfnnc_controller'
                results[label] = measure(proc, listener, prefix, a.seconds)
            finally:
                stop_processes([proc])
                stop_processes([feeder])
            r = results[label]
            print(f'{label:>10}: rate {r["rate_hz"]:7.1f} Hz   p99 period error {r["p99_ms"]:6.3f} ms   '
                  f'CPU {r["cpu_pct"]:5.1f} % of one core   ({r["windows"]} windows)')
    finally:
        listener.close()
    b, c = results['bare'], results['controller']
    print(f'    ratios: rate {c["rate_hz"] / b["rate_hz"]:.3f} (target >= 0.99)   '
          f'CPU {c["cpu_pct"] / b["cpu_pct"]:.2f} (target <= 0.6)   '
          f'p99 period error {c["p99_ms"] / b["p99_ms"]:.2f} (target <= 1.5)')
    med, mean, p99 = step_time_us()
    print(f'DSMFNNC step (5x5 rules, in-process): median {med:.1f} us, mean {mean:.1f} us, p99 {p99:.1f} us '
          '(target <= 30 us)')
    print(f'logs: {logdir}')


if __name__ == '__main__':
    main()
