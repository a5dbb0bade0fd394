"""
The controller's model of the plant: ``model_plant`` with its ``model_params.<field>``, and the surfaces designed on it.

ROS-free: ``make_model(values)``; ``design_surface(values, model)`` for ``surface_design: model``.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from .surfaces import design_decoupled_surface, linear_surface_row, lqr_gain
from ..models import make_plant, Plant
from ..params import defaults, model_overrides, MODEL_PARAM_PREFIX, ParamError, SEESAW_PLANTS


def make_model(values: Mapping[str, Any]) -> Plant:
    """
    Return the controller's model: ``make_plant(values['model_plant'])`` with its ``model_params.<field>``.

    The model parameters apply to the seesaw plants; another ``model_plant`` with a model parameter other than the
    schema's default is refused.  Raises ParamError naming the parameter (a non-physical value, e.g. I <= 0).
    """
    base = defaults()
    merged = {**base, **values}
    name = merged['model_plant']
    over = model_overrides(merged)
    if name not in SEESAW_PLANTS:
        changed = sorted(k for k, v in over.items() if v != base[MODEL_PARAM_PREFIX + k])
        if changed:
            raise ParamError(MODEL_PARAM_PREFIX + changed[0], "the model parameters are the seesaw's; model_plant "
                             f'{name} takes its nominal parameters')
        over = {}
    try:
        return make_plant(name, **over)
    except ValueError as exc:
        raise ParamError(MODEL_PARAM_PREFIX + (sorted(over)[0] if over else 'm'), str(exc)) from None


#: the law's gains for a rig run on its own model, written by ``dsmfnnc-identify --out`` beside the model (with the
#: sliding poles of ``lqr_sliding_poles`` on that model, ``own_model_values``): the set issue 8 tuned on the rig's CAN
#: path (the shipped defaults until issue 19), plus the model's equivalent control (reach rate 5 /s).  Its fallback,
#: while the health check says the model does not fit, is the same law model-free on issue 8's sliding poles
#: (fallback_sliding_poles_per_s' default).  No FNN leak: the dead zone already stops the drift at rest.  Measured on
#: the rigs of ``bench/per_rig.py`` and the model-off ones of ``bench/own_model_off.py`` (docs/estimators.md).
OWN_MODEL_LAW = {'equivalent_control': 'model', 'reach_rate_per_s': 5.0, 'phi_z': 4.17, 'phi1': 0.143,
                 'eta_theta_per_s': 67.9, 'eta_k_per_s': 1.62, 'k_hat_init_n': 4.2, 'fnn_s1_range': 1.55,
                 'fnn_s1_dot_range': 10.1, 'dead_zone': 0.035, 's1_dot_filter_tau_s': 0.01, 'theta_leak_per_s': 0.0}

#: the quiet model filter of a rig on its own model: it trusts the model's accelerations and the force it applies
#: (the model error is the identification's, ~1 %); its health check (on by default) is the safety net
OWN_MODEL_FILTER = {'state_estimator': 'model', 'estimator_accel_psd': [1e-9, 1e-9], 'estimator_force_psd_n2s': 1e-5}


def own_model_values(model: Plant) -> dict[str, Any]:
    """
    Return what a rig's own configuration sets beside its ``model_params``: surfaces, law, filter (``identify --out``).

    ``surface_design: model`` with the sliding poles of the LQR on ``model`` (``lqr_sliding_poles``, the schema's
    ``lqr_q`` and ``lqr_r``), ``OWN_MODEL_LAW`` and ``OWN_MODEL_FILTER``.
    """
    base = defaults()
    return {'surface_design': 'model', 'sliding_poles_per_s': lqr_sliding_poles(model, base['lqr_q'], base['lqr_r']),
            **OWN_MODEL_LAW, **OWN_MODEL_FILTER}


def design_fallback_surface(gains: Mapping[str, Any], model: Plant) -> dict[str, Any]:
    """
    Return the DESIGNED values of the fallback law: ``fallback_sliding_poles_per_s`` placed on ``model``.

    ``gains`` are the law's, its surfaces already designed (``design_surface``); phi1 is theirs scaled by the two
    surfaces' input gains C B, so the fallback's hitting loop gain K_hat C B / phi1 is the law's.  Raises ParamError
    naming fallback_sliding_poles_per_s when those poles cannot be placed.
    """
    d = _design(gains, model, 'fallback_sliding_poles_per_s')
    k = gains['z_sign'] * gains['z_max'] / gains['phi_z']
    B = np.asarray(model.linearize()[1], dtype=float).reshape(4)
    cb = float(linear_surface_row(gains['c1'], gains['c2'], k, int(gains['main_pair'])) @ B)
    return _designed(d, gains, float(gains['phi1']) * abs(d.cb / cb) if cb else float(gains['phi1']))


def lqr_sliding_poles(model: Plant, lqr_q, lqr_r: float) -> list[float]:
    """
    Return ``sliding_poles_per_s`` [a, b, w] (1/s) that move like the LQR on ``model``: its slowest closed-loop poles.

    The closed loop A - B K of the LQR (weights ``lqr_q``, ``lqr_r``) on the model's linearisation has four poles;
    the sliding motion has three.  Kept: the slowest complex pair -b +- j w and, as -a, the real part of the slowest
    pole left (the fastest closed-loop pole, the surface's own reaching, is the one dropped).  With four real poles:
    the slowest as a double pole -b (w = 0) and the next as -a.  docs/control_law.md section 3.4.
    """
    A, B = model.linearize()
    K = lqr_gain(A, B, lqr_q, lqr_r)
    poles = sorted(np.linalg.eigvals(A - B.reshape(4, 1) @ K.reshape(1, 4)), key=lambda p: -p.real)
    pair = next((p for p in poles if p.imag > 1e-9), None)
    if pair is None:
        return [round(float(-poles[1].real), 4), round(float(-poles[0].real), 4), 0.0]
    rest = [p for p in poles if abs(p.real - pair.real) > 1e-9 or abs(abs(p.imag) - pair.imag) > 1e-9]
    return [round(float(-rest[0].real), 4), round(float(-pair.real), 4), round(float(pair.imag), 4)]


#: what ``surface_design: model`` designs (and a live change of which it refuses)
DESIGNED = ('c1', 'c2', 'z_max', 'z_sign', 'b1_sign', 'phi1')


def sliding_poles_of(values: Mapping[str, Any]) -> list[complex]:
    """Return the three sliding poles of ``sliding_poles_per_s`` [a, b, w]: -a and -b +- j w (1/s)."""
    a, b, w = (float(v) for v in values['sliding_poles_per_s'])
    return [complex(-a, 0.0), complex(-b, w), complex(-b, -w)]


def _design(values: Mapping[str, Any], model: Plant, poles_name: str = 'sliding_poles_per_s'):
    """Design the surface placing the poles ``values[poles_name]`` on ``model``; ParamError naming them if not."""
    A, B = model.linearize()
    try:
        return design_decoupled_surface(A, B, sliding_poles_of({'sliding_poles_per_s': values[poles_name]}),
                                        int(values['main_pair']))
    except ValueError as exc:
        raise ParamError(poles_name, f'surface_design model on {model.name}: {exc}') from None


def _designed(d, values: Mapping[str, Any], phi1: float) -> dict[str, Any]:
    """Return the DESIGNED values of design ``d`` (z_max for values' phi_z) with boundary layer ``phi1``."""
    return {'c1': round(d.c1, 6), 'c2': round(d.c2, 6), 'z_max': round(d.z_max_for(float(values['phi_z'])), 6),
            'z_sign': int(d.z_sign), 'b1_sign': int(d.b1_sign), 'phi1': round(phi1, 6)}


def design_surface(values: Mapping[str, Any], model: Plant) -> dict[str, Any]:
    """
    Return c1, c2, z_max, z_sign, b1_sign and phi1 of the surfaces designed on ``model`` (eqs. 2, 3, 12).

    The sliding poles placed on ``model``'s linearisation; z_max = |k| phi_z with k the design's coupling (phi_z as
    set).  phi1, the boundary layer of the main surface, is the one set for the nominal seesaw scaled by the designed
    surface's input gain C B over the nominal design's, so that the hitting loop's gain K_hat C B / phi1 is the
    nominal's on every rig (the light wedges' surfaces grip 1.4 times harder).  Raises ParamError naming
    sliding_poles_per_s when the poles cannot be placed with a decoupled surface of ``main_pair`` on this model.
    """
    d = _design(values, model)
    nominal = _design(values, make_model({'model_plant': model.name}))
    return _designed(d, values, float(values['phi1']) * abs(d.cb / nominal.cb))
