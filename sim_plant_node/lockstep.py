"""
Lockstep: the step of the simulation is the controller's tick.

``lockstep_step`` is the arithmetic (pure); ``ControllerRate`` asks the node that publishes the force commands for
its ``rate_hz`` (and the two parameters lockstep needs of it) over its parameter service, without blocking the
executor: ``poll()`` is called from a timer until ``result`` is set.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
import threading
import time

from dsmfnnc_ros.loop_thread import SubscriptionWaiter
from dsmfnnc_ros.node_common import name_this_thread
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import GetParameters

#: what lockstep reads of the command publisher: its tick rate, and whether it ticks on /clock and waits for its state
ASKED = ('rate_hz', 'use_sim_time', 'lockstep_state_wait_s')
#: how long (wall clock) a command publisher's parameter service may take to be found and to answer
ASK_TIMEOUT_S = 5.0
#: the node name of an endpoint whose node is not discovered yet (rmw's placeholder)
UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'
#: how long the command thread waits with no command before it checks its stop flag again (ns)
IDLE_WAIT_NS = 100_000_000


@dataclass(frozen=True)
class LockstepStep:
    """One lockstep step: the controller's tick period and the RK4 steps that integrate it."""

    rate_hz: float
    period_ns: int
    substeps: int

    @property
    def h_s(self) -> float:
        """Return the RK4 step (s)."""
        return self.period_ns * 1e-9 / self.substeps


def lockstep_step(rate_hz: float, publish_rate_hz: float, physics_substeps: int) -> LockstepStep:
    """
    Return the step for a controller ticking at ``rate_hz``, integrated no coarser than in real time.

    The period is rclpy's own (``int(1e9 / rate_hz)`` ns, as a timer of that rate on the ROS clock), the RK4 step at
    most the real-time one, 1 / (``publish_rate_hz`` * ``physics_substeps``): any rate ratio steps on the tick.
    """
    if not (math.isfinite(rate_hz) and rate_hz > 0.0):
        raise ValueError(f'controller rate {rate_hz!r} Hz is not a positive number')
    substeps = max(1, math.ceil(physics_substeps * publish_rate_hz / rate_hz - 1e-9))
    return LockstepStep(rate_hz, int(1e9 / rate_hz), substeps)


def _value(p):
    """Return a Parameter message's value (None when not set)."""
    return {ParameterType.PARAMETER_DOUBLE: p.double_value, ParameterType.PARAMETER_INTEGER: p.integer_value,
            ParameterType.PARAMETER_BOOL: p.bool_value}.get(p.type)


class ControllerRate:
    """
    Ask the publishers of ``topic`` for ``ASKED`` (their parameter services), once; non-blocking, polled.

    ``result`` becomes ``{node: {name: value or None}}`` once every publisher that has a parameter service answered,
    or ``ASK_TIMEOUT_S`` after the first poll with what answered (an empty dict: none did); ``waiting_for`` names
    those asked that did not answer (yet).
    """

    def __init__(self, node, topic: str):
        self._node = node
        self._topic = topic
        self._clients: dict[str, object] = {}
        self._futures: dict[str, object] = {}
        self._answers: dict[str, dict] = {}
        self._t0: float | None = None
        self.result: dict[str, dict] | None = None

    @property
    def waiting_for(self) -> list[str]:
        """Return the publishers asked that did not answer."""
        return sorted(set(self._clients) - set(self._answers))

    def poll(self) -> None:
        if self.result is not None:
            return
        now = time.monotonic()
        if self._t0 is None:
            self._t0 = now
        for info in self._node.get_publishers_info_by_topic(self._topic):
            if info.node_name == UNKNOWN_NODE:     # its participant is matched before its node: asked once known
                continue
            ns = info.node_namespace.rstrip('/')
            name = f'{ns}/{info.node_name}'
            if name not in self._clients:
                self._clients[name] = self._node.create_client(GetParameters, f'{name}/get_parameters')
        for name, client in self._clients.items():
            if name in self._answers:
                continue
            future = self._futures.get(name)
            if future is None and client.service_is_ready():
                self._futures[name] = client.call_async(GetParameters.Request(names=list(ASKED)))
            elif future is not None and future.done():
                response = future.result()
                if response is not None:
                    self._answers[name] = {k: _value(p) for k, p in zip(ASKED, response.values)}
        if (self._clients and not self.waiting_for) or now - self._t0 > ASK_TIMEOUT_S:
            self.result = dict(self._answers)
            for client in self._clients.values():
                self._node.destroy_client(client)
            self._clients.clear()


