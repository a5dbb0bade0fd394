"""
The ROS-free control loop (dsmfnnc_ros.control.loop).

The ROS-free control loop (dsmfnnc_ros.control.loop): input guards, staleness by arrival and by stamp,
dt, the output guard, signal gating, adaptation hold and the diagnostics window - the behaviour the
controller node and simulate() share.
"""
from __future__ import annotations

import math

from conftest import own_config_values
from dsmfnnc_ros.control import build_controller
from dsmfnnc_ros.control.base import SIGNAL_NAMES
from dsmfnnc_ros.control.loop import (
    ControlLoop, CORE_ERROR, FRESH_AGAIN, JointStateReader, LoopConfig, NONFINITE_OUTPUT,
    NONFINITE_SIGNALS, STALE,
)
from dsmfnnc_ros.control.model import make_model
from dsmfnnc_ros.drive_status import DriveStatusWatch
from dsmfnnc_ros.models import make_plant
from dsmfnnc_ros.models.sensor import RigSensor
from dsmfnnc_ros.params import CONTROLLER_SPECS, defaults
import numpy as np
import pytest

pytestmark = pytest.mark.offline   # judges nothing by the wall clock (conftest.py)

MS = 1_000_000
NAMES = ['cart_joint', 'wedge_joint']
NEAR = (0.02, 0.0, 0.01, 0.0)
JOINTS = make_plant('seesaw_lagrange').joints


def make_loop(**cfg) -> ControlLoop:
    gains = {k: v for k, v in cfg.items() if k in CONTROLLER_SPECS and k not in LoopConfig.__dataclass_fields__}
    return ControlLoop(build_controller(gains), LoopConfig(**{k: v for k, v in cfg.items() if k not in gains}), JOINTS)


def js(x):
    return NAMES, [x[0], x[2]], [x[1], x[3]]


def reader():
    return JointStateReader(JOINTS, {'cart': 'c', 'wedge': 'w'})


def test_joint_state_reader_matches_by_name_any_order():
    r = reader()
    assert r.read(['w', 'c'], [0.1, 0.2], [1.0, 2.0]) == ([0.2, 2.0, 0.1, 1.0], '')
    assert r.read(['x', 'c', 'w'], [9.0, 0.2, 0.1], [9.0, 2.0, 1.0]) == ([0.2, 2.0, 0.1, 1.0], '')


@pytest.mark.parametrize('names,pos,vel,why', [
    (['c'], [0.1], [0.1], 'missing'),
    (['c', 'w'], [0.1], [0.1, 0.2], 'malformed'),
    (['c', 'w'], [0.1, 0.2], [], 'malformed'),
    (['c', 'w', 'c'], [0.1, 0.2, 0.3], [0.0, 0.0, 0.0], 'malformed'),      # which cart position is it?
    (['x', 'c', 'w', 'x'], [0.0, 0.1, 0.2, 0.3], [0.0] * 4, 'malformed'),
])
def test_joint_state_reader_rejects(names, pos, vel, why):
    assert reader().read(names, pos, vel) == (None, why)


def test_joint_state_reader_rename():
    r = reader()
    r.read(['c', 'w'], [0, 0], [0, 0])
    r.set_names({'cart': 'a', 'wedge': 'b'})
    assert r.read(['c', 'w'], [0, 0], [0, 0]) == (None, 'missing')
    assert r.read(['a', 'b'], [1, 2], [3, 4])[0] == [1.0, 3.0, 2.0, 4.0]


@pytest.mark.parametrize('pos,vel,why,counter', [
    ([math.nan, 0.2], [0.0, 0.0], 'nonfinite', 'rejected_nonfinite'),
    ([0.1, 0.2], [0.0, math.inf], 'nonfinite', 'rejected_nonfinite'),
    ([1e300, 0.0], [0.0, 0.0], 'implausible', 'rejected_implausible'),
])
def test_bad_states_rejected_counted_and_never_stepped(pos, vel, why, counter):
    loop = make_loop()
    assert loop.measure(NAMES, *js(NEAR)[1:], 0, 0) == ''
    assert loop.measure(NAMES, pos, vel, MS, MS) == why
    assert loop.counters[counter] == 1 and loop.state == [0.02, 0.0, 0.01, 0.0]    # the previous one stays
    assert loop.tick(2 * MS).force_n != 0.0


