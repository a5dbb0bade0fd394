"""
Bridge benchmark (not a test): can_bridge against the obvious relay, same traffic on the same link, one run.

    python bench/bench_bridge.py [--seconds 10] [--command-rate 500] [--rounds 2]

The link is the rehearsal one (``ptylink``: two pseudo-terminals and a relay process, python-can's ``serial``
interface), the rig is ``rig_emulator`` (1 kHz EncoderState frames, 100 Hz DriveStatus), and a command source
publishes ``[0.0]`` force commands at ``--command-rate`` on the command topic.  Measured in turn, each for
``--seconds`` after a warm-up: the BARE relay - a python-can ``Notifier`` callback decoding each frame with the
same DBC and publishing one JointState per frame, an rclpy subscription (executor) sending one DriveCommand frame
per command - and the real ``can_bridge`` (shipped config, serial interface).  Each in two phases: frames only (no
command source) and frames + commands.  Prints CPU (psutil, user + system, % of one core), the joint-state rate a
subscriber here receives, and the ratio bridge / bare (issue 18's target: <= 0.6).  ``--rounds`` alternates the two
(bare first, then the bridge first, ...: a shared VM's speed drifts within minutes) and prints each round's ratios
and their median.  Localhost discovery, a private ROS_DOMAIN_ID.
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

from dsmfnnc_ros.can.ptylink import PtyLinkProcess
from dsmfnnc_ros.proc import stop_processes

REPO = benchlib.REPO

BARE_RELAY = r"""
import sys, can, rclpy
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from dsmfnnc_ros.can.frames import EncoderSample, FrameMap
rclpy.init()
n = Node('bare_relay')
frames = FrameMap()
bus = can.Bus(interface='serial', channel=sys.argv[1])
pub = n.create_publisher(JointState, '/joint_states', 10)
m = JointState(name=['cart_joint', 'wedge_joint'])
counter = [0]
class Relay(can.Listener):
    def on_message_received(self, msg):
        d = frames.decode(msg)
        if isinstance(d, EncoderSample):
            m.header.stamp = n.get_clock().now().to_msg()
            m.position = [d.cart_m, d.wedge_rad]
            m.velocity = [0.0, 0.0]
            pub.publish(m)
notifier = can.Notifier(bus, [Relay()])
def on_command(msg):
    counter[0] = (counter[0] + 1) % 256
    bus.send(frames.encode_command(float(msg.data[0]), True, counter[0]))
n.create_subscription(Float64MultiArray, '/effort_controller/commands', on_command, qos_profile_sensor_data)
try:
    rclpy.spin(n)
except BaseException:
    pass
"""

COMMANDS = r"""
import sys, rclpy
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray
rclpy.init()
n = Node('bench_commands')
pub = n.create_publisher(Float64MultiArray, '/effort_controller/commands', 10)
msg = Float64MultiArray(data=[0.0])
n.create_timer(1.0 / float(sys.argv[1]), lambda: pub.publish(msg), clock=Clock(clock_type=ClockType.STEADY_TIME))
try:
    rclpy.spin(n)
except BaseException:
    pass
"""


class StateCounter:
    """Counts /joint_states in this process (the rate the relay or the bridge delivers)."""

    def __init__(self):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import JointState
        rclpy.init()
        self.node = rclpy.create_node('bench_state_counter')
        self.count = 0
        self.node.create_subscription(JointState, '/joint_states', self._cb, qos_profile_sensor_data)
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)
        self._run = True
        self.th = threading.Thread(target=self._spin, daemon=True)
        self.th.start()

    def _cb(self, _msg):
        self.count += 1

    def _spin(self):
        while self._run:
            self.ex.spin_once(timeout_sec=0.05)

    def close(self):
        import rclpy
        self._run = False
        self.th.join(2)
        self.node.destroy_node()
        rclpy.shutdown()


def cpu_share(proc, seconds, counter):
    import psutil
    ps = psutil.Process(proc.pid)
    c0, n0, t0 = ps.cpu_times(), counter.count, time.monotonic()
    time.sleep(seconds)
    c1, n1, t1 = ps.cpu_times(), counter.count, time.monotonic()
    return ((c1.user - c0.user) + (c1.system - c0.system)) / (t1 - t0) * 100.0, (n1 - n0) / (t1 - t0)


def main(argv=None):
    ap = argparse.ArgumentParser(description='can_bridge against the obvious relay on the same link')
    ap.add_argument('--seconds', type=float, default=10.0)
    ap.add_argument('--command-rate', type=float, default=500.0)
    ap.add_argument('--warmup', type=float, default=3.0)
    ap.add_argument('--rounds', type=int, default=2, help='bare and bridge measured this many times, alternated')
    a = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix='bench_bridge-'))
    print(f'ROS_DOMAIN_ID={os.environ["ROS_DOMAIN_ID"]} (localhost only); cores: {os.cpu_count()}; logs {tmp}')
    counter = StateCounter()
    link = PtyLinkProcess(tmp / 'link', env=benchlib.node_env())
    emu = benchlib.spawn(['-m', 'dsmfnnc_ros.can.rig_emulator', '--ros-args', '-p', 'interface:=serial',
                          '-p', f'channel:={link.path("rig")}'], open(tmp / 'rig_emulator.log', 'w'))
    ratios = []
    try:
        time.sleep(1.0)
        bridge_args = ['-m', 'dsmfnnc_ros.can.bridge_node', '--ros-args', '--params-file',
                       str(REPO / 'config' / 'can_bridge.yaml'), '-p', 'interface:=serial',
                       '-p', f'channel:={link.path("bridge")}']
        for rnd in range(a.rounds):
            ratios.append(_round(a, rnd, tmp, counter, link, bridge_args))
    finally:
        stop_processes([emu])
        link.close()
        counter.close()
    if len(ratios) > 1:
        med_f = statistics.median(r[0] for r in ratios)
        med_b = statistics.median(r[1] for r in ratios)
        print(f'median of {len(ratios)} rounds: frames only {med_f:.2f}, frames + commands {med_b:.2f} (target <= 0.6)')


def _round(a, rnd, tmp, counter, link, bridge_args):
    """One round: bare and bridge (the order alternates by round); returns the two ratios bridge / bare."""
    results = {}
    order = (('bare', ['-c', BARE_RELAY, link.path('bridge')]), ('bridge', bridge_args))
    if rnd % 2:
        order = order[::-1]
    for label, args in order:
        proc = benchlib.spawn(args, open(tmp / f'{label}.log', 'w'))
        try:
            time.sleep(a.warmup)
            frames_only = cpu_share(proc, a.seconds, counter)
            cmd = benchlib.spawn(['-c', COMMANDS, str(a.command_rate)], open(tmp / f'commands-{label}.log', 'w'))
            try:
                time.sleep(a.warmup)
                both = cpu_share(proc, a.seconds, counter)
            finally:
                stop_processes([cmd])
        finally:
            stop_processes([proc])
        results[label] = (frames_only, both)
        print(f'{label:>7}: frames only CPU {frames_only[0]:5.1f} % ({frames_only[1]:6.1f} joint states/s)   '
              f'frames + {a.command_rate:g} Hz commands CPU {both[0]:5.1f} % ({both[1]:6.1f} joint states/s)')
        time.sleep(0.5)
    (bf, bb), (rf, rb) = results['bare'], results['bridge']
    print(f'  round {rnd + 1} ratio bridge / bare: frames only {rf[0] / bf[0]:.2f}, frames + commands '
          f'{rb[0] / bb[0]:.2f} (target <= 0.6)')
    return rf[0] / bf[0], rb[0] / bb[0]


if __name__ == '__main__':
    main()
