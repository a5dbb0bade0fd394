"""
The ROS side of ``dsmfnnc-commission``: one small node that watches the running rig and calls its services.

It only subscribes (``/diagnostics``, the joint states, ``/clock``) and calls the controller's services and parameter
services; the control loop never waits for it.  The node is spun on a thread of its own, so that the command's
stages can block on their own conditions with a bound (``wait_for``).
"""
from __future__ import annotations

import math
import threading
import time
from typing import Any, Callable

from dsmfnnc_ros.dds import apply_transport_defaults
from dsmfnnc_ros.node_common import drained_group, take_waiting
from dsmfnnc_ros.params import ALL_SPECS

CONTROLLER_STATUS_SUFFIX = ': control loop'      # the controller's DiagnosticStatus is '<node name>: control loop'


class RigError(RuntimeError):
    """A condition on the running rig that a stage needs was not met (one line, for the user)."""


def parameter_value(pv) -> Any:
    """Return the Python value of an rcl_interfaces/ParameterValue (None when not set)."""
    from rcl_interfaces.msg import ParameterType as T
    return {T.PARAMETER_BOOL: lambda: pv.bool_value, T.PARAMETER_INTEGER: lambda: pv.integer_value,
            T.PARAMETER_DOUBLE: lambda: pv.double_value, T.PARAMETER_STRING: lambda: pv.string_value,
            T.PARAMETER_BOOL_ARRAY: lambda: list(pv.bool_array_value),
            T.PARAMETER_INTEGER_ARRAY: lambda: list(pv.integer_array_value),
            T.PARAMETER_DOUBLE_ARRAY: lambda: list(pv.double_array_value),
            T.PARAMETER_STRING_ARRAY: lambda: list(pv.string_array_value)}.get(pv.type, lambda: None)()


def to_parameter_value(kind: str, value: Any):
    """Return an rcl_interfaces/ParameterValue of the schema type ``kind`` (ParamSpec.type) for ``value``."""
    from rcl_interfaces.msg import ParameterType as T, ParameterValue
    if kind == 'double':
        return ParameterValue(type=T.PARAMETER_DOUBLE, double_value=float(value))
    if kind == 'int':
        return ParameterValue(type=T.PARAMETER_INTEGER, integer_value=int(value))
    if kind == 'bool':
        return ParameterValue(type=T.PARAMETER_BOOL, bool_value=bool(value))
    if kind == 'string':
        return ParameterValue(type=T.PARAMETER_STRING, string_value=str(value))
    if kind == 'double_array':
        return ParameterValue(type=T.PARAMETER_DOUBLE_ARRAY, double_array_value=[float(v) for v in value])
    if kind == 'string_array':
        return ParameterValue(type=T.PARAMETER_STRING_ARRAY, string_array_value=[str(v) for v in value])
    if kind == 'int_array':
        return ParameterValue(type=T.PARAMETER_INTEGER_ARRAY, integer_array_value=[int(v) for v in value])
    if kind == 'bool_array':
        return ParameterValue(type=T.PARAMETER_BOOL_ARRAY, bool_array_value=[bool(v) for v in value])
    raise ValueError(f'no ROS parameter type for schema type {kind!r}')