def test_duplicate_joint_names_counted_as_malformed():
    loop = make_loop()
    assert loop.measure(['cart_joint', 'wedge_joint', 'cart_joint'], [0.1, 0.0, 0.3], [0.0] * 3, 0, 0) == 'malformed'
    assert loop.counters['rejected_malformed'] == 1 and loop.state is None


def test_implausible_limits_per_entry_and_zero_disables():
    loop = make_loop(state_abs_limits=[1.0, 10.0, 1.0, 0.0])
    assert loop.measure_state([0.9, -9.0, -0.9, 1e6], 0, 0) == ''        # within; wedge velocity unlimited
    for bad in ([1.0 + 1e-9, 0, 0, 0], [0, 0, -1.5, 0], [0, -10.5, 0, 0]):
        assert loop.measure_state(bad, 0, 0) == 'implausible'
    loop.configure(LoopConfig(state_abs_limits=[0.0] * 4))
    assert loop.measure_state([1e300, 0, 0, 0], 0, 0) == ''
    shipped = CONTROLLER_SPECS['state_abs_limits'].default          # generous: no paper plant comes near
    for name in ('seesaw_lagrange', 'seesaw_paper', 'cart_pole', 'ball_beam', 'tora'):
        x0 = make_plant(name).x0_paper()
        assert all(abs(v) <= lim / 5 for v, lim in zip(x0, shipped)), name


def test_stale_by_arrival_zero_force_once_counted_then_resume_without_derivative_spike():
    loop = make_loop(state_timeout_s=0.05, rate_hz=500.0, signals_every_n=1)
    s1_dot = SIGNAL_NAMES.index('s1_dot')
    assert loop.tick(0).force_n == 0.0 and loop.counters['stale_events'] == 0   # nothing yet: 0 N, no event
    loop.measure_state(NEAR, 0, 0)
    for k in range(1, 24):                       # age + period <= 50 ms: fresh
        out = loop.tick(k * 2 * MS)
        assert out.force_n != 0.0 and out.event == '', k
    out = loop.tick(49 * MS)                     # 49 + 2 > 50: stale
    assert out.force_n == 0.0 and out.event == STALE and 'state_timeout_s' in out.detail
    assert loop.stale and loop.counters['stale_events'] == 1 and loop.last_stale_reaction_ms == pytest.approx(49.0)
    assert loop.tick(60 * MS).event == '' and loop.counters['stale_events'] == 1     # counted once
    assert loop.window() == (0, 1) and loop.window() == (0, 0)       # the window says so, once
    loop.measure_state((0.03, 0.0, 0.02, 0.0), 100 * MS, 100 * MS)
    out = loop.tick(100 * MS)
    assert out.event == FRESH_AGAIN and out.force_n != 0.0 and not loop.stale
    assert loop.controller.signals[s1_dot] == 0.0                  # no derivative across the gap


def test_timeout_zero_disables_staleness():
    loop = make_loop(state_timeout_s=0.0)
    loop.measure_state(NEAR, 0, 0)
    assert loop.tick(10_000 * MS).force_n != 0.0


def test_stamp_check_old_and_future_stamps_rejected_and_freshness_counts_from_the_stamp():
    loop = make_loop(state_timeout_s=0.05, state_future_tolerance_s=0.01)
    now = 1000 * MS
    assert loop.measure_state(NEAR, now - 51 * MS, now) == 'old_stamp'
    assert loop.measure_state(NEAR, now + 11 * MS, now) == 'future_stamp'
    assert loop.counters['rejected_old_stamp'] == 1 and loop.counters['rejected_future_stamp'] == 1
    assert loop.state is None
    assert loop.measure_state(NEAR, now + 5 * MS, now) == ''      # within the tolerance: aged from arrival
    assert loop.state_ref_ns == now
    assert loop.measure_state(NEAR, now - 40 * MS, now) == ''     # 40 ms old on arrival: ages from the stamp
    assert loop.tick(now).force_n != 0.0
    assert loop.tick(now + 9 * MS).force_n == 0.0 and loop.stale  # 49 + 2 > 50 ms by the stamp
    # a source without synchronised clocks: by arrival only
    loop = make_loop(state_stamp_check=False)
    assert loop.measure_state(NEAR, 0, now) == '' and loop.tick(now + 2 * MS).force_n != 0.0


