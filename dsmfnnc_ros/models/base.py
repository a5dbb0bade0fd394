"""
Common plant interface: parameters, dynamics, contacts, linearisation, fixed-step RK4.

Every plant is a fourth-order system in the paper's form (eq. 1): two second-order pairs
``(x1, x2)`` and ``(x3, x4)`` with ``x2 = d(x1)/dt`` and ``x4 = d(x3)/dt``, one scalar input ``u``
and one scalar disturbance input ``d`` whose meaning each plant documents.  The state vector is in
the plant's own order (``state_names``), SI units.  Plants are ROS-free and allocation-light: the
derivative works on Python floats.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
import math
from typing import ClassVar, Sequence

import numpy as np


@dataclass(frozen=True)
class JointMap:
    """
    How a plant pair is published as a ROS joint.

    ``role`` is ``'cart'`` (prismatic, published under the ``cart_joint`` name) or ``'wedge'``
    (revolute, published under ``wedge_joint``); ``position_index``/``velocity_index`` index the
    plant's state vector.
    """

    role: str
    position_index: int
    velocity_index: int


@dataclass(frozen=True)
class Contact:
    """
    A one-sided stop on a position state: the state rests on it and does not pass through.

    ``limit`` is the absolute position of the stop (symmetric, ±limit), in the state's unit.
    Hitting it is plastic: the velocity into the stop is removed.
    """

    name: str
    position_index: int
    velocity_index: int
    limit: float


class Plant:
    """
    Base class.

    Subclasses define ``Params`` (a frozen dataclass), the class attributes below,
    ``free_accelerations`` and, where they have one, an analytic ``linearize``.
    """

    name: ClassVar[str]
    state_names: ClassVar[tuple[str, str, str, str]]
    state_units: ClassVar[tuple[str, str, str, str]]
    joints: ClassVar[tuple[JointMap, ...]]
    disturbance_doc: ClassVar[str] = 'additive input disturbance (same unit as u)'
    input_unit: ClassVar[str] = 'N'
    Params: ClassVar[type]

    def __init__(self, **overrides: float):
        fields = {f.name for f in dataclasses.fields(self.Params)}
        unknown = sorted(set(overrides) - fields)
        if unknown:
            raise ValueError(f'{self.name}: unknown plant parameter(s) {unknown}; known: {sorted(fields)}')
        for key, value in overrides.items():
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                raise ValueError(f'{self.name}: plant parameter {key} must be a finite number, got {value!r}')
        self.params = dataclasses.replace(self.Params(), **{k: float(v) for k, v in overrides.items()})
        self._check_params()
        self.contacts: tuple[Contact, ...] = self._contacts()
        self.active_contacts: list[str] = []

    # -- to be provided by subclasses -------------------------------------------------------------
    #: parameters that must be > 0, and >= 0 (checked when the plant is built)
    positive_params: ClassVar[tuple[str, ...]] = ('force_limit',)
    nonnegative_params: ClassVar[tuple[str, ...]] = ()

    def _check_params(self) -> None:
        """Raise ValueError naming the parameter if a value is physically meaningless."""
        for key in self.positive_params:
            if getattr(self.params, key) <= 0:
                raise ValueError(f'{self.name}: plant parameter {key} must be > 0, got {getattr(self.params, key)}')
        for key in self.nonnegative_params:
            if getattr(self.params, key) < 0:
                raise ValueError(f'{self.name}: plant parameter {key} must be >= 0, got {getattr(self.params, key)}')

    def _contacts(self) -> tuple[Contact, ...]:
        return ()

    @property
    def force_limit_n(self) -> float:
        """Return the actuator saturation |u| <= force_limit_n, in the unit ``input_unit``."""
        return float(self.params.force_limit)

    def x0_paper(self) -> np.ndarray:
        """Return the paper's initial state for this plant (plant state order, SI)."""
        raise NotImplementedError

    def settle_bands(self) -> dict[int, float]:
        """Absolute settling bands: {state index: half-width} for the regulated position states."""
        raise NotImplementedError

    def free_accelerations(self, x: Sequence[float], u: float, d: float) -> tuple[float, float]:
        """Free (unconstrained) accelerations (dx2/dt, dx4/dt)."""
        raise NotImplementedError

    def _constrained_accelerations(self, x, u, d, blocked: tuple[bool, bool]) -> tuple[float, float]:
        """
        Accelerations while the pairs flagged in ``blocked`` rest on a stop (their acceleration is 0).

        Default: just zero the blocked pair (exact for decoupled pairs); coupled plants override.
        """
        a2, a4 = self.free_accelerations(x, u, d)
        return (0.0 if blocked[0] else a2), (0.0 if blocked[1] else a4)

    # -- shared machinery ---------------------------------------------------------------------------
    def deriv(self, x: Sequence[float], u: float, d: float = 0.0) -> np.ndarray:
        """dx/dt with actuator saturation and stop contacts applied."""
        lim = self.force_limit_n
        u = -lim if u < -lim else (lim if u > lim else u)
        a2, a4 = self.free_accelerations(x, u, d)
        if self.contacts:
            blocked = [False, False]
            acc = (a2, a4)
            for c in self.contacts:
                pair = 0 if c.position_index == 0 else 1
                side = 1.0 if x[c.position_index] >= c.limit else (-1.0 if x[c.position_index] <= -c.limit else 0.0)
                if side and side * x[c.velocity_index] >= 0.0 and side * acc[pair] >= 0.0:
                    blocked[pair] = True
            if blocked[0] or blocked[1]:
                a2, a4 = self._constrained_accelerations(x, u, d, (blocked[0], blocked[1]))
        return np.array((x[1], a2, x[3], a4))

    def apply_contacts(self, x: np.ndarray) -> list[str]:
        """
        Project x onto the admissible set after an integration step (plastic impact).

        Returns the names of the contacts that are active (resting or hit).
        """
        active = []
        for c in self.contacts:
            p = x[c.position_index]
            if abs(p) >= c.limit:
                side = 1.0 if p > 0 else -1.0
                x[c.position_index] = side * c.limit
                if side * x[c.velocity_index] > 0.0:
                    self._impact(x, c)
                active.append(c.name)
        return active

    def _impact(self, x: np.ndarray, contact: Contact) -> None:
        """
        Plastic impact on ``contact``: remove the velocity into the stop (in place).

        Coupled plants override this to conserve the momentum the stop's impulse does not act on.
        """
        x[contact.velocity_index] = 0.0

    def rk4_step(self, x: np.ndarray, u: float, d: float, h: float) -> np.ndarray:
        """One classical RK4 step of length h (s) with u and d held (zero-order hold)."""
        k1 = self.deriv(x, u, d)
        k2 = self.deriv(x + 0.5 * h * k1, u, d)
        k3 = self.deriv(x + 0.5 * h * k2, u, d)
        k4 = self.deriv(x + h * k3, u, d)
        out = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        #: names of the stops the state rests on or hit in the last step (for logging and metrics)
        self.active_contacts = self.apply_contacts(out) if self.contacts else []
        return out

    def input_gain(self, x: Sequence[float], a0: tuple[float, float] | None = None) -> tuple[float, float]:
        """
        Return the input gains (d(dx2/dt)/du, d(dx4/dt)/du) at x.

        At x, ignoring saturation and contacts (plants are affine in u); ``a0``: the free accelerations at u = d = 0 if
        the caller has them already.
        """
        if a0 is None:
            a0 = self.free_accelerations(x, 0.0, 0.0)
        a1 = self.free_accelerations(x, 1.0, 0.0)
        return a1[0] - a0[0], a1[1] - a0[1]

    def affine_terms(self, x: Sequence[float]) -> tuple[tuple[float, float], tuple[float, float]]:
        """
        Return the control-affine form of the free dynamics at x (eq. 1): dx2/dt = f1 + b1 u, dx4/dt = f2 + b2 u.

        Returns ``((f1, f2), (b1, b2))``: the drift at u = d = 0 and the input gain, what the model-based
        laws (DSMC's equivalent control, eq. 9) need from the nominal model.
        """
        f = self.free_accelerations(x, 0.0, 0.0)
        return f, self.input_gain(x, f)

    def numeric_linearization(self, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
        """Return (A, B) at the origin by central finite differences of the free dynamics."""
        def f(x, u):
            a2, a4 = self.free_accelerations(x, u, 0.0)
            return np.array((x[1], a2, x[3], a4))
        A = np.zeros((4, 4))
        z = np.zeros(4)
        for j in range(4):
            e = np.zeros(4)
            e[j] = eps
            A[:, j] = (f(z + e, 0.0) - f(z - e, 0.0)) / (2 * eps)
        B = ((f(z, eps) - f(z, -eps)) / (2 * eps)).reshape(4, 1)
        return A, B

    def linearize(self) -> tuple[np.ndarray, np.ndarray]:
        """Return (A, B) of the free dynamics at the origin; analytic where the subclass provides it."""
        return self.numeric_linearization()

    def limit_violations(self, x: Sequence[float]) -> list[str]:
        """Names of hard limits the state is on or beyond (stops count as violations)."""
        out = []
        for c in self.contacts:
            if abs(x[c.position_index]) >= c.limit - 1e-12:
                out.append(c.name)
        return out
