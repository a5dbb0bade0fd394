"""
The controller executable as a subprocess, fed joint states by the test probe.

The controller executable as a subprocess, fed joint states by the test probe: parameters through
the parameter services, lifecycle, services, signals topic and every safety reaction.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
import re
import signal
import statistics
import threading
import time

from conftest import CONFIG, diag_values, identified_file, latest_diag, thread_affinities, wait_until
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from dsmfnnc_ros.control.base import SIGNAL_NAMES
from dsmfnnc_ros.node_common import cpu_list_text
from dsmfnnc_ros.params import ALL_SPECS, CONTROLLER_SPECS, defaults
from lifecycle_msgs.msg import Transition
import numpy as np
import psutil
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray
from std_srvs.srv import Trigger
import yaml

NODE = 'dsmfnnc_controller'
CMD = '/effort_controller/commands'
TILTED = (0.25, 0.0, math.radians(-10.0), 0.0)      # saturates the force (|u| = force_limit_n)
NEAR = (0.02, 0.0, 0.01, 0.0)                         # a modest, non-zero command; |s1| outside the dead zone
ZERO = (0.0, 0.0, 0.0, 0.0)                           # s1 = 0: inside the dead zone, Theta does not move
# Slack on the stale reaction as seen on the wire, on top of the state_timeout_s + 2 periods:
# the bound covers the controller's own reaction (age + period > timeout, checked once a period); the
# wire adds two loopback DDS hops (< 1 ms each, measured ~0.1 ms) and the delay before the controller's
# executor takes the last state (its receipt time is stamped in the callback, so a late callback makes the
# internal figure look shorter than the wire's).  On this 2-core machine shared with another test run a
# process can wait one scheduler latency period (CFS: 6-24 ms) before it runs: 30 ms covers that once.
# Both ends are DDS timestamps (the feeder's source_timestamp, the probe's received_timestamp), so the
# test process's own scheduling is not in the measurement.
WIRE_SLACK_S = 0.030
# The feeder is a Python thread of the test process: a stall of that process (the VM's, see README
# "soak") stops the joint states, and the controller rightly goes stale.  A gap is recorded above
# GAP_RECORD_S; one of SOURCE_STALL_S or more can explain a stale event at state_timeout_s = 50 ms
# (stale when age + one 2 ms period > 50 ms; the age also holds up to a period of tick phase and the
# sub-millisecond delivery).  A stale event without such a gap is the controller's fault.
GAP_RECORD_S = 0.010
SOURCE_STALL_S = 0.045


def stamp(m, t_ns=None):
    """header.stamp = t_ns (default: now on the system clock, the controller's ROS clock without sim time)."""
    t_ns = time.time_ns() if t_ns is None else int(t_ns)
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
    return m


def js(x=TILTED, names=('cart_joint', 'wedge_joint'), t_ns=None):
    m = JointState()
    m.name = list(names)
    m.position = [float(x[0]), float(x[2])][:len(names)]
    m.velocity = [float(x[1]), float(x[3])][:len(names)]
    return stamp(m, t_ns)


class Feeder:
    """Publishes joint states at ``rate_hz`` from a thread; ``last_pub`` is the time of the last one."""

    def __init__(self, probe, rate_hz=500.0, state=TILTED):
        self.pub = probe.publisher('/joint_states', JointState)
        self.period = 1.0 / rate_hz
        self.msg = js(state)
        self.extra: list[JointState] = []       # bad messages to interleave (each sent once)
        self.cycle: list[JointState] = []       # when set, sent in turn instead of msg
        self.last_pub = None
        self.gaps: list[tuple[float, float]] = []   # (start, end) of publish gaps > GAP_RECORD_S (monotonic)
        self._run = True
        self.lock = threading.Lock()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self):
        nxt = time.monotonic()
        while self._run:
            with self.lock:
                if self.cycle:
                    self.cycle.append(self.cycle.pop(0))
                self.pub.publish(stamp(self.cycle[-1] if self.cycle else self.msg))
                now = time.monotonic()
                if self.last_pub is not None and now - self.last_pub > GAP_RECORD_S:
                    self.gaps.append((self.last_pub, now))
                self.last_pub = now
                if self.extra:
                    self.pub.publish(stamp(self.extra.pop(0)))
            nxt += self.period
            time.sleep(max(0.0, nxt - time.monotonic()))

    def set_state(self, state):
        with self.lock:
            self.msg = js(state)
            self.cycle = []

    def set_cycle(self, states):
        with self.lock:
            self.cycle = [js(x) for x in states]

    def inject(self, msgs):
        with self.lock:
            self.extra.extend(msgs)

    def stalled(self, since: float, gap_s: float = SOURCE_STALL_S) -> list[tuple[float, float]]:
        """Return the publish gaps of at least ``gap_s`` that ended after ``since`` or last until now (monotonic)."""
        gaps = list(self.gaps)
        now, last = time.monotonic(), self.last_pub
        if last is not None and now - last > GAP_RECORD_S:
            gaps.append((last, now))                # still going on
        return [(a, b) for a, b in gaps if b > since and b - a >= gap_s]

    def stop(self) -> float:
        self._run = False
        self.thread.join(2)
        return self.last_pub


def _cpu_s(pid: int) -> float:
    """Return the CPU time (user + system) process ``pid`` has used, s."""
    return sum(psutil.Process(pid).cpu_times()[:2])


def forces(rec, since=0.0):
    """
    Return (time, force, n) of the commands recorded since ``since`` (time.monotonic).

    With a recorder made ``with_info`` the time is when the controller sent the command, not when this process
    received it: a burst of commands retransmitted after a lost datagram is not a late command.
    """
    items = rec.snapshot_sent() if rec.dds else rec.snapshot()
    return [(t, m.data[0] if len(m.data) == 1 else float('nan'), len(m.data)) for t, m in items if t >= since]


def forces_after(rec, since: float, n: int = 20, timeout: float = 5.0):
    """
    Wait for ``n`` commands sent after ``since`` (time.monotonic) and return them as ``forces`` does.

    A window is judged by what was sent in it, waited for, never by a fixed sleep: a fresh-clone CI once saw no
    command received in a 0.3 s window when the test process was starved beside the SCHED_FIFO controller.
    """
    return wait_until(lambda: f if len(f := forces(rec, since)) >= n else None, timeout,
                      what=f'{n} commands sent after the window start')


def wire_reaction_s(js_rec, cmd_rec) -> tuple[float, int]:
    """
    Return the fallback delay and the number of commands from ``with_info`` recorders.

    (seconds from the DDS source timestamp of the last joint state sent to the DDS receipt of the
    first command of the final all-zero run, number of commands in between) from recorders made
    ``with_info``.
    """
    states = js_rec.snapshot_dds()
    assert states, 'the probe recorded no joint states'
    t_sent = states[-1][0]
    after = [(r, m.data[0]) for _s, r, m in cmd_rec.snapshot_dds() if r >= t_sent]
    assert after and after[-1][1] == 0.0, after[-5:]
    i = len(after)
    while i > 0 and after[i - 1][1] == 0.0:
        i -= 1
    return (after[i][0] - t_sent) * 1e-9, i


def signal_values(rec, name, since=0.0):
    """(time, value) of one ~/signals entry; the time is when the controller sent it if ``rec`` is ``with_info``."""
    k = SIGNAL_NAMES.index(name)
    return [(t, m.data[k]) for t, m in (rec.snapshot_sent() if rec.dds else rec.snapshot()) if t >= since]


def signals_after(rec, name, since: float, n: int = 10, timeout: float = 5.0):
    """Wait for ``n`` values of ``name`` sent after ``since`` and return them (values only)."""
    return wait_until(lambda: v if len(v := [x for _t, x in signal_values(rec, name, since)]) >= n else None,
                      timeout, what=f'{n} {name} values sent after the window start')


def start_controller(launch, probe, feeder_state=TILTED, **params):
    cmds = probe.record(CMD, Float64MultiArray, with_info=True)
    diags = probe.record('/diagnostics', DiagnosticArray)
    proc = launch('controller', params_file=CONFIG / 'controller.yaml', params=params)
    feeder = Feeder(probe, 500.0, feeder_state) if feeder_state is not None else None
    if params.get('autostart', True):
        wait_until(lambda: any(f != 0.0 for _t, f, _n in forces(cmds)), 30, what='non-zero commands')
    return proc, cmds, diags, feeder


@pytest.mark.offline   # judges nothing by the wall clock (conftest.py)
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
    assert 'law' in out and 'pid' in out, out