def test_dt_from_the_loop_clock_and_clamped():
    loop = make_loop(rate_hz=500.0, signals_every_n=1, state_timeout_s=0.0)
    ref = build_controller({})
    a, b = NEAR, (0.03, 0.0, 0.015, 0.0)
    loop.measure_state(a, 0, 0)
    loop.tick(0)
    loop.measure_state(b, 3 * MS, 3 * MS)
    loop.tick(3 * MS)                             # dt 3 ms, not the nominal 2 ms
    ref.step(list(a), 0.002)
    ref.step(list(b), 0.003)
    assert np.array_equal(loop.controller.signals, ref.signals)
    loop.tick(3 * MS + 100 * MS)                  # 100 ms > 10 periods: dt clamped to one period
    ref.step(list(b), 0.002)
    assert np.array_equal(loop.controller.signals, ref.signals)


class _Fake:
    """A law whose step answers what the test says."""

    def __init__(self):
        self.answer = 1.0
        self.signals = np.zeros(len(SIGNAL_NAMES))
        self.adaptation_hold = False
        self.resumed = 0

    def step(self, state, dt):
        if isinstance(self.answer, Exception):
            raise self.answer
        return self.answer

    def resume(self):
        self.resumed += 1


def test_output_guard_core_errors_and_nonfinite_signals_never_on_the_wire():
    fake = _Fake()
    loop = ControlLoop(fake, LoopConfig(state_timeout_s=0.0, force_limit_n=10.0, signals_every_n=1), JOINTS)
    loop.measure_state(NEAR, 0, 0)
    out = loop.tick(0)
    assert out.force_n == 1.0 and out.signals_due
    fake.answer = 25.0
    assert loop.tick(2 * MS).force_n == 10.0                       # saturated to force_limit_n
    fake.answer = -math.inf
    out = loop.tick(4 * MS)
    assert out.force_n == 0.0 and out.event == NONFINITE_OUTPUT and loop.counters['nonfinite_outputs'] == 1
    fake.answer = ValueError('law failed')
    out = loop.tick(6 * MS)
    assert out.force_n == 0.0 and out.event == CORE_ERROR and 'law failed' in out.detail
    fake.answer, fake.signals[3] = 1.0, math.nan
    out = loop.tick(8 * MS)
    assert out.force_n == 1.0 and not out.signals_due and out.event == NONFINITE_SIGNALS
    assert loop.counters['nonfinite_signals'] == 1 and loop.counters['core_errors'] == 1
    assert loop.window() == (3, 0) and loop.window() == (0, 0)


def test_signals_gated_every_n_steps():
    loop = make_loop(signals_every_n=3, state_timeout_s=0.0)
    loop.measure_state(NEAR, 0, 0)
    due = [loop.tick(k * 2 * MS).signals_due for k in range(9)]
    assert due == [False, False, True] * 3
    loop.configure(LoopConfig(signals_every_n=0, state_timeout_s=0.0))
    assert not any(loop.tick(k * 2 * MS).signals_due for k in range(9, 20))


def test_drive_disabled_holds_the_adaptation_and_keeps_commanding():
    loop = make_loop(state_timeout_s=0.0)
    ctrl = loop.controller
    far = (0.2, 0.0, -0.1, 0.0)
    assert loop.actuator_enabled is None and not ctrl.adaptation_hold        # no drive known: learning
    assert loop.set_actuator_enabled(False) == 'first_off' and loop.counters['actuator_off_events'] == 0
    assert loop.set_actuator_enabled(True) == 'on' and loop.set_actuator_enabled(True) == ''
    assert loop.set_actuator_enabled(False) == 'off' and loop.counters['actuator_off_events'] == 1
    loop.measure_state(far, 0, 0)
    k_hat, theta = ctrl.k_hat, ctrl.fnn.theta.copy()
    for k in range(50):
        assert loop.tick(k * 2 * MS).force_n != 0.0        # still commanding: the bridge re-arms on fresh commands
    assert ctrl.k_hat == k_hat and (ctrl.fnn.theta == theta).all()
    loop.set_actuator_enabled(True)
    for k in range(50, 100):
        loop.tick(k * 2 * MS)
    assert ctrl.k_hat != k_hat


