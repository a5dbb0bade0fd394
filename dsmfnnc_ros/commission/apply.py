"""
``dsmfnnc-commission --apply``: load a configuration into the running controller, verify it, restore on worse.

The switch: the controller's ``~/switch_parameters`` with every changed parameter at once.  It builds the law, its
surfaces and the estimator from the values beside its running loop and hands the loop over between two steps: the
law is never off, and a refusal changes nothing.  A change of the loop's wiring or thread (``NOT_SWITCHED_LIVE``:
command_topic, actuator_enabled_topic, realtime_priority, cpu_affinity) takes the lifecycle way instead:
deactivate (the controller publishes 0 N and stops its loop), cleanup, set every changed parameter at once
(SetParametersAtomically; unconfigured, the controller takes the designed surfaces' gains too), configure,
activate; the time without the law is measured from the deactivate request to the activate's answer (30-120 ms
here, long enough for the drive's 50 ms command timeout).  No mixed configuration ever runs either way.
Parameters a controller applies only at a process restart are not changed (and said).

The verification, before and after: ``rest_s`` at rest (force std and peak on the command topic), then one kick
(the controller's own excitation for ``KICK_S`` at ``KICK_AMPLITUDE_N``, the amplitude set back after it) and the
time from its end until the cart and the wedge are back inside their settling bands for ``HOLD_S``.  The wedge is
lost when the controller reports ERROR or the wedge reaches 90 % of its tilt limit.  Worse: lost, not settled after
the kick, or at-rest std or kick settling more than ``WORSE_RATIO`` times the old one's plus a floor
(``WORSE_STD_FLOOR_N``, ``WORSE_SETTLE_FLOOR_S``).
"""
from __future__ import annotations

import math
import time
from typing import Any, Callable

from dsmfnnc_ros.params import ALL_SPECS, NOT_SWITCHED_LIVE
import numpy as np

KICK_S = 1.0                 # the excitation's length as the kick, s of the rig's time
KICK_AMPLITUDE_N = 4.0       # its peak (excitation_amplitude_n for the kick, set back after it), N
HOLD_S = 1.0                 # back inside the bands for this long counts as settled, s
SETTLE_TIMEOUT_S = 10.0      # after the kick, s of the rig's time
BAND_X_M = 0.01              # the settling bands (models/seesaw_lagrange.py settle_bands)
BAND_THETA_RAD = math.radians(0.5)
LOST_TILT_FRACTION = 0.9
WORSE_RATIO = 1.25
WORSE_STD_FLOOR_N = 0.005
#: one kick's settling varies by tenths of a second (0.3-0.9 s, the same law), and a law that keeps the wedge inside
#: the bands through the kick scores 0 s: a quiet model filter that lets it swing and settles in 1.04 s was restored
#: against such a 0 s with a 1 s floor (CI); the at-rest force is the figure that matters, the kick checks recovery
WORSE_SETTLE_FLOOR_S = 1.5
SERVICE_TIMEOUT_S = 10.0


class ApplyError(RuntimeError):
    """The switch could not be made (one line); the controller has the parameters the message says."""


def _wait_ros(rig, seconds: float, every: Callable[[], None], lost: Callable[[], str]) -> str:
    """Wait ``seconds`` of the rig's time calling ``every``; return why the wedge was lost ('' if it was not)."""
    t0 = rig.ros_time_s()
    end_wall = time.monotonic() + 10.0 * seconds + 10.0       # a rig whose clock stopped ends the wait too
    while rig.ros_time_s() - t0 < seconds and time.monotonic() < end_wall:
        every()
        why = lost()
        if why:
            return why
        time.sleep(0.05)
    every()
    return ''


def measure(rig, command_topic: str, rest_s: float, tilt_limit_rad: float, say: Callable[[str], None],
            diagnostics_period_s: float = 1.0) -> dict:
    """
    Return the at-rest force (std, peak) over ``rest_s`` and the settling after one kick, or the loss.

    An ERROR counts only from a diagnostics report whose window (``diagnostics_period_s``) began after the check
    did: a stale state while the command itself computed its predictions (both cores busy) is not this check's.
    """
    rig.start_capture(command_topic)
    t_counts = time.monotonic() + diagnostics_period_s + 0.1

    def lost() -> str:
        st = rig.controller_status() or {}
        if st.get('level') == 2 and st.get('received_monotonic', 0.0) > t_counts:     # (an ERROR from before: no)
            return f'the controller reports ERROR: {st.get("message")}'
        js = rig.captured['js']
        if js and abs(js[-1][2]) >= LOST_TILT_FRACTION * tilt_limit_rad:
            return f'the wedge at {math.degrees(js[-1][2]):.1f} deg, at its stop'
        return ''
    out: dict[str, Any] = {'lost': ''}
    try:
        t0 = rig.ros_time_s()
        out['lost'] = _wait_ros(rig, rest_s, rig.capture, lost)
        u = np.array([f for t, f in rig.capture()['u'] if t >= t0])
        out.update(rest_s=rest_s, force_std_at_rest_n=float(np.std(u)) if u.size > 1 else None,
                   max_abs_force_at_rest_n=float(np.abs(u).max()) if u.size else None, commands=int(u.size))
        if out['lost']:
            return out
        amplitude = rig.parameters().get('excitation_amplitude_n')
        reason = rig.set_parameters({'excitation_amplitude_n': KICK_AMPLITUDE_N})
        if reason:
            out['lost'] = f'the kick amplitude was refused: {reason}'
            return out
        try:
            ok, message = rig.trigger('start_excitation', SERVICE_TIMEOUT_S)
            if not ok:
                out['lost'] = f'the kick was refused: {message}'
                return out
            out['lost'] = _wait_ros(rig, KICK_S, rig.capture, lost)
            rig.trigger('stop_excitation', SERVICE_TIMEOUT_S)
        finally:
            rig.set_parameters({'excitation_amplitude_n': amplitude})
        t_stop = rig.ros_time_s()
        peak = [abs(r[2]) for r in rig.capture()['js'] if r[0] >= t_stop - KICK_S]
        out['kick_peak_theta_deg'] = math.degrees(max(peak)) if peak else None
        if out['lost']:
            return out

        def settled_at() -> float | None:
            js = [r for r in rig.capture()['js'] if r[0] >= t_stop]
            if not js or js[-1][0] - t_stop < HOLD_S:
                return None
            outside = [r[0] for r in js if abs(r[1]) > BAND_X_M or abs(r[2]) > BAND_THETA_RAD]
            t_in = outside[-1] if outside else t_stop
            return t_in - t_stop if js[-1][0] - t_in >= HOLD_S else None
        end = rig.ros_time_s() + SETTLE_TIMEOUT_S
        end_wall = time.monotonic() + 10.0 * SETTLE_TIMEOUT_S + 10.0
        settle = None
        while settle is None and rig.ros_time_s() < end and time.monotonic() < end_wall:
            out['lost'] = lost()
            if out['lost']:
                return out
            settle = settled_at()
            time.sleep(0.05)
        out['kick_settling_s'] = settle
        say(f'  at rest {rest_s:g} s: force std {out["force_std_at_rest_n"]:.4f} N, peak '
            f'{out["max_abs_force_at_rest_n"]:.3f} N; kick {KICK_AMPLITUDE_N:g} N {KICK_S:g} s (wedge to '
            f'{out["kick_peak_theta_deg"]:.2f} deg): back in the bands '
            + ('never (within 10 s)' if settle is None else f'{settle:.2f} s after it'))
        return out
    finally:
        rig.stop_capture()


