"""The controller executable as a subprocess, fed joint states by the test probe: parameters through
the parameter services, lifecycle, services, signals topic and every safety reaction."""
from __future__ import annotations

import math
import signal
import threading
import time

import pytest
import yaml
from conftest import CONFIG, diag_values, latest_diag, wait_until
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from lifecycle_msgs.msg import Transition
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from dsmfnnc_ros.control.base import SIGNAL_NAMES

NODE = 'dsmfnnc_controller'
CMD = '/effort_controller/commands'
TILTED = (0.25, 0.0, math.radians(-10.0), 0.0)      # saturates the force (|u| = force_limit_n)
NEAR = (0.02, 0.0, 0.01, 0.0)                         # a modest, non-zero command


def js(x=TILTED, names=('cart_joint', 'wedge_joint')):
    m = JointState()
    m.name = list(names)
    m.position = [float(x[0]), float(x[2])][:len(names)]
    m.velocity = [float(x[1]), float(x[3])][:len(names)]
    return m


class Feeder:
    """Publishes joint states at ``rate_hz`` from a thread; ``last_pub`` is the time of the last one."""

    def __init__(self, probe, rate_hz=500.0, state=TILTED):
        self.pub = probe.publisher('/joint_states', JointState)
        self.period = 1.0 / rate_hz
        self.msg = js(state)
        self.extra: list[JointState] = []       # bad messages to interleave (each sent once)
        self.last_pub = None
        self._run = True
        self.lock = threading.Lock()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self):
        nxt = time.monotonic()
        while self._run:
            with self.lock:
                self.pub.publish(self.msg)
                self.last_pub = time.monotonic()
                if self.extra:
                    self.pub.publish(self.extra.pop(0))
            nxt += self.period
            time.sleep(max(0.0, nxt - time.monotonic()))

    def set_state(self, state):
        with self.lock:
            self.msg = js(state)

    def inject(self, msgs):
        with self.lock:
            self.extra.extend(msgs)

    def stop(self) -> float:
        self._run = False
        self.thread.join(2)
        return self.last_pub


def forces(rec, since=0.0):
    return [(t, m.data[0] if len(m.data) == 1 else float('nan'), len(m.data)) for t, m in rec.snapshot() if t >= since]


def start_controller(launch, probe, feeder_state=TILTED, **params):
    cmds = probe.record(CMD, Float64MultiArray)
    diags = probe.record('/diagnostics', DiagnosticArray)
    proc = launch('controller', params_file=CONFIG / 'controller.yaml', params=params)
    feeder = Feeder(probe, 500.0, feeder_state) if feeder_state is not None else None
    if params.get('autostart', True):
        wait_until(lambda: any(f != 0.0 for _t, f, _n in forces(cmds)), 30, what='non-zero commands')
    return proc, cmds, diags, feeder