def test_an_excitation_holds_the_adaptation_while_it_runs_and_only_then():
    loop = make_loop(state_timeout_s=0.0, excitation_amplitude_n=2.0, excitation_duration_s=0.2)
    ctrl = loop.controller
    loop.measure_state((0.2, 0.0, -0.1, 0.0), 0, 0)
    assert loop.start_excitation(0) == '' and ctrl.adaptation_hold
    k_hat, theta = ctrl.k_hat, ctrl.fnn.theta.copy()
    for k in range(150):                        # 0.3 s: the excitation's 0.2 s, then 0.1 s without
        loop.tick(k * 2 * MS)
        if k == 99:
            assert ctrl.k_hat == k_hat and (ctrl.fnn.theta == theta).all()
    assert loop.excitation is None and not ctrl.adaptation_hold and ctrl.k_hat != k_hat
    loop.set_actuator_enabled(False)            # the drive's hold outlasts an excitation stopped meanwhile
    loop.set_actuator_enabled(True)
    assert loop.start_excitation(0.4e9) == '' and ctrl.adaptation_hold
    loop.set_actuator_enabled(False)
    loop.tick(0.4e9 + 2 * MS)
    assert loop.excitation is None and ctrl.adaptation_hold
    loop.set_actuator_enabled(True)
    assert not ctrl.adaptation_hold


def test_forget_state_after_a_clock_change():
    loop = make_loop()
    loop.measure_state(NEAR, 0, 0)
    loop.forget_state()
    assert loop.state is None and loop.tick(2 * MS).force_n == 0.0 and loop.counters['stale_events'] == 0


# -- identification excitation ------------------------------------------------------------------------
def _excited_pair(**cfg):
    """Two loops, one excited from t = 0, fed the same state: their force difference is the excitation."""
    loops = [make_loop(law='lqr', **cfg), make_loop(law='lqr', **cfg)]
    for loop in loops:
        loop.measure(*js(NEAR), 0, 0)
    return loops


def test_excitation_adds_a_bounded_known_signal_and_stops_after_its_duration():
    plain, excited = _excited_pair(excitation_amplitude_n=0.5, excitation_duration_s=2.0)
    assert excited.start_excitation(0) == ''
    diffs = []
    for k in range(1500):                       # 3 s at 500 Hz, the state kept fresh
        t = k * 2 * MS
        for loop in (plain, excited):
            loop.measure(*js(NEAR), t, t)
        u0, u1 = plain.tick(t).force_n, excited.tick(t).force_n
        diffs.append(u1 - u0)
        assert abs(u1) <= excited.config.force_limit_n
        if k == 1000:
            assert excited.out.excitation_stopped == 'excitation_duration_s 2 s done'
    d = np.array(diffs)
    assert 0.45 < np.abs(d[:1000]).max() <= 0.5 + 1e-12          # peak = amplitude
    assert np.all(d[1000:] == 0.0)                                 # stopped after 2 s
    assert excited.excitation_last == 'stopped: excitation_duration_s 2 s done'
    spectrum = np.abs(np.fft.rfft(d[:1000]))
    f = np.fft.rfftfreq(1000, 0.002)
    assert spectrum[f > 6.0].max() < 0.05 * spectrum.max()         # inside its 0.2-3 Hz band


@pytest.mark.parametrize('fault,why', [('stale', 'joint state stale'),
                                       ('drive_off', 'the drive does not apply the force')])
