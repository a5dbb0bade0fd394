"""
``dsmfnnc-live``: node ``dsmfnnc_live``, the loop served to the Foxglove app (desktop or browser) over WebSocket.

    dsmfnnc-live [--port 8765] [--host 127.0.0.1] [--rate-hz 50] [--topic NAME ...] [--node /dsmfnnc_controller]
                 [--ros-args ...]

Open ``ws://HOST:PORT`` in the app ("Open connection" > Foxglove WebSocket) and the shipped layout
(``config/foxglove/dsmfnnc.json``).  Served:

- every topic of ``DEFAULT_TOPICS`` (or ``--topic``) as it is on the wire: serialised CDR with its ROS 2 message
  definition (``ros2msg``), the same channels and schemas as a ``dsmfnnc-record`` bag, so one layout opens both;
- the named views (``views.py``): ``/dsmfnnc_live/state`` (x_m, theta_deg, ...), ``/dsmfnnc_live/force``
  (force_n) and ``/dsmfnnc_live/signals`` (s1, k_hat_n, u_n, ...), JSON with units in the schema;
- the parameters of ``--node`` (``/dsmfnnc_controller.force_limit_n``), kept up to date from ``/parameter_events``;
  a set from the app's parameter panel goes through the controller's own validation (``parameters.py``);
- a status message in the app when a node's diagnostics turn WARN or ERROR, replaced when their message changes
  (removed when they are OK again).

The fast topics (the joint states, the commands, the signals and any ``--topic`` not in ``EVENT_TOPICS``) are
decimated to ``rate_hz`` (a parameter, live): depth-1 subscriptions outside the executor's wait set, drained every
1/rate_hz, so each period sends the newest message and the node's cost does not grow with the loop's rate.  The
event topics (diagnostics, parameter events, the drive state, rosout) go out whole.  A message's log time is its
publisher's send time (the DDS source timestamp; the receive time where the rmw gives none).  The node only
subscribes: it is never on the control path, and the server's sockets are the Foxglove SDK's own threads (a bounded
backlog per client), so a slow or stalled client costs the loop nothing.  Needs the ``live``
extra (``pip install dsmfnnc_ros[live]``: foxglove-sdk).
"""
from __future__ import annotations

import argparse
import sys
import threading
import time
from typing import Any

from dsmfnnc_ros.commission.rig_client import parameter_value, to_parameter_value
from dsmfnnc_ros.live import views
from dsmfnnc_ros.live.parameters import ParameterBridge
from dsmfnnc_ros.node_common import drained_group, run, StartupError, take_waiting_timed
from dsmfnnc_ros.params.controller import ALL_SPECS
from dsmfnnc_ros.record.recorder_node import KNOWN_LATCHED, KNOWN_TYPES, message_class, subscription_qos
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

NODE_NAME = 'dsmfnnc_live'
COMMAND_TOPIC = ALL_SPECS['command_topic'].default
SIGNALS_TOPIC = '/dsmfnnc_controller/signals'
DRIVE_TOPIC = ALL_SPECS['actuator_enabled_topic'].default
#: the recorder's known topics (their types known before anyone publishes them) but the log and the clock
DEFAULT_TOPICS = tuple(t for t in KNOWN_TYPES if t not in ('/rosout', '/clock'))
#: topics with a named view (views.py)
VIEW_SOURCES = {'/joint_states', COMMAND_TOPIC, SIGNALS_TOPIC}
#: topics forwarded whole (every message); all others are decimated to rate_hz
EVENT_TOPICS = {'/diagnostics', '/parameter_events', DRIVE_TOPIC, '/rosout'}
EVENT_DEPTH = 100
DEFAULT_RATE_HZ = 50.0
DISCOVERY_PERIOD_S = 0.5
UNKNOWN_TOPIC_WARN_S = 5.0
SERVICE_TIMEOUT_S = 5.0
LEVEL_NAMES = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}


def _unused(_msg) -> None:
    """Never called: drained subscriptions are taken by ``LiveNode._drain``."""


def ros2msg_schema(msgtype: str) -> bytes:
    """Return the ROS 2 Jazzy message definition of ``msgtype`` with its dependencies, as rosbag2 writes it."""
    from rosbags.typesys import get_typestore, Stores
    return get_typestore(Stores.ROS2_JAZZY).generate_msgdef(msgtype, ros_version=2)[0].encode()


