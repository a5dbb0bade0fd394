"""
The controller's model of the plant: ``model_plant`` with its ``model_params.<field>``, and the surfaces designed on it.

ROS-free: ``make_model(values)``; ``design_surface(values, model)`` for ``surface_design: model``.
"""
from __future__ import annotations

from typing import Any, Mapping

from .surfaces import design_decoupled_surface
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


#: the law's gains for a rig run on its own model, written by ``dsmfnnc-identify --out`` beside the model: the set
#: issue 8 tuned on the rig's CAN path (the shipped defaults until issue 19), with ``surface_design: model`` placing
#: its sliding poles on the rig's model and scaling phi1.  With the quiet model filter they hold the 19 rigs of
#: ``bench/per_rig.py`` at 0.016-0.048 N at rest in 0.70-2.63 s; the shipped defaults since issue 19 (held over the
#: whole box without a model) are as quiet but 0.1-0.9 s slower there (docs/estimators.md, per rig).  No FNN leak:
#: the dead zone already stops the drift at rest (0.016-0.017 N from 30 s to 420 s on the nominal rig's counts,
#: ``bench/rest_drift.py``), and a leak of 0.05 forgets what the law learned: 0.026 N.
OWN_MODEL_LAW = {'sliding_poles_per_s': [3.537, 4.58, 0.5948], 'phi_z': 4.17, 'phi1': 0.143, 'eta_theta_per_s': 67.9,
                 'eta_k_per_s': 1.62, 'k_hat_init_n': 4.2, 'fnn_s1_range': 1.55, 'fnn_s1_dot_range': 10.1,
                 'dead_zone': 0.035, 's1_dot_filter_tau_s': 0.01, 'theta_leak_per_s': 0.0}

#: what ``surface_design: model`` designs (and a live change of which it refuses)
DESIGNED = ('c1', 'c2', 'z_max', 'z_sign', 'b1_sign', 'phi1')


def sliding_poles_of(values: Mapping[str, Any]) -> list[complex]:
    """Return the three sliding poles of ``sliding_poles_per_s`` [a, b, w]: -a and -b +- j w (1/s)."""
    a, b, w = (float(v) for v in values['sliding_poles_per_s'])
    return [complex(-a, 0.0), complex(-b, w), complex(-b, -w)]


def _design(values: Mapping[str, Any], model: Plant):
    A, B = model.linearize()
    try:
        return design_decoupled_surface(A, B, sliding_poles_of(values), int(values['main_pair']))
    except ValueError as exc:
        raise ParamError('sliding_poles_per_s', f'surface_design model on {model.name}: {exc}') from None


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
    return {'c1': round(d.c1, 6), 'c2': round(d.c2, 6), 'z_max': round(d.z_max_for(float(values['phi_z'])), 6),
            'z_sign': int(d.z_sign), 'b1_sign': int(d.b1_sign),
            'phi1': round(float(values['phi1']) * abs(d.cb / nominal.cb), 6)}