def test_excitation_stops_at_a_fault_and_needs_a_new_request(fault, why):
    _, loop = _excited_pair(excitation_amplitude_n=0.5)
    assert loop.start_excitation(0) == ''
    loop.tick(0)
    if fault == 'stale':
        loop.tick(100 * MS)                     # no state for 100 ms > state_timeout_s
    else:
        loop.set_actuator_enabled(False)
        loop.measure(*js(NEAR), 2 * MS, 2 * MS)
        loop.tick(2 * MS)
    assert loop.excitation is None and loop.excitation_last == f'stopped: {why}'
    loop.set_actuator_enabled(True)
    loop.measure(*js(NEAR), 200 * MS, 200 * MS)
    loop.tick(200 * MS)
    assert loop.excitation is None             # not back by itself


def test_excitation_refused_without_fresh_state_or_with_zero_amplitude_and_bad_bands_refused():
    loop = make_loop()
    assert loop.start_excitation(0) == 'no fresh joint state'
    loop.measure(*js(NEAR), 0, 0)
    loop.set_actuator_enabled(False)
    assert loop.start_excitation(0) == 'the drive does not apply the force'
    zero = make_loop(excitation_amplitude_n=0.0)
    zero.measure(*js(NEAR), 0, 0)
    assert zero.start_excitation(0) == 'excitation_amplitude_n is 0'
    for band in ((3.0, 1.0), (0.0, 1.0), (1.0, 500.0), (0.01, 0.05)):
        with pytest.raises(ValueError, match='excitation_band_hz'):
            LoopConfig(excitation_band_hz=band).check()


def test_prbs_excitation_is_plus_minus_its_amplitude():
    plain, excited = _excited_pair(excitation_signal='prbs', excitation_amplitude_n=0.3)
    assert excited.start_excitation(0) == ''
    d = set()
    for k in range(500):
        t = k * 2 * MS
        for loop in (plain, excited):
            loop.measure(*js(NEAR), t, t)
        d.add(round(excited.tick(t).force_n - plain.tick(t).force_n, 12))
    assert d == {0.3, -0.3}


def _own_loop() -> tuple[object, ControlLoop]:
    """Return the nominal seesaw and a loop on its own configuration (test_can_hil.own_model_file): the model filter."""
    plant = make_plant('seesaw_lagrange')
    values = {**defaults(), **own_config_values(plant)}
    gains = {k: v for k, v in values.items() if k in CONTROLLER_SPECS}
    model = make_model(gains)
    return plant, ControlLoop(build_controller(gains, model=model), LoopConfig.from_values(values), model.joints)


def _held_then_released(hold_s: float, outage_s: tuple[float, float] | None = None, seconds: float = 5.0,
                        told: str = 'off'):
    """
    Run the HIL stand-in's start: x0 held while the drive waits for its first command.

    The states flow meanwhile (1 kHz integer counts, the bridge's velocity filter), the controller at 500 Hz
    commanding; released when the drive is on.  ``outage_s``: (start, end) after the release with the drive off
    (force 0, the plant free).  ``told``: what the controller knows of the drive before the release — 'off' (its
    latched status said so), 'pending' (a drive-status publisher matched, silent: ``DriveStatusWatch``) or 'nothing'.
    Returns (t after the release, force, the loop).
    """
    plant, loop = _own_loop()
    sensor = RigSensor.for_plant(plant)
    x = np.array(plant.x0_paper(), dtype=float)
    h, applied, t_out, u_out = 0.00025, 0.0, [], []
    if told == 'off':
        assert loop.set_actuator_enabled(False) == 'first_off'
    elif told == 'pending':
        assert loop.set_actuator_pending(True) and loop.controller.adaptation_hold
    for k in range(int(round((hold_s + seconds) / h))):
        t = k * h
        after = t - hold_s
        on = after >= 0.0 and not (outage_s and outage_s[0] <= after < outage_s[1])
        if (on or loop.actuator_enabled is not None) and on != loop.actuator_enabled:   # 'nothing': no 'off' said
            loop.set_actuator_enabled(on)
        sensor.observe(t, x)
        if k % 4 == 0:                                       # its encoder frame of this ms
            assert loop.measure_state(sensor.measure(x), sensor.stamp_s * 1e9, t * 1e9) == ''
        if k % 8 == 0:                                       # a tick each 2 ms
            u = loop.tick(t * 1e9).force_n
            applied = u if on else 0.0                       # (the actuation delay left out)
            t_out.append(after)
            u_out.append(u)
        if after >= 0.0:                                     # held at x0 until the release
            x = plant.rk4_step(x, applied, 0.0, h)
    return np.array(t_out), np.array(u_out), loop


