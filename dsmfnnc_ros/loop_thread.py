"""
A fixed-rate loop on its own thread that steps when the state of its tick arrives.

rclpy's executor costs a few hundred microseconds of Python per wake (it rebuilds its wait set, its task list and
its callback groups every time): a 500 Hz timer fed 1 kHz joint states keeps most of a core busy doing nothing
else.  ``StateTriggeredLoop`` instead waits on a wait set of its own holding one subscription (kept out of the
executor's wait set, ``node_common.drained_group``) and a guard condition (to stop it):

* between steps it sleeps until the window of the next tick opens (``T_k - period / 4``), however many states arrive
  meanwhile;
* then it takes what arrived since the last step (``take``), waits for the next state and steps the moment it
  arrives, so a step reacts to the newest state within a wake-up, not at a free-running timer phase;
* a source no faster than the loop (``take`` returns how many states it took: about one per step on average, an EMA
  below 1.3; above 1.6 again it is a faster source) has no state between two ticks to pass over: the window opens
  half a period before the tick, and a state that came before it opened is the tick's own, early, and is stepped on
  at once (at 1 kHz against 1 kHz frames a third of the steps otherwise waited for the deadline: their frame had
  come a little early, before a quarter-period window opened);
* if no state arrives by ``T_k + period / 2`` it steps anyway: the timer is the deadline, and the loop's own
  staleness guard answers a source that went quiet (0 N after ``state_timeout_s``).

The ticks keep the period: ``T_k+1 = T_k + period``, moved by at most 1/16 period toward the arrival that
triggered step k (a quarter of the phase error), so that a source at the loop's rate or an integer multiple of it
ends up arriving in the middle of the window, where its jitter cannot push a state into the previous window.  A
tick more than a period late skips the ones it missed; after each step ``on_stepped(skipped, arrived)`` tells the
caller how many ticks it skipped and whether a state triggered the step (False: the deadline did).  ``step(now_ns)`` and
``take(now_ns)`` run under ``lock``, which the node's executor callbacks (parameters, services, diagnostics) take
too.  The thread may run under SCHED_FIFO (``priority``): it blocks in the wait set's ``wait``, which releases the
GIL, and never spins.
"""
from __future__ import annotations

import threading
import time
from typing import Callable

from .node_common import name_this_thread, set_loop_path_priority, shorten_gil_switch_interval, take_waiting

#: a tick's window: it opens this part of a period before the tick's time (a state arriving then is its state) ...
TRIGGER_EARLY_FRACTION = 0.25
#: ... or this part, for a source no faster than the loop (one state a tick: no state between two ticks to avoid)
TRIGGER_EARLY_FRACTION_ONE_TO_ONE = 0.5
#: ... and closes this part of a period after it: no state by then, the tick steps without one
TRIGGER_LATE_AFTER_TICK = 0.5
#: states taken per step (an EMA with this gain) below which the source counts as one to one, and above which not
PER_STEP_GAIN = 0.05
ONE_TO_ONE_ENTER, ONE_TO_ONE_LEAVE = 1.3, 1.6
#: how far (part of the phase error) the tick grid moves toward the arrivals each triggered step, at most 1/16 period
PHASE_GAIN = 0.25


class SubscriptionWaiter:
    """
    A wait set of our own: one subscription and a guard condition, waited on without rclpy's executor.

    ``wait(timeout_ns)`` returns True when a message is waiting in the subscription (it is not taken),
    ``sleep(timeout_ns)`` waits on the guard condition alone; both release the GIL while they wait and return at
    once after ``wake()``.  ``take(raw=False)`` yields ``(message, received_ns)`` for every waiting message, oldest
    first (``node_common.take_waiting``; ``raw``: the serialized bytes).  ``close()`` destroys the guard condition.
    For one thread.
    """

    def __init__(self, node, subscription):
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        self._node = node
        self._sub = subscription
        self._guard = node.create_guard_condition(lambda: None)
        self._idle = _rclpy.WaitSet(0, 1, 0, 0, 0, 0, node.context.handle)
        self._armed = _rclpy.WaitSet(1, 1, 0, 0, 0, 0, node.context.handle)
        self.wakes = 0

    def take(self, raw: bool = False):
        return take_waiting(self._sub, raw)

    def wake(self) -> None:
        try:
            self._guard.trigger()
        except Exception:  # noqa: BLE001 - a context already shut down: the wait returns by itself
            pass

    def close(self) -> None:
        try:
            self._node.destroy_guard_condition(self._guard)
        except Exception:  # noqa: BLE001 - best effort on the way out
            pass

    def sleep(self, timeout_ns: int) -> None:
        guard, ws = self._guard, self._idle
        with guard.handle, self._node.context.handle:
            ws.clear_entities()
            ws.add_guard_condition(guard.handle)
            ws.wait(max(0, timeout_ns))

    def wait(self, timeout_ns: int) -> bool:
        guard, sub, ws = self._guard, self._sub, self._armed
        with guard.handle, sub.handle, self._node.context.handle:
            ws.clear_entities()
            ws.add_guard_condition(guard.handle)
            ws.add_subscription(sub.handle)
            ws.wait(max(0, timeout_ns))
            self.wakes += 1
            return sub.handle.pointer in ws.get_ready_entities('subscription')


