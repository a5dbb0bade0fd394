"""ROS-free control laws.  ``build_controller(values)`` makes the law named by ``values['law']``.

    from dsmfnnc_ros.control import build_controller
    ctrl = build_controller({'law': 'dsmfnnc', 'c1': 3.5})   # missing names take schema defaults
    u = ctrl.step(state, dt)          # state in the model plant's order, SI; returns N
    ctrl.signals                      # np.ndarray, order SIGNAL_NAMES
"""
from __future__ import annotations

from typing import Any, Mapping

from ..params import defaults
from .base import SIGNAL_NAMES, SIGNAL_UNITS, Controller


def build_controller(values: Mapping[str, Any] | None = None, model=None) -> Controller:
    """Build the law ``values['law']`` from parameter values (schema defaults fill the rest).

    ``model`` is the nominal plant for the model-based laws (dsmc, smc, lqr); by default
    ``make_plant(values['model_plant'])`` with nominal parameters.  Raises ParamError (a ValueError)
    naming the parameter when a value or combination is invalid."""
    from sim_plant_node.plants import make_plant

    from .baselines import Dfsmc, Dsmc, Lqr, Smc
    from .dsmfnnc import Dsmfnnc

    merged = defaults()
    merged.update(values or {})
    if model is None:
        model = make_plant(merged['model_plant'])
    law = merged['law']
    classes = {'dsmfnnc': Dsmfnnc, 'dsmc': Dsmc, 'dfsmc': Dfsmc, 'smc': Smc, 'lqr': Lqr}
    if law not in classes:
        from ..params import ParamError
        raise ParamError('law', f'{law!r} is not one of {sorted(classes)}')
    cls = classes[law]
    return cls(merged, model) if cls.needs_model else cls(merged)


__all__ = ['build_controller', 'Controller', 'SIGNAL_NAMES', 'SIGNAL_UNITS']