@pytest.mark.timeout(60)
def test_the_file_dsmfnnc_identify_writes_loads_after_the_shipped_config(launch, probe, tmp_path):
    """--params-file config/controller.yaml --params-file identified.yaml: the node runs on the rig's model."""
    ident = identified_file(tmp_path)
    launch('controller', params_file=CONFIG / 'controller.yaml', ros_args=['--params-file', str(ident)])
    wait_until(lambda: probe.get_state('dsmfnnc_controller') == 'active', 20, what='the controller active')
    from dsmfnnc_ros.control.model import OWN_MODEL_LAW
    names = ['model_params.I', 'model_params.B', 'model_params.m', 'model_params.r1', 'estimator_actuation_delay_s',
             'c1', 'eta_theta_per_s', 'fnn_s1_range']
    assert probe.get_params('dsmfnnc_controller', names) == [0.12, 6.5, 0.47, 0.121, 0.002, defaults()['c1'],
                                                             OWN_MODEL_LAW['eta_theta_per_s'],
                                                             OWN_MODEL_LAW['fnn_s1_range']]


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
        after = [abs(f) for t, f, _n in forces_after(cmds, t_set + 0.05, n=200)]
        assert after and max(after) == pytest.approx(2.0), max(after)
        # a reconfigure param is accepted, stored and said to apply at the next configure
        (res,) = probe.set_params(NODE, {'law': 'lqr'})
        assert res.successful, res.reason   # (rclpy does not forward the reason of a success)
        wait_until(lambda: 'law takes effect at the next configure' in proc.output(), 3, what='log of the pending law')
        wait_until(lambda: (st := latest_diag(diags, NODE)) is not None
                   and diag_values(st).get('pending_reconfigure') == 'law', 3,
                   what='pending_reconfigure in diagnostics')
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


def _switch(probe, values: dict, raw=()):
    """Call the controller's ~/switch_parameters with ``values`` (schema types) and ``raw`` Parameter messages."""
    from dsmfnnc_ros.commission.rig_client import to_parameter_value
    from rcl_interfaces.msg import Parameter
    from rcl_interfaces.srv import SetParametersAtomically
    params = [Parameter(name=k, value=to_parameter_value(ALL_SPECS[k].type, v)) for k, v in values.items()]
    request = SetParametersAtomically.Request(parameters=params + list(raw))
    return probe.call(SetParametersAtomically, f'/{NODE}/switch_parameters', request).result


@pytest.mark.timeout(90)
def test_switch_parameters_changes_the_law_between_two_steps_and_refuses_what_it_cannot_switch(launch, probe):
    """
    ``~/switch_parameters``: a new law built beside the running loop, switched to between two steps.

    The commands go on (no 0 N, no gap the drive's 50 ms command timeout would notice) and the next ones are the new
    law's; the node's parameters say what runs.  Refused with the reason, nothing changed: the loop's wiring, a
    parameter that is not the controller's, a bad value, a set that builds no controller, an unconfigured node.
    """
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from dsmfnnc_ros.control import build_controller
    proc, cmds, diags, feeder = start_controller(launch, probe, feeder_state=NEAR)
    try:
        sim_time = Parameter(name='use_sim_time', value=ParameterValue(type=ParameterType.PARAMETER_BOOL,
                                                                       bool_value=True))
        for values, raw, words in (({'command_topic': '/elsewhere'}, (), 'command_topic: not switched live'),
                                   ({}, (sim_time,), 'use_sim_time: not switched live'),
                                   ({'law': 'pid', 'force_limit_n': 3.0}, (), 'law'),
                                   ({'k_hat_init_n': 5.0, 'k_hat_max_n': 1.0}, (), 'k_hat'),
                                   ({}, (Parameter(name='law', value=ParameterValue(type=99)),), 'no known type')):
            res = _switch(probe, values, raw)
            assert not res.successful and words in res.reason, (values, res.reason)
        assert probe.get_params(NODE, ['law', 'force_limit_n']) == ['dsmfnnc', 10.0]
        assert proc.alive()
        # the good one: a law stored for the next configure (pending) and a live gain, switched to at once
        (res,) = probe.set_params(NODE, {'law': 'lqr'})
        assert res.successful, res.reason
        wait_until(lambda: (st := latest_diag(diags, NODE)) is not None
                   and diag_values(st).get('pending_reconfigure') == 'law', 5, what='the law pending')
        shipped = yaml.safe_load((CONFIG / 'controller.yaml').read_text())[NODE]['ros__parameters']
        lqr = build_controller({**{k: v for k, v in shipped.items() if k in CONTROLLER_SPECS}, 'law': 'lqr'})
        expected = lqr.step(list(NEAR), 0.002)
        assert 0.1 < abs(expected) < 5.0, expected          # the new law's own force, inside the new limit
        t0 = time.monotonic()
        res = _switch(probe, {'force_limit_n': 5.0})
        t1 = time.monotonic()
        assert res.successful and 'the law never off' in res.reason, res.reason
        assert probe.get_params(NODE, ['law', 'force_limit_n']) == ['lqr', 5.0]
        after = forces_after(cmds, t1 + 0.05, n=100)
        assert all(f == pytest.approx(expected, rel=1e-6) for _t, f, _n in after), (expected, after[:5])
        first = next(t for t, f, _n in forces(cmds) if f != 0.0)        # (0 N until the first state came)
        around = forces(cmds, max(t0 - 0.5, first))[:int(0.5 * 500 + (t1 - t0) * 500 + 200)]
        gaps = [b[0] - a[0] for a, b in zip(around, around[1:])]
        feeder_stalled = any(t0 - 0.6 < end and start < t1 + 0.5 and end - start > SOURCE_STALL_S
                             for start, end in feeder.gaps)
        worst = max(range(len(gaps)), key=gaps.__getitem__)
        before = max((g for a, g in zip(around, gaps) if a[0] < t0), default=0.0)
        print(f'switch call {(t1 - t0) * 1e3:.0f} ms; commands around it: {len(around)} in '
              f'{(around[-1][0] - around[0][0]) * 1e3:.0f} ms, largest gap {gaps[worst] * 1e3:.1f} ms '
              f'{(around[worst][0] - t0) * 1e3:+.0f} ms from the call (before it: {before * 1e3:.1f} ms); the source '
              f'stalled: {feeder_stalled}')
        assert max(gaps) < 0.05, max(gaps)
        assert feeder_stalled or all(f != 0.0 for _t, f, _n in around), around
        wait_until(lambda: (st := latest_diag(diags, NODE)) is not None and diags.snapshot()[-1][0] > t1
                   and diag_values(st)['law'] == 'lqr' and 'pending_reconfigure' not in diag_values(st), 5,
                   what='law lqr in diagnostics, nothing pending')
        assert 'switched between two steps' in proc.output()
        # unconfigured: nothing runs to switch from
        for tid in (Transition.TRANSITION_DEACTIVATE, Transition.TRANSITION_CLEANUP):
            assert probe.change_state(NODE, tid), tid
        res = _switch(probe, {'law': 'dsmfnnc'})
        assert not res.successful and 'unconfigured: nothing runs to switch from' in res.reason, res.reason
    finally:
        feeder.stop()


@pytest.mark.timeout(90)
def test_stale_state_zero_within_timeout_and_error(launch, probe):
    states = probe.record('/joint_states', JointState, with_info=True)
    sigs = probe.record(f'/{NODE}/signals', Float64MultiArray)
    proc, cmds, diags, feeder = start_controller(launch, probe)
    time.sleep(0.5)
    feeder.stop()
    time.sleep(0.5)
    bound = 0.05 + 2 / 500.0                      # state_timeout_s + 2 periods (shipped config: 500 Hz)
    st = wait_until(lambda: (st := latest_diag(diags, NODE)) is not None and st.level == DiagnosticStatus.ERROR
                    and st, 5, what='diagnostics ERROR')
    internal = float(diag_values(st)['last_stale_reaction_ms']) * 1e-3
    wire, n_before = wire_reaction_s(states, cmds)
    print(f'stale reaction: {internal * 1e3:.1f} ms in the controller, {wire * 1e3:.1f} ms on the wire (last '
          f'state sent -> first 0 N received, {n_before} commands between; bound {bound * 1e3:.0f} ms + '
          f'{WIRE_SLACK_S * 1e3:.0f} ms slack on the wire)')
    assert internal <= bound
    assert wire <= bound + WIRE_SLACK_S
    assert all(f == 0.0 for _t, f, _n in forces(cmds, time.monotonic() - 0.3))
    st = latest_diag(diags, NODE)
    assert int(diag_values(st)['stale_events']) >= 1
    # states come back, and another state than before the gap: control resumes without a derivative
    # spike (Controller.resume: the first step after the gap starts the s1 filter afresh; the state is
    # constant, so s1_dot stays exactly 0 -- without resume it would be ~(s1_new - s1_old) / dt)
    feeder = Feeder(probe, 500.0, NEAR)
    try:
        t_back = time.monotonic()
        wait_until(lambda: any(f != 0.0 for _t, f, _n in forces(cmds, t_back)), 5, what='control resumed')
        wait_until(lambda: len(signal_values(sigs, 's1_dot', t_back)) >= 5, 5, what='signals after the gap')
        after = signal_values(sigs, 's1_dot', t_back)
        assert all(v == 0.0 for _t, v in after), after[:5]
        wait_until(lambda: (st := latest_diag(diags, NODE)) is not None and st.level == DiagnosticStatus.OK
                   and diags.snapshot()[-1][0] > t_back + 1.1, 6, what='diagnostics OK again')
    finally:
        feeder.stop()


def _can_use_fifo() -> bool:
    """Whether this process may put a thread under SCHED_FIFO (root, CAP_SYS_NICE or an rtprio limit)."""
    result = []

    def attempt():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            result.append(True)
        except (AttributeError, OSError):
            result.append(False)
    t = threading.Thread(target=attempt)       # a thread of its own: ours keeps its scheduling
    t.start()
    t.join()
    return result[0]