@pytest.mark.parametrize('hold_s, told', [(0.0, 'off'), (0.2, 'off'), (1.0, 'off'), (1.0, 'pending')])
def test_the_model_filter_starts_when_the_drive_first_applies_the_force_not_on_the_held_plant(hold_s, told):
    """
    Issue 19: a held plant (the HIL stand-in holds x0 until the drive is enabled) is not the model's free plant.

    Run on it with the commands it was told of, the filter drifted 161 counts off in 0.2 s, fell back for ~4 s after
    the release, and each wedge count step on the fallback gave a 0.6-0.9 N pulse at rest (0.862 N in a CI run).
    Until the drive is first on the filter starts afresh at each state: at rest after the release as quiet as without a
    hold, and never on the fallback.  A drive status on its way (its publisher matched, its value not come) counts
    as 'not yet on' too: the states of the bridge can come before its latched status.
    """
    t, u, loop = _held_then_released(hold_s, told=told)
    at_rest = np.abs(u[(t >= 3.0) & (t < 5.0)])
    summary = loop.estimator.summary()
    print(f'held {hold_s} s: at rest max {at_rest.max():.3f} N, std {at_rest.std():.4f} N; fallbacks '
          f'{summary["model_fallbacks"]:.0f}')
    assert summary['model_fallbacks'] == 0.0
    assert at_rest.max() < 0.15                           # 0.044-0.056 N; 0.88-0.90 N with the filter run held


def test_a_drive_outage_after_the_first_on_keeps_the_model_filter_running():
    """Off after it was on, the plant is free and the model with 0 N is right: no restart (one settled it later)."""
    t, u, loop = _held_then_released(0.2, outage_s=(0.3, 0.5))
    assert loop.counters['actuator_off_events'] == 1 and loop.estimator.restarts == 0
    assert loop.estimator.summary()['model_fallbacks'] == 0.0
    assert np.abs(u[(t >= 3.5) & (t < 5.0)]).max() < 0.15


def test_told_nothing_of_a_held_plant_the_filter_falls_back_which_is_why_a_silent_status_counts_as_not_on():
    """The case the pending status covers: run on the held plant from the first state, the filter falls back."""
    t, u, loop = _held_then_released(1.0, told='nothing')
    assert loop.estimator.summary()['model_fallbacks'] > 0.0
    assert np.abs(u[(t >= 3.0) & (t < 5.0)]).max() > 0.3                # the pulses at rest (0.88-0.90 N)


def test_a_pending_drive_status_holds_until_it_comes_and_is_ignored_after():
    loop = make_loop(state_timeout_s=0.0)
    ctrl = loop.controller
    loop.measure_state(NEAR, 0, 0)
    assert loop.set_actuator_pending(True) and ctrl.adaptation_hold and loop.actuator_enabled is None
    assert loop.start_excitation(0) == "the drive's status has not come yet"
    assert loop.set_actuator_pending(False) and not ctrl.adaptation_hold      # given up on: as without a drive
    loop.set_actuator_pending(True)
    assert loop.set_actuator_enabled(True) == 'on' and not loop.actuator_pending and not ctrl.adaptation_hold
    assert not loop.set_actuator_pending(True) and not ctrl.adaptation_hold   # a status came: ignored


class _Sub:
    def __init__(self):
        self.publishers = 0

    def get_publisher_count(self):
        return self.publishers


class _Log:
    def __init__(self):
        self.lines = []

    def info(self, text):
        self.lines.append(('info', text))

    def warning(self, text):
        self.lines.append(('warn', text))


