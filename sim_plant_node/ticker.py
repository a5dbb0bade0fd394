"""
The real-time plant's tick on a thread of its own: ``tick()`` at ``next_due_ns()``, never through the executor.

An rclpy timer at 1 kHz costs the executor a wake a tick (its wait set, task list and callback groups rebuilt):
half a core here for a simulator that publishes a joint state per tick and integrates two RK4 steps.  ``Ticker``
sleeps until the next tick is due (steady clock), runs ``tick()`` under ``lock`` (which the executor's callbacks -
parameters, ``~/reset``, diagnostics - take too) and asks again; ``tick`` itself catches up late ticks from its own
anchor, as the timer callback did.  ``priority`` > 0: SCHED_FIFO for this thread only (one WARN through
``on_scheduling`` if refused).  ``on_error(exc)``: ``tick`` raised (the thread then stops).
"""
from __future__ import annotations

import threading
import time
from typing import Callable

from dsmfnnc_ros.node_common import name_this_thread, set_realtime_priority

#: a wait never lasts longer than this (ns): a new anchor (reset, rate change) is seen within it
MAX_WAIT_NS = 50_000_000
#: after a tick whose next one is already due, wait this long (ns) anyway: the thread never spins
MIN_GAP_NS = 100_000


class Ticker:
    """Call ``tick()`` at the steady-clock times ``next_due_ns()`` returns, on a thread of its own."""

    def __init__(self, tick: Callable[[], None], next_due_ns: Callable[[], int], lock, priority: int = 0,
                 on_scheduling: Callable[[str, bool], None] = lambda text, refused: None,
                 on_error: Callable[[BaseException], None] = lambda exc: None):
        self._tick = tick
        self._next_due_ns = next_due_ns
        self._lock = lock
        self._priority = priority
        self._on_scheduling = on_scheduling
        self._on_error = on_error
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='sim-tick', daemon=True)

    def start(self) -> 'Ticker':
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 1.0) -> None:
        """Stop the thread (a tick in progress completes)."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout_s)

    def _run(self) -> None:
        name_this_thread(self._thread.name)
        if self._priority:
            refused = set_realtime_priority(self._priority)
            self._on_scheduling(refused or f'SCHED_FIFO {self._priority}', bool(refused))
        stop, mono = self._stop, time.monotonic_ns
        not_before = 0
        try:
            while not stop.is_set():
                now = mono()
                wait_ns = max(self._next_due_ns(), not_before) - now
                if wait_ns > 0:
                    stop.wait(min(wait_ns, MAX_WAIT_NS) * 1e-9)
                    continue
                with self._lock:
                    self._tick()
                not_before = now + MIN_GAP_NS
        except BaseException as exc:  # noqa: BLE001 - reported to the node, which leaves
            if not stop.is_set():
                self._on_error(exc)
        finally:
            if self._priority:
                set_realtime_priority(0)
