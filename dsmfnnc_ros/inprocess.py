"""
The loop path inside one process: the CAN bridge and the controller handing states and commands to each other.

Two DDS hops (encoder frame -> ``/joint_states`` -> controller -> force command -> bridge) cost most of the
reaction time of the two-process loop on a two-core machine (issue 18: the step -> command frame p50 of 1.8-3.0 ms
splits into 0.7 ms to the state at a subscriber, 1.1 ms to the command, 0.8 ms to the frame).  ``can_controller``
runs both nodes in one process and joins them by two ``InProcessQueue`` s: the bridge's receive thread puts each
joint state into one (before it publishes it on ``/joint_states`` for everyone else), the controller's loop thread
waits on it as it waits on its subscription elsewhere, and its force command goes into the other, on which the
bridge's command thread waits.  A hand-over is a ``threading.Condition`` notify: the waiting thread runs as soon as
it gets the GIL, no serialisation, no middleware thread.  The topics are all still published (recorders, the live
view, the report see the same run).
"""
from __future__ import annotations

import collections
import threading
import time


class Stamp:
    """``builtin_interfaces/Time`` as the controller reads it."""

    __slots__ = ('sec', 'nanosec')

    def __init__(self, sec: int, nanosec: int):
        self.sec, self.nanosec = sec, nanosec


class Header:
    __slots__ = ('stamp',)

    def __init__(self, stamp: Stamp):
        self.stamp = stamp


class InProcessJointState:
    """A joint state handed over in the process: the fields of ``sensor_msgs/JointState`` the controller reads."""

    __slots__ = ('name', 'position', 'velocity', 'header')

    def __init__(self, name, position, velocity, sec: int, nanosec: int):
        self.name, self.position, self.velocity = name, position, velocity
        self.header = Header(Stamp(sec, nanosec))


class InProcessCommand:
    """A force command handed over in the process: ``data`` as in ``std_msgs/Float64MultiArray``."""

    __slots__ = ('data',)

    def __init__(self, force_n: float):
        self.data = (force_n,)


class InProcessQueue:
    """
    Messages from one thread to another, with the waiter interface of ``loop_thread.SubscriptionWaiter``.

    ``put(msg)`` (any thread) keeps ``(msg, put time on the system clock in ns)``, the oldest dropped beyond
    ``depth`` (as a KEEP_LAST history), and wakes a waiting thread.  For the one thread that
    takes: ``wait(timeout_ns)`` returns True once a message is waiting (not taken), ``sleep(timeout_ns)`` waits for
    ``wake()`` alone, ``take()`` returns what is waiting, oldest first.  ``wake()`` makes the pending or the next
    ``wait`` / ``sleep`` return at once, as a guard condition does.
    """

    def __init__(self, depth: int = 64):
        if depth < 1:
            raise ValueError(f'depth must be >= 1, got {depth}')
        self._items: collections.deque = collections.deque(maxlen=depth)
        lock = threading.Lock()
        self._cond = threading.Condition(lock)      # a message arrived (or wake)
        self._guard = threading.Condition(lock)     # wake only: a sleeping thread is not woken by messages
        self._woken = False

    def put(self, msg) -> None:
        with self._cond:
            self._items.append((msg, time.time_ns()))
            self._cond.notify()

    def take(self) -> list:
        with self._cond:
            items = list(self._items)
            self._items.clear()
        return items

    def wait(self, timeout_ns: int) -> bool:
        with self._cond:
            if not self._items and not self._woken:
                self._cond.wait(max(0, timeout_ns) * 1e-9)
            self._woken = False
            return bool(self._items)

    def sleep(self, timeout_ns: int) -> None:
        with self._guard:
            if not self._woken:
                self._guard.wait(max(0, timeout_ns) * 1e-9)
            self._woken = False

    def wake(self) -> None:
        with self._cond:
            self._woken = True
            self._cond.notify_all()
            self._guard.notify_all()

    def close(self) -> None:
        """Nothing to release (the interface of ``SubscriptionWaiter``)."""