class StateTriggeredLoop:
    """
    Run ``take`` and ``step`` for a subscription on a thread of its own (see the module docstring).

    ``period_ns()`` is read at every tick (a live rate change applies at the next one), ``priority`` (0 = normal
    scheduling) is applied by the thread to itself; ``on_scheduling(text_or_refusal, refused)`` reports the
    outcome once.  ``on_error(exc)`` is called with an exception a step raised (the thread then stops: the node
    publishes its safe message and leaves, as for an executor callback).  ``take(now_ns)`` returns how many states
    it took.  ``waiter``: what the thread waits on instead of ``SubscriptionWaiter(node, subscription)``
    (``inprocess.InProcessQueue``: states handed over inside the process).
    """

    def __init__(self, node, subscription, period_ns: Callable[[], int], take: Callable[[int], int],
                 step: Callable[[int], None], lock, priority: int = 0,
                 on_scheduling: Callable[[str, bool], None] = lambda text, refused: None,
                 on_error: Callable[[BaseException], None] = lambda exc: None, name: str = 'control-loop',
                 on_stepped: Callable[[int, bool], None] = lambda skipped, arrived: None, waiter=None):
        self._node = node
        self._sub = subscription
        self._period_ns = period_ns
        self._take = take
        self._step = step
        self._lock = lock
        self._priority = priority
        self._on_scheduling = on_scheduling
        self._on_error = on_error
        self._on_stepped = on_stepped
        self._stop = threading.Event()
        self._waiter = waiter if waiter is not None else SubscriptionWaiter(node, subscription)
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> 'StateTriggeredLoop':
        shorten_gil_switch_interval()        # the executor thread's Python must not hold a woken loop for 5 ms
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 1.0) -> None:
        """Stop the thread and wait for it (the step in progress completes); then release the guard condition."""
        self._stop.set()
        self._waiter.wake()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout_s)
        self._waiter.close()

    @property
    def period_ns(self) -> int:
        """Return the period the next tick is scheduled with (ns)."""
        return self._period_ns()

    def _run(self) -> None:
        name_this_thread(self._thread.name)
        refused = set_loop_path_priority(self._priority)
        self._on_scheduling(refused or (f'SCHED_FIFO {self._priority}' if self._priority else 'normal'),
                            bool(refused))
        waiter = self._waiter
        stop = self._stop
        mono = time.monotonic_ns
        tick = mono() + self._period_ns()           # the time of the next tick
        one_to_one = False                          # a source at the loop's rate or slower (see the module doc)
        per_step = 2.0                              # states taken per step (EMA of ``take``'s counts)
        try:
            while not stop.is_set():
                period = self._period_ns()
                early = int(period * (TRIGGER_EARLY_FRACTION_ONE_TO_ONE if one_to_one else TRIGGER_EARLY_FRACTION))
                due = tick - early                  # the window of the tick opens
                now = mono()
                if now < due:
                    waiter.sleep(due - now)
                    continue
                with self._lock:
                    taken = self._take(now)
                deadline = tick + int(period * TRIGGER_LATE_AFTER_TICK)
                # one to one: a state that came before the window opened is this tick's own, early; step on it
                arrived = early_state = one_to_one and bool(taken)
                while not arrived and not stop.is_set():
                    now = mono()
                    if now >= deadline:
                        break
                    if waiter.wait(deadline - now):
                        arrived = True
                        break
                if stop.is_set():
                    break
                now = mono()
                with self._lock:
                    if arrived and not early_state:
                        taken += self._take(now)
                    self._step(now)
                    per_step += PER_STEP_GAIN * (taken - per_step)
                    one_to_one = per_step < (ONE_TO_ONE_LEAVE if one_to_one else ONE_TO_ONE_ENTER)
                    slide = 0
                    if arrived and not early_state:     # the grid slides toward the arrivals (bounded): they come
                        # mid-window; an early state's arrival time is not known here (it came while the thread slept)
                        slide = min(max(int(PHASE_GAIN * (now - tick)), -period // 16), period // 16)
                    tick += period + slide
                    skipped = 0
                    if tick - early <= now - period:    # more than a period late: skip the ticks that were missed
                        skipped = (now - (tick - early)) // period
                        tick += skipped * period
                    self._on_stepped(skipped, arrived)
        except BaseException as exc:  # noqa: BLE001 - reported to the node, which leaves safely
            if not stop.is_set():
                self._on_error(exc)
        finally:
            set_loop_path_priority(0)
