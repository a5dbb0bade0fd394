"""The controller's model of the plant: ``model_plant`` with its ``model_params.<field>`` (ROS-free)."""
from __future__ import annotations

from typing import Any, Mapping

from ..models import make_plant, Plant
from ..params import defaults, model_overrides, MODEL_PARAM_PREFIX, ParamError, SEESAW_PLANTS


def make_model(values: Mapping[str, Any]) -> Plant:
    """
    Return the controller's model: ``make_plant(values['model_plant'])`` with its ``model_params.<field>``.

    The model parameters apply to the seesaw plants; another ``model_plant`` with a model parameter other than the
    schema's default is refused.  Raises ParamError naming the parameter (a non-physical value, e.g. I <= 0).
    """
    merged = defaults()
    merged.update(values)
    name = merged['model_plant']
    over = model_overrides(merged)
    if name not in SEESAW_PLANTS:
        changed = sorted(k for k, v in over.items() if v != defaults()[MODEL_PARAM_PREFIX + k])
        if changed:
            raise ParamError(MODEL_PARAM_PREFIX + changed[0], "the model parameters are the seesaw's; model_plant "
                             f'{name} takes its nominal parameters')
        over = {}
    try:
        return make_plant(name, **over)
    except ValueError as exc:
        raise ParamError(MODEL_PARAM_PREFIX + (sorted(over)[0] if over else 'm'), str(exc)) from None
