"""
ROS-free control laws.  ``build_controller(values)`` makes the law named by ``values['law']``.

    from dsmfnnc_ros.control import build_controller
    ctrl = build_controller({'law': 'dsmfnnc', 'c1': 3.5})   # missing names take schema defaults
    u = ctrl.step(state, dt)          # state in the model plant's order, SI; returns N
    ctrl.signals                      # np.ndarray, order SIGNAL_NAMES
"""
from __future__ import annotations

from typing import Any, Mapping

from .base import Controller, SIGNAL_NAMES
from .baselines import Dfsmc, Dsmc, Lqr, Smc
from .dsmfnnc import Dsmfnnc
from .model import design_surface, make_model
from ..models import Plant
from ..params import defaults, ParamError

LAW_CLASSES: dict[str, type[Controller]] = {'dsmfnnc': Dsmfnnc, 'dsmc': Dsmc, 'dfsmc': Dfsmc, 'smc': Smc,
                                            'lqr': Lqr}


def build_controller(values: Mapping[str, Any] | None = None, model: Plant | None = None) -> Controller:
    """
    Build the law ``values['law']`` from parameter values (schema defaults fill the rest).

    ``model`` is the plant model of the model-based laws (dsmc, smc, lqr); by default ``make_model(values)``
    (``model_plant`` with its ``model_params``); with ``surface_design: model`` the surfaces are designed on it.
    Raises ParamError (a ValueError) naming the parameter when a value or combination is invalid.
    """
    merged = defaults()
    merged.update(values or {})
    law = merged['law']
    if law not in LAW_CLASSES:
        raise ParamError('law', f'{law!r} is not one of {sorted(LAW_CLASSES)}')
    if model is None:
        model = make_model(merged)
    if merged.get('surface_design') == 'model':
        merged.update(design_surface(merged, model))
    cls = LAW_CLASSES[law]
    return cls(merged, model) if cls.needs_model else cls(merged)


__all__ = ['build_controller', 'make_model', 'Controller', 'LAW_CLASSES', 'SIGNAL_NAMES']
