"""
``dsmfnnc-record``: node ``dsmfnnc_record``, which writes a rosbag2 bag (MCAP storage) of an experiment.

    dsmfnnc-record --out DIR [--topic NAME ...] [--duration S] [--params-of NODE ...] [--ros-args ...]

Records ``DEFAULT_TOPICS`` (or the ``--topic`` list) as serialised CDR straight off the wire (raw subscriptions:
nothing is decoded or re-encoded), each topic from the moment a publisher of it appears, with that publisher's type
and offered QoS in the bag; the subscription is reliable / transient-local only where every publisher offers it (as
``ros2 bag record`` adapts). Log time = the middleware's receive timestamp (system clock, also under ``use_sim_time``:
it is taken as the message arrives, so the log times of two topics order them as they arrived; a lockstep bag relates
them to simulated time through ``/clock`` and the stamps). The subscriptions are drained every ``DRAIN_PERIOD_S``
outside the executor's wait set: one executor wake per message cost more than the rest of the recorder together. The
parameter set of each ``--params-of`` node (default the controller) is written once, as soon as its parameter services
answer, as an ``rcl_interfaces/msg/ParameterEvent`` listing every parameter on ``/dsmfnnc_record/parameters``; every
later accepted change is on ``/parameter_events``: a run can be reproduced from its bag. Stops on SIGINT/SIGTERM or
after ``--duration`` seconds (wall clock) and closes the bag; exits non-zero with a one-line reason when the bag
cannot be written (path, full disk) or a topic's type is unknown. The recorder is never on the control path: it only
subscribes.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import time

from dsmfnnc_ros.node_common import drained_group, run, StartupError, take_waiting_timed
from dsmfnnc_ros.params.controller import ALL_SPECS
from dsmfnnc_ros.record.bag import BagError, BagWriter, DEFAULT_CHUNK_PERIOD_S, qos_from_rmw
from rcl_interfaces.msg import Parameter, ParameterEvent
from rcl_interfaces.srv import GetParameters, ListParameters
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message

NODE_NAME = 'dsmfnnc_record'
#: topics of this package's interface whose type is known before anyone publishes them (names from the
#: controller's parameter defaults): subscribed at start, so that nothing published after the recorder started is
#: lost to discovery (a lockstep run starts at full speed)
KNOWN_TYPES = {'/joint_states': 'sensor_msgs/msg/JointState',
               ALL_SPECS['command_topic'].default: 'std_msgs/msg/Float64MultiArray',
               '/dsmfnnc_controller/signals': 'std_msgs/msg/Float64MultiArray',
               ALL_SPECS['actuator_enabled_topic'].default: 'std_msgs/msg/Bool',
               '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
               '/parameter_events': 'rcl_interfaces/msg/ParameterEvent', '/rosout': 'rcl_interfaces/msg/Log',
               '/clock': 'rosgraph_msgs/msg/Clock'}
#: recorded unless --topic says otherwise: the known topics but the clock (only lockstep runs have one)
DEFAULT_TOPICS = tuple(t for t in KNOWN_TYPES if t != '/clock')
#: the QoS a known topic's publishers offer in this package (drive_enabled is latched)
KNOWN_LATCHED = {ALL_SPECS['actuator_enabled_topic'].default}
PARAMETERS_TOPIC = '/dsmfnnc_record/parameters'
PARAMETERS_TYPE = 'rcl_interfaces/msg/ParameterEvent'
DISCOVERY_PERIOD_S = 0.1
#: period of draining the subscriptions (wall-clock mode), s; their history (depth 1000) holds far more than that
DRAIN_PERIOD_S = 0.02


def message_class(msgtype: str):
    """Import the Python class of ``pkg/msg/Type``; raise BagError when it cannot be imported."""
    try:
        pkg, kind, name = msgtype.split('/')
        return getattr(importlib.import_module(f'{pkg}.{kind}'), name)
    except (ValueError, ImportError, AttributeError):
        raise BagError(f'message type {msgtype}: no Python message package for it on this machine') from None


def subscription_qos(offered) -> QoSProfile:
    """Reliable / transient local only if every publisher offers it (a best-effort publisher needs best effort)."""
    reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
    latched = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


class RecorderNode(Node):
    def __init__(self, out: str, topics, duration_s: float | None, params_of, chunk_period_s: float, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        try:
            self.bag = BagWriter(out, chunk_period_s)
        except BagError as exc:
            raise StartupError(f'dsmfnnc-record: {exc}') from None
        self.exit_code = 0
        self.done = False
        self._wanted = [self.resolve_topic_name(t) for t in topics]
        self._subs: dict[str, object] = {}
        self._types: dict[str, str] = {}
        self._duration_s = duration_s
        self._t0 = time.monotonic()
        self._param_nodes = {n if n.startswith('/') else '/' + n: None for n in params_of}
        self._pending: dict[str, object] = {}
        self._drained = drained_group()
        self._seen: set[str] = set()            # topics with a message in the bag (logged once each)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(DISCOVERY_PERIOD_S, self._discover, clock=steady)
        self.create_timer(chunk_period_s, self._flush, clock=steady)
        self.create_timer(DRAIN_PERIOD_S, self._drain, clock=steady)
        self.get_logger().info(f'recording {", ".join(self._wanted)} to {out}'
                               + (f' for {duration_s:g} s' if duration_s else ''))

    # -- topics ---------------------------------------------------------------------------------------
    def _discover(self) -> None:
        if self.done:
            return
        if self._duration_s is not None and time.monotonic() - self._t0 >= self._duration_s:
            self.get_logger().info(f'--duration {self._duration_s:g} s reached')
            self.done = True
            return
        try:
            for topic in self._wanted:
                if topic not in self._subs:
                    self._subscribe(topic)
                elif topic not in self.bag.counts:
                    self._adapt(topic)
            self._snapshot_parameters()
        except BagError as exc:
            self._fail(str(exc))

    def _subscribe(self, topic: str) -> None:
        """Subscribe when a publisher shows its type and QoS, or at once for a topic of ``KNOWN_TYPES``."""
        infos = self.get_publishers_info_by_topic(topic)
        if infos:
            msgtype = infos[0].topic_type
            offered = [i.qos_profile for i in infos]
            qos = subscription_qos(offered)
        elif topic in KNOWN_TYPES:
            msgtype = KNOWN_TYPES[topic]
            qos = QoSProfile(depth=1000, durability=DurabilityPolicy.TRANSIENT_LOCAL if topic in KNOWN_LATCHED
                             else DurabilityPolicy.VOLATILE)
        else:
            return
        cls = message_class(msgtype)
        if infos:
            self.bag.add_topic(topic, msgtype, qos_from_rmw(offered))
        self._types[topic] = msgtype
        self._subs[topic] = self.create_subscription(cls, topic, _unused, qos, raw=True, callback_group=self._drained)
        self.get_logger().info(f'{topic} ({msgtype}): recording')

    def _adapt(self, topic: str) -> None:
        """Take the QoS of a topic's publishers once they show up (subscribed before them; best effort needs it)."""
        infos = self.get_publishers_info_by_topic(topic)
        if not infos:
            return
        offered = [i.qos_profile for i in infos]
        self.bag.add_topic(topic, self._types[topic], qos_from_rmw(offered))
        wanted = subscription_qos(offered)
        sub = self._subs[topic]
        if wanted.reliability != sub.qos_profile.reliability or wanted.durability != sub.qos_profile.durability:
            self.destroy_subscription(sub)
            self._subs[topic] = self.create_subscription(message_class(self._types[topic]), topic, _unused, wanted,
                                                         raw=True, callback_group=self._drained)
            self.get_logger().info(f"{topic}: subscription changed to the publishers' QoS")

    def _drain(self) -> None:
        """
        Take every waiting message of every subscription: logged at its DDS receive time, published at its send time.

        As rosbag2 records them (MCAP ``log_time`` and ``publish_time``): the send times order what one machine's
        publishers sent as they sent it, where the receive times of two topics may cross.
        """
        if self.exit_code:                 # failed (the bag cannot be written); --duration ends with a last drain
            return
        try:
            for topic, sub in list(self._subs.items()):
                if topic not in self.bag.counts:   # subscribed before its publisher: adapt at its first message
                    first = next(take_waiting_timed(sub, raw=True), None)
                    if first is None:
                        continue
                    self._adapt(topic)             # may replace the subscription
                    if topic not in self.bag.counts:
                        self.bag.add_topic(topic, self._types[topic])
                    self._write(topic, *first)
                    sub = self._subs[topic]
                for raw, received_ns, source_ns in take_waiting_timed(sub, raw=True):
                    self._write(topic, raw, received_ns, source_ns)
                if topic not in self._seen and self.bag.counts.get(topic):
                    self._seen.add(topic)
                    self.get_logger().info(f'{topic}: first message recorded')
        except BagError as exc:
            self._fail(str(exc))

    def _write(self, topic: str, raw: bytes, received_ns: int, source_ns: int) -> None:
        log_ns = received_ns or time.time_ns()                  # 0: an rmw without the time
        self.bag.write(topic, log_ns, raw, publish_ns=source_ns or log_ns)

    def _flush(self) -> None:
        if not self.done:
            try:
                self.bag.flush()
            except (BagError, OSError) as exc:
                self._fail(str(exc))

    def _fail(self, reason: str) -> None:
        self.get_logger().error(f'{reason}: stopping')
        self.exit_code = 1
        self.done = True

    # -- the parameter set at start -----------------------------------------------------------------
    def _snapshot_parameters(self) -> None:
        for node, state in self._param_nodes.items():
            if state is not None:
                continue
            client = self._pending.get(node)
            if client is None:
                client = self._pending[node] = (self.create_client(ListParameters, f'{node}/list_parameters'),
                                                self.create_client(GetParameters, f'{node}/get_parameters'))
            if client[0].service_is_ready() and client[1].service_is_ready():
                self._param_nodes[node] = 'asked'
                future = client[0].call_async(ListParameters.Request())
                future.add_done_callback(lambda f, n=node: self._got_names(n, f))

    def _got_names(self, node: str, future) -> None:
        names = list(future.result().result.names)
        future2 = self._pending[node][1].call_async(GetParameters.Request(names=names))
        future2.add_done_callback(lambda f, n=node, k=names: self._got_values(n, k, f))

    def _got_values(self, node: str, names, future) -> None:
        values = future.result().values
        event = ParameterEvent(node=node, new_parameters=[Parameter(name=k, value=v) for k, v in zip(names, values)])
        event.stamp = self.get_clock().now().to_msg()
        try:
            if PARAMETERS_TOPIC not in self.bag.counts:
                self.bag.add_topic(PARAMETERS_TOPIC, PARAMETERS_TYPE)
            self.bag.write(PARAMETERS_TOPIC, time.time_ns(), serialize_message(event))
        except BagError as exc:
            self._fail(str(exc))
            return
        self._param_nodes[node] = 'recorded'
        self.get_logger().info(f'{node}: {len(names)} parameters recorded on {PARAMETERS_TOPIC}')

    def on_exit(self, executor) -> None:
        if self.exit_code == 0:
            self._drain()                           # what arrived since the last drain
        try:
            self.bag.close()
        except BagError as exc:
            self.get_logger().error(str(exc))
            self.exit_code = 1
            return
        counts = ', '.join(f'{t} {n}' for t, n in self.bag.counts.items())
        self.get_logger().info(f'bag {self.bag.path} closed: {counts or "no messages"}')


