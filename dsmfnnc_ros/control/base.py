"""
The controller interface every law shares (DSMFNNC and the four baselines).

A controller is built from a dict of parameter values (names and meanings in
``dsmfnnc_ros.params``) and, for model-based laws, a nominal ``Plant``.  ``step`` takes the state in
the plant's own order and the time since the previous step, returns the saturated force and leaves
its internal signals in ``signals`` (order ``SIGNAL_NAMES``) for logging.  ROS-free.
"""
from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from ..params import ParamError, validate

#: order of ``Controller.signals`` (also the order of the controller node's signals topic)
SIGNAL_NAMES = ('s1', 's1_dot', 's2', 'z', 'u_eq', 'u_hit', 'k_hat', 'theta_norm', 'u_unsat', 'u')


def check_loop_params(g: Mapping[str, Any]) -> None:
    """
    Check the consistency of the loop parameters.

    A command is held for one period, so the state it comes from must be allowed to be at least one period old when the
    next tick checks it.
    """
    timeout, rate = g.get('state_timeout_s'), g.get('rate_hz')
    if timeout is not None and rate is not None and 0.0 < timeout < 2.0 / rate:
        raise ParamError('state_timeout_s', f'{timeout:g} s is shorter than two control periods (2/rate_hz = '
                         f'{2.0 / rate:g} s): every state would be stale; use 0 (off) or >= {2.0 / rate:g}')


class Controller:
    """
    Base class: validation of the inputs of ``step`` and the signals buffer.

    ``adaptation_hold``: set True while the actuator does not apply the force (a disabled or faulted
    drive): an adaptive law then keeps what it learned unchanged (no update, no leakage), because
    the error it sees is not the answer to its force.  Laws without adaptation ignore it.
    ``model_trusted``: cleared by the loop while the model filter's health check says the model does not fit; a law
    that adds its model's equivalent control (DSMFNNC with ``equivalent_control: model``) drops it meanwhile.
    """

    name = 'base'

    def __init__(self, gains: Mapping[str, Any]):
        self.adaptation_hold = False
        self.model_trusted = True
        self.signals = np.zeros(len(SIGNAL_NAMES))
        self.gains: dict[str, Any] = {}
        self.set_gains(gains)

    # -- public API --------------------------------------------------------------------------------
    def set_gains(self, gains: Mapping[str, Any]) -> None:
        """
        Validate and take new parameter values (a full or partial dict).

        Raises ParamError naming the parameter and leaves the controller unchanged if any value or combination is
        invalid.
        """
        merged = dict(self.gains)
        merged.update(validate(gains))
        check_loop_params(merged)
        self._check(merged)
        previous = self.gains
        self.gains = merged
        try:
            self._apply_gains()
        except ParamError:
            self.gains = previous
            if previous:
                self._apply_gains()
            raise

    def reset(self) -> None:
        """Back to the initial internal state (filters, adaptation)."""

    def step(self, state: Sequence[float], dt: float) -> float:
        """
        One control step: state in plant order (SI), dt > 0 in s.

        Returns the force (N), saturated to ``force_limit_n``.  Raises ValueError naming the bad value for non-finite
        input or dt <= 0.
        """
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f'dt must be finite and > 0 s, got {dt!r}')
        if len(state) != 4:
            raise ValueError(f'state must have 4 entries, got {len(state)}')
        for i in range(4):
            if not math.isfinite(state[i]):
                raise ValueError(f'state[{i}] is not finite: {state[i]!r}')
        u = self._step(state, dt)
        # each element: a sum of large finite signals can overflow and look non-finite
        if not (math.isfinite(u) and np.isfinite(self.signals).all()):
            # e.g. a huge but finite state overflowed a derivative: never hand on a NaN, start clean
            bad = [n for n, v in zip(SIGNAL_NAMES, self.signals) if not math.isfinite(v)]
            self.reset()
            self.signals[:] = 0.0
            raise ValueError(f'law {self.name} produced non-finite {bad or ["u"]} for state {list(state)}; '
                             'controller reset')
        return u

    def resume(self) -> None:
        """
        Resume after a gap in the measurements.

        Forget the filters (no derivative across the gap), keep what was learned.
        """

    # -- for subclasses ----------------------------------------------------------------------------
    def _check(self, g: Mapping[str, Any]) -> None:
        """Cross-parameter consistency; raise ParamError."""

    def _apply_gains(self) -> None:
        """Recompute derived constants after ``self.gains`` changed."""

    def _step(self, state: Sequence[float], dt: float) -> float:
        raise NotImplementedError

    def _saturate(self, u: float) -> float:
        lim = self.gains['force_limit_n']
        return -lim if u < -lim else (lim if u > lim else u)
