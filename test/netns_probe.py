"""
A probe process for the two-host tests: records topics as JSON lines on stdout, or echoes / sends pings.

Run inside a network namespace by ``twohost.TwoHosts.probe`` (the test process itself is in the root
namespace and cannot join the DDS network of the namespaces).  Discovery comes from the environment
the harness gives it (ROS_AUTOMATIC_DISCOVERY_RANGE, ROS_STATIC_PEERS, ROS_DOMAIN_ID).

Modes:

* ``--topic NAME KIND`` (repeatable; KIND: cmd, js, diag, bool): one JSON line per message,
  ``{"topic", "t" (time.monotonic at the callback), "w" (time.time at the callback), "src", "rx"
  (the writer's and the reader's DDS timestamps, ns, system clock), "d" (payload)}``;
* ``--echo``: republish every ``/twohost_ping`` on ``/twohost_pong``;
* ``--ping N``: once ``/twohost_pong`` answers, send N pings one after the other and print
  ``{"rtt_ms": [...]}``, then exit.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

from dsmfnnc_ros.dds import apply_transport_defaults

apply_transport_defaults()

import rclpy  # noqa: E402, I100
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import qos_profile_sensor_data, QoSDurabilityPolicy, QoSProfile  # noqa: E402

PING, PONG = '/twohost_ping', '/twohost_pong'


def _emit(obj: dict) -> None:
    sys.stdout.write(json.dumps(obj, separators=(',', ':')) + '\n')
    sys.stdout.flush()


def _payload(kind: str, msg):
    if kind == 'cmd':
        return list(msg.data)
    if kind == 'js':
        return {'stamp': msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, 'position': list(msg.position)}
    if kind == 'diag':
        return [{'name': s.name, 'level': int.from_bytes(s.level, 'little') if isinstance(s.level, bytes)
                 else int(s.level), 'message': s.message, 'values': {kv.key: kv.value for kv in s.values}}
                for s in msg.status]
    return bool(msg.data)


def _types():
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool, Float64MultiArray
    return {'cmd': Float64MultiArray, 'js': JointState, 'diag': DiagnosticArray, 'bool': Bool}


def _record(node: Node, name: str, kind: str) -> None:
    if kind == 'bool':      # the bridge's ~/drive_enabled is latched (transient local)
        qos = QoSProfile(depth=10, durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)
    elif kind == 'js':
        qos = qos_profile_sensor_data
    else:
        qos = QoSProfile(depth=1000)

    def cb(msg, info):
        _emit({'topic': name, 't': time.monotonic(), 'w': time.time(), 'src': int(info['source_timestamp']),
               'rx': int(info['received_timestamp']), 'd': _payload(kind, msg)})
    node.create_subscription(_types()[kind], name, cb, qos)


def _ping(node: Node, executor, n: int, timeout: float = 30.0) -> int:
    from std_msgs.msg import Float64MultiArray
    got: dict[int, float] = {}
    pub = node.create_publisher(Float64MultiArray, PING, QoSProfile(depth=10))
    node.create_subscription(Float64MultiArray, PONG, lambda m: got.setdefault(int(m.data[0]), time.perf_counter()),
                             QoSProfile(depth=10))
    end = time.monotonic() + timeout
    seq = -1
    while not got and time.monotonic() < end:          # warm-up until the echo answers (both ways matched)
        pub.publish(Float64MultiArray(data=[float(seq)]))
        for _ in range(10):
            executor.spin_once(timeout_sec=0.01)
        seq -= 1
    if not got:
        _emit({'error': f'no pong within {timeout} s'})
        return 1
    rtts = []
    for k in range(n):
        t0 = time.perf_counter()
        pub.publish(Float64MultiArray(data=[float(k)]))
        while k not in got and time.perf_counter() - t0 < 1.0:
            executor.spin_once(timeout_sec=0.001)
        if k in got:
            rtts.append((got[k] - t0) * 1e3)
        time.sleep(0.005)
    _emit({'rtt_ms': rtts, 'lost': n - len(rtts)})
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--topic', nargs=2, action='append', default=[], metavar=('NAME', 'KIND'))
    ap.add_argument('--echo', action='store_true')
    ap.add_argument('--ping', type=int, default=0)
    ap.add_argument('--name', default='twohost_probe')
    from rclpy.utilities import remove_ros_args
    args = ap.parse_args(remove_ros_args(sys.argv if argv is None else ['probe', *argv])[1:])
    rclpy.init()
    node = Node(args.name)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    code = 0
    try:
        for name, kind in args.topic:
            _record(node, name, kind)
        if args.echo:
            from std_msgs.msg import Float64MultiArray
            pong = node.create_publisher(Float64MultiArray, PONG, QoSProfile(depth=10))
            node.create_subscription(Float64MultiArray, PING, pong.publish, QoSProfile(depth=10))
        if args.ping:
            code = _ping(node, executor, args.ping)
        else:
            _emit({'ready': True, 't': time.monotonic()})
            executor.spin()
    except KeyboardInterrupt:
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
