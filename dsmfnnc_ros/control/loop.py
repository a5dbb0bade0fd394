"""
The control loop, ROS-free: what runs between a measurement and the force on the wire.

One ``ControlLoop`` serves the controller node (fed by ``/joint_states`` and its timer) and the offline
simulator ``simulate()`` (fed by the sensor model at the sample times), so stale inputs, input guards,
saturation and the output guard behave offline exactly as on the rig.

    loop = ControlLoop(controller, LoopConfig.from_values(values), plant.joints)
    loop.measure(names, positions, velocities, stamp_ns, now_ns)   # a JointState; or measure_state(...)
    out = loop.tick(now_ns)                                        # once per control period
    out.force_n, out.signals_due, out.event, loop.counters

Time: every ``*_ns`` argument is on one clock, the loop's (the node's steady clock, or ROS time with
``use_sim_time``; simulated time offline).  ``stamp_ns`` is the measurement time (``header.stamp``)
mapped onto that clock by the caller.

Per tick: freshness (a state whose reference time - its arrival, or the older of arrival and stamp
with ``state_stamp_check`` - plus one period is older than ``state_timeout_s`` is stale: 0 N), dt from
the loop clock (clamped to one period when absurd), the law's step (``Controller.step``; an error
answers 0 N), saturation to ``force_limit_n``, a non-finite force -> 0 N, and the gating of the
signals (every ``signals_every_n`` steps, never non-finite).  Between the measurements and the law sits the
state estimator ``state_estimator`` (``estimators.py``): it takes each accepted measurement at its stamp, each
force at its tick, and gives the law the state predicted to the tick; ``none`` hands the measurement on as it
came.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
import math
from typing import Any, Mapping, Sequence

from .base import Controller
from .estimators import build_estimator, StateEstimator
from .excitation import check as check_excitation, Excitation
from ..params import model_overrides, ParamError

#: counters of the loop (all monotonic)
COUNTERS = ('rejected_nonfinite', 'rejected_missing_joint', 'rejected_malformed', 'rejected_implausible',
            'rejected_old_stamp', 'rejected_future_stamp', 'stale_events', 'core_errors', 'nonfinite_outputs',
            'nonfinite_signals', 'actuator_off_events', 'steps', 'states_received')

#: rejection kind (``measure``'s answer) -> counter
REJECTION_COUNTER = {'missing': 'rejected_missing_joint', 'malformed': 'rejected_malformed',
                     'nonfinite': 'rejected_nonfinite', 'implausible': 'rejected_implausible',
                     'old_stamp': 'rejected_old_stamp', 'future_stamp': 'rejected_future_stamp'}

# events of a tick (``TickOutput.event``), for the caller to log
STALE, FRESH_AGAIN, CORE_ERROR, NONFINITE_OUTPUT, NONFINITE_SIGNALS = (
    'stale', 'fresh_again', 'core_error', 'nonfinite_output', 'nonfinite_signals')


@dataclass
class LoopConfig:
    """The loop's parameters (names and units as in ``dsmfnnc_ros.params.controller``)."""

    rate_hz: float = 500.0
    force_limit_n: float = 10.0
    state_timeout_s: float = 0.05
    state_abs_limits: Sequence[float] = (10.0, 100.0, 10.0, 1000.0)
    state_stamp_check: bool = True
    state_future_tolerance_s: float = 0.01
    signals_every_n: int = 5
    cart_joint: str = 'cart_joint'
    wedge_joint: str = 'wedge_joint'
    # the state estimator (dsmfnnc_ros.control.estimators, docs/estimators.md)
    state_estimator: str = 'none'
    model_plant: str = 'seesaw_lagrange'
    model_params: Mapping[str, float] = field(default_factory=dict)   # {field: value}: model_params.<field>
    cart_counts_per_m: float = 20000.0
    wedge_counts_per_rad: float = 16384 / (2 * math.pi)
    estimator_velocity_bandwidth_hz: float = 40.0
    estimator_accel_psd: Sequence[float] = (1e-3, 1e-2)
    estimator_force_psd_n2s: float = 10.0
    estimator_actuation_delay_s: float = 0.0
    estimator_disturbance_psd: Sequence[float] = (0.0, 0.0)
    levant_accel_bound: Sequence[float] = (50.0, 200.0)
    model_health_check: bool = True
    model_health_window_s: float = 1.0
    model_health_fail_counts: float = 20.0
    model_health_recover_counts: float = 5.0
    model_health_recover_s: float = 2.0
    model_health_region: Sequence[float] = (0.05, 0.05)
    model_health_region_timeout_s: float = 3.0
    model_health_recover_window_s: float = 0.25
    # identification excitation (excitation.py), added while started (start_excitation)
    excitation_signal: str = 'multisine'
    excitation_amplitude_n: float = 1.0
    excitation_band_hz: Sequence[float] = (0.2, 3.0)
    excitation_duration_s: float = 30.0
    excitation_seed: int = 0

    @classmethod
    def from_values(cls, values: Mapping[str, Any], **overrides: Any) -> 'LoopConfig':
        """From a parameter dict (extra names are ignored, missing ones take the defaults above)."""
        names = {f.name for f in fields(cls)} - {'model_params'}
        picked = {k: v for k, v in values.items() if k in names}
        return cls(**{**picked, 'model_params': model_overrides(values), **overrides})

    def check(self) -> None:
        """Raise ParamError for a combination the loop cannot run (the excitation's band and signal)."""
        try:
            check_excitation(self.excitation_signal, self.excitation_amplitude_n, self.excitation_band_hz)
        except ValueError as exc:
            raise ParamError('excitation_band_hz', str(exc)) from None

    def make_excitation(self) -> Excitation:
        return Excitation(self.excitation_signal, self.excitation_amplitude_n, self.excitation_band_hz,
                          seed=self.excitation_seed)

    @property
    def period_ns(self) -> float:
        return 1e9 / self.rate_hz

    def estimator_key(self) -> tuple:
        """Return what the estimator is built from: a change of any of these rebuilds (restarts) it."""
        return (self.state_estimator, self.model_plant, tuple(sorted(self.model_params.items())),
                self.cart_counts_per_m, self.wedge_counts_per_rad,
                self.estimator_velocity_bandwidth_hz, tuple(self.estimator_accel_psd), self.estimator_force_psd_n2s,
                self.estimator_actuation_delay_s, tuple(self.estimator_disturbance_psd), tuple(self.levant_accel_bound),
                self.model_health_check, self.model_health_window_s, self.model_health_fail_counts,
                self.model_health_recover_counts, self.model_health_recover_s, tuple(self.model_health_region),
                self.model_health_region_timeout_s, self.model_health_recover_window_s)