def _unused(_msg) -> None:
    """Never called: drained subscriptions are taken by ``RecorderNode._drain``."""


def parse_args(argv):
    ap = argparse.ArgumentParser(prog='dsmfnnc-record', description=__doc__.strip().splitlines()[0])
    ap.add_argument('--out', required=True, help='bag directory to create (must not exist)')
    ap.add_argument('--topic', action='append', help=f'topic to record (repeat; default: {" ".join(DEFAULT_TOPICS)})')
    ap.add_argument('--duration', type=float, default=None, help='stop after this many seconds (wall clock)')
    ap.add_argument('--params-of', action='append', help='node whose parameter set is recorded at start '
                    '(repeat; default /dsmfnnc_controller)')
    ap.add_argument('--chunk-period', type=float, default=DEFAULT_CHUNK_PERIOD_S,
                    help='seconds between MCAP chunks written to disk (the most a SIGKILL loses)')
    args = ap.parse_args(argv)
    if args.duration is not None and not args.duration > 0.0:
        ap.error(f'--duration must be > 0, got {args.duration}')
    if not args.chunk_period > 0.0:
        ap.error(f'--chunk-period must be > 0, got {args.chunk_period}')
    return args


def main(argv=None) -> int:
    from rclpy.utilities import remove_ros_args
    argv = sys.argv if argv is None else argv
    args = parse_args(remove_ros_args(argv)[1:])
    raise SystemExit(run(lambda: RecorderNode(args.out, args.topic or DEFAULT_TOPICS, args.duration,
                                              args.params_of or ['/dsmfnnc_controller'], args.chunk_period), argv))


if __name__ == '__main__':
    main()
