"""
The named views ``dsmfnnc-live`` serves beside the raw topics: ROS-free, plain values in, JSON-ready dicts out.

Each view has a JSON schema (``VIEW_SCHEMAS``) whose properties carry their units, so that the Foxglove app offers
the fields by name (``/dsmfnnc_live/state.theta_deg``) where the raw topics give arrays (``position[1]``,
``data[6]``).  Field names end in their unit where they have one.
"""
from __future__ import annotations

import math
from typing import Any, Iterable, Mapping, Sequence

STATE_VIEW = '/dsmfnnc_live/state'
FORCE_VIEW = '/dsmfnnc_live/force'
SIGNALS_VIEW = '/dsmfnnc_live/signals'

#: unit suffix of each of the controller's signal labels (control/base.py SIGNAL_NAMES; README "Signals"); a label
#: not listed (another law's) goes out as it is
SIGNAL_FIELDS = {'s1': 's1', 's1_dot': 's1_dot', 's2': 's2', 'z': 'z', 'u_eq': 'u_eq_n', 'u_hit': 'u_hit_n',
                 'k_hat': 'k_hat_n', 'theta_norm': 'theta_norm_n', 'u_unsat': 'u_unsat_n', 'u': 'u_n'}
SIGNAL_DESCRIPTIONS = {
    's1': 'main sliding surface s1 = c1 (x1 - z) + x2 (eqs. 1-13)', 's1_dot': 'd(s1)/dt, per second',
    's2': 'sub sliding surface s2 = c2 x3 + x4', 'z': 'intermediate target z of x1, |z| <= Zu',
    'u_eq_n': 'u_FNN (eqs. 14-30) for DSMFNNC (the equivalent control for dsmc/smc), N',
    'u_hit_n': 'hitting control, N',
    'k_hat_n': 'adaptive hitting gain K-hat, N', 'theta_norm_n': 'norm of the FNN weights, N',
    'u_unsat_n': 'force before saturation, N', 'u_n': 'force commanded (after saturation), N'}


def _number(description: str) -> dict[str, Any]:
    return {'type': ['number', 'null'], 'description': description}


VIEW_SCHEMAS: dict[str, dict[str, Any]] = {
    STATE_VIEW: {'title': 'dsmfnnc_ros/LiveState', 'type': 'object', 'properties': {
        'stamp_s': _number('header.stamp of the joint state (measurement time), s'),
        'x_m': _number('cart position x, m'), 'x_dot_m_s': _number('cart velocity, m/s'),
        'theta_rad': _number('wedge angle theta, rad (positive: the right end down)'),
        'theta_deg': _number('wedge angle theta, deg'),
        'theta_dot_rad_s': _number('wedge angular velocity, rad/s'),
        'theta_dot_deg_s': _number('wedge angular velocity, deg/s')}},
    FORCE_VIEW: {'title': 'dsmfnnc_ros/LiveForce', 'type': 'object', 'properties': {
        'force_n': _number('cart force commanded (data[0] of the command topic), N')}},
    SIGNALS_VIEW: {'title': 'dsmfnnc_ros/LiveSignals', 'type': 'object', 'properties': {
        name: _number(text) for name, text in SIGNAL_DESCRIPTIONS.items()}, 'additionalProperties': True},
}


def _finite(value: float) -> float | None:
    """JSON has no NaN or infinity: a non-finite value goes out as null."""
    value = float(value)
    return value if math.isfinite(value) else None


def state_view(stamp_s: float, names: Sequence[str], position: Sequence[float], velocity: Sequence[float],
               cart_joint: str, wedge_joint: str) -> dict[str, Any] | None:
    """
    Return the cart and wedge of a JointState by joint name (SI and degrees), or None when either joint is missing.

    A joint without a velocity gives ``None`` there (a JointState may leave ``velocity`` empty).
    """
    try:
        i, j = list(names).index(cart_joint), list(names).index(wedge_joint)
    except ValueError:
        return None
    if len(position) <= max(i, j):
        return None
    has_velocity = len(velocity) > max(i, j)
    theta = _finite(position[j])
    theta_dot = _finite(velocity[j]) if has_velocity else None
    return {'stamp_s': _finite(stamp_s), 'x_m': _finite(position[i]),
            'x_dot_m_s': _finite(velocity[i]) if has_velocity else None,
            'theta_rad': theta, 'theta_deg': None if theta is None else math.degrees(theta),
            'theta_dot_rad_s': theta_dot, 'theta_dot_deg_s': None if theta_dot is None else math.degrees(theta_dot)}


def force_view(data: Sequence[float]) -> dict[str, Any] | None:
    """Return the commanded force (``data[0]``), or None for an empty command."""
    return {'force_n': _finite(data[0])} if len(data) else None


def signals_view(labels: Iterable[str], data: Sequence[float]) -> dict[str, Any]:
    """Return the controller's signals by their ``layout.dim`` labels, named with their units (``SIGNAL_FIELDS``)."""
    return {SIGNAL_FIELDS.get(label, label): _finite(v) for label, v in zip(labels, data)}


def diagnostic_levels(statuses: Iterable[Any]) -> Mapping[str, tuple[int, str]]:
    """Return {status name: (level, message)} of a DiagnosticArray's statuses (level as an int)."""
    out = {}
    for st in statuses:
        level = st.level
        out[st.name] = (level[0] if isinstance(level, (bytes, bytearray)) else int(level), st.message)
    return out