def worse(after: dict, before: dict) -> str:
    """Return why ``after`` is worse than ``before`` ('' if it is not)."""
    if after.get('lost'):
        return f'the wedge was lost: {after["lost"]}'
    if after.get('kick_settling_s') is None:
        return 'it did not settle after the kick'
    b_std, a_std = before.get('force_std_at_rest_n'), after.get('force_std_at_rest_n')
    if b_std is not None and a_std is not None and a_std > WORSE_RATIO * b_std + WORSE_STD_FLOOR_N:
        return f'its force std at rest {a_std:.4f} N is above {WORSE_RATIO:g} x the old {b_std:.4f} N'
    b_ts, a_ts = before.get('kick_settling_s'), after['kick_settling_s']
    if b_ts is not None and a_ts > WORSE_RATIO * b_ts + WORSE_SETTLE_FLOOR_S:
        return f'it settles after the kick in {a_ts:.2f} s, above {WORSE_RATIO:g} x the old {b_ts:.2f} s'
    return ''


def changed(new: dict[str, Any], old: dict[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """Return ({name: value} to set, [names that would need a process restart]) of ``new`` against ``old``."""
    def same(a, b) -> bool:
        if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
            return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
        if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
            return float(a) == float(b)
        return a == b
    diff = {k: v for k, v in new.items() if k in ALL_SPECS and not same(v, old.get(k))}
    restart = sorted(k for k in diff if ALL_SPECS[k].apply == 'restart')
    return {k: v for k, v in diff.items() if k not in restart}, restart


def switch(rig, values: dict[str, Any], steps: dict[str, float] | None = None) -> float:
    """
    Switch the controller to ``values``; return the wall time without the law (s): 0.0 for a live switch.

    Live (``~/switch_parameters``) unless ``values`` change the loop's wiring or thread; else deactivate, cleanup,
    set ``values`` at once, configure, activate.  ``steps`` (when given) gets each step's wall time (s) by name, in
    order: 'switch' for a live one, where the time without the law went for the other.
    """
    live = not set(values) & set(NOT_SWITCHED_LIVE)
    rig.prepare_switch(SERVICE_TIMEOUT_S, live)  # the clients matched before the switch begins
    steps = {} if steps is None else steps
    t0 = last = time.monotonic()
    if live:
        ok, reason = rig.switch_parameters(values, SERVICE_TIMEOUT_S)
        steps['switch'] = time.monotonic() - t0
        if not ok:
            raise ApplyError(f'the controller refused the parameters ({reason}): nothing changed')
        return 0.0

    def timed(name: str, ok):
        nonlocal last
        now = time.monotonic()
        steps[name] = now - last
        last = now
        return ok

    if not timed('deactivate', rig.change_state('deactivate', SERVICE_TIMEOUT_S)):
        raise ApplyError('the controller refused to deactivate: nothing changed')
    if not timed('cleanup', rig.change_state('cleanup', SERVICE_TIMEOUT_S)):
        rig.change_state('activate', SERVICE_TIMEOUT_S)
        raise ApplyError('the controller refused to clean up: nothing changed, active again')
    # unconfigured: every parameter is taken (the designed surfaces' gains too) and checked as a whole at configure
    reason = timed('set', rig.set_parameters(values, SERVICE_TIMEOUT_S) if values else '')
    if reason:
        for step in ('configure', 'activate'):
            rig.change_state(step, SERVICE_TIMEOUT_S)
        raise ApplyError(f'the controller refused the parameters ({reason}): nothing changed, active again')
    for step in ('configure', 'activate'):
        if not timed(step, rig.change_state(step, SERVICE_TIMEOUT_S)):
            raise ApplyError(f'the controller refused to {step} with the new parameters')
    return time.monotonic() - t0