def test_drive_status_watch_takes_a_matched_silent_publisher_as_not_on_then_gives_up_with_a_warning():
    loop, sub, log = make_loop(), _Sub(), _Log()
    watch = DriveStatusWatch(sub, loop, log, '/bridge/drive_enabled', wait_s=2.0)
    watch.poll(0)
    assert not loop.actuator_pending and not log.lines                   # no publisher: as without a drive status
    sub.publishers = 1
    watch.poll(1 * MS)
    assert loop.actuator_pending and loop.controller.adaptation_hold and log.lines[-1][0] == 'info'
    watch.poll(2001 * MS)
    assert loop.actuator_pending                                          # 2 s not over yet
    watch.poll(2002 * MS)
    assert not loop.actuator_pending and not loop.controller.adaptation_hold
    assert log.lines[-1][0] == 'warn' and 'said nothing in 2 s' in log.lines[-1][1]
    watch.poll(3000 * MS)
    assert not loop.actuator_pending and len(log.lines) == 2              # once
    loop2 = make_loop()
    watch2 = DriveStatusWatch(sub, loop2, log, '/t')
    watch2.poll(0)
    loop2.set_actuator_enabled(False)                                     # it came: the watch is done
    watch2.poll(5000 * MS)
    assert loop2.actuator_enabled is False and not loop2.actuator_pending and len(log.lines) == 3


def _gone_stale() -> ControlLoop:
    """Return a loop (state_timeout_s 0.05) whose one state, taken at 0, went stale at its tick of 49 ms."""
    loop = make_loop(state_timeout_s=0.05)
    loop.measure_state(NEAR, 0, 0)
    assert loop.tick(49 * MS).event == STALE
    return loop


def test_a_switched_loop_steps_its_law_at_the_next_tick_on_the_old_loops_state_drive_and_counters():
    """``take_over`` (the controller's ``~/switch_parameters``): no tick without a law, nothing forgotten."""
    old = make_loop(state_timeout_s=0.05, excitation_amplitude_n=2.0)
    old.set_actuator_enabled(True)
    old.measure_state(NEAR, 0, 0)
    for k in range(3):
        assert old.tick(k * 2 * MS).force_n != 0.0
    assert old.start_excitation(4 * MS) == ''
    new = make_loop(state_timeout_s=0.05, law='lqr')
    new.take_over(old)
    # the old loop's excitation is stopped (a kick's caller sees why), not carried
    assert old.excitation is None and new.excitation is None
    assert new.excitation_last == 'stopped: the law was switched'
    assert new.actuator_enabled is True and not new.controller.adaptation_hold
    fresh = make_loop(state_timeout_s=0.05, law='lqr')
    fresh.measure_state(NEAR, 0, 0)
    u = new.tick(6 * MS).force_n
    assert u != 0.0 and u == pytest.approx(fresh.tick(6 * MS).force_n)     # the new law on the carried state
    assert new.counters['steps'] == 4 and new.counters['stale_events'] == 0
    # a stale state stays stale through a switch by the same timeout: 0 N, counted once, fresh with the next state
    new = make_loop(state_timeout_s=0.05, law='lqr')
    new.take_over(_gone_stale())
    out = new.tick(52 * MS)
    assert out.force_n == 0.0 and out.event == '' and new.counters['stale_events'] == 1
    assert new.window() == (0, 1)                                   # the old loop's window goes on
    new.measure_state(NEAR, 60 * MS, 60 * MS)
    out = new.tick(60 * MS)
    assert out.event == FRESH_AGAIN and out.force_n != 0.0
    # ... and a longer timeout judges it fresh at once: the new law steps on it (its estimator started on it)
    new = make_loop(state_timeout_s=0.5, state_estimator='kinematic')
    new.take_over(_gone_stale())
    out = new.tick(52 * MS)
    assert out.event == FRESH_AGAIN and out.force_n != 0.0
    assert new.estimator.output(52e-3)[0] == pytest.approx(NEAR[0]) and new.estimator.output(52e-3)[2] == \
        pytest.approx(NEAR[2])
    # a state the new limits would refuse is carried all the same (it was accepted): the law steps on it
    old = make_loop()
    old.measure_state(NEAR, 0, 0)
    new = make_loop(state_abs_limits=[0.01, 0.0, 0.0, 0.0], law='lqr')
    new.take_over(old)
    assert new.tick(2 * MS).force_n != 0.0 and new.counters['rejected_implausible'] == 0


