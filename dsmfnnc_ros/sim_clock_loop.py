"""
The control loop on the ROS clock (``use_sim_time``): a thread of its own that ticks on /clock, no executor.

On /clock an executor timer costs rclpy's executor several wakes a tick - the clock message (rclpy's
``TimeSource``), the timer it makes ready, the joint state the tick waits for - each a few hundred microseconds of
Python rebuilding the executor's wait set (profiled in a lockstep run: three quarters of the controller's CPU).
``SimClockLoop`` instead waits on a wait set of its own holding the node's /clock subscription (the TimeSource's,
taken out of the executor while the loop runs, ``node_common.drained_group``), the joint state subscription and a
guard condition (to stop it).  Each wake it

1. takes the /clock messages and hands them to the TimeSource, so the node's clock moves as it always did;
2. takes the joint states (``take(now_ns)``, ``now_ns`` the ROS clock);
3. runs a tick that waited for its state, then the tick that is due, as an rcl timer on the ROS clock would:
   ticks on the grid ``T_k+1 = T_k + period`` from the clock's time at start (at once when it already runs: a
   re-activated loop in lockstep), one step for a jump over several
   periods (the ticks it passed are skipped), a new grid ``now + period`` after the clock went back;
   with ``state_wait_s()`` > 0 a tick due at sim time t waits for a state stamped t or later (``state_stamp_ns()``)
   up to that long on the wall clock (lockstep: the simulator publishes the state of t right after t's /clock),
   and the clock reaching the next tick runs it at once with what there is.

It never takes real-time priority: sim time is not real time, and a loop that a bug made spin must not starve the
machine.  Every wake takes whatever made the wait set ready, so the thread blocks between messages.
"""
from __future__ import annotations

import threading
import time
from typing import Callable

from .node_common import drained_group, name_this_thread, take_waiting

#: how long a wait may last with nothing due (wall clock): the thread re-checks its stop flag at least this often
IDLE_WAIT_NS = 100_000_000


class SimClockLoop:
    """
    Step ``step(now_ns)`` on the ticks of the node's ROS clock (see the module docstring), on a thread of its own.

    ``take(now_ns)`` takes the waiting joint states (under ``lock``, as ``step``); ``period_ns()`` and
    ``state_wait_s()`` are read at every tick; ``on_error(exc)`` is called with an exception a step raised (the
    thread then stops).  ``stop()`` gives the /clock subscription back to the executor.
    """

    def __init__(self, node, state_subscription, period_ns: Callable[[], int], take: Callable[[int], int],
                 step: Callable[[int], None], lock, state_stamp_ns: Callable[[], int],
                 state_wait_s: Callable[[], float],
                 on_error: Callable[[BaseException], None] = lambda exc: None, name: str = 'sim-clock-loop'):
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        time_source = getattr(node, '_time_source', None)
        clock_sub = getattr(time_source, '_clock_sub', None)
        if clock_sub is None:
            raise RuntimeError('use_sim_time: the node has no /clock subscription (rclpy TimeSource)')
        self._node = node
        self._time_source = time_source
        self._clock_sub = clock_sub
        # the subscription and its QoS event handlers: an event handler left in the executor's wait set makes
        # rmw_fastrtps's wait return at once while the subscription holds data (the executor spun at 90 % of a
        # core, holding the GIL against this thread, seen)
        self._clock_entities = [clock_sub, *getattr(clock_sub, 'event_handlers', ())]
        self._clock_groups = [e.callback_group for e in self._clock_entities]
        self._state_sub = state_subscription
        self._period_ns = period_ns
        self._take = take
        self._step = step
        self._lock = lock
        self._state_stamp_ns = state_stamp_ns
        self._state_wait_s = state_wait_s
        self._on_error = on_error
        self._ros_clock = node.get_clock()
        self._guard = node.create_guard_condition(lambda: None)
        self._wait_set = _rclpy.WaitSet(2, 1, 0, 0, 0, 0, node.context.handle)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.wakes = 0

    def start(self) -> 'SimClockLoop':
        drained = drained_group()               # this thread takes /clock now, not the executor
        for entity in self._clock_entities:
            entity.callback_group = drained
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 1.0) -> None:
        """Stop the thread (a step in progress completes), give /clock back to the executor."""
        self._stop.set()
        try:
            self._guard.trigger()
        except Exception:  # noqa: BLE001 - a context already shut down: the wait returns by itself
            pass
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout_s)
        for entity, group in zip(self._clock_entities, self._clock_groups):
            entity.callback_group = group
        try:
            self._node.destroy_guard_condition(self._guard)
        except Exception:  # noqa: BLE001 - best effort on the way out
            pass

    def _wait(self, timeout_ns: int) -> None:
        ws = self._wait_set
        with self._guard.handle, self._clock_sub.handle, self._state_sub.handle, self._node.context.handle:
            ws.clear_entities()
            ws.add_guard_condition(self._guard.handle)
            ws.add_subscription(self._clock_sub.handle)
            ws.add_subscription(self._state_sub.handle)
            ws.wait(max(0, timeout_ns))
        self.wakes += 1

    def _take_clock(self) -> None:
        for msg, _received in take_waiting(self._clock_sub):
            self._time_source.clock_callback(msg)

    def _run(self) -> None:
        name_this_thread(self._thread.name)
        mono = time.monotonic_ns
        clock_now = self._ros_clock.now
        stop = self._stop
        # an rcl timer's grid: from its start.  But on a clock that already runs (the loop started again after a
        # deactivate) the first tick is due at once: a lockstep simulator waits for the command of the step it
        # published, and its clock does not move until one comes (re-activated in lockstep, the loop waited for
        # ever; dsmfnnc-commission --apply)
        started_at = clock_now().nanoseconds
        next_tick = started_at if started_at > 0 else started_at + self._period_ns()
        last_now = None
        deferred = None                     # sim time of a tick waiting for its state
        deferred_deadline = 0               # ... until then (steady clock)
        try:
            while not stop.is_set():
                self._wait(deferred_deadline - mono() if deferred is not None else IDLE_WAIT_NS)
                if stop.is_set():
                    break
                with self._lock:
                    self._take_clock()
                    now = clock_now().nanoseconds
                    self._take(now)
                    period = self._period_ns()
                    if last_now is not None and now < last_now:        # the clock went back: a new grid
                        next_tick = now + period
                        deferred = None
                    last_now = now
                    if deferred is not None and (self._state_stamp_ns() >= deferred or mono() >= deferred_deadline
                                                 or now >= next_tick):
                        when, deferred = deferred, None
                        self._step(when)
                    if deferred is None and now >= next_tick:
                        next_tick += period * ((now - next_tick) // period + 1)
                        wait_s = self._state_wait_s()
                        if wait_s > 0.0 and self._state_stamp_ns() < now:
                            deferred, deferred_deadline = now, mono() + int(wait_s * 1e9)
                        else:
                            self._step(now)
        except BaseException as exc:  # noqa: BLE001 - reported to the node, which leaves safely
            if not stop.is_set():
                self._on_error(exc)