class RigClient:
    """Watch the rig's topics and talk to the controller ``controller`` (a fully qualified node name)."""

    def __init__(self, controller: str, joint_state_topic: str = '/joint_states'):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState

        apply_transport_defaults()          # before the participant exists (dsmfnnc_ros/dds.py)
        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.controller = controller if controller.startswith('/') else '/' + controller
        self._base = self.controller.rsplit('/', 1)[-1]
        self.node = rclpy.create_node('dsmfnnc_commission', context=self.context)
        self._lock = threading.Lock()
        self._status = None                 # (monotonic receive time, DiagnosticStatus)
        self._joint = None                  # (monotonic receive time, positions)
        self._clock_s = None                # the latest /clock, s
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 50)
        # The 1 kHz topics are never in the executor's wait set (one Python callback per message cost the recorder
        # beside it half of its joint states in a lockstep run): the latest is taken when asked for.
        latest = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
        group = drained_group()
        self._js_sub = self.node.create_subscription(JointState, joint_state_topic, _unused, latest,
                                                     callback_group=group)
        self._clock_sub = self.node.create_subscription(Clock, '/clock', _unused, latest, callback_group=group)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._cap: dict[str, list] = {'u': [], 'js': []}
        self._cap_subs: tuple = ()
        self._clients: dict[str, Any] = {}      # service name -> client (_client)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name='commission-ros', daemon=True)
        self._thread.start()

    # -- the spin thread ---------------------------------------------------------------------------
    def _spin(self) -> None:
        while not self._stop.is_set() and self.context.ok():
            self._executor.spin_once(timeout_sec=0.05)

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            if st.hardware_id == self.controller or st.name == self._base + CONTROLLER_STATUS_SUFFIX:
                with self._lock:
                    self._status = (time.monotonic(), st)

    def _take(self) -> None:
        """Take the latest joint state and clock waiting (this thread only: the executor never runs them)."""
        for msg, received_ns in take_waiting(self._js_sub):
            age_s = max(0.0, time.time() - received_ns * 1e-9) if received_ns else 0.0
            self._joint = (time.monotonic() - age_s, list(msg.position))
        for msg, _received_ns in take_waiting(self._clock_sub):
            self._clock_s = msg.clock.sec + msg.clock.nanosec * 1e-9

    # -- what the stages read ------------------------------------------------------------------------
    def controller_status(self, max_age_s: float = 3.0) -> dict | None:
        """
        Return the controller's latest status as {'level', 'message', key: value ...}, or None if none is fresh.

        ``received_monotonic`` is when it arrived (time.monotonic()).
        """
        with self._lock:
            got = self._status
        if got is None or time.monotonic() - got[0] > max_age_s:
            return None
        t, st = got
        level = st.level if isinstance(st.level, int) else int.from_bytes(st.level, 'little')
        return {'level': level, 'message': st.message, 'received_monotonic': t,
                **{kv.key: kv.value for kv in st.values}}

    def joint_positions(self, max_age_s: float = 0.5) -> list[float] | None:
        """Return the latest joint positions (cart m, wedge rad), or None when none arrived within max_age_s."""
        with self._lock:
            self._take()
            got = self._joint
        return None if got is None or time.monotonic() - got[0] > max_age_s else got[1]

    def sim_time_s(self) -> float | None:
        """Return the latest /clock (s), or None when nobody publishes one (wall-clock rig)."""
        with self._lock:
            self._take()
            return self._clock_s

    def ros_time_s(self) -> float:
        """Return the rig's time: /clock when a simulator owns it, else the wall clock (s)."""
        sim = self.sim_time_s()
        return time.time() if sim is None else sim

    def node_names(self) -> set[str]:
        """Return the fully qualified names of the nodes in the graph."""
        return {(ns.rstrip('/') + '/' + name) for name, ns in self.node.get_node_names_and_namespaces()}

    # -- services ------------------------------------------------------------------------------------
    def _client(self, srv_type, name: str):
        """
        Return the client of ``name``, made once and kept.

        A new client per call costs its DDS match and a turn of the spin thread (which waits on a new client only
        from its next turn) every time: the switch's five calls took the law off for 190-530 ms so.
        """
        with self._lock:
            client = self._clients.get(name)
            if client is None:
                client = self._clients[name] = self.node.create_client(srv_type, name)
        return client

    def _call(self, srv_type, name: str, request, timeout_s: float):
        client = self._client(srv_type, name)
        if not client.wait_for_service(timeout_sec=timeout_s):
            raise RigError(f'{name}: no such service answered within {timeout_s:g} s')
        done = threading.Event()
        future = client.call_async(request)
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(timeout_s):
            client.remove_pending_request(future)
            raise RigError(f'{name}: no answer within {timeout_s:g} s')
        return future.result()

    def prepare_switch(self, timeout_s: float = 10.0, live: bool = True) -> None:
        """Make and match the clients a switch calls (live; or lifecycle and atomic parameters) before it begins."""
        from lifecycle_msgs.srv import ChangeState, GetState
        from rcl_interfaces.srv import SetParametersAtomically
        self._call(GetState, f'{self.controller}/get_state', GetState.Request(), timeout_s)    # one round trip
        names = (((SetParametersAtomically, 'switch_parameters'),) if live else
                 ((ChangeState, 'change_state'), (SetParametersAtomically, 'set_parameters_atomically')))
        for srv_type, name in names:
            if not self._client(srv_type, f'{self.controller}/{name}').wait_for_service(timeout_sec=timeout_s):
                raise RigError(f'{self.controller}/{name}: no such service answered within {timeout_s:g} s')

    def trigger(self, service: str, timeout_s: float = 5.0) -> tuple[bool, str]:
        """Call the controller's std_srvs/Trigger ``~/<service>``; return (success, message)."""
        from std_srvs.srv import Trigger
        r = self._call(Trigger, f'{self.controller}/{service}', Trigger.Request(), timeout_s)
        return bool(r.success), str(r.message)

    def parameters(self, node: str | None = None, timeout_s: float = 5.0) -> dict[str, Any]:
        """Return every parameter of ``node`` (the controller) as {name: Python value}."""
        from rcl_interfaces.srv import GetParameters, ListParameters
        node = node or self.controller
        names = list(self._call(ListParameters, f'{node}/list_parameters', ListParameters.Request(),
                                timeout_s).result.names)
        values = self._call(GetParameters, f'{node}/get_parameters', GetParameters.Request(names=names),
                            timeout_s).values
        return {k: parameter_value(v) for k, v in zip(names, values)}

    def set_parameters(self, values: dict[str, Any], timeout_s: float = 10.0, node: str | None = None) -> str:
        """
        Set ``values`` on the controller at once (SetParametersAtomically: all or none); '' or the refusal's reason.

        Each value is sent as its schema type (``ALL_SPECS``): a double stays a double when the YAML said 4.
        """
        result = self._set_atomically(f'{node or self.controller}/set_parameters_atomically', values, timeout_s)
        return '' if result.successful else (result.reason or 'refused without a reason')

    def switch_parameters(self, values: dict[str, Any], timeout_s: float = 10.0) -> tuple[bool, str]:
        """
        Switch the running controller to ``values`` between two of its steps (its ``~/switch_parameters``).

        All or none, the law never off.  Returns (switched, the controller's message or the refusal's reason).
        """
        result = self._set_atomically(f'{self.controller}/switch_parameters', values, timeout_s)
        return bool(result.successful), str(result.reason or ('refused without a reason'
                                                              if not result.successful else ''))

    def _set_atomically(self, service: str, values: dict[str, Any], timeout_s: float):
        """Call the SetParametersAtomically ``service`` with ``values`` as their schema types; its result."""
        from rcl_interfaces.msg import Parameter
        from rcl_interfaces.srv import SetParametersAtomically
        params = [Parameter(name=k, value=to_parameter_value(ALL_SPECS[k].type, v)) for k, v in values.items()]
        return self._call(SetParametersAtomically, service, SetParametersAtomically.Request(parameters=params),
                          timeout_s).result

    def change_state(self, transition: str, timeout_s: float = 10.0) -> bool:
        """Request a lifecycle transition of the controller by label (deactivate, cleanup, configure, activate)."""
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState
        ids = {'configure': Transition.TRANSITION_CONFIGURE, 'cleanup': Transition.TRANSITION_CLEANUP,
               'activate': Transition.TRANSITION_ACTIVATE, 'deactivate': Transition.TRANSITION_DEACTIVATE}
        r = self._call(ChangeState, f'{self.controller}/change_state',
                       ChangeState.Request(transition=Transition(id=ids[transition])), timeout_s)
        return bool(r.success)

    def start_capture(self, command_topic: str, joint_state_topic: str = '/joint_states') -> None:
        """Keep every command and joint state from now on (drained into lists by ``capture``)."""
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray
        deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000, reliability=ReliabilityPolicy.BEST_EFFORT)
        group = drained_group()
        self._cap = {'u': [], 'js': []}
        self._cap_subs = (self.node.create_subscription(Float64MultiArray, command_topic, _unused, deep,
                                                        callback_group=group),
                          self.node.create_subscription(JointState, joint_state_topic, _unused, deep,
                                                        callback_group=group))

    def capture(self) -> dict[str, list]:
        """
        Take what arrived since the last call; return everything captured so far.

        ``u``: (the rig's time at the take, force N) per command; ``js``: (stamp s, x m, theta rad) per joint state.
        """
        cmd_sub, js_sub = self._cap_subs
        now = self.ros_time_s()
        for msg, _r in take_waiting(cmd_sub):
            if msg.data:
                self._cap['u'].append((now, float(msg.data[0])))
        for msg, _r in take_waiting(js_sub):
            if len(msg.position) >= 2:
                self._cap['js'].append((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9,
                                        float(msg.position[0]), float(msg.position[1])))
        return self._cap

    @property
    def captured(self) -> dict[str, list]:
        """Return what ``capture`` has taken so far (without taking more)."""
        return self._cap

    def stop_capture(self) -> dict[str, list]:
        got = self.capture()
        for sub in self._cap_subs:
            self.node.destroy_subscription(sub)
        self._cap_subs = ()
        return got

    def wait_for(self, what: str, condition: Callable[[], Any], timeout_s: float,
                 progress: Callable[[float], None] | None = None, period_s: float = 0.05):
        """Return condition()'s first truthy value; raise RigError naming ``what`` after ``timeout_s``."""
        end = time.monotonic() + timeout_s
        while True:
            got = condition()
            if got:
                return got
            if time.monotonic() > end:
                raise RigError(f'gave up after {timeout_s:g} s waiting for {what}')
            if progress is not None:
                progress(end - time.monotonic())
            time.sleep(period_s)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        if self.context.ok():
            self._rclpy.shutdown(context=self.context)


def at_rest(positions, x_band_m: float, theta_band_rad: float) -> bool:
    """Return whether the cart and the wedge are within their settling bands."""
    return (positions is not None and len(positions) >= 2 and all(math.isfinite(p) for p in positions[:2])
            and abs(positions[0]) <= x_band_m and abs(positions[1]) <= theta_band_rad)


def _unused(_msg) -> None:
    """Never called: the drained subscriptions are taken by ``RigClient._take``."""