class JointStateReader:
    """
    Turns a JointState's (names, positions, velocities) into the plant's state vector.

    ``joint_maps`` are the plant's ``JointMap`` (role, position_index, velocity_index); ``names`` maps a
    role ('cart', 'wedge') to the joint name to look for.  ``read`` returns (state, '') or (None, kind)
    with kind 'missing' (a joint is not in the message) or 'malformed' (array lengths differ from the
    names, or a name appears twice).  Finiteness and plausibility are the loop's checks.
    """

    def __init__(self, joint_maps, names: Mapping[str, str]):
        self.joint_maps = tuple(joint_maps)
        self.set_names(names)

    def set_names(self, names: Mapping[str, str]) -> None:
        self.names = dict(names)
        self._cache_key: tuple | None = None
        self._cache: tuple[list[int] | None, str] = (None, 'missing')

    def read(self, msg_names: Sequence[str], position: Sequence[float], velocity: Sequence[float]):
        key = tuple(msg_names)
        if key != self._cache_key:
            if len(set(key)) != len(key):
                self._cache = (None, 'malformed')       # which of two cart positions is the cart?
            else:
                try:
                    self._cache = ([key.index(self.names[jm.role]) for jm in self.joint_maps], '')
                except ValueError:
                    self._cache = (None, 'missing')
            self._cache_key = key
        idx, why = self._cache
        if idx is None:
            return None, why
        n = len(key)
        if len(position) != n or len(velocity) != n:
            return None, 'malformed'
        state = [0.0, 0.0, 0.0, 0.0]
        for jm, i in zip(self.joint_maps, idx):
            state[jm.position_index] = float(position[i])
            state[jm.velocity_index] = float(velocity[i])
        return state, ''