def _threads_named(pid: int, name: str, prefix: bool = False) -> list[int]:
    """Thread ids of process ``pid`` whose kernel name is ``name`` (or starts with it)."""
    out = []
    for t in os.listdir(f'/proc/{pid}/task'):
        try:
            comm = open(f'/proc/{pid}/task/{t}/comm').read().strip()
            if comm == name or (prefix and comm.startswith(name)):
                out.append(int(t))
        except OSError:
            pass
    return out


def _without_sys_nice():
    """preexec_fn: the node without CAP_SYS_NICE (dropped from the bounding set, so root's exec lacks it) nor rtprio."""
    import ctypes
    import resource
    pr_capbset_drop, cap_sys_nice = 24, 23
    if ctypes.CDLL(None, use_errno=True).prctl(pr_capbset_drop, cap_sys_nice, 0, 0, 0) != 0:
        raise OSError(ctypes.get_errno(), 'prctl(PR_CAPBSET_DROP, CAP_SYS_NICE)')
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))


@pytest.mark.offline   # judges nothing by the wall clock (conftest.py)
@pytest.mark.timeout(90)
def test_cpu_affinity_pins_the_whole_process_and_a_cpu_the_machine_lacks_gets_a_warning(launch, probe):
    """
    ``cpu_affinity`` (shipped ''): every thread of the process on those CPUs, the middleware's and the loop's too.

    Diagnostics say where the process runs; a CPU the machine does not have: one warning, unpinned, it controls.
    """
    shipped = yaml.safe_load((CONFIG / 'controller.yaml').read_text())[NODE]['ros__parameters']
    assert shipped.get('cpu_affinity', '') == '' == ALL_SPECS['cpu_affinity'].default
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip('needs two CPUs to pin to one of them')
    cpu = max(os.sched_getaffinity(0))
    proc, cmds, diags, feeder = start_controller(launch, probe, cpu_affinity=cpu)   # an int, as `-p ...:=1` gives
    try:
        pid = proc.proc.pid
        wait_until(lambda: _threads_named(pid, 'control-loop'), 5, what='the control-loop thread')
        cpus = thread_affinities(pid)
        assert len(cpus) > 3 and all(c == {cpu} for c in cpus.values()), cpus
        wait_until(lambda: (st := latest_diag(diags, NODE)) is not None
                   and diag_values(st).get('cpu_affinity') == str(cpu), 10, what=f'diagnostics: cpu_affinity {cpu}')
        assert re.search(rf'cpu_affinity: the process \(\d+ threads\) pinned to CPU {cpu}\n', proc.output()), \
            proc.output()
        # '' at the next configure: back on the CPUs it was started on
        assert probe.set_params(NODE, {'cpu_affinity': ''})[0].successful
        for tid in (Transition.TRANSITION_DEACTIVATE, Transition.TRANSITION_CLEANUP,
                    Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
            assert probe.change_state(NODE, tid), tid
        started = os.sched_getaffinity(0)
        assert all(c == started for c in thread_affinities(pid).values())
        assert f"cpu_affinity '': the process back on CPU {cpu_list_text(started)}, as started" in proc.output()
    finally:
        feeder.stop()
    assert proc.stop() == 0, proc.output()
    missing = os.cpu_count()
    cmds2 = probe.record(CMD, Float64MultiArray, with_info=True)
    other = launch('controller', params_file=CONFIG / 'controller.yaml', params={'cpu_affinity': str(missing)})
    feeder = Feeder(probe, 500.0, TILTED)
    try:
        wait_until(lambda: any(f != 0.0 for _t, f, _n in forces(cmds2)), 30, what='commands from the unpinned node')
        assert f'cpu_affinity: CPU {missing} not on this machine (CPUs 0-{missing - 1}); the process stays on CPU ' \
               f'{cpu_list_text(os.sched_getaffinity(0))}' in other.output(), other.output()
        assert all(c == os.sched_getaffinity(0) for c in thread_affinities(other.proc.pid).values())
    finally:
        feeder.stop()


@pytest.mark.timeout(90)
def test_the_loop_thread_runs_under_sched_fifo_or_says_why_not(launch, probe):
    """
    ``realtime_priority`` 50 (an opt-in; shipped 0): the loop's own thread (``control-loop``) under SCHED_FIFO, alone.

    0 at a reconfigure: normal scheduling again.

    Without the right to it the node warns, says ``normal`` in its diagnostics and controls all the same.
    """
    shipped = yaml.safe_load((CONFIG / 'controller.yaml').read_text())[NODE]['ros__parameters']
    assert shipped['realtime_priority'] == 0 == ALL_SPECS['realtime_priority'].default
    proc, cmds, diags, feeder = start_controller(launch, probe, realtime_priority=50)
    try:
        st = wait_until(lambda: latest_diag(diags, NODE), 10, what='diagnostics')
        fifo = _can_use_fifo()
        pid = proc.proc.pid
        loop_tids = wait_until(lambda: _threads_named(pid, 'control-loop'), 5, what='the control-loop thread')
        assert len(loop_tids) == 1
        receive_tids = _threads_named(pid, 'dds.udp', prefix=True)   # the middleware's side of the subscription
        assert receive_tids
        others = [int(t) for t in os.listdir(f'/proc/{pid}/task') if int(t) not in loop_tids + receive_tids]
        assert pid in others and all(os.sched_getscheduler(t) == os.SCHED_OTHER for t in others)
        if fifo:
            for tid in loop_tids + receive_tids:
                assert os.sched_getscheduler(tid) == os.SCHED_FIFO
                assert os.sched_getparam(tid).sched_priority == 50
            assert diag_values(st)['loop_scheduling'] == 'SCHED_FIFO 50'
            # 0 at the next configure: back to normal scheduling
            assert probe.set_params(NODE, {'realtime_priority': 0})[0].successful
            for tid in (Transition.TRANSITION_DEACTIVATE, Transition.TRANSITION_CLEANUP,
                        Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
                assert probe.change_state(NODE, tid), tid
            loop_tids = wait_until(lambda: _threads_named(pid, 'control-loop'), 5, what='the new control-loop thread')
            assert all(os.sched_getscheduler(t) == os.SCHED_OTHER for t in os.listdir(f'/proc/{pid}/task')
                       for t in [int(t)])
            wait_until(lambda: diag_values(latest_diag(diags, NODE))['loop_scheduling'] == 'normal', 5,
                       what='diagnostics: normal scheduling')
        else:
            assert all(os.sched_getscheduler(t) == os.SCHED_OTHER for t in loop_tids + receive_tids)
            assert 'realtime_priority: SCHED_FIFO priority 50 not set' in proc.output()
            assert diag_values(st)['loop_scheduling'] == 'normal'
    finally:
        feeder.stop()
    if os.geteuid() != 0:
        return
    # as root, also the refusal: the same node without the right to SCHED_FIFO
    cmds2 = probe.record(CMD, Float64MultiArray, with_info=True)
    nobody = launch('controller', params_file=CONFIG / 'controller.yaml', params={'realtime_priority': 50},
                    preexec_fn=_without_sys_nice)
    wait_until(lambda: 'realtime_priority' in nobody.output() or not nobody.alive(), 30, what='the warning')
    assert nobody.alive(), nobody.output()
    assert 'realtime_priority: SCHED_FIFO priority 50 not set (Operation not permitted); the loop runs with ' \
           'normal scheduling' in nobody.output()
    assert all(os.sched_getscheduler(int(t)) == os.SCHED_OTHER for t in os.listdir(f'/proc/{nobody.proc.pid}/task'))
    feeder = Feeder(probe, 500.0, TILTED)
    try:
        wait_until(lambda: any(f != 0.0 for _t, f, _n in forces(cmds2)), 30, what='commands from the unprivileged node')
    finally:
        feeder.stop()


@pytest.mark.timeout(90)
def test_identification_excitation_on_request_bounded_and_stopped_by_a_fault(launch, probe):
    """
    ~/start_excitation adds the excitation to the force (lqr on a constant state: a constant force without it).

    A stall of the test's own joint-state source (the feeder thread: a gap of SOURCE_STALL_S or more) makes the
    controller go stale and stop the excitation, as it must; the window is then measured again (at most twice
    more), after checking that reaction.  A stale event or a force off the excitation's two levels without
    such a gap fails the test.
    """
    proc, cmds, diags, feeder = start_controller(launch, probe, feeder_state=NEAR, law='lqr',
                                                 excitation_amplitude_n=0.5, excitation_signal='prbs')
    stale_seen = 0
    try:
        for attempt in range(3):
            t_base = time.monotonic()
            time.sleep(0.3)
            base = [f for _t, f, _n in forces(cmds, time.monotonic() - 0.2)]
            r = probe.call(Trigger, f'/{NODE}/start_excitation')
            assert r.success and r.message.startswith('excitation running: prbs 0.5 N'), r.message
            t_on = time.monotonic()
            time.sleep(1.0)
            excited = [f for _t, f, _n in forces(cmds, t_on + 0.05)]
            levels = {round(f - base[-1], 9) for f in excited}
            if max(base) - min(base) < 1e-9 and levels == {0.5, -0.5}:
                break
            stalls = feeder.stalled(t_base)
            n_stale = proc.output().count('joint state older than state_timeout_s')
            assert stalls and n_stale > stale_seen and attempt < 2, (
                f'attempt {attempt}: base {sorted(set(base))[:3]}, levels {sorted(levels)[:5]}, '
                f'feeder gaps {feeder.gaps}, stale events {n_stale}')
            # the source stalled, the controller went stale (0 N, the excitation stopped if running) and resumes
            stale_seen = n_stale
            wait_until(lambda: proc.output().count('joint state fresh again') == n_stale, 5, what='control resumed')
            r = probe.call(Trigger, f'/{NODE}/stop_excitation')
            assert r.success, r.message
            print(f'attempt {attempt}: the feeder stalled {[round(b - a, 3) for a, b in stalls]} s; measured again')
        assert max(base) - min(base) < 1e-9, 'lqr on a constant state gives a constant force'
        assert all(abs(f) <= 10.0 for f in excited)
        # a stall of the source after the window (this VM) may have stopped it already (seen once in a CI): run it
        # again, so that the fault below has a running excitation to stop
        wait_until(lambda: probe.call(Trigger, f'/{NODE}/start_excitation').success, 5,
                   what='the excitation running again before the fault')
        n_stopped = proc.output().count('excitation stopped: joint state stale')
        feeder.stop()                               # a fault: the joint state goes stale
        t_fault = time.monotonic()
        # this fault's own log line (the diagnostics may still say so of a stall in an earlier attempt: a window
        # published before this attempt's start_excitation), then a window published after the fault
        wait_until(lambda: proc.output().count('excitation stopped: joint state stale') == n_stopped + 1, 5,
                   what='excitation stopped by the fault')
        wait_until(lambda: any(t > t_fault + 0.1 and diag_values(st).get('excitation') == 'stopped: joint state stale'
                               for t, arr in diags.snapshot() for st in arr.status if st.name.startswith(NODE)), 5,
                   what='excitation stopped in diagnostics')
        feeder = Feeder(probe, 500.0, NEAR)
        t_back = time.monotonic()
        wait_until(lambda: len(forces(cmds, t_back + 0.3)) > 50, 5, what='commands again')
        after = {f for _t, f, _n in forces(cmds, t_back + 0.3)}
        off = {f for f in after if abs(f - base[-1]) > 1e-9}
        # the excitation does not come back by itself (0 N only while the feeder stalled, as above)
        assert not off or (off == {0.0} and feeder.stalled(t_back)), (sorted(after)[:5], feeder.gaps)
        assert proc.output().count('excitation stopped: joint state stale') == n_stopped + 1
    finally:
        feeder.stop()
    r = probe.call(Trigger, f'/{NODE}/stop_excitation')
    assert r.success and r.message == 'no excitation was running'
    assert probe.change_state(NODE, Transition.TRANSITION_DEACTIVATE)
    r = probe.call(Trigger, f'/{NODE}/start_excitation')
    assert not r.success and r.message == 'not controlling (inactive)'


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
            bad.append(js((0.1, 0.0, 0.0, 0.0), names=('cart_joint', 'wedge_joint', 'cart_joint')))  # duplicate
            m = js((0.1, 0.0, 0.05, 0.0))
            m.name, m.position, m.velocity = ['cart_joint', 'wedge_joint', 'cart_joint'], [0.1, 0.05, 0.2], [0.0] * 3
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
        assert int(v['rejected_malformed']) <= 60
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


@pytest.mark.timeout(90)
def test_states_with_old_or_future_stamps_are_rejected_and_never_controlled_on(launch, probe):
    """
    Check freshness by header.stamp as well as by arrival.

    Freshness by header.stamp as well as arrival: a state stamped 10 s ago or 10 s ahead arrives now but
    is rejected and counted, so only those states means 0 N after state_timeout_s; with
    state_stamp_check false the same old stamps are controlled on (a source with its own clock).
    """
    proc, cmds, diags, feeder = start_controller(launch, probe, feeder_state=NEAR)
    feeder.stop()
    pub = probe.publisher('/joint_states', JointState, matched=1)
    for offset_s, key in ((-10.0, 'rejected_old_stamp'), (10.0, 'rejected_future_stamp')):
        t0 = time.monotonic()
        for _ in range(100):
            pub.publish(js(NEAR, t_ns=time.time_ns() + offset_s * 1e9))
            time.sleep(0.004)
        got = forces(cmds, t0 + 0.15)
        assert got and all(f == 0.0 for _t, f, _n in got), got[:5]
        v = wait_until(lambda: (st := latest_diag(diags, NODE)) is not None and int(diag_values(st)[key]) >= 90
                       and diag_values(st), 4, what=key)
        assert int(v[key]) <= 100
    (r,) = probe.set_params(NODE, {'state_stamp_check': False})
    assert r.successful, r.reason
    t0 = time.monotonic()
    for _ in range(100):
        pub.publish(js(NEAR, t_ns=time.time_ns() - 10e9))
        time.sleep(0.004)
    assert any(f != 0.0 for _t, f, _n in forces(cmds, t0))
    assert proc.alive()


@pytest.mark.timeout(90)
def test_invalid_lifecycle_transitions_by_id_are_refused_and_the_controller_keeps_running(launch, probe):
    """
    Check invalid ChangeState transitions answer success=false.

    ChangeState by id with a transition not valid from the current state (and ids that exist nowhere)
    answers success=false; the controller keeps running and commanding.  Two concurrent activates too.
    """
    import concurrent.futures

    from lifecycle_msgs.srv import ChangeState
    proc, cmds, diags, feeder = start_controller(launch, probe, feeder_state=NEAR)
    try:
        for tid in (Transition.TRANSITION_ACTIVATE, Transition.TRANSITION_CONFIGURE, 0, 99,
                    Transition.TRANSITION_CLEANUP):
            assert probe.change_state(NODE, tid) is False, tid
            assert proc.alive(), f'controller died on transition id {tid}:\n{proc.output()[-2000:]}'
        assert probe.get_state(NODE) == 'active'
        t0 = time.monotonic()
        time.sleep(0.3)
        assert any(f != 0.0 for _t, f, _n in forces(cmds, t0)), 'no longer commanding'
        assert probe.change_state(NODE, Transition.TRANSITION_DEACTIVATE)
        req = ChangeState.Request(transition=Transition(id=Transition.TRANSITION_ACTIVATE))
        with concurrent.futures.ThreadPoolExecutor(2) as pool:
            done = list(pool.map(lambda _: probe.call(ChangeState, f'/{NODE}/change_state', req).success, range(2)))
        assert sorted(done) == [False, True], done
        assert proc.alive() and probe.get_state(NODE) == 'active'
        wait_until(lambda: any(f != 0.0 for _t, f, _n in forces(cmds, time.monotonic() - 0.2)), 3,
                   what='commanding after the concurrent activates')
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


def _theta_norms(sigs, since):
    return [v for _t, v in signal_values(sigs, 'theta_norm', since)]


@pytest.mark.timeout(120)
def test_services_and_signals_topic(launch, probe, tmp_path):
    """
    Check the services by their effect on the adaptation.

    The services by their effect on the adaptation as ~/signals shows it (theta_norm = ||Theta||), the
    weights file's content, and the warm start from weights_file at configure.
    """
    import shutil

    import numpy as np
    sigs = probe.record(f'/{NODE}/signals', Float64MultiArray, with_info=True)
    proc, cmds, diags, feeder = start_controller(launch, probe, feeder_state=NEAR)
    try:
        wait_until(lambda: len(sigs) > 5, 5, what='signals')
        _t, m = sigs.snapshot()[-1]
        assert [d.label for d in m.layout.dim] == list(SIGNAL_NAMES)
        assert len(m.data) == len(SIGNAL_NAMES) and all(math.isfinite(v) for v in m.data)
        assert m.data[SIGNAL_NAMES.index('u')] == pytest.approx(forces(cmds)[-1][1], abs=0.5)
        # learn on NEAR (|s1| outside the dead zone), then hold still at ZERO (s1 = 0: Theta frozen)
        wait_until(lambda: (v := _theta_norms(sigs, 0.0)) and v[-1] > 0.05, 5, what='Theta learning')
        feeder.set_state(ZERO)
        t_zero = time.monotonic()
        learned = signals_after(sigs, 'theta_norm', t_zero + 0.3)[-1]
        assert learned > 0.05
        # save: needs weights_file; the file holds the learned Theta
        r = probe.call(Trigger, f'/{NODE}/save_weights')
        assert not r.success and 'weights_file' in r.message
        wf = tmp_path / 'w.npz'
        (res,) = probe.set_params(NODE, {'weights_file': str(wf)})
        assert res.successful
        r = probe.call(Trigger, f'/{NODE}/save_weights')
        assert r.success and wf.exists(), r.message
        with np.load(wf) as data:
            saved = float(np.linalg.norm(data['theta']))
        assert saved > 0.05 and saved == pytest.approx(learned, rel=0.05), (saved, learned)
        # reset: theta_norm is 0 from the next publish on (allow 0.1 s for samples already in flight)
        r = probe.call(Trigger, f'/{NODE}/reset_adaptation')
        assert r.success, r.message
        t_reset = time.monotonic()
        wait_until(lambda: (v := _theta_norms(sigs, t_reset)) and v[-1] == 0.0, 2, what='theta_norm 0 after reset')
        late = signals_after(sigs, 'theta_norm', t_reset + 0.1, n=20)
        assert all(v == 0.0 for v in late), late[:5]
        # load: the saved Theta is back
        r = probe.call(Trigger, f'/{NODE}/load_weights')
        assert r.success, r.message
        t_load = time.monotonic()
        loaded = signals_after(sigs, 'theta_norm', t_load + 0.1, n=20)
        assert all(v == pytest.approx(saved, rel=0.02) for v in loaded), (loaded[:3], saved)
        warm = tmp_path / 'warm.npz'
        shutil.copy(wf, warm)
        # a bad file: refused with a reason, the controller keeps running
        wf.write_text('not an npz')
        r = probe.call(Trigger, f'/{NODE}/load_weights')
        assert not r.success and 'failed' in r.message
        t_bad = time.monotonic()
        # it keeps controlling: non-zero commands after the refusal (waited for, not judged after a fixed sleep: a
        # fresh-clone CI once saw none in a 0.1 s window 0.2 s after it)
        wait_until(lambda: any(f != 0.0 for t, f, _n in forces(cmds, t_bad)), 3, what='commands after the refusal')
        assert proc.alive()
    finally:
        feeder.stop()
    assert proc.stop() == 0
    # warm start: weights_file present at configure is loaded, theta_norm is the saved one at the first
    # signals message (ZERO state: no adaptation moves it)
    sigs.clear()
    proc = launch('controller', params_file=CONFIG / 'controller.yaml', params={'weights_file': str(warm)})
    feeder = Feeder(probe, 500.0, ZERO)
    try:
        wait_until(lambda: len(sigs) > 0, 30, what='signals of the warm-started controller')
        first = _theta_norms(sigs, 0.0)[0]
        assert first == pytest.approx(saved, rel=0.02), (first, saved)
        assert 'warm start: FNN weights loaded' in proc.output()
    finally:
        feeder.stop()


@pytest.mark.timeout(90)
def test_absurd_states_are_rejected_and_without_limits_never_nan_on_the_wire(launch, probe):
    """
    Check finite but absurd joint states (1e300 m/rad: an encoder glitch).

    Finite but absurd joint states (1e300 m/rad: an encoder glitch).  With the default
    state_abs_limits they are rejected as implausible, so the force goes to 0 N after state_timeout_s
    and the report is ERROR.  With the limits off (set live): 1e300 gives a finite force within the
    limit; 1e307 alternating with a normal state overflows the s1 derivative, the core raises (and
    resets), the node publishes 0 N for that step, counts core_errors and reports ERROR; nothing
    non-finite on any topic in either case.
    """
    sigs = probe.record(f'/{NODE}/signals', Float64MultiArray)
    proc, cmds, diags, feeder = start_controller(launch, probe, feeder_state=NEAR, signals_every_n=1)

    def diag_after(t, pred):
        for tt, arr in diags.snapshot():
            for st in arr.status:
                if tt > t and st.name.startswith(NODE) and pred(st):
                    return st
        return None
    try:
        feeder.set_state((1e300, 0.0, 1e300, 0.0))
        t_bad = time.monotonic()
        st = wait_until(lambda: diag_after(t_bad, lambda st: st.level == DiagnosticStatus.ERROR
                                           and int(diag_values(st)['rejected_implausible']) > 0), 5,
                        what='ERROR with rejected_implausible')
        assert 'stale' in st.message
        late = forces_after(cmds, t_bad + 0.1)
        assert all(f == 0.0 for _t, f, _n in late)
        assert all(r.successful for r in probe.set_params(NODE, {'state_abs_limits': [0.0, 0.0, 0.0, 0.0]}))
        feeder.set_state((1e300, 0.0, 1e300, 0.0))
        t300 = time.monotonic()
        f300 = forces_after(cmds, t300 + 0.05, n=400)
        assert all(math.isfinite(f) and abs(f) <= 10.0 and n == 1 for _t, f, n in f300)
        feeder.set_cycle([NEAR, (1e307, 0.0, 1e307, 0.0)])
        t307 = time.monotonic()
        # the window that reports the failed steps (a window in which the feeder, starved, let the state go stale
        # says "stale" first, with core_errors, a total, already >= 1: the next one reports the errors)
        st = wait_until(lambda: diag_after(t307, lambda st: st.level == DiagnosticStatus.ERROR
                                           and int(diag_values(st)['core_errors']) >= 1
                                           and 'control step errors' in st.message), 5,
                        what='diagnostics ERROR reporting the control step errors')
        assert any(f == 0.0 for _t, f, _n in forces(cmds, t307))
    finally:
        feeder.stop()
    allf = forces(cmds)
    assert all(math.isfinite(f) and abs(f) <= 10.0 and n == 1 for _t, f, n in allf)
    assert all(math.isfinite(v) for _t, m in sigs.snapshot() for v in m.data)
    assert len(sigs) > 100


@pytest.mark.timeout(90)
def test_combinations_checked_unconfigured_and_diagnostics_period_at_reconfigure(launch, probe):
    diags = probe.record('/diagnostics', DiagnosticArray, with_info=True)
    launch('controller', params_file=CONFIG / 'controller.yaml', params={'autostart': False})
    wait_until(lambda: probe.get_state(NODE) == 'unconfigured', 30, what='unconfigured node')
    # unconfigured: each value is in range, the combination is not -> refused with the core's reason
    (res,) = probe.set_params(NODE, {'k_hat_init_n': 30.0})            # k_hat_max_n is 20
    assert not res.successful and 'k_hat_init_n' in res.reason and 'k_hat_max_n' in res.reason, res.reason
    (res,) = probe.set_params(NODE, {'state_timeout_s': 0.001})        # < 2 / 500 Hz
    assert not res.successful and 'state_timeout_s' in res.reason, res.reason
    shipped = CONTROLLER_SPECS['k_hat_init_n'].default
    assert probe.get_params(NODE, ['k_hat_init_n', 'state_timeout_s']) == [shipped, 0.05]
    assert probe.change_state(NODE, Transition.TRANSITION_CONFIGURE)
    assert probe.change_state(NODE, Transition.TRANSITION_ACTIVATE)
    # configured: a live change that breaks the combination is refused too
    (res,) = probe.set_params(NODE, {'rate_hz': 20.0})                 # needs state_timeout_s >= 0.1
    assert not res.successful and 'state_timeout_s' in res.reason, res.reason
    # diagnostics_period_s: stored while inactive, applied by the reconfigure
    assert probe.change_state(NODE, Transition.TRANSITION_DEACTIVATE)
    wait_until(lambda: len(diags) >= 4, 10, what='diagnostics at the shipped period')
    (res,) = probe.set_params(NODE, {'diagnostics_period_s': 0.25})
    assert res.successful
    t_set = time.time_ns()
    for tid in (Transition.TRANSITION_CLEANUP, Transition.TRANSITION_CONFIGURE):
        assert probe.change_state(NODE, tid), tid
    t_conf = time.time_ns()

    def received(since_ns):
        return [r for _s, r, arr in diags.snapshot_dds() if r > since_ns
                and any(st.name.startswith(NODE) for st in arr.status)]
    before = received(0)
    before = [r for r in before if r < t_set]
    gaps_before = [(b - a) * 1e-9 for a, b in zip(before, before[1:])]
    wait_until(lambda: len(received(t_conf)) >= 8, 10, what='diagnostics after reconfigure')
    rx = received(t_conf)
    gaps = sorted((b - a) * 1e-9 for a, b in zip(rx, rx[1:]))
    median = gaps[len(gaps) // 2]
    print(f'diagnostics period: {sorted(gaps_before)} before, median {median:.3f} s after the reconfigure')
    assert gaps_before and min(gaps_before) > 0.7          # the shipped 1 s
    assert median == pytest.approx(0.25, abs=0.06)


@pytest.mark.timeout(90)
def test_sim_time_staleness_follows_the_ros_clock(launch, probe):
    """
    Check use_sim_time with /clock published by the test.

    use_sim_time: /clock published by the test.  While the simulation is paused no time passes for
    the controller, so a state received just before the pause is still fresh when the clock moves on
    by 10 ms, however long the pause was in wall time; 200 ms of ROS time later it is stale (0 N).
    """
    from rosgraph_msgs.msg import Clock as ClockMsg
    cmds = probe.record(CMD, Float64MultiArray)
    clock_pub = probe.publisher('/clock', ClockMsg)
    state_pub = probe.publisher('/joint_states', JointState)
    sim = [1000.0]
    lock = threading.Lock()
    run = [True]

    def publish_clock(t):
        m = ClockMsg()
        m.clock.sec = int(t)
        m.clock.nanosec = int(round((t - int(t)) * 1e9))
        clock_pub.publish(m)

    def loop():                          # sim time at the wall rate, a joint state every 2 ms of it
        while run[0]:
            with lock:
                sim[0] += 0.002
                publish_clock(sim[0])
                state_pub.publish(js(TILTED, t_ns=round(sim[0] * 1e9)))
            time.sleep(0.002)
    th = threading.Thread(target=loop, daemon=True)
    proc = launch('controller', params_file=CONFIG / 'controller.yaml', params={'use_sim_time': True})
    th.start()
    try:
        wait_until(lambda: any(f != 0.0 for _t, f, _n in forces(cmds)), 30, what='non-zero commands on sim time')
        time.sleep(0.3)
    finally:
        run[0] = False
        th.join(2)
    t_pause = time.monotonic()
    time.sleep(0.6)                      # 0.6 s of wall time: stale on a steady clock (timeout 50 ms)
    assert not forces(cmds, t_pause + 0.1), 'commands while ROS time stood still'
    t_frozen = sim[0]
    for dt_ms, fresh in ((10, True), (200, False)):
        t0 = time.monotonic()
        for _ in range(3):
            publish_clock(t_frozen + dt_ms * 1e-3)
            time.sleep(0.02)
        time.sleep(0.3)
        got = forces(cmds, t0)
        assert got, f'no command after ROS time moved by {dt_ms} ms'
        if fresh:
            assert all(f != 0.0 for _t, f, _n in got), got
        else:
            assert got[-1][1] == 0.0, got
    assert proc.alive()


def _thread_cpu_s(pid: int, tid: int) -> float:
    """CPU time (user + system, s) of one thread of process ``pid``."""
    fields = Path(f'/proc/{pid}/task/{tid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


@pytest.mark.timeout(90)
def test_sim_time_ticks_once_per_clock_step_off_the_executor_and_after_the_clock_went_back(launch, probe):
    """
    Check on /clock the loop's own thread ticks once per clock step of one period, the executor's thread idle.

    SimClockLoop.  Found while it was written: the /clock subscription's QoS event handlers left in the executor's
    wait set made it return at once while /clock held data - the executor's thread spun at 90 % of a core, holding
    the GIL, and the loop answered 150 of 800 clock steps.  After the clock went back (a simulator reset) the ticks
    go on from the new time, as an rcl timer's.
    """
    from rosgraph_msgs.msg import Clock as ClockMsg
    cmds = probe.record(CMD, Float64MultiArray)
    clock_pub = probe.publisher('/clock', ClockMsg)
    state_pub = probe.publisher('/joint_states', JointState)
    proc = launch('controller', params_file=CONFIG / 'controller.yaml', params={'use_sim_time': True})
    period_ns = 2_000_000                          # controller.yaml's 500 Hz

    def publish(t_ns):
        m = ClockMsg()
        m.clock.sec, m.clock.nanosec = divmod(t_ns, 1_000_000_000)
        clock_pub.publish(m)
        state_pub.publish(js(NEAR, t_ns=t_ns))

    def steps(t0_ns, n, wall_period_s=0.004):      # sim time at half the wall rate
        for k in range(n):
            publish(t0_ns + k * period_ns)
            time.sleep(wall_period_s)
    t_ns = 1000 * 1_000_000_000
    wait_until(lambda: (steps(t_ns, 5), len(cmds) > 0)[1], 30, what='commands on sim time')
    time.sleep(0.2)
    pid = proc.proc.pid
    cpu0 = _thread_cpu_s(pid, pid)
    n_before, wall0 = len(cmds), time.monotonic()
    steps(t_ns + 10 * period_ns, 400)
    time.sleep(0.2)
    executor_share = (_thread_cpu_s(pid, pid) - cpu0) / (time.monotonic() - wall0)
    answered = len(cmds) - n_before
    assert answered >= 0.95 * 400, f'{answered} commands for 400 clock steps'
    assert answered <= 400, f'{answered} commands for 400 clock steps: a tick without a clock step'
    assert executor_share < 0.25, f"the executor's thread used {executor_share:.0%} of a core"
    n_before = len(cmds)
    steps(t_ns // 2, 50)                           # the clock went back by 500 s: ticks from there on
    time.sleep(0.2)
    assert len(cmds) - n_before >= 45, f'{len(cmds) - n_before} commands for 50 clock steps after the clock went back'
    assert proc.alive()


# ---------------------------------------------------------------------------------------------------
# In-process tests: a ControllerNode in the test's own rclpy context, never spun: what the node itself
# decides (parameters, transitions, teardown).  The loop's behaviour is test_control_loop.py's.
@pytest.fixture
def inproc(rclpy_context):
    from rclpy.parameter import Parameter

    from dsmfnnc_ros.controller_node import ControllerNode
    nodes = []

    def make(**params):
        params.setdefault('autostart', False)
        params.setdefault('command_topic', '/inproc_test/commands')
        n = ControllerNode(context=rclpy_context, namespace='inproc_test',
                           parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
        nodes.append(n)
        return n

    yield make
    for n in nodes:
        n.destroy_node()


def _topics(node):
    return {p.topic_name for p in node.publishers} | {s.topic_name for s in node.subscriptions}


def _arm(node):
    from rclpy.lifecycle import TransitionCallbackReturn
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS and node.lifecycle_state == 'inactive'
    assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS and node.lifecycle_state == 'active'


def test_inproc_diagnostics_period_rebuilt_at_configure_and_combination_checks(inproc):
    from rclpy.parameter import Parameter
    n = inproc()
    assert n._diag_timer.timer_period_ns == 1_000_000_000
    # unconfigured: the merged set must build a controller
    for name, value, word in (('k_hat_init_n', 30.0, 'k_hat_max_n'), ('state_timeout_s', 0.001, 'two control')):
        (res,) = n.set_parameters([Parameter(name, value=value)])
        assert not res.successful and name in res.reason and word in res.reason, res.reason
    (res,) = n.set_parameters([Parameter('diagnostics_period_s', value=0.25)])
    assert res.successful
    assert n._diag_timer.timer_period_ns == 1_000_000_000          # pending until configure
    _arm(n)
    assert n._diag_timer.timer_period_ns == 250_000_000
    # configured: live changes go through the core (rate_hz 20 Hz needs a timeout >= 0.1 s)
    (res,) = n.set_parameters([Parameter('rate_hz', value=20.0)])
    assert not res.successful and 'state_timeout_s' in res.reason, res.reason
    res = n.set_parameters_atomically([Parameter('rate_hz', value=20.0), Parameter('state_timeout_s', value=0.2)])
    assert res.successful, res.reason
    assert n.loop.controller.gains['rate_hz'] == 20.0 and n.loop.config.rate_hz == 20.0
    assert n.loop.config.state_timeout_s == 0.2 and n._loop_thread.period_ns == 50_000_000
    # a reconfigure param is checked against the merged set too, and waits for configure
    (res,) = n.set_parameters([Parameter('law', value='lqr')])
    assert res.successful and n.loop.controller.name == 'dsmfnnc'      # pending until configure


@pytest.mark.parametrize('name,value', [
    ('command_topic', 'bad topic!'), ('command_topic', '/ends/with/'), ('command_topic', '1leading_digit'),
    ('command_topic', ' /x'), ('actuator_enabled_topic', 'bad topic!'), ('cart_joint', ''), ('wedge_joint', '  '),
    ('cart_joint', 'cart joint'),
])
def test_inproc_invalid_names_refused_with_a_reason(inproc, name, value):
    from rclpy.parameter import Parameter
    n = inproc()
    (res,) = n.set_parameters([Parameter(name, value=value)])
    assert not res.successful and name in res.reason and 'name' in res.reason, res.reason
    _arm(n)                                     # the refused value never reaches configure
    assert '/inproc_test/commands' in _topics(n)


def test_inproc_invalid_names_in_the_params_file_refuse_to_start(rclpy_context):
    from rclpy.parameter import Parameter

    from dsmfnnc_ros.controller_node import ControllerNode
    from dsmfnnc_ros.node_common import StartupError
    with pytest.raises(StartupError, match='command_topic'):
        ControllerNode(context=rclpy_context, namespace='inproc_test',
                       parameter_overrides=[Parameter('command_topic', value='bad topic!')])


def test_inproc_model_params_build_the_estimator_and_the_model_based_laws(inproc, tmp_path):
    """model_params.<field>: the model estimator's linearisation and the LQR's gain are the rig's, not the nominal."""
    from rclpy.parameter import Parameter

    from dsmfnnc_ros.control import build_controller
    from dsmfnnc_ros.models import make_plant
    rig = make_plant('seesaw_lagrange', I=0.1, B=3.0)
    n = inproc(**{'model_params.I': 0.1, 'model_params.B': 3.0, 'state_estimator': 'model', 'law': 'lqr'})
    _arm(n)
    A, B = rig.linearize()
    assert np.allclose(n.loop.estimator.A[:4, :4], A) and np.allclose(n.loop.estimator.B[:4], np.ravel(B))
    assert not np.allclose(A, make_plant('seesaw_lagrange').linearize()[0])
    expected = build_controller({'law': 'lqr'}, model=rig).K
    assert np.allclose(n.loop.controller.K, expected)
    # a model change waits for configure (the estimator and the law are rebuilt), then applies
    (res,) = n.set_parameters([Parameter('model_params.I', value=0.2)])
    assert res.successful and np.allclose(n.loop.estimator.A[:4, :4], A)
    from rclpy.lifecycle import TransitionCallbackReturn
    assert n.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
    assert n.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
    _arm(n)
    assert np.allclose(n.loop.estimator.A[:4, :4], make_plant('seesaw_lagrange', I=0.2, B=3.0).linearize()[0])
    (res,) = n.set_parameters([Parameter('model_params.I', value=-0.1)])
    assert not res.successful and 'model_params.I' in res.reason, res.reason


def test_inproc_surface_design_model_designs_at_configure_and_refuses_live_surface_changes(inproc):
    from rclpy.parameter import Parameter

    from dsmfnnc_ros.control import build_controller
    n = inproc(**{'model_params.I': 0.25, 'surface_design': 'model'})
    _arm(n)
    expected = build_controller({'model_params.I': 0.25, 'surface_design': 'model'}).gains
    assert n.loop.controller.gains['c1'] == expected['c1'] != n.get_parameter('c1').value
    for name, value in (('c1', 4.0), ('phi_z', 3.0)):
        (res,) = n.set_parameters([Parameter(name, value=value)])
        assert not res.successful and 'surface_design is model' in res.reason, res.reason
    (res,) = n.set_parameters([Parameter('eta_theta_per_s', value=50.0)])      # the other gains stay live
    assert res.successful and n.loop.controller.gains['eta_theta_per_s'] == 50.0
    assert n.loop.controller.gains['c1'] == expected['c1']
    # unconfigured, as the refusal says, a design input is taken, and the next configure designs with it
    from rclpy.lifecycle import TransitionCallbackReturn
    assert n.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
    assert n.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
    (res,) = n.set_parameters([Parameter('phi_z', value=3.0)])
    assert res.successful, res.reason
    _arm(n)
    again = build_controller({'model_params.I': 0.25, 'surface_design': 'model', 'phi_z': 3.0}).gains
    assert n.loop.controller.gains['z_max'] == pytest.approx(again['z_max']) != expected['z_max']


@pytest.mark.parametrize('params, word', [({'model_params.I': 0.0}, 'model_params.I'),
                                          ({'model_plant': 'cart_pole', 'model_params.B': 3.0}, 'cart_pole')])
def test_inproc_a_model_that_is_not_the_seesaw_s_or_not_physical_refuses_to_start(rclpy_context, params, word):
    from rclpy.parameter import Parameter

    from dsmfnnc_ros.controller_node import ControllerNode
    from dsmfnnc_ros.node_common import StartupError
    with pytest.raises(StartupError, match=word):
        ControllerNode(context=rclpy_context, namespace='inproc_test',
                       parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])


def test_inproc_failed_configure_leaves_nothing_behind_and_says_why(inproc, monkeypatch, caplog):
    """
    Check a configure that fails part-way tears its publishers down again.

    A configure that fails after creating some of its publishers tears them down again: the next
    successful configure has one of each.
    """
    from rclpy.lifecycle import TransitionCallbackReturn
    n = inproc()
    before = _topics(n)
    real = n.create_subscription
    calls = []

    def failing(msg_type, topic, *a, **kw):
        calls.append(topic)
        if msg_type is JointState:
            raise RuntimeError('subscription refused (test)')
        return real(msg_type, topic, *a, **kw)
    monkeypatch.setattr(n, 'create_subscription', failing)
    assert n.trigger_configure() == TransitionCallbackReturn.FAILURE
    assert n.lifecycle_state == 'unconfigured' and n.loop is None
    assert _topics(n) == before, _topics(n) - before
    monkeypatch.setattr(n, 'create_subscription', real)
    _arm(n)
    assert sum(p.topic_name == '/inproc_test/commands' for p in n.publishers) == 1
    assert sum(s.topic_name == '/joint_states' for s in n.subscriptions) == 1


def test_inproc_refused_set_keeps_the_declared_descriptor_types(inproc):
    """
    Check a refused set keeps the declared descriptor types.

    rclpy writes the requested type into a dynamic-typing descriptor before the callback refuses.
    """
    from rcl_interfaces.msg import ParameterType
    from rclpy.parameter import Parameter
    n = inproc()
    for name, bad, declared in (('c1', 'fast', ParameterType.PARAMETER_DOUBLE),
                                ('law', True, ParameterType.PARAMETER_STRING),
                                ('fnn_terms_s1', 2.5, ParameterType.PARAMETER_INTEGER)):
        (res,) = n.set_parameters([Parameter(name, value=bad)])
        assert not res.successful
        assert n.describe_parameter(name).type == declared, name
    assert n.get_parameter('c1').value == pytest.approx(defaults()['c1'])


def test_inproc_use_sim_time_changes_only_while_the_loop_is_stopped(inproc):
    """
    Check use_sim_time is refused with the reason while the loop runs, and applies at the next activate.

    rclpy's TimeSource drops its /clock subscription the moment use_sim_time goes false: under a running sim-clock
    loop that subscription is in the loop's wait set.
    """
    from rclpy.parameter import Parameter
    from rclpy.lifecycle import TransitionCallbackReturn
    n = inproc()
    _arm(n)
    (res,) = n.set_parameters([Parameter('use_sim_time', value=True)])
    assert not res.successful and 'deactivate' in res.reason
    assert n.get_parameter('use_sim_time').value is False and not n._clock_is_ros
    assert n.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
    (res,) = n.set_parameters([Parameter('use_sim_time', value=True)])
    assert res.successful
    assert n.trigger_activate() == TransitionCallbackReturn.SUCCESS
    assert n._clock_is_ros and type(n._loop_thread).__name__ == 'SimClockLoop'
    (res,) = n.set_parameters([Parameter('use_sim_time', value=False)])
    assert not res.successful and n._time_source._clock_sub is not None      # the loop's /clock is still there
    assert n.trigger_deactivate() == TransitionCallbackReturn.SUCCESS


def test_inproc_on_error_tears_down_to_unconfigured(inproc, monkeypatch):
    from rclpy.lifecycle import TransitionCallbackReturn
    n = inproc()
    _arm(n)
    monkeypatch.setattr(n.loop, 'resume', None)           # on_deactivate -> _stop_loop is fine; make activate raise
    assert n.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
    assert n.trigger_activate() == TransitionCallbackReturn.ERROR       # the callback raised
    assert n.lifecycle_state == 'unconfigured' and n.loop is None
    assert '/inproc_test/commands' not in _topics(n)
    _arm(n)                                                  # and it can be configured again


@pytest.mark.timeout(60)
def test_run_unexpected_exception_sends_safe_last_message_and_exits_nonzero(probe, capfd):
    """
    Check node_common.run when a callback raises an unexpected exception.

    node_common.run in this process (default rclpy context; the probe has its own): a callback that
    raises something other than StartupError / KeyboardInterrupt still gets on_exit (its safe 0 N on the
    wire), the exception is logged, ROS is shut down and the exit code is non-zero.
    """
    import rclpy
    from rclpy.node import Node

    from dsmfnnc_ros.node_common import run
    topic = f'/run_test_{id(probe)}/commands'
    rec = probe.record(topic, Float64MultiArray)
    exits = []

    class Boom(Node):
        def __init__(self):
            super().__init__('run_exception_test')
            self.pub = self.create_publisher(Float64MultiArray, topic, 10)
            self.ticks = 0
            self.create_timer(0.01, self._tick)

        def _tick(self):
            self.pub.publish(Float64MultiArray(data=[5.0]))
            self.ticks += 1
            # raise once the probe is matched and has seen some non-zero commands
            if self.ticks > 3000 or (self.pub.get_subscription_count() > 0 and len(rec) >= 5):
                raise RuntimeError('boom from a timer callback')

        def on_exit(self, executor):
            exits.append(executor)
            for _ in range(3):
                self.pub.publish(Float64MultiArray(data=[0.0]))
                time.sleep(0.02)
            time.sleep(0.1)

    handler = signal.getsignal(signal.SIGINT)
    code = run(Boom, ['run_exception_test'])
    assert code == 1
    assert exits == [None]                       # called once, without spinning the failed executor
    assert not rclpy.ok()                        # the default context was shut down
    assert signal.getsignal(signal.SIGINT) is handler     # the process's handlers are back
    wait_until(lambda: len(rec) and rec.snapshot()[-1][1].data[0] == 0.0, 3, what='0 N after the exception')
    assert any(m.data[0] == 5.0 for _t, m in rec.snapshot())
    err = capfd.readouterr().err
    assert 'boom from a timer callback' in err and 'RuntimeError' in err, err[-2000:]


def test_inproc_warnings_then_errors_from_one_node_do_not_kill_it(inproc):
    """
    Check a severity change at one logging call site cannot kill the controller.

    rclpy refuses a severity change at one logging call site (ValueError): the controller once died at
    its first throttled error after a throttled warning.  Every event has its own call site now.
    """
    from dsmfnnc_ros.control.loop import CORE_ERROR, NONFINITE_OUTPUT
    n = inproc(state_abs_limits=[1.0, 1.0, 1.0, 1.0])
    _arm(n)

    def measure(msg):                                          # as the loop thread takes a state
        stamp = msg.header.stamp
        n._measure(msg, stamp.sec * 1_000_000_000 + stamp.nanosec, n._clock_ns())
    for _ in range(2):
        measure(js((5.0, 0.0, 0.0, 0.0)))                      # warning: rejected (implausible)
        n._log_event(CORE_ERROR, 'an error')
        n._log_event(NONFINITE_OUTPUT, 'another error')
        measure(js((0.0, 0.0, 0.0, 0.0), names=('cart_joint',)))   # warning, another reason
    assert n.loop.counters['rejected_implausible'] == 2 and n.loop.counters['rejected_missing_joint'] == 2


def test_inproc_a_state_that_arrives_while_its_tick_is_taken_is_not_from_the_future(inproc):
    """
    A state that arrives while the loop thread takes its tick's states is aged at its own receive time.

    The loop thread reads the tick's steady time, then takes what came; held up there (the GIL, the scheduler: beside
    a CPU hog 11-29 ms), a state that arrived meanwhile was carried onto the steady clock by the tick's time and
    looked stamped ahead of it: rejected_future_stamp, then a stale state and 0 N (a HIL run of test_realtime).
    """
    from rclpy.lifecycle import TransitionCallbackReturn
    n = inproc()
    assert n.trigger_configure() == TransitionCallbackReturn.SUCCESS
    held_up_s = 0.03                                    # 3 x state_future_tolerance_s

    class HeldUpSource:
        def take(self):
            wall = time.time_ns()
            yield js(t_ns=wall - 1_000_000), wall           # measured 1 ms before it came, before the tick
            time.sleep(held_up_s)                           # the take held up; another state comes meanwhile
            wall = time.time_ns()
            yield js(t_ns=wall - 1_000_000), wall
    n._state_source = HeldUpSource()
    tick_ns = time.monotonic_ns()
    assert n._take_joint_states(tick_ns) == 2
    assert n.loop.counters['rejected_future_stamp'] == 0
    assert n.loop.state_stamp_ns > tick_ns + 0.5 * held_up_s * 1e9     # the later one is the latest state


@pytest.mark.timeout(90)
def test_a_flood_of_rejected_states_costs_the_loop_nothing_and_is_logged_once_a_second(launch, probe):
    """
    Four old-stamped states beside each fresh one at 500 Hz (2 kHz rejected) for 3 s, from one source process.

    The loop keeps its rate, never goes stale while the source's fresh states keep coming (a gap of theirs of
    SOURCE_STALL_S or more would explain one), every rejection is counted, and the log says so about once a second
    with the count, not once per message.  (rclpy's own throttle inspects the caller's source file before it
    throttles, ~0.2 ms a call: at five rejections a tick it cost the loop up to half its rate here.)
    """
    proc, cmds, diags, feeder = start_controller(launch, probe, feeder_state=NEAR)
    try:
        time.sleep(1.2)
        cpu0, t_base = _cpu_s(proc.proc.pid), time.monotonic()
        time.sleep(3.0)
        base_cpu_s = _cpu_s(proc.proc.pid) - cpu0
        flood = launch(str(Path(__file__).resolve().parent / 'js_flood.py'), cli_args=['3', '10', '4'])
        start = wait_until(lambda: re.search(r'\{"start": ([0-9.]+)\}', flood.output()), 45, what='the flood')
        t0 = float(start.group(1))
        feeder.stop()                              # the flood's fresh states only, from here
        received_before = max((int(diag_values(st)['states_received']) for t, arr in diags.snapshot() if t <= t0
                               for st in arr.status if st.name.startswith(NODE)), default=0)
        cpu0 = _cpu_s(proc.proc.pid)
        assert flood.wait(30) == 0, flood.output()
        cpu_s = _cpu_s(proc.proc.pid) - cpu0
        end = json.loads(next(ln for ln in flood.output().splitlines() if ln.startswith('{"end"')))
        t1 = end['end']
        time.sleep(1.2)
        reports = [diag_values(st) for t, arr in diags.snapshot() if t0 + 1.0 < t <= t1
                   for st in arr.status if st.name.startswith(NODE)]
        got = [f for t, f, _n in forces(cmds, t0 + 0.1) if t <= t1]
        assert got and (all(f != 0.0 for f in got) or end['max_fresh_gap_s'] >= SOURCE_STALL_S), \
            ('went stale during the flood', end)
        v = diag_values(latest_diag(diags, NODE))
        # best effort, history depth 5: a few may be overwritten before a tick takes them (more when this machine
        # holds the loop thread back for a few ms: 20 % were seen here); every old one that was taken is rejected
        # and counted, so the rejections fall short of the flood by no more than what never reached the loop
        # (received_before also counts the test's own states until the feeder stopped: the bound is the stricter)
        rejected = int(v['rejected_old_stamp'])
        never_taken = end['old'] + end['fresh'] - (int(v['states_received']) - received_before)
        assert 0.9 * end['old'] - max(0, never_taken) <= rejected <= end['old'], (rejected, never_taken, end)
        assert never_taken < 0.5 * (end['old'] + end['fresh']), (never_taken, end)
        # the loop's rate during the flood against its own rate in the 3 s before it (a throttled VM gave 414-433 Hz
        # during a flood: judged by its own rate then, not by the machine's)
        base = [float(diag_values(st)['rate_hz_achieved']) for t, arr in diags.snapshot() if t_base + 1.0 < t <= t0
                for st in arr.status if st.name.startswith(NODE)]
        floor = 0.9 * min(500.0, statistics.median(base)) if base else 450.0
        assert reports and all(float(r['rate_hz_achieved']) >= floor for r in reports), (base, reports)
        lines = [ln for ln in proc.output().splitlines() if 'joint state rejected (old_stamp)' in ln]
        logged = sum(1 + int(m.group(1)) if (m := re.search(r'\((\d+) more like it', ln)) else 1 for ln in lines)
        print(f'flood of {end["old"]} old states in {t1 - t0:.2f} s: {len(lines)} log lines, controller CPU '
              f'{cpu_s:.2f} s (3 s before it: {base_cpu_s:.2f} s); source: {end}')
        assert len(lines) <= (t1 - t0) + 2 and rejected - 2500 <= logged <= rejected, (len(lines), logged, rejected)
    finally:
        feeder.stop()


def test_inproc_a_fallback_over_before_the_report_still_says_warn_in_it(inproc):
    """A health-check fallback that began and ended between two diagnostics reports: the next one says WARN."""
    n = inproc(state_estimator='model', diagnostics_period_s=60.0)
    _arm(n)
    sent = []
    n._diag_pub.publish = sent.append
    n.loop.state = np.zeros(4)                       # a state taken (the report's precondition for the estimator's)
    health = n.loop.estimator.health
    n._publish_diagnostics()
    assert sent[-1].status[0].level != DiagnosticStatus.WARN or 'off its model' not in sent[-1].status[0].message
    health.fallbacks += 1                            # a fallback and its return since that report
    health.reason = 'innovation RMS 30 counts on joint 1 > 20 near the origin: the model does not fit'
    n._publish_diagnostics()
    st = sent[-1].status[0]
    assert st.level == DiagnosticStatus.WARN and 'does not fit' in st.message and 'back on the model now' in st.message
    n._publish_diagnostics()                         # nothing new since: not reported again
    assert 'off its model' not in sent[-1].status[0].message


def test_inproc_a_matched_silent_drive_status_is_not_yet_on_until_it_speaks(inproc, rclpy_context):
    """
    Issue 19: the bridge's states can come before its latched drive status; a matched, silent one is 'not yet on'.

    Until the drive's value comes, the adaptation is held, the estimator starts afresh at each state, and the
    diagnostics say so; the value, when it comes, decides.
    """
    from rclpy.lifecycle import TransitionCallbackReturn
    import rclpy

    from dsmfnnc_ros.node_common import latched_qos
    topic = '/inproc_test/pending_drive_enabled'
    n = inproc(actuator_enabled_topic=topic, state_estimator='model', diagnostics_period_s=60.0)
    assert n.trigger_configure() == TransitionCallbackReturn.SUCCESS
    sent = []
    n._diag_pub.publish = sent.append

    class NoStates:
        def take(self):
            return iter(())
    n._state_source = NoStates()
    n._take_joint_states(time.monotonic_ns())
    assert not n.loop.actuator_pending and not n.loop.controller.adaptation_hold     # no publisher: no drive
    drive = rclpy.create_node('inproc_drive', context=rclpy_context)
    try:
        pub = drive.create_publisher(Bool, topic, latched_qos())
        wait_until(lambda: n._act_sub.get_publisher_count() == 1, 10.0, what='the drive status matched')
        n._take_joint_states(time.monotonic_ns())
        assert n.loop.actuator_pending and n.loop.controller.adaptation_hold and n.loop.actuator_enabled is None
        assert n.trigger_activate() == TransitionCallbackReturn.SUCCESS
        n.loop.state = np.zeros(4)
        n._publish_diagnostics()
        assert "the drive's status has not come yet" in sent[-1].status[0].message
        pub.publish(Bool(data=True))
        n._on_actuator_state(Bool(data=True))                # (never spun: the callback by hand)
        assert not n.loop.actuator_pending and n.loop.actuator_was_on and not n.loop.controller.adaptation_hold
    finally:
        drive.destroy_node()
