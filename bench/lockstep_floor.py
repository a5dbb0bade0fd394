"""
The floor of any two-process lockstep through rclpy: a bare ping-pong, one message each way a step, no work.

Two processes (this one and a child started with ``--role pong``), each waiting on a wait set of its own
(``loop_thread.SubscriptionWaiter``, the controller's and sim_plant's lockstep path) and publishing serialized bytes
(as ``dsmfnnc_ros.cdr`` does): the least a step of sim_plant + controller in lockstep can cost through ROS, against
the same closed loop offline (``bench/lockstep.py``'s ``offline_s``) timed in the same run.  If the floor alone takes
more than issue 18's 2x of the offline run, no lockstep design with one DDS hop each way a step meets it on this
machine.  Not a test.

    python bench/lockstep_floor.py [--steps 5000] [--runs 3]

Every process runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a private ROS_DOMAIN_ID (benchlib).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import benchlib  # noqa: F401 - the network rule and the DDS defaults, before anything imports rclpy
import psutil

WAIT_NS = 1_000_000_000


def _endpoints(name: str, sub_topic: str, pub_topic: str):
    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray

    from dsmfnnc_ros.cdr import force_command_cdr
    from dsmfnnc_ros.loop_thread import SubscriptionWaiter
    rclpy.init()
    node = rclpy.create_node(name)
    qos = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE)
    sub = node.create_subscription(Float64MultiArray, sub_topic, lambda _m: None, qos)
    pub = node.create_publisher(Float64MultiArray, pub_topic, qos)
    return node, pub, SubscriptionWaiter(node, sub), force_command_cdr(1.0)


def _take_all(waiter) -> list:
    return list(waiter.take(raw=True))


def pong() -> None:
    """Answer every ping with one message, until no ping came for 10 s."""
    node, pub, waiter, payload = _endpoints('lockstep_floor_pong', 'floor_ping', 'floor_pong')
    idle_since = time.monotonic()
    while time.monotonic() - idle_since < 10.0:
        if waiter.wait(WAIT_NS):
            for _ in _take_all(waiter):
                pub.publish(payload)
            idle_since = time.monotonic()


def matched_pinger():
    """Return ``ping(steps)``: the wall time of ``steps`` round trips, once a first ping was answered (the match)."""
    node, pub, waiter, payload = _endpoints('lockstep_floor_ping', 'floor_pong', 'floor_ping')
    deadline = time.monotonic() + 20.0
    while True:                                 # until matched: a ping answered
        pub.publish(payload)
        if waiter.wait(100_000_000) and _take_all(waiter):
            break
        if time.monotonic() > deadline:
            raise SystemExit('no answer from the pong process within 20 s')

    def ping(steps: int) -> float:
        time.sleep(0.2)
        _take_all(waiter)
        t0 = time.perf_counter()
        for _ in range(steps):
            pub.publish(payload)
            got = 0
            while not got:
                if not waiter.wait(WAIT_NS):
                    raise SystemExit('a ping went unanswered for 1 s')
                got = len(_take_all(waiter))
        return time.perf_counter() - t0
    return ping


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--steps', type=int, default=5000, help='round trips a run (10 s at 500 Hz: 5000)')
    ap.add_argument('--runs', type=int, default=3)
    ap.add_argument('--role', choices=['ping', 'pong'], default='ping', help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.role == 'pong':
        pong()
        return
    from lockstep import offline_s
    seconds = args.steps / 500.0
    env = dict(benchlib.node_env(), DSMFNNC_DOMAIN_ID=os.environ['ROS_DOMAIN_ID'])     # the child's benchlib: ours
    child = subprocess.Popen([sys.executable, __file__, '--role', 'pong'], env=env)
    try:
        proc = psutil.Process(child.pid)
        ping = matched_pinger()
        for k in range(args.runs):
            off = offline_s(seconds)
            c0 = sum(proc.cpu_times()[:2])
            me0 = sum(psutil.Process().cpu_times()[:2])
            floor = ping(args.steps)
            c1 = sum(proc.cpu_times()[:2])
            me1 = sum(psutil.Process().cpu_times()[:2])
            print(f'run {k + 1}: {args.steps} round trips in {floor:.2f} s ({floor / args.steps * 1e6:.0f} us each; '
                  f'CPU ping {me1 - me0:.2f} s, pong {c1 - c0:.2f} s); offline closed loop of {seconds:g} s '
                  f'{off:.2f} s -> floor/offline {floor / off:.2f} (issue 18 target for the whole lockstep: <= 2)',
                  flush=True)
    finally:
        child.terminate()
        child.wait(15)


if __name__ == '__main__':
    main()
