"""
The machine's floor for a fixed-rate loop (not a test): a bare Python loop, no ROS, at SCHED_FIFO.

    python bench/bare_fifo_loop.py [--rate-hz 500] [--priority 50] [--seconds 60]

Sleeps to absolute deadlines (``clock_nanosleep`` on CLOCK_MONOTONIC, as the controller's loop thread does), a tick
more than a period late skips the ticks it missed; prints one JSON line per second: ``t`` (CLOCK_MONOTONIC, s, the
same clock in every process of the machine), ``ticks``, ``missed_periods`` (the controller's definition: the ticks
skipped, more than a period late), ``long_periods`` (periods of 1.5 periods or more: per period between two ticks,
its length in periods rounded, minus one), ``period_max_ms``, ``period_error_p99_ms``, and first a line with the
scheduling it got.  ``bench/soak.py`` runs it beside the nodes.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--rate-hz', type=float, default=500.0)
    ap.add_argument('--priority', type=int, default=50, help='SCHED_FIFO priority (0: normal scheduling)')
    ap.add_argument('--seconds', type=float, default=60.0)
    a = ap.parse_args()
    scheduling = 'normal'
    if a.priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(a.priority))
            scheduling = f'SCHED_FIFO {a.priority}'
        except OSError as exc:
            scheduling = f'normal (SCHED_FIFO {a.priority} refused: {exc.strerror})'
    print(json.dumps({'scheduling': scheduling, 'rate_hz': a.rate_hz}), flush=True)
    period_ns = int(round(1e9 / a.rate_hz))
    clock = time.CLOCK_MONOTONIC
    now = time.clock_gettime_ns(clock)
    end = now + int(a.seconds * 1e9)
    due = now + period_ns
    last = None
    window_start = now
    periods: list[int] = []
    skipped = 0
    while True:
        now = time.clock_gettime_ns(clock)
        if now < due:
            time.sleep((due - now) * 1e-9)       # CPython >= 3.11: clock_nanosleep on CLOCK_MONOTONIC
            now = time.clock_gettime_ns(clock)
        if last is not None:
            periods.append(now - last)
        last = now
        due += period_ns
        if due <= now - period_ns:               # more than a period late: skip the ticks that were missed
            skipped += (now - due) // period_ns
            due += ((now - due) // period_ns) * period_ns
        if now - window_start >= 1_000_000_000 or now >= end:
            errors = sorted(abs(p - period_ns) for p in periods)
            print(json.dumps({
                't': now * 1e-9, 'ticks': len(periods),
                'missed_periods': skipped,
                'long_periods': sum(max(0, int(p / period_ns + 0.5) - 1) for p in periods),
                'period_max_ms': max(periods, default=0) * 1e-6,
                'period_error_p99_ms': errors[int(0.99 * (len(errors) - 1))] * 1e-6 if errors else 0.0}), flush=True)
            periods.clear()
            skipped = 0
            window_start = now
            if now >= end:
                return 0


if __name__ == '__main__':
    sys.exit(main())