def decide_rate(answers: dict[str, dict], lockstep_rate_hz: float, topic: str) -> tuple[float | None, str, list[str]]:
    """
    Decide the lockstep rate from the command publishers' ``answers`` and ``lockstep_rate_hz`` (0 = theirs).

    Returns ``(rate_hz, source, warnings)``, or ``(None, reason, [])`` when lockstep cannot run: no rate to step at,
    controllers at different rates, or a ``lockstep_rate_hz`` other than the controller's (both rates named).
    """
    rates = {name: a['rate_hz'] for name, a in answers.items() if isinstance(a.get('rate_hz'), float)}
    warnings = []
    for name, a in answers.items():
        if name not in rates:
            continue
        if a.get('use_sim_time') is False:
            warnings.append(f'{name} is not on use_sim_time: its ticks follow the wall clock, not the lockstep '
                            '(run it with -p use_sim_time:=true)')
        elif not a.get('lockstep_state_wait_s'):
            warnings.append(f'{name} has lockstep_state_wait_s 0: which state a tick sees is a race (run it with '
                            '-p lockstep_state_wait_s:=0.5)')
    if len(set(rates.values())) > 1:
        named = ', '.join(f'{n} {r:g} Hz' for n, r in sorted(rates.items()))
        return None, f'the publishers of {topic} tick at different rates ({named}): one controller at a time', []
    if lockstep_rate_hz > 0.0:
        if rates and next(iter(rates.values())) != lockstep_rate_hz:
            name, rate = next(iter(rates.items()))
            return None, (f'lockstep_rate_hz {lockstep_rate_hz:g} Hz is not the rate_hz {rate:g} Hz of {name}: '
                          'a step would wait for a command that comes at another sim time; set one to the other '
                          "(lockstep_rate_hz 0 = the controller's)"), []
        return lockstep_rate_hz, 'lockstep_rate_hz', warnings
    if not rates:
        asked = ', '.join(sorted(answers)) or 'no publisher answered'
        return None, (f'no rate_hz to step at: the publishers of {topic} ({asked}) have no rate_hz parameter or '
                      "did not answer; set lockstep_rate_hz to the controller's tick rate"), []
    name, rate = next(iter(rates.items()))
    return rate, f'rate_hz of {name}', warnings


class CommandThread:
    """
    Take the force commands on a thread of their own, each as it arrives: ``on_command(msg, rx_ns)`` under ``lock``.

    Lockstep is a ping-pong with the controller, one command per step: through rclpy's executor each costs a wake
    of a few hundred microseconds (its wait set rebuilt), as much as the step itself.  The thread waits on a wait
    set of its own (``loop_thread.SubscriptionWaiter``: the subscription must be in ``node_common.drained_group``)
    and takes every command waiting when it wakes, so it blocks between commands; normal scheduling.
    ``on_error(exc)``: a handler raised (the thread then stops).
    """

    def __init__(self, node, subscription, on_command, lock, on_error=lambda exc: None):
        self._waiter = SubscriptionWaiter(node, subscription)
        self._on_command = on_command
        self._lock = lock
        self._on_error = on_error
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='lockstep-cmd', daemon=True)

    def start(self) -> 'CommandThread':
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 1.0) -> None:
        """Stop the thread (a step in progress completes) and release its guard condition."""
        self._stop.set()
        self._waiter.wake()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout_s)
        self._waiter.close()

    def _run(self) -> None:
        name_this_thread(self._thread.name)
        waiter, stop = self._waiter, self._stop
        try:
            while not stop.is_set():
                if not waiter.wait(IDLE_WAIT_NS):
                    continue
                with self._lock:
                    for msg, _received in waiter.take():
                        self._on_command(msg, time.monotonic_ns())
        except BaseException as exc:  # noqa: BLE001 - reported to the node, which leaves
            if not stop.is_set():
                self._on_error(exc)