class LiveNode(Node):
    def __init__(self, host: str, port: int, topics, rate_hz: float, controller: str, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        import foxglove
        from foxglove import Channel, Context, Schema
        from foxglove.websocket import Capability
        self.exit_code = 0
        self._foxglove, self._Channel, self._Schema = foxglove, Channel, Schema
        self._fox_context = Context()
        self._controller = controller if controller.startswith('/') else '/' + controller
        self._params: dict[str, dict[str, Any]] = {}        # node -> {name: value}: the cache the app reads
        self._params_lock = threading.Lock()
        self._params_asked = False
        self._bridge = ParameterBridge(self._read_params, self._write_params, self._status)
        from rcl_interfaces.srv import GetParameters, ListParameters, SetParameters
        self._list_client = self.create_client(ListParameters, f'{self._controller}/list_parameters')
        self._get_client = self.create_client(GetParameters, f'{self._controller}/get_parameters')
        self._set_client = self.create_client(SetParameters, f'{self._controller}/set_parameters')
        try:
            self.server = foxglove.start_server(
                name='dsmfnnc_live', host=host, port=port, capabilities=[Capability.Parameters],
                server_listener=self._bridge, supported_encodings=['json', 'cdr'], context=self._fox_context)
        except (RuntimeError, OverflowError, TypeError) as exc:
            raise StartupError(f'dsmfnnc-live: cannot serve on {host}:{port}: '
                               f'{str(exc).replace("FoxgloveError: ", "")}') from None
        self.port = self.server.port
        self._views = {name: Channel(name, schema=Schema(name=schema['title'], encoding='jsonschema',
                                                         data=_json(schema).encode()), message_encoding='json',
                                     context=self._fox_context)
                       for name, schema in views.VIEW_SCHEMAS.items()}
        self._wanted = [self.resolve_topic_name(t) for t in topics]
        self._subs: dict[str, Any] = {}
        self._channels: dict[str, Any] = {}
        self._types: dict[str, str] = {}
        self._t0 = time.monotonic()
        self._warned: set[str] = set()
        self._levels: dict[str, tuple[int, str]] = {}     # per status name: (level, message) last shown
        self._drained = drained_group()
        self._joints = (ALL_SPECS['cart_joint'].default, ALL_SPECS['wedge_joint'].default)
        self.sent = 0
        rate_descriptor = ParameterDescriptor(description='rate of the decimated topics and views, Hz (live); '
                                              'range [0.5, 1000]')
        rate_hz = self.declare_parameter('rate_hz', float(rate_hz), rate_descriptor).value
        if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float)) or not 0.5 <= rate_hz <= 1000.0:
            raise StartupError(f'dsmfnnc-live: rate_hz must be in [0.5, 1000], got {rate_hz!r}')
        self.add_on_set_parameters_callback(self._on_set)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._steady = steady
        self.create_timer(DISCOVERY_PERIOD_S, self._discover, clock=steady)
        self._drain_timer = self.create_timer(1.0 / rate_hz, self._drain, clock=steady)
        self._discover()
        self.get_logger().info(f'serving {", ".join(self._wanted)} and the named views at ws://{host}:{self.port} '
                               f'({rate_hz:g} Hz); parameters of {self._controller}')

    # -- parameters of this node ----------------------------------------------------------------------
    def _on_set(self, params) -> SetParametersResult:
        for p in params:
            if p.name == 'rate_hz':
                v = p.value
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.5 <= float(v) <= 1000.0:
                    return SetParametersResult(successful=False, reason=f'rate_hz must be in [0.5, 1000], got {v!r}')
                self.destroy_timer(self._drain_timer)
                self._drain_timer = self.create_timer(1.0 / float(v), self._drain, clock=self._steady)
        return SetParametersResult(successful=True)

    # -- topics ---------------------------------------------------------------------------------------
    def _discover(self) -> None:
        for topic in self._wanted:
            if topic not in self._subs:
                self._subscribe(topic)
        if not self._params_asked:
            self._ask_parameters()

    def _subscribe(self, topic: str) -> None:
        infos = self.get_publishers_info_by_topic(topic)
        msgtype = infos[0].topic_type if infos else KNOWN_TYPES.get(topic)
        if msgtype is None:
            if topic not in self._warned and time.monotonic() - self._t0 > UNKNOWN_TOPIC_WARN_S:
                self._warned.add(topic)
                self.get_logger().warn(f'{topic}: no publisher yet and not a topic of this package: served once one '
                                       'appears (its type comes from it)')
            return
        try:
            cls = message_class(msgtype)
            schema = ros2msg_schema(msgtype)
        except Exception as exc:             # a type without its Python package or definition here
            if topic not in self._warned:
                self._warned.add(topic)
                self.get_logger().error(f'{topic} ({msgtype}): cannot be served: {exc}')
            return
        if topic in EVENT_TOPICS:              # the publishers' QoS, as the recorder takes it
            if infos:
                qos = subscription_qos([i.qos_profile for i in infos])
                qos.depth = EVENT_DEPTH
            else:
                qos = QoSProfile(depth=EVENT_DEPTH, durability=DurabilityPolicy.TRANSIENT_LOCAL
                                 if topic in KNOWN_LATCHED else DurabilityPolicy.VOLATILE)
        else:                               # decimated: the newest only, best effort (accepts any publisher)
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
        self._types[topic] = msgtype
        self._channels[topic] = self._Channel(topic, schema=self._Schema(name=msgtype, encoding='ros2msg',
                                                                         data=schema),
                                              message_encoding='cdr', context=self._fox_context)
        self._subs[topic] = self.create_subscription(cls, topic, _unused, qos, raw=True, callback_group=self._drained)
        self.get_logger().info(f'{topic} ({msgtype}): served' + ('' if topic in EVENT_TOPICS else ', decimated'))

    def _drain(self) -> None:
        """Send the newest message of each decimated topic and every waiting message of the event topics."""
        from rclpy.serialization import deserialize_message
        for topic, sub in self._subs.items():
            channel = self._channels[topic]
            taken = take_waiting_timed(sub, raw=True)
            if topic not in EVENT_TOPICS:      # one take: what arrives meanwhile is the next period's newest
                first = next(taken, None)
                taken = () if first is None else (first,)
            for raw, received_ns, source_ns in taken:
                log_ns = source_ns or received_ns or time.time_ns()
                channel.log(raw, log_time=log_ns)
                self.sent += 1
                if topic in VIEW_SOURCES or topic in ('/parameter_events', '/diagnostics'):
                    try:
                        msg = deserialize_message(raw, sub.msg_type)
                    except Exception:       # noqa: BLE001 - a message that does not decode is not shown
                        continue
                    self._view(topic, msg, log_ns)

    def _view(self, topic: str, msg, log_ns: int) -> None:
        if topic == '/joint_states':
            stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            view = views.state_view(stamp, msg.name, msg.position, msg.velocity, *self._joints)
            if view is not None:
                self._views[views.STATE_VIEW].log(view, log_time=log_ns)
        elif topic == COMMAND_TOPIC:
            view = views.force_view(msg.data)
            if view is not None:
                self._views[views.FORCE_VIEW].log(view, log_time=log_ns)
        elif topic == SIGNALS_TOPIC:
            self._views[views.SIGNALS_VIEW].log(views.signals_view([d.label for d in msg.layout.dim], msg.data),
                                                log_time=log_ns)
        elif topic == '/parameter_events':
            self._on_parameter_event(msg)
        elif topic == '/diagnostics':
            self._on_diagnostics(msg)

    # -- the controller's parameters --------------------------------------------------------------------
    def _ask_parameters(self) -> None:
        from rcl_interfaces.srv import GetParameters, ListParameters
        lister, getter = self._list_client, self._get_client
        if not (lister.service_is_ready() and getter.service_is_ready()):
            return
        self._params_asked = True

        def got_names(future):
            if future.result() is None:          # the node went away meanwhile: asked again when it is back
                self._params_asked = False
                return
            names = list(future.result().result.names)
            getter.call_async(GetParameters.Request(names=names)).add_done_callback(
                lambda f: got_values(names, f))

        def got_values(names, future):
            if future.result() is None:
                self._params_asked = False
                return
            values = {k: parameter_value(v) for k, v in zip(names, future.result().values)}
            with self._params_lock:
                self._params[self._controller] = values
            self.server.publish_parameter_values(self._bridge.values())
            self.get_logger().info(f'{self._controller}: {len(values)} parameters served')
        lister.call_async(ListParameters.Request()).add_done_callback(got_names)

    def _on_parameter_event(self, event) -> None:
        node = event.node if event.node.startswith('/') else '/' + event.node
        if node != self._controller:
            return
        changed = {p.name: parameter_value(p.value) for p in [*event.new_parameters, *event.changed_parameters]}
        with self._params_lock:
            cache = self._params.setdefault(node, {})
            cache.update(changed)
            for p in event.deleted_parameters:
                cache.pop(p.name, None)
        if changed:
            self.server.publish_parameter_values(self._bridge.values({f'{node}.{k}' for k in changed}))
        if 'cart_joint' in changed or 'wedge_joint' in changed:
            self._joints = (cache.get('cart_joint', self._joints[0]), cache.get('wedge_joint', self._joints[1]))

    def _read_params(self) -> dict[str, dict[str, Any]]:
        with self._params_lock:
            return {n: dict(v) for n, v in self._params.items()}

    def _write_params(self, node: str, values: dict[str, Any]) -> dict[str, str]:
        """Set ``values`` on ``node`` through its set_parameters service (from the SDK's thread; bounded)."""
        from rcl_interfaces.msg import Parameter as RosParameter
        from rcl_interfaces.srv import SetParameters
        if node != self._controller:             # only the controller's parameters are served
            return {k: f'{node} is not the node served (--node {self._controller})' for k in values}
        client = self._set_client                 # made on the executor's thread: none is made or destroyed here
        if not client.service_is_ready():
            return {k: f'{node}/set_parameters is not answering' for k in values}
        done = threading.Event()
        future = client.call_async(SetParameters.Request(parameters=[
            RosParameter(name=k, value=ros_value(v)) for k, v in values.items()]))
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(SERVICE_TIMEOUT_S) or future.result() is None:
            return {k: f'no answer from {node} within {SERVICE_TIMEOUT_S:g} s' for k in values}
        results = future.result().results
        out = {}
        for (name, value), r in zip(values.items(), results):
            out[name] = '' if r.successful else (r.reason or 'refused without a reason')
            if r.successful:                       # the event follows; the cache answers the app at once
                with self._params_lock:
                    self._params.setdefault(node, {})[name] = value
        return out

    def _status(self, text: str, level) -> None:
        self.get_logger().warn(text)
        self.server.publish_status(text, level)

    # -- diagnostics -> status messages in the app -------------------------------------------------------
    def _on_diagnostics(self, msg) -> None:
        from foxglove import StatusLevel
        for name, (level, message) in views.diagnostic_levels(msg.status).items():
            shown = self._levels.get(name, (0, ''))
            if shown == (level, message) or (level == 0 and shown[0] == 0):
                continue
            # a new level, or a new message at WARN/ERROR (the status replaced under its id): a client that came
            # after a status was shown gets it with the next change (a stale controller's ERROR, say)
            self._levels[name] = (level, message)
            sid = f'diagnostics:{name}'
            if level in (1, 2, 3):
                self.server.publish_status(f'{name}: {LEVEL_NAMES[level]}: {message}',
                                           StatusLevel.Warning if level == 1 else StatusLevel.Error, sid)
            else:
                self.server.remove_status([sid])

    def on_exit(self, executor) -> None:
        try:
            self.server.stop()
        except Exception:                    # noqa: BLE001 - best effort on the way out
            pass
        self.get_logger().info(f'stopped; {self.sent} messages sent')


