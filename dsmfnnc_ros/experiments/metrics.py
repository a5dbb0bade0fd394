"""Measures to compare controllers (docs/control_law.md section 8.1) on one simulated run."""
from __future__ import annotations

import math

import numpy as np


def settling_time(t: np.ndarray, e: np.ndarray, band: float) -> float | None:
    """
    Return the time of the last entry into |e| <= band, staying until the end.

    t[0] if never outside; None if it ends outside.
    """
    inside = np.abs(e) <= band
    if inside.size == 0 or not inside[-1]:
        return None
    outside = np.nonzero(~inside)[0]
    return float(t[0]) if outside.size == 0 else float(t[outside[-1] + 1])


def joint_settling_time(t: np.ndarray, signals_and_bands) -> float | None:
    """Latest settling time over several (signal, band) pairs; None if any of them ends outside."""
    times = [settling_time(t, e, band) for e, band in signals_and_bands]
    return None if any(v is None for v in times) else max(times)


#: the at-rest window starts at the settling time, or at this time when the run settled earlier (s)
AT_REST_EARLIEST_S = 3.0


def at_rest_chatter(t: np.ndarray, u: np.ndarray, settling_time_s: float | None) -> dict:
    """
    Measure the force at rest: std, max |u| and total variation per second after the run settled.

    "At rest" is from the settling time on, or from ``AT_REST_EARLIEST_S`` when the run settled earlier (the
    adaptation still moves right after the entry into the bands), to the end.  All three are None when the run did
    not settle or the window holds fewer than two samples.
    """
    keys = ('force_std_at_rest_n', 'max_abs_force_at_rest_n', 'tv_force_per_s_at_rest')
    if settling_time_s is None:
        return dict.fromkeys(keys)
    rest = t >= max(settling_time_s, AT_REST_EARLIEST_S)
    if np.count_nonzero(rest) < 2:
        return dict.fromkeys(keys)
    tr, ur = t[rest], u[rest]
    span = float(tr[-1] - tr[0])
    return {'force_std_at_rest_n': float(np.std(ur)), 'max_abs_force_at_rest_n': float(np.abs(ur).max()),
            'tv_force_per_s_at_rest': float(np.sum(np.abs(np.diff(ur))) / span) if span > 0 else None}


def compute_metrics(plant, result, t_final_s: float) -> dict:
    t, x, u = result.t, result.x, result.u
    bands = plant.settle_bands()
    per_state = {}
    settle_all: list[float | None] = []
    itae = iae = 0.0
    dt = np.diff(t, append=t[-1]) if t.size > 1 else np.zeros(1)
    for i, band in bands.items():
        e = x[:, i]
        ts = settling_time(t, e, band) if not result.diverged else None
        settle_all.append(ts)
        name = plant.state_names[i]
        x0 = e[0] if e.size else 0.0
        opposite = -np.sign(x0) * e if x0 != 0 else np.abs(e)
        per_state[name] = {
            'band': band,
            'settling_time_s': ts,
            'iae': float(np.sum(np.abs(e) * dt)),
            'ise': float(np.sum(e * e * dt)),
            'itae': float(np.sum(t * np.abs(e) * dt)),
            'overshoot': float(max(0.0, opposite.max()) / abs(x0)) if x0 != 0 and e.size else 0.0,
            'max_abs': float(np.abs(e).max()) if e.size else 0.0,
            'final': float(e[-1]) if e.size else math.nan,
        }
        itae += per_state[name]['itae']
        iae += per_state[name]['iae']
    converged = all(s is not None for s in settle_all)
    settling = max(settle_all) if converged else None
    # The tilt stops are part of the rig: resting on one is a recorded contact, not a violation.
    # Any other stop (the track ends) is a violation: the cart crashed into the end of its travel.
    benign = getattr(plant, 'benign_contacts', ())
    violations = [f'{name} touched at t={tc:.3f} s' for tc, name in result.contacts if name not in benign]
    if result.diverged:
        violations.append(f'diverged at t={t[-1]:.3f} s')
    ended_early = t.size == 0 or t[-1] < t_final_s - 1e-9
    limit = plant.force_limit_n
    metrics = {
        'plant': plant.name,
        'stable': bool(converged and not violations and not ended_early),
        'settling_time_s': settling,
        'max_abs_force_n': float(np.abs(u).max()) if u.size else 0.0,
        'tv_force': float(np.sum(np.abs(np.diff(u)))) if u.size > 1 else 0.0,
        'itae': itae,
        'iae': iae,
        'u2_integral': float(np.sum(u * u * dt)),
        'time_saturated_s': float(np.sum(dt[np.abs(u) >= limit * (1 - 1e-9)])),
        'limit_violations': violations,
        'contacts': [f'{name} touched at t={tc:.3f} s' for tc, name in result.contacts if name in benign],
        'states': per_state,
    }
    metrics.update(at_rest_chatter(t, u, settling))
    for jm in plant.joints:
        key = 'max_abs_cart_m' if jm.role == 'cart' else 'max_abs_angle_rad'
        metrics[key] = float(np.abs(x[:, jm.position_index]).max()) if x.size else 0.0
    return metrics
