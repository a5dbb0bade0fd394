"""
StateTriggeredLoop (the controller's loop thread) on an in-process source: when it steps, against what arrives.

ROS-free: the loop waits on an ``inprocess.InProcessQueue``, which a feeder thread fills.  Periods of 10 ms keep
the figures far above this machine's scheduling noise (a wake-up here is 0.05-0.5 ms, now and then 10 ms).
"""
from __future__ import annotations

import random
import statistics
import threading
import time

from dsmfnnc_ros.inprocess import InProcessQueue
from dsmfnnc_ros.loop_thread import StateTriggeredLoop

PERIOD_S = 0.010


class Recorder:
    def __init__(self, queue: InProcessQueue):
        self.queue = queue
        self.steps: list[tuple[float, int]] = []       # (step time, the newest state's sequence number)
        self.arrived: list[bool] = []
        self.newest = -1
        self.newest_put = 0.0
        self.wake_up_delays: list[float] = []     # the machine's own, meanwhile (_wake_up_delays)

    def take(self, now_ns: int) -> int:
        items = self.queue.take()
        for (seq, t_put), _wall in items:
            self.newest, self.newest_put = seq, t_put
        return len(items)

    def step(self, now_ns: int) -> None:
        self.steps.append((time.monotonic(), self.newest))

    def stepped(self, skipped: int, arrived: bool) -> None:
        self.arrived.append(arrived)


def _wake_up_delays(stop: threading.Event, out: list[float]) -> None:
    """Record the machine's own wake-up delay meanwhile: how late a 2 ms sleep of another thread here ends."""
    while not stop.is_set():
        t = time.monotonic()
        time.sleep(0.002)
        out.append(time.monotonic() - t - 0.002)


def _run(source_period_s: float, jitter_s: float, seconds: float = 3.0, seed: int = 1):
    q = InProcessQueue()
    rec = Recorder(q)
    stop = threading.Event()
    puts: list[float] = []

    def feed():
        rng = random.Random(seed)
        t0 = time.monotonic() + 0.003
        k = 0
        while not stop.is_set():
            t = t0 + k * source_period_s + rng.uniform(-jitter_s, jitter_s)
            delay = t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            puts.append(time.monotonic())
            q.put((k, puts[-1]))
            k += 1

    loop = StateTriggeredLoop(None, None, lambda: int(PERIOD_S * 1e9), rec.take, rec.step, threading.Lock(),
                              on_stepped=rec.stepped, waiter=q)
    feeder = threading.Thread(target=feed, daemon=True)
    probe = threading.Thread(target=_wake_up_delays, args=(stop, rec.wake_up_delays), daemon=True)
    loop.start()
    feeder.start()
    probe.start()
    time.sleep(seconds)
    stop.set()
    loop.stop()
    feeder.join(1)
    probe.join(1)
    settle = len(rec.steps) // 3                        # the phase and the rate estimate have settled
    return rec, puts, settle


def test_a_source_at_the_loop_rate_triggers_every_step_even_when_its_states_come_early():
    """
    One state a period with +-4 ms of jitter: each step is triggered by its state (none waits for the deadline).

    A quarter-period window (2.5 ms before the tick) let the early ones come before it opened, and those steps
    waited for the deadline (at 1 kHz against the rig's 1 kHz frames a third of them did).
    """
    rec, puts, settle = _run(PERIOD_S, 0.004)
    arrived = rec.arrived[settle:]
    assert len(arrived) > 100
    assert sum(arrived) >= 0.95 * len(arrived), f'{len(arrived) - sum(arrived)} of {len(arrived)} by the deadline'
    # and a step uses the newest state within a few ms of its arrival (beyond the machine's own wake-up delay in the
    # same run: a fresh-clone CI once gave 4.6 ms here, unchanged code), one step per state
    lags = [t - puts[seq] for t, seq in rec.steps[settle:] if seq >= 0]
    wake_up_s = statistics.median(rec.wake_up_delays)
    assert statistics.median(lags) < 0.002 + wake_up_s, (statistics.median(lags), wake_up_s)
    seqs = [seq for _t, seq in rec.steps[settle:]]
    assert sum(1 for a, b in zip(seqs, seqs[1:]) if b == a + 1) >= 0.9 * (len(seqs) - 1)


def test_a_source_twice_as_fast_keeps_the_loop_rate_and_the_state_of_the_tick():
    """Two states a period: the loop keeps its own rate (not the source's) and steps on every other state."""
    rec, puts, settle = _run(PERIOD_S / 2, 0.0005)
    times = [t for t, _seq in rec.steps[settle:]]
    rate = (len(times) - 1) / (times[-1] - times[0])
    assert 0.9 / PERIOD_S < rate < 1.1 / PERIOD_S, rate
    seqs = [seq for _t, seq in rec.steps[settle:]]
    assert statistics.median(b - a for a, b in zip(seqs, seqs[1:])) == 2
    assert sum(rec.arrived[settle:]) >= 0.9 * len(rec.arrived[settle:])
