"""
Disturbance signals d(t) from a one-line spec, shared by the simulator, the CLI and sim_plant.

Spec grammar (units are the plant's disturbance unit, time in s):
    none                      d = 0
    const:A                   d = A
    sin:A,W[,PHASE]           d = A sin(W t + PHASE)           (W in rad/s)
    step:A,T0                 d = A for t >= T0, else 0
    pulse:A,T0,T1             d = A for T0 <= t < T1, else 0
Terms can be added with '+', e.g. ``sin:0.5,3+const:0.1``.
"""
from __future__ import annotations

import math
from typing import Callable


def parse_disturbance(spec: str) -> Callable[[float], float]:
    """Return d(t) for ``spec``; raise ValueError with the reason for a bad spec."""
    spec = (spec or 'none').strip()
    terms = [_term(t.strip(), spec) for t in spec.split('+')]
    if len(terms) == 1:
        return terms[0]
    return lambda t: sum(f(t) for f in terms)


def _term(term: str, whole: str) -> Callable[[float], float]:
    if term in ('', 'none', '0'):
        return lambda t: 0.0
    kind, _, args = term.partition(':')
    try:
        vals = [float(v) for v in args.split(',')] if args else []
    except ValueError:
        raise ValueError(f'disturbance {whole!r}: arguments of {kind!r} must be numbers') from None
    if any(not math.isfinite(v) for v in vals):
        raise ValueError(f'disturbance {whole!r}: arguments must be finite')
    need = {'const': (1, 1), 'sin': (2, 3), 'step': (2, 2), 'pulse': (3, 3)}
    if kind not in need:
        raise ValueError(f'disturbance {whole!r}: unknown kind {kind!r}; use none, const, sin, step or pulse')
    lo, hi = need[kind]
    if not lo <= len(vals) <= hi:
        raise ValueError(f'disturbance {whole!r}: {kind} takes {lo if lo == hi else f"{lo}-{hi}"} numbers')
    if kind == 'const':
        a = vals[0]
        return lambda t: a
    if kind == 'sin':
        a, w = vals[0], vals[1]
        ph = vals[2] if len(vals) > 2 else 0.0
        return lambda t: a * math.sin(w * t + ph)
    if kind == 'step':
        a, t0 = vals
        return lambda t: a if t >= t0 else 0.0
    a, t0, t1 = vals
    return lambda t: a if t0 <= t < t1 else 0.0
