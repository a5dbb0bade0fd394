"""
Log-throttle benchmark (not a test): what a log line that is throttled away costs, rclpy's against ours.

    python bench/log_throttle.py [--calls 5000]

rclpy's ``throttle_duration_sec`` finds the caller's source line (``inspect``: file-system calls) before it decides
to drop the line; ``dsmfnnc_ros.node_common.LogThrottle`` decides first.  Prints the median of 5 rounds per call
for each, and for an rclpy debug line below the logger's level (the floor).  Localhost-only discovery on a private
ROS_DOMAIN_ID.
"""
from __future__ import annotations

import os
import random

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = os.environ.get('DSMFNNC_DOMAIN_ID') or str(random.randint(1, 100))

import argparse  # noqa: E402, I100
import statistics  # noqa: E402
import time  # noqa: E402

from dsmfnnc_ros.node_common import LogThrottle  # noqa: E402
import rclpy  # noqa: E402


def _per_call_us(fn, calls: int) -> float:
    rounds = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        rounds.append((time.perf_counter() - t0) / calls * 1e6)
    return statistics.median(rounds)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--calls', type=int, default=5000)
    calls = ap.parse_args().calls
    rclpy.init()
    node = rclpy.create_node('bench_log_throttle')
    log = node.get_logger()
    throttle = LogThrottle(3600.0)
    log.warning('the first line of each kind is printed once; every later one is throttled away')
    rclpy_us = _per_call_us(lambda: log.warning('rejected', throttle_duration_sec=3600.0), calls)

    def ours():
        if (suffix := throttle.due('rejected')) is not None:
            log.warning('rejected' + suffix)
    ours_us = _per_call_us(ours, calls)
    debug_us = _per_call_us(lambda: log.debug('below the level'), calls)
    print(f'a throttled-away line, per call ({calls} calls, median of 5 rounds):')
    print(f'  rclpy throttle_duration_sec   {rclpy_us:8.2f} us')
    print(f'  LogThrottle.due               {ours_us:8.2f} us')
    print(f'  rclpy debug below the level   {debug_us:8.2f} us')
    print(f'  at 5 rejections per 2 ms tick: rclpy {5 * rclpy_us / 20:.1f} % of the period, '
          f'LogThrottle {5 * ours_us / 20:.2f} %')
    node.destroy_node()
    rclpy.shutdown()


if __name__ == '__main__':
    main()