@pytest.mark.timeout(60)
def test_invalid_params_file_refused_at_start(launch, tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('dsmfnnc_controller:\n  ros__parameters:\n    c1: -1.0\n    rate_hz: fast\n    law: pid\n')
    proc = launch('controller', params_file=bad)
    rc = proc.wait(30)
    out = proc.output()
    assert rc == 2, out
    assert 'c1' in out and 'out of range' in out, out
    assert 'rate_hz' in out and 'expected a number' in out, out
    assert "law" in out and 'pid' in out, out


@pytest.mark.timeout(90)
def test_parameters_invalid_refused_valid_applied(launch, probe):
    proc, cmds, diags, feeder = start_controller(launch, probe)
    try:
        wait_until(lambda: max(abs(f) for _t, f, _n in forces(cmds)) == pytest.approx(10.0), 5,
                   what='saturated force')
        for name, value, why in (('c1', -1.0, 'out of range'), ('force_limit_n', 0.0, 'out of range'),
                                 ('rate_hz', 'fast', 'expected a number'), ('c1', True, 'expected a number'),
                                 ('c2', float('nan'), 'range'), ('law', 'pid', 'not one of'),
                                 ('signals_every_n', 2.5, 'integer')):
            (res,) = probe.set_params(NODE, {name: value})
            assert not res.successful, (name, value)
            assert name in res.reason and why in res.reason, res.reason
        # (rclpy's descriptor range check answers first for out-of-range doubles; the schema for the rest)
        # nothing changed, and the law kept its limit
        shipped = yaml.safe_load((CONFIG / 'controller.yaml').read_text())[NODE]['ros__parameters']
        names = ['c1', 'c2', 'force_limit_n', 'rate_hz', 'law', 'signals_every_n']
        assert probe.get_params(NODE, names) == [shipped[n] for n in names]
        t_set = time.monotonic()
        assert max(abs(f) for _t, f, _n in forces(cmds, t_set - 0.3)) == pytest.approx(10.0)
        # a valid live change: lower the limit; an int for a double is accepted and coerced
        (res,) = probe.set_params(NODE, {'force_limit_n': 2})
        assert res.successful, res.reason
        t_set = time.monotonic()
        time.sleep(0.5)
        after = [abs(f) for t, f, _n in forces(cmds, t_set + 0.05)]
        assert after and max(after) == pytest.approx(2.0), max(after)
        # a reconfigure param is accepted, stored and said to apply at the next configure
        (res,) = probe.set_params(NODE, {'law': 'lqr'})
        assert res.successful, res.reason   # (rclpy does not forward the reason of a success)
        wait_until(lambda: 'law takes effect at the next configure' in proc.output(), 3, what='log of the pending law')
        wait_until(lambda: (st := latest_diag(diags, NODE)) is not None
                   and diag_values(st).get('pending_reconfigure') == 'law', 3, what='pending_reconfigure in diagnostics')
        # rate change recreates the timer: the achieved rate follows
        (res,) = probe.set_params(NODE, {'rate_hz': 200.0})
        assert res.successful, res.reason
        t_set = time.monotonic()

        def rate_ok():
            st = next((s for tt, a in reversed(diags.snapshot()) if tt > t_set + 1.2 for s in a.status
                       if s.name.startswith(NODE)), None)
            return st is not None and abs(float(diag_values(st)['rate_hz_achieved']) - 200.0) < 20.0
        wait_until(rate_ok, 8, what='achieved rate ~200 Hz in diagnostics')
        n0 = len(forces(cmds, time.monotonic() - 1.0))
        assert 150 <= n0 <= 250, n0
        # the stored law applies after a reconfigure cycle
        for tid in (Transition.TRANSITION_DEACTIVATE, Transition.TRANSITION_CLEANUP,
                    Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
            assert probe.change_state(NODE, tid), tid
        t_re = time.monotonic()
        wait_until(lambda: (st := latest_diag(diags, NODE)) is not None and diag_values(st)['law'] == 'lqr'
                   and diags.snapshot()[-1][0] > t_re, 5, what='law lqr in diagnostics')
    finally:
        feeder.stop()


@pytest.mark.timeout(90)
def test_stale_state_zero_within_timeout_and_error(launch, probe):
    proc, cmds, diags, feeder = start_controller(launch, probe)
    time.sleep(0.5)
    t_last = feeder.stop()
    time.sleep(0.5)
    after = forces(cmds, t_last)
    assert after, 'no commands after the joint states stopped'
    first_zero_run = None
    for i, (t, f, _n) in enumerate(after):
        if all(ff == 0.0 for _t, ff, _nn in after[i:]):
            first_zero_run = t
            break
    assert first_zero_run is not None, after[-10:]
    wire = first_zero_run - t_last
    bound = 0.05 + 2 / 500.0
    st = wait_until(lambda: (st := latest_diag(diags, NODE)) is not None and st.level == DiagnosticStatus.ERROR
                    and st, 5, what='diagnostics ERROR')
    internal = float(diag_values(st)['last_stale_reaction_ms']) * 1e-3
    print(f'stale reaction: {internal * 1e3:.1f} ms in the controller, {wire * 1e3:.1f} ms seen by the probe '
          f'(bound {bound * 1e3:.0f} ms)')
    assert internal <= bound
    st = latest_diag(diags, NODE)
    assert int(diag_values(st)['stale_events']) >= 1
    # states come back: control resumes and the error clears
    feeder = Feeder(probe, 500.0, TILTED)
    try:
        t_back = time.monotonic()
        wait_until(lambda: any(f != 0.0 for _t, f, _n in forces(cmds, t_back)), 5, what='control resumed')
        wait_until(lambda: (st := latest_diag(diags, NODE)) is not None and st.level == DiagnosticStatus.OK
                   and diags.snapshot()[-1][0] > t_back + 1.1, 6, what='diagnostics OK again')
    finally:
        feeder.stop()


@pytest.mark.timeout(90)
def test_bad_joint_states_rejected_counted_never_published(launch, probe):
    proc, cmds, diags, feeder = start_controller(launch, probe, feeder_state=NEAR)
    try:
        nan = float('nan')
        bad = []
        for _ in range(20):
            bad.append(js((nan, 0.0, 0.0, 0.0)))                     # NaN position
            bad.append(js((0.0, float('inf'), 0.0, 0.0)))            # inf velocity
            bad.append(js(NEAR, names=('cart_joint',)))              # wedge missing
            m = js(NEAR)
            m.velocity = [0.0]                                        # malformed: 2 names, 1 velocity
            bad.append(m)
        feeder.inject(bad)
        wait_until(lambda: not feeder.extra, 5, what='bad messages sent')
        time.sleep(1.5)

        def counted():
            st = latest_diag(diags, NODE)
            if st is None:
                return False
            v = diag_values(st)
            return (int(v['rejected_nonfinite']) >= 1 and int(v['rejected_missing_joint']) >= 1
                    and int(v['rejected_malformed']) >= 1) and v
        v = wait_until(counted, 4, what='rejection counters')
        assert int(v['rejected_nonfinite']) <= 40 and int(v['rejected_missing_joint']) <= 20
        # only NaN states for a while: the controller goes stale, publishes 0 N, never NaN
        feeder.stop()
        pub = probe.publisher('/joint_states', JointState)
        for _ in range(100):
            pub.publish(js((nan, nan, nan, nan)))
            time.sleep(0.004)
        time.sleep(0.3)
        allf = forces(cmds)
        assert all(math.isfinite(f) and n == 1 for _t, f, n in allf)
        assert any(f != 0.0 for _t, f, _n in allf)
        assert allf[-1][1] == 0.0
    finally:
        feeder.stop()


@pytest.mark.timeout(60)
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_signal_publishes_zero_before_exit(launch, probe, sig):
    proc, cmds, diags, feeder = start_controller(launch, probe)
    try:
        time.sleep(0.3)
        t_sig = proc.send(sig)
        rc = proc.wait(15)
        time.sleep(0.3)
    finally:
        feeder.stop()
    assert rc == 0, proc.output()
    allf = forces(cmds)
    assert allf[-1][1] == 0.0, allf[-5:]
    assert any(f != 0.0 for t, f, _n in allf if t < t_sig)
    assert 'published 0 N before exit' in proc.output()


@pytest.mark.timeout(90)
def test_lifecycle_deactivate_zero_and_autostart_false(launch, probe):
    proc, cmds, diags, feeder = start_controller(launch, probe)
    try:
        assert probe.get_state(NODE) == 'active'
        assert probe.change_state(NODE, Transition.TRANSITION_DEACTIVATE)
        t_off = time.monotonic()
        time.sleep(0.4)
        allf = forces(cmds)
        assert allf[-1][1] == 0.0
        n = len(allf)
        time.sleep(0.4)
        assert len(forces(cmds)) == n, 'commands published while inactive'
        assert probe.get_state(NODE) == 'inactive'
        wait_until(lambda: (st := latest_diag(diags, NODE)) is not None and st.level == DiagnosticStatus.STALE, 3,
                   what='diagnostics STALE while inactive')
        assert probe.change_state(NODE, Transition.TRANSITION_ACTIVATE)
        wait_until(lambda: any(f != 0.0 for t, f, _n in forces(cmds, t_off + 0.8)), 5, what='control resumed')
    finally:
        feeder.stop()
    proc.stop()
    cmds.clear()
    # autostart false: nothing is published until an operator configures and activates
    proc = launch('controller', params_file=CONFIG / 'controller.yaml', params={'autostart': False})
    feeder = Feeder(probe, 500.0, TILTED)
    try:
        wait_until(lambda: probe.get_state(NODE) == 'unconfigured', 30, what='unconfigured node')
        time.sleep(0.5)
        assert len(cmds) == 0
        assert probe.change_state(NODE, Transition.TRANSITION_CONFIGURE)
        assert probe.change_state(NODE, Transition.TRANSITION_ACTIVATE)
        wait_until(lambda: any(f != 0.0 for _t, f, _n in forces(cmds)), 5, what='commands after activate')
    finally:
        feeder.stop()


@pytest.mark.timeout(60)
def test_services_and_signals_topic(launch, probe, tmp_path):
    sigs = probe.record(f'/{NODE}/signals', Float64MultiArray)
    proc, cmds, diags, feeder = start_controller(launch, probe, feeder_state=NEAR)
    try:
        wait_until(lambda: len(sigs) > 5, 5, what='signals')
        _t, m = sigs.snapshot()[-1]
        assert [d.label for d in m.layout.dim] == list(SIGNAL_NAMES)
        assert len(m.data) == len(SIGNAL_NAMES) and all(math.isfinite(v) for v in m.data)
        assert m.data[SIGNAL_NAMES.index('u')] == pytest.approx(forces(cmds)[-1][1], abs=0.5)
        r = probe.call(Trigger, f'/{NODE}/reset_adaptation')
        assert r.success, r.message
        r = probe.call(Trigger, f'/{NODE}/save_weights')
        assert not r.success and 'weights_file' in r.message
        wf = tmp_path / 'w.npz'
        (res,) = probe.set_params(NODE, {'weights_file': str(wf)})
        assert res.successful
        r = probe.call(Trigger, f'/{NODE}/save_weights')
        assert r.success and wf.exists(), r.message
        r = probe.call(Trigger, f'/{NODE}/load_weights')
        assert r.success, r.message
        wf.write_text('not an npz')
        r = probe.call(Trigger, f'/{NODE}/load_weights')
        assert not r.success and 'failed' in r.message
        time.sleep(0.2)
        assert proc.alive()
        assert any(f != 0.0 for t, f, _n in forces(cmds, time.monotonic() - 0.1))
    finally:
        feeder.stop()