def test_a_switch_keeps_the_running_estimator_when_it_would_build_the_same_and_remaps_another_joint_order():
    plant, old = _own_loop()
    values = {**defaults(), **own_config_values(plant), 'eta_k_per_s': 3.0}     # a gain of the law only
    gains = {k: v for k, v in values.items() if k in CONTROLLER_SPECS}
    model = make_model(gains)
    new = ControlLoop(build_controller(gains, model=model), LoopConfig.from_values(values), model.joints)
    old.measure_state(NEAR, 0, 0)
    old.tick(2 * MS)
    kept = old.estimator
    new.take_over(old)
    assert new.estimator is kept and new.estimator.t == 0.0        # its state, forces and health check go on
    # another plant's joint order (cart_pole: wedge first): the state by the joints' roles
    old = make_loop()
    old.measure_state(NEAR, 0, 0)
    pole = make_plant('cart_pole')
    new = ControlLoop(build_controller({}), LoopConfig(), pole.joints)
    new.take_over(old)
    assert new.state == [NEAR[2], NEAR[3], NEAR[0], NEAR[1]]


def test_a_switch_in_the_transient_onto_the_own_model_filter_settles_and_never_falls_back():
    """
    From the shipped law (measured states) to the rig's own configuration (model filter) at 1.0 s, the wedge moving.

    The switch comes between a measurement and the next tick, so that tick steps on what the old loop took: the
    filter starts on it (the source's velocities) and is told the force on the wire; its estimate at that tick is
    the true state within a few counts, no fallback follows, and the loop settles about as the unswitched one
    (1.48 s here) and is as quiet at rest as its own.
    """
    plant = make_plant('seesaw_lagrange')
    values = {**defaults(), **own_config_values(plant)}
    gains = {k: v for k, v in values.items() if k in CONTROLLER_SPECS}
    model = make_model(gains)
    loop = make_loop()
    sensor = RigSensor.for_plant(plant)
    x = np.array(plant.x0_paper(), dtype=float)
    h, applied, t_out, u_out, x_out = 0.00025, 0.0, [], [], []
    k_switch = int(round(1.0 / h)) + 5                 # after the measurement of k = 4004, before the tick of 4008
    first = None
    for k in range(int(round(5.0 / h))):
        t = k * h
        if k == k_switch:
            new = ControlLoop(build_controller(gains, model=model), LoopConfig.from_values(values), model.joints)
            new.take_over(loop)
            loop = new
        sensor.observe(t, x)
        if k % 4 == 0:
            assert loop.measure_state(sensor.measure(x), sensor.stamp_s * 1e9, t * 1e9) == ''
        if k % 8 == 0:
            applied = loop.tick(t * 1e9).force_n
            if k > k_switch and first is None:
                first = (np.array(loop.estimator.output(t)) - x, applied)
            t_out.append(t)
            u_out.append(applied)
            x_out.append(x.copy())
        x = plant.rk4_step(x, applied, 0.0, h)
    error, u_first = first
    print(f'first tick after the switch: {u_first:+.3f} N; estimate - truth {np.round(error, 4)}')
    q = (1.0 / values['cart_counts_per_m'], 1.0 / values['wedge_counts_per_rad'])
    assert abs(error[0]) <= 3 * q[0] and abs(error[2]) <= 3 * q[1] and abs(error[3]) <= 0.1, error
    t, u, xs = np.array(t_out), np.array(u_out), np.array(x_out)
    outside = np.where((np.abs(xs[:, 0]) >= 0.01) | (np.abs(xs[:, 2]) >= math.radians(0.5)))[0]
    settled_s = t[outside[-1]] + 0.002
    rest = np.abs(u[t >= 3.0])
    print(f'switched at 1.0 s: settled {settled_s:.2f} s, at rest std {rest.std():.4f} N, max {rest.max():.3f} N')
    assert loop.estimator.summary()['model_fallbacks'] == 0.0 and loop.counters['steps'] == len(t)
    assert settled_s <= 2.0                                      # 1.39 s
    assert rest.std() <= 0.05 and rest.max() <= 0.3             # 0.010 N (the shipped law alone: 0.11 N)
