"""
The machine's floor for a fixed-rate loop (not a test): a bare Python loop, no ROS, at SCHED_FIFO.

    python bench/bare_fifo_loop.py [--rate-hz 500] [--priority 50] [--seconds 60]

Sleeps to absolute deadlines (``clock_nanosleep`` on CLOCK_MONOTONIC, as the controller's loop thread does), a tick
more than a period late skips the ticks it missed; prints one JSON line per second: ``t`` (CLOCK_MONOTONIC, s, the
same clock in every process of the machine), ``ticks``, ``missed_periods``, ``long_periods``, ``period_max_ms``,
``period_error_p99_ms`` (``node_common.LoopStats``, as the controller's diagnostics), and first a line with the
scheduling it got.  ``bench/soak.py`` runs it beside the nodes.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

from dsmfnnc_ros.node_common import LoopStats        # pure Python: no ROS is imported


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
    stats = LoopStats(period_ns * 1e-9)      # the controller's figures, by the controller's definitions
    clock = time.CLOCK_MONOTONIC
    now = time.clock_gettime_ns(clock)
    end = now + int(a.seconds * 1e9)
    due = now + period_ns
    stats.window(now)
    window_start = now
    while True:
        now = time.clock_gettime_ns(clock)
        if now < due:
            time.sleep((due - now) * 1e-9)       # CPython >= 3.11: clock_nanosleep on CLOCK_MONOTONIC
            now = time.clock_gettime_ns(clock)
        stats.tick(now)
        due += period_ns
        skipped = 0
        if due <= now - period_ns:               # more than a period late: skip the ticks that were missed
            skipped = (now - due) // period_ns
            due += skipped * period_ns
        stats.stepped(skipped, True)
        if now - window_start >= 1_000_000_000 or now >= end:
            w = stats.window(now)
            print(json.dumps({'t': now * 1e-9, 'ticks': int(w['cycles']), 'missed_periods': int(w['missed_periods']),
                              'long_periods': int(w['long_periods']), 'period_max_ms': w['period_max_ms'],
                              'period_error_p99_ms': w['period_error_p99_ms']}), flush=True)
            window_start = now
            if now >= end:
                return 0


if __name__ == '__main__':
    sys.exit(main())