def ros_value(value: Any):
    """Return the rcl_interfaces/ParameterValue of a Python value (its type: bool, int, float, str or a list)."""
    def kind(v) -> str:
        return ('bool' if isinstance(v, bool) else 'int' if isinstance(v, int) else 'double' if isinstance(v, float)
                else 'string')
    if isinstance(value, list):
        return to_parameter_value(kind(value[0] if value else 0.0) + '_array', value)
    return to_parameter_value(kind(value), value)


def _json(obj) -> str:
    import json
    return json.dumps(obj)


def parse_args(argv):
    ap = argparse.ArgumentParser(prog='dsmfnnc-live', description=__doc__.strip().splitlines()[0])
    ap.add_argument('--port', type=int, default=8765, help='WebSocket port (default %(default)s; 0: any free one)')
    ap.add_argument('--host', default='127.0.0.1',
                    help='address to listen on (default %(default)s; 0.0.0.0 for another machine)')
    ap.add_argument('--rate-hz', type=float, default=DEFAULT_RATE_HZ,
                    help='rate of the decimated topics and views, Hz (default %(default)s; parameter rate_hz)')
    ap.add_argument('--topic', action='append', help=f'topic to serve (repeat; default: {" ".join(DEFAULT_TOPICS)})')
    ap.add_argument('--node', default='/dsmfnnc_controller', help='node whose parameters are served '
                    '(default %(default)s)')
    a = ap.parse_args(argv)
    if not 0 <= a.port <= 65535:
        ap.error(f'--port must be in [0, 65535], got {a.port}')
    if not 0.5 <= a.rate_hz <= 1000.0:
        ap.error(f'--rate-hz must be in [0.5, 1000], got {a.rate_hz:g}')
    return a


def main(argv=None) -> int:
    from rclpy.utilities import remove_ros_args
    argv = sys.argv if argv is None else argv
    a = parse_args(remove_ros_args(argv)[1:])
    try:
        import foxglove  # noqa: F401
    except ImportError:
        print('dsmfnnc-live: needs the foxglove-sdk package: pip install "dsmfnnc_ros[live]"', file=sys.stderr)
        raise SystemExit(2) from None
    raise SystemExit(run(lambda: LiveNode(a.host, a.port, a.topic or DEFAULT_TOPICS, a.rate_hz, a.node), argv))


if __name__ == '__main__':
    main()