class TickOutput:
    """What one tick hands to the publisher (one object, reused: no allocation per tick)."""

    __slots__ = ('force_n', 'signals_due', 'event', 'detail', 'excitation_stopped')

    def __init__(self):
        self.force_n = 0.0
        self.excitation_stopped = ''  # the excitation ended at this tick: why
        self.signals_due = False     # publish controller.signals now (finite, every signals_every_n steps)
        self.event = ''              # one of the event names above, or ''
        self.detail = ''             # text for the log line of the event


def _remap(state: Sequence[float], old_maps, new_maps) -> list[float]:
    """Return ``state`` (in the order of ``old_maps``' plant) in the order of ``new_maps``' plant, by joint role."""
    by_role = {m.role: (state[m.position_index], state[m.velocity_index]) for m in old_maps}
    out = [0.0, 0.0, 0.0, 0.0]
    for m in new_maps:
        out[m.position_index], out[m.velocity_index] = by_role[m.role]
    return out


class ControlLoop:
    """Measurements in, one force per tick out; see the module docstring."""

    def __init__(self, controller: Controller, config: LoopConfig, joint_maps=()):
        self.controller = controller
        self.counters = dict.fromkeys(COUNTERS, 0)
        self.reader = JointStateReader(joint_maps, {'cart': config.cart_joint, 'wedge': config.wedge_joint})
        self.out = TickOutput()
        self.joint_maps = tuple(joint_maps)
        self.estimator: StateEstimator | None = None   # None: the measurement is the state
        self._estimator_key: tuple | None = None
        self.configure(config)
        self.state: Sequence[float] | None = None  # the latest accepted measurement
        self.state_ref_ns = 0.0                   # the time its freshness counts from
        self.state_arrival_ns = 0.0
        self.state_stamp_ns = -math.inf
        self.stale = False
        self.last_stale_reaction_ms = float('nan')
        self.actuator_enabled: bool | None = None  # None: never told (no drive, e.g. the simulator)
        self.actuator_was_on = False              # the drive has applied the force since this loop was built
        self.actuator_pending = False             # a drive status is on its way (its publisher matched), not come
        self._last_step_ns: float | None = None
        self._window_errors = 0
        self._window_stale = 0
        self.excitation: Excitation | None = None    # running
        self._excitation_t0_ns = 0.0
        self.excitation_last = 'never started'     # what the last one did

    def configure(self, config: LoopConfig, estimator: StateEstimator | None = None) -> None:
        """
        Take new loop parameters (live); the law's own gains go through ``controller.set_gains``.

        A change of the estimator's parameters rebuilds it, unless ``estimator`` is one already built from
        ``config`` (``prepare_estimator``: the node builds it to refuse a bad one before accepting the change).
        """
        self.config = config
        self._limits = [(i, float(v)) for i, v in enumerate(config.state_abs_limits) if v > 0.0]
        self.reader.set_names({'cart': config.cart_joint, 'wedge': config.wedge_joint})
        key = config.estimator_key()
        if key != self._estimator_key:
            self.set_estimator(estimator if estimator is not None else build_estimator(config, self.joint_maps))
            self._estimator_key = key

    def prepare_estimator(self, config: LoopConfig) -> StateEstimator | None:
        """
        Build the estimator ``config`` asks for if it differs from the running one (None otherwise, or for 'none').

        Raises ParamError naming ``state_estimator`` for parameters without a steady-state gain.
        """
        if config.estimator_key() == self._estimator_key:
            return None
        return build_estimator(config, self.joint_maps)

    # -- inputs -------------------------------------------------------------------------------------
    def measure(self, names: Sequence[str], positions: Sequence[float], velocities: Sequence[float],
                stamp_ns: float, now_ns: float) -> str:
        """Take a JointState: matched by name, then ``measure_state``.  Returns '' or the rejection kind."""
        self.counters['states_received'] += 1
        state, why = self.reader.read(names, positions, velocities)
        if state is None:
            self.counters[REJECTION_COUNTER[why]] += 1
            return why
        return self.measure_state(state, stamp_ns, now_ns)

    def measure_state(self, state: Sequence[float], stamp_ns: float, now_ns: float) -> str:
        """
        Take a state in plant order (SI) measured at ``stamp_ns``, arrived at ``now_ns``.

        Rejected (counted, never stepped, the previous state stays the latest): a non-finite entry, an entry beyond
        ``state_abs_limits``, and with ``state_stamp_check`` a stamp older than ``state_timeout_s`` or ahead of
        ``now_ns`` by more than ``state_future_tolerance_s``.  Returns '' or the rejection kind.
        """
        why = ''
        isfinite = math.isfinite
        if not (isfinite(state[0]) and isfinite(state[1]) and isfinite(state[2]) and isfinite(state[3])):
            why = 'nonfinite'
        else:
            for i, lim in self._limits:
                if abs(state[i]) > lim:
                    why = 'implausible'
                    break
        cfg = self.config
        ref = now_ns
        if not why and cfg.state_stamp_check:
            if stamp_ns - now_ns > cfg.state_future_tolerance_s * 1e9:
                why = 'future_stamp'
            elif cfg.state_timeout_s > 0.0 and now_ns - stamp_ns > cfg.state_timeout_s * 1e9:
                why = 'old_stamp'
            elif stamp_ns < now_ns:
                ref = stamp_ns
        if why:
            self.counters[REJECTION_COUNTER[why]] += 1
            return why
        if self.estimator is not None:
            if self._drive_not_on() and not self.actuator_was_on:
                # a drive waiting for its first command: the plant may be held (on a stop, by hand, the HIL stand-in
                # holds x0 until the drive is enabled), not the free plant the model filter predicts with the forces
                # it is told of.  Run on it, the filter drifted 161 counts off in 0.2 s, then fell back for ~4 s
                # after the release, with a 0.6-0.9 N pulse at each wedge count step (issue 19; over the CAN HIL with
                # the first command held back 1 s: 0.95 N max, 0.127 N std at rest; 0.057 N, 0.014 N with this): it
                # starts afresh at each measurement until the drive applies the force.  A drive status on its way
                # (``actuator_pending``) counts as 'not yet on'; never told of a drive (the simulator) the filter runs
                # from the first state
                self.estimator.reset()
            self.estimator.update(state, stamp_ns * 1e-9)
        self.state = state
        self.state_ref_ns = ref
        self.state_arrival_ns = now_ns
        self.state_stamp_ns = stamp_ns
        return ''

    def set_estimator(self, estimator: StateEstimator | None) -> None:
        """Put a state estimator between the measurements and the law (None: the measurement itself)."""
        self.estimator = estimator
        if estimator is not None:
            estimator.reset()

    def set_actuator_enabled(self, enabled: bool) -> str:
        """
        Whether the actuator applies the force (the CAN bridge's ``drive_enabled``).

        While not, the law holds its adaptation (``Controller.adaptation_hold``) and keeps commanding, so the drive can
        be re-armed.  Returns '' (no change), 'first_off' (off before it was ever on: a drive waiting for commands),
        'off' (counted in ``actuator_off_events``) or 'on'.  Until the drive was first on, the estimator starts
        afresh at each measurement (``measure_state``).
        """
        enabled = bool(enabled)
        self.actuator_pending = False             # it came
        if enabled == self.actuator_enabled:
            self._hold_adaptation()
            return ''
        if not enabled:
            change = 'first_off' if self.actuator_enabled is None else 'off'
            if change == 'off':
                self.counters['actuator_off_events'] += 1
        else:
            change = 'on'
            self.actuator_was_on = True
        self.actuator_enabled = enabled
        self._hold_adaptation()
        return change

    def set_actuator_pending(self, pending: bool) -> bool:
        """
        Say whether a drive status is on its way: its publisher is matched, its (latched) value has not come yet.

        Until it comes, the drive is taken as not yet on (adaptation held, the estimator afresh at each measurement):
        the states can reach the controller before the drive's status does, and the plant may be held meanwhile (issue
        19).  Ignored once a status came.  Returns whether it changed anything.
        """
        pending = bool(pending) and self.actuator_enabled is None
        if pending == self.actuator_pending:
            return False
        self.actuator_pending = pending
        self._hold_adaptation()
        return True

    def _drive_not_on(self) -> bool:
        """Tell whether the drive is known not to apply the force, or its status is on its way (not come yet)."""
        return self.actuator_enabled is False or (self.actuator_enabled is None and self.actuator_pending)

    def _hold_adaptation(self) -> None:
        """
        Hold the law's adaptation while the drive does not apply the force, or while an excitation runs.

        An excitation is a disturbance the law is meant to let through, not learn: adapting to it (Theta, eq. 28, and
        K-hat, eq. 30), the shipped law measured 1.07-1.11 N std at rest after a 20 s excitation in the lockstep
        commission test, 0.32-0.37 N with the hold.
        """
        self.controller.adaptation_hold = self._drive_not_on() or self.excitation is not None

    # -- identification excitation ------------------------------------------------------------------
    def start_excitation(self, now_ns: float) -> str:
        """
        Start adding the configured excitation to the force (``excitation_*``); '' or why it was refused.

        The law's adaptation is held while it runs (``_hold_adaptation``): it balances on what it had learnt.

        Refused while the state is stale or missing, while the drive reports it does not apply the force, or for a
        zero amplitude.  It stops by itself after ``excitation_duration_s`` and at any fault (stale state, a failed
        or non-finite step, the drive off); a stopped one is started again only by another request.
        """
        cfg = self.config
        if self.state is None or self.stale:
            return 'no fresh joint state'
        if self.actuator_enabled is False:
            return 'the drive does not apply the force'
        if self._drive_not_on():
            return "the drive's status has not come yet"
        if cfg.excitation_amplitude_n <= 0.0:
            return 'excitation_amplitude_n is 0'
        try:
            self.excitation = cfg.make_excitation()
        except ValueError as exc:
            return str(exc)
        self._excitation_t0_ns = now_ns
        self._hold_adaptation()
        self.excitation_last = (f'running: {cfg.excitation_signal} {cfg.excitation_amplitude_n:g} N, '
                                f'{cfg.excitation_band_hz[0]:g}-{cfg.excitation_band_hz[1]:g} Hz, '
                                f'{cfg.excitation_duration_s:g} s')
        return ''

    def stop_excitation(self, why: str) -> bool:
        """Stop the excitation (True if one was running); ``why`` is kept in ``excitation_last``."""
        if self.excitation is None:
            return False
        self.excitation = None
        self._hold_adaptation()
        self.excitation_last = f'stopped: {why}'
        self.out.excitation_stopped = why
        return True

    # -- the tick ----------------------------------------------------------------------------------
    def resume(self) -> None:
        """After a gap in the loop (inactive, stale): no dt and no derivative across it."""
        self._last_step_ns = None
        self.controller.resume()

    def forget_state(self) -> None:
        """Drop the latest state (its times are on a clock no longer in use)."""
        self.state = None
        self.stale = False
        self.state_stamp_ns = -math.inf
        if self.estimator is not None:
            self.estimator.reset()

    def take_over(self, old: 'ControlLoop') -> None:
        """
        Go on from where ``old`` (the loop this one replaces, between two of its steps) is: a switch with no gap.

        Carried over: the counters, the drive's state, the latest accepted state with its times and staleness (the
        new configuration judges its age at the next tick; a plant of another joint order gets it remapped by the
        joints' roles) and the time of the last step, so the next tick steps the new law as the old one would have
        been stepped.  The estimator: the old one itself when this configuration builds the same one (its state,
        its forces, its health check); else the new one starts on the old one's estimate at that state's stamp
        (the model filter from its positions and velocities; the per-joint filters from the positions, as at any
        restart) and is told the force on the wire from that stamp on.  The law starts afresh (its adaptation too,
        as after configure).  An excitation is not carried: ``old``'s is stopped (``old.excitation_last`` says so).
        """
        old.stop_excitation('the law was switched')
        self.excitation_last = old.excitation_last
        self.counters = dict(old.counters)
        self._window_errors, self._window_stale = old._window_errors, old._window_stale
        self.actuator_enabled = old.actuator_enabled
        self.actuator_was_on = old.actuator_was_on
        self.actuator_pending = old.actuator_pending
        self._hold_adaptation()
        self.last_stale_reaction_ms = old.last_stale_reaction_ms
        self._last_step_ns = old._last_step_ns
        same_estimator = (old.estimator is not None and self._estimator_key == old._estimator_key
                          and self.joint_maps == old.joint_maps)
        if same_estimator:
            self.estimator = old.estimator
        if old.state is None:
            return
        stamp_s = old.state_stamp_ns * 1e-9
        carried = list(old.estimator.output(stamp_s)) if old.estimator is not None and old.estimator.t is not None \
            else list(old.state)
        if self.joint_maps != old.joint_maps:
            carried = _remap(carried, old.joint_maps, self.joint_maps)
        self.state = carried
        self.state_ref_ns, self.state_arrival_ns = old.state_ref_ns, old.state_arrival_ns
        self.state_stamp_ns, self.stale = old.state_stamp_ns, old.stale
        if self.estimator is not None and not same_estimator:
            self.estimator.update(carried, stamp_s)
            if old._last_step_ns is not None and not self._drive_not_on():
                delay = self.config.estimator_actuation_delay_s      # applied from that stamp on
                self.estimator.command(old.out.force_n, min(stamp_s, old._last_step_ns * 1e-9) - delay)

    def tick(self, now_ns: float) -> TickOutput:
        out = self.out
        out.signals_due = False
        out.event = out.detail = out.excitation_stopped = ''
        cfg = self.config
        period_ns = cfg.period_ns
        timeout = cfg.state_timeout_s
        state = self.state
        # A command is held for one period, so the state it is computed from must still be younger than
        # the timeout at the next tick: stale when age + period > timeout.
        if state is None or (timeout > 0.0 and now_ns - self.state_ref_ns + period_ns > timeout * 1e9):
            self._last_step_ns = None
            out.force_n = 0.0
            if self.estimator is not None:
                self.estimator.command(0.0, now_ns * 1e-9)
            if state is not None and not self.stale:
                self.stale = True
                self.counters['stale_events'] += 1
                self._window_stale += 1
                self.last_stale_reaction_ms = (now_ns - self.state_ref_ns) * 1e-6
                out.event = STALE
                out.detail = (f'joint state older than state_timeout_s={timeout:g} s: 0 N '
                              f'({self.last_stale_reaction_ms:.1f} ms after the last state)')
            self.stop_excitation('joint state stale')
            return out
        if self.stale:
            self.stale = False
            self.controller.resume()              # the first step after the gap: no derivative spike
            out.event = FRESH_AGAIN
        dt_ns = period_ns if self._last_step_ns is None else now_ns - self._last_step_ns
        if not 0 < dt_ns < 10 * period_ns:
            dt_ns = period_ns
        self._last_step_ns = now_ns
        if self.estimator is not None:
            state = self.estimator.output(now_ns * 1e-9)
            # a law that uses its model (equivalent_control: model) drops it while the model does not fit
            self.controller.model_trusted = not getattr(self.estimator, 'on_fallback', False)
        try:
            u = float(self.controller.step(state, dt_ns / 1e9))
        except (ValueError, ArithmeticError) as exc:
            self.counters['core_errors'] += 1
            self._window_errors += 1
            out.event, out.detail = CORE_ERROR, f'control step failed ({exc}): 0 N'
            u = 0.0
        lim = cfg.force_limit_n
        if not math.isfinite(u):
            self.counters['nonfinite_outputs'] += 1
            self._window_errors += 1
            out.event, out.detail = NONFINITE_OUTPUT, 'non-finite force from the control law: 0 N'
            u = 0.0
        if self.excitation is not None:
            if out.event in (CORE_ERROR, NONFINITE_OUTPUT):
                self.stop_excitation('the control step failed')
            elif self.actuator_enabled is False:
                self.stop_excitation('the drive does not apply the force')
            elif now_ns - self._excitation_t0_ns >= cfg.excitation_duration_s * 1e9:
                self.stop_excitation(f'excitation_duration_s {cfg.excitation_duration_s:g} s done')
            else:
                u += self.excitation.value((now_ns - self._excitation_t0_ns) * 1e-9)
        if u > lim or u < -lim:                  # belt and braces; the law saturates already
            u = lim if u > 0 else -lim
        out.force_n = u
        if self.estimator is not None:
            self.estimator.command(0.0 if self._drive_not_on() else u, now_ns * 1e-9)
        self.counters['steps'] += 1
        n = cfg.signals_every_n
        if n and self.counters['steps'] % n == 0:
            for v in self.controller.signals:
                if not math.isfinite(v):
                    self.counters['nonfinite_signals'] += 1
                    self._window_errors += 1
                    out.event, out.detail = NONFINITE_SIGNALS, 'non-finite internal signals: sample dropped'
                    break
            else:
                out.signals_due = True
        return out

    def window(self) -> tuple[int, int]:
        """
        Return (errors, stale events) since the previous call.

        Core errors, non-finite forces and signals; the times the state went stale (each answered with 0 N) - so a
        diagnostics window in which anything went wrong says so even if it recovered before the report.
        """
        w = (self._window_errors, self._window_stale)
        self._window_errors = self._window_stale = 0
        return w
