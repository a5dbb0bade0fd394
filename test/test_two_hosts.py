"""
Two hosts (issue 11): controller in one network namespace, the plant or the CAN bridge in another, over a veth link.

The harness is test/twohost.py (namespaces, veth pair, unicast discovery by ROS_STATIC_PEERS only, clean-up);
topics inside a namespace are read by test/netns_probe.py processes (JSON lines).  All clocks are the one kernel's:
time.monotonic() of this process, of the probes and of the emulator, and the system clock of the DDS timestamps
and the node logs, are the same clocks in both namespaces.

Timing slack, once for all asserts below: WIRE_SLACK_S (30 ms) as in test_closed_loop.py - the DDS hops (here the
veth hop: its RTT is measured below, about 1 ms) and one scheduler latency period (CFS: 6-24 ms) on this 2-core
machine shared with other work.  The bounds themselves are the nodes' own parameters (state_timeout_s,
command_timeout_s of the shipped configs) plus their periods.
"""
from __future__ import annotations

import math
import re
import signal
import statistics
import time

from conftest import CONFIG, node_env, wait_until
import numpy as np
import pytest
from test_can_hil import assert_drive_rule, BRIDGE_TIMEOUT_S, COMMAND_PERIOD_S, SLACK_S, TH_BAND, X_BAND
from test_can_hil import SETTLE_BOUND_S as HIL_SETTLE_BOUND_S
from test_can_hil import settling_time as hil_settling_time
from test_closed_loop import read_trajectory, SETTLE_BOUND_S, settling_time, WIRE_SLACK_S
import twohost

pytestmark = pytest.mark.timeout(150)

CMD, JS, DIAG = '/effort_controller/commands', '/joint_states', '/diagnostics'
DRIVE_ENABLED = '/seesaw_can_bridge/drive_enabled'
STATE_TIMEOUT_S = 0.05              # config/controller.yaml
CONTROL_PERIOD_S = 1 / 500.0        # rate_hz
PLANT_TIMEOUT_S = 0.1               # config/sim_plant.yaml command_timeout_s
PLANT_TICK_S = 1 / 1000.0           # publish_rate_hz
# The loop closes again with the first samples after the link is back: no rediscovery (a participant's lease, 20 s
# by Fast DDS's default, outlives the cut), only host A's ARP exchange for B (its veth end went down, which flushed
# its neighbour entries).  Measured 10-35 ms; but in about 1 run in 3 that first ARP request after the carrier
# came back went unanswered and A sent commands to B only after the kernel's ARP retransmit interval
# (retrans_time_ms, 1 s by default; `ip neigh` showed B INCOMPLETE until then, docs/two_hosts.md).  The bound is
# that interval + RECOVER_SLACK_S (a scheduler stall of the probe or the node: the HIL tests saw tens of ms).
RECOVER_SLACK_S = 0.25
PEER_COPY_S = 0.005
STALL_RUN_MAX_S = 0.1                # a 0 N run from a stall, not a cut: the VM's stalls last 37-74 ms
# the plant's log of an overrun: simulated time it dropped (a stall of the plant's process over max_catchup_s)
DROP_LOG = re.compile(r'\[WARN\] \[(\d+\.\d+)\] \[seesaw_sim\]: tick (\d+) ms late')
PING_COUNT = 300


@pytest.fixture
def two_hosts():
    why = twohost.unavailable()
    if why:
        pytest.skip(why)
    try:
        th = twohost.TwoHosts()
    except RuntimeError as exc:
        pytest.skip(f'cannot create network namespaces: {exc}')
    try:
        yield th
    finally:
        out = th.outputs()
        th.close()
        print(out)
        assert not [ns for ns in twohost._netns_names() if ns in (th.a.ns, th.b.ns)], 'namespaces left behind'


def _log_times(proc, text: str) -> list[float]:
    """System-clock times of the log lines of ``proc`` that contain ``text`` (rcutils: ``[LEVEL] [sec.ns] ...``)."""
    return [float(m.group(1)) for m in re.finditer(r'^\[\w+\] \[(\d+\.\d+)\] [^\n]*' + re.escape(text),
                                                   proc.output(), re.M)]


def _mono(e: dict, key: str = 'rx') -> float:
    """Carry a DDS timestamp (ns, system clock) of a probe line over to time.monotonic()."""
    return e['t'] - (e['w'] - e[key] * 1e-9)


# -- RTT -------------------------------------------------------------------------------------------------
def _ping(th, echo_host: str) -> list[float]:
    echo = th.probe(echo_host, name=f'echo_{echo_host}', extra=['--echo'])
    ping = th.probe('A', name='ping', extra=['--ping', str(PING_COUNT)])
    ping.proc.wait(60)
    echo.proc.proc.send_signal(signal.SIGINT)
    echo.proc.proc.wait(10)
    res = [e for e in ping.read() if 'rtt_ms' in e or 'error' in e]
    assert res and 'rtt_ms' in res[-1], ping.proc.output()[-2000:]
    assert res[-1]['lost'] == 0, res[-1]
    return res[-1]['rtt_ms']


def test_rtt_across_the_link_beside_loopback(two_hosts):
    """
    Ping-pong of std_msgs over DDS (reliable, the packaged UDPv4 profile): loopback in host A, then A to B.

    Every ping is answered on both paths; the figures are printed (docs/two_hosts.md).  Sanity bound only: the
    median round trip stays below 5 ms on both (a path that needed retransmissions or fell back to another
    route would show tens of ms).
    """
    lo = _ping(two_hosts, 'A')
    veth = _ping(two_hosts, 'B')

    def fig(r):
        r = sorted(r)
        return f'median {statistics.median(r):.2f} ms, p90 {r[int(0.9 * len(r))]:.2f} ms, max {r[-1]:.2f} ms'
    print(f'RTT over DDS, {PING_COUNT} pings each: loopback {fig(lo)}; veth (A <-> B) {fig(veth)}')
    assert statistics.median(lo) < 5.0 and statistics.median(veth) < 5.0


# -- closed loop -----------------------------------------------------------------------------------------
def _start_loop(th, traj):
    """Probes, controller in A, sim_plant in B; returns (probe A, probe B, controller, plant, release time)."""
    pa = th.probe('A', (CMD, 'cmd'), (JS, 'js'), (DIAG, 'diag'), name='probe_a')
    pb = th.probe('B', (CMD, 'cmd'), (DIAG, 'diag'), name='probe_b')
    ctl = th.start('A', 'controller', params_file=CONFIG / 'controller.yaml')
    # both probes must hear the controller before the plant starts (the release is the start of the stream);
    # probe B across the link: that match is the two-host discovery itself
    wait_until(lambda: len(pa.topic(CMD)) > 10, 30, what='controller commands at probe A')
    wait_until(lambda: len(pb.topic(CMD)) > 10, 30, what='controller commands at probe B (across the link)')
    assert all(e['d'][0] == 0.0 for e in pa.topic(CMD)), 'non-zero force without joint states'
    plant = th.start('B', 'sim_plant', params_file=CONFIG / 'sim_plant.yaml', params={'trajectory_file': str(traj)})
    first = wait_until(lambda: next((e for e in pa.topic(CMD) if e['d'][0] != 0.0), None), 30,
                       what='first non-zero command')
    return pa, pb, ctl, plant, first['t']


@pytest.mark.timeout(120)
def test_closed_loop_across_the_link_settles(two_hosts, tmp_path):
    """The same loop and bounds as test_closed_loop.py's one-host test, with the controller and plant on two hosts."""
    traj = tmp_path / 'traj.csv'
    pa, pb, ctl, plant, _t_rel = _start_loop(two_hosts, traj)
    time.sleep(5.0)
    assert plant.stop(signal.SIGINT) == 0, plant.output()
    data, t, u, first_cmd, ts = read_trajectory(traj)
    settle = ts - t[first_cmd]
    forces = np.array([e['d'][0] for e in pa.topic(CMD)])
    print(f'closed loop across the link: settled {settle:.3f} s after the first command (bound {SETTLE_BOUND_S} s); '
          f'max |u| {np.abs(forces).max():.3f} N; final state {data[-1, 1:5]}; sim ran {t[-1]:.2f} s')
    assert settle <= SETTLE_BOUND_S
    assert np.isfinite(forces).all() and np.abs(forces).max() <= 10.0 and np.abs(u).max() <= 10.0
    assert t[-1] > 4.5
    # the plant gone: 0 N and ERROR on host A
    wait_until(lambda: (d := _latest_diag(pa, 'dsmfnnc_controller')) is not None and d['level'] == 2, 5,
               what='controller ERROR after the plant stopped')
    assert pa.topic(CMD)[-1]['d'][0] == 0.0


def _latest_diag(probe, prefix: str, after: float = -math.inf):
    for e in reversed(probe.topic(DIAG)):
        if e['t'] <= after:
            break
        for st in e['d']:
            if st['name'].startswith(prefix):
                return st
    return None


def _diags(probe, prefix: str, after: float):
    return [(e['t'], st) for e in probe.topic(DIAG) if e['t'] > after for st in e['d'] if st['name'].startswith(prefix)]


def _zero_runs(t, u, first):
    """[(t_start, t_end)] of the runs of exactly 0 N after ``first`` (the plant's own record of its safe state)."""
    z = u[first:] == 0.0
    runs, i = [], 0
    while i < len(z):
        if z[i]:
            j = i
            while j < len(z) and z[j]:
                j += 1
            runs.append((t[first + i], t[first + j] if first + j < len(t) else t[-1], first + j))
            i = j
        i += 1
    return runs


def _cut(th, seconds: float) -> dict:
    """
    Set the link down for ``seconds``.

    'down' is taken after ``ip link set down`` returned (the link is down by then), 'up' before ``ip link set up``
    is run (nothing can cross before): the windows asserted on are inside the cut whatever this process's
    scheduling.
    """
    t_down, w_down = th.set_link(False), time.time()
    time.sleep(seconds)
    t_up, w_up = time.monotonic(), time.time()
    th.set_link(True)
    return {'down': t_down, 'up': t_up, 'w_down': w_down, 'w_up': w_up, 's': seconds}


def _check_cut(th, cut, pa, pb, ctl, plant, what):
    """Assert the safe reactions of both sides to one cut and the recovery; return the figures."""
    d, u = cut['down'], cut['up']
    # -- controller (host A): 0 N and ERROR after state_timeout_s
    bound = STATE_TIMEOUT_S + 2 * CONTROL_PERIOD_S
    err = wait_until(lambda: next((st for _t, st in _diags(pa, 'dsmfnnc_controller', d) if st['level'] == 2), None),
                     5, what=f'{what}: controller ERROR')
    internal = float(err['values']['last_stale_reaction_ms']) * 1e-3
    cmds = pa.topic(CMD)
    states = [e for e in pa.topic(JS) if _mono(e, 'src') <= d]
    wire = None
    t_last_state = d            # the cut: no state crosses after it
    if states:                  # probe A hears the plant (its own match, not needed by the loop)
        t_sent = states[-1]['src']
        t_last_state = _mono(states[-1], 'src')
        after = [(e['rx'], e['d'][0]) for e in cmds if e['rx'] >= t_sent and _mono(e, 'src') <= u]
        i = len(after)
        while i > 0 and after[i - 1][1] == 0.0:
            i -= 1
        wire = (after[i][0] - t_sent) * 1e-9 if i < len(after) else None
    # by the time it was sent (the probe may take a command late): 0 N from the timeout until the link is back
    during = [e['d'][0] for e in cmds if t_last_state + bound + WIRE_SLACK_S <= _mono(e, 'src') <= u]
    assert during and all(f == 0.0 for f in during), f'{what}: non-zero force while the link was down'
    # -- plant (host B): 0 N after command_timeout_s, from the last command that crossed the link
    last_cmd = max((e for e in pb.topic(CMD) if e['t'] <= u), key=lambda e: e['rx'])
    stale_logs = [w for w in _log_times(plant, 'applying 0 N') if w > cut['w_down']]
    assert stale_logs, f'{what}: the plant did not log its command timeout'
    plant_safe = stale_logs[0] - last_cmd['rx'] * 1e-9
    # -- recovery: the first non-zero command after the link is back, at the controller's host and across
    rec_a = wait_until(lambda: next((e for e in pa.topic(CMD) if e['t'] > u and e['d'][0] != 0.0), None), 10,
                       what=f'{what}: controller resumes')
    rec_b = wait_until(lambda: next((e for e in pb.topic(CMD) if e['t'] > u and e['d'][0] != 0.0), None), 10,
                       what=f'{what}: commands reach the plant again')
    fig = {'what': what, 'ctl_safe_s': internal, 'wire_s': wire, 'plant_safe_s': plant_safe,
           'ctl_recover_s': _mono(rec_a, 'src') - u, 'plant_recover_s': _mono(rec_b) - u}
    wire_text = 'n/a' if wire is None else f'{wire * 1e3:.1f} ms'
    print(f'{what}: controller 0 N {internal * 1e3:.1f} ms after its last state (wire {wire_text}; bound '
          f'{bound * 1e3:.0f} ms + {WIRE_SLACK_S * 1e3:.0f} on the wire), plant 0 N {plant_safe * 1e3:.1f} ms after '
          f'its last command (bound {(PLANT_TIMEOUT_S + PLANT_TICK_S) * 1e3:.0f} ms + {WIRE_SLACK_S * 1e3:.0f}); '
          f'link up -> controller non-zero again {fig["ctl_recover_s"] * 1e3:.1f} ms, at the plant '
          f'{fig["plant_recover_s"] * 1e3:.1f} ms')
    # a late reaction says whether the controller's loop itself stood still then (a fresh-clone CI once gave 460 ms
    # here, unexplained; 48-50 ms in every other run): its longest period per report around the cut
    longest = [v['values']['period_max_ms'] for _t, v in _diags(pa, 'dsmfnnc_controller', d - 1.0)][:4]
    assert internal <= bound, f'{what}: loop periods around the cut (longest per report, ms) {longest}'
    assert wire is None or wire <= bound + WIRE_SLACK_S, what
    # not before the timeout: the probe's copy of the last command is its own datagram, sent and received after
    # the plant's (by 0.2 ms in the one run where it showed): PEER_COPY_S below the timeout is still 'after' it
    assert PLANT_TIMEOUT_S - PEER_COPY_S <= plant_safe <= PLANT_TIMEOUT_S + PLANT_TICK_S + WIRE_SLACK_S, what
    recover_bound = th.arp_retrans_s('A') + RECOVER_SLACK_S
    assert fig['plant_recover_s'] <= recover_bound and fig['ctl_recover_s'] <= recover_bound, what
    assert ctl.alive() and plant.alive()
    return fig


@pytest.mark.timeout(150)
@pytest.mark.parametrize('settling_s,rest_s', [(0.2, 2.0), (2.0, 0.2)],
                         ids=['200ms-settling,2s-rest', '2s-settling,200ms-rest'])
def test_link_down_both_sides_go_safe_and_the_loop_recovers(two_hosts, tmp_path, settling_s, rest_s):
    """
    Cut the link while the loop settles and again at rest; each side goes safe by its own timeout, then recovers.

    Per cut: the controller (A) publishes 0 N within state_timeout_s + 2 periods of its last state (its own
    measure, and on the wire when probe A hears the plant, + WIRE_SLACK_S) and reports ERROR; the plant (B) applies
    0 N after command_timeout_s (not before, and within one tick + WIRE_SLACK_S) from the last command that crossed;
    no non-zero force while the link is down; when the link is back, non-zero commands at both ends within
    the ARP retransmit interval + RECOVER_SLACK_S, no process restarted; the plant's record shows one 0 N run per
    cut (in sim time: shorter by what the plant logged as dropped during the cut), and after it the loop settles
    again within the one-host bound (from where the cut left it).
    """
    th = two_hosts
    traj = tmp_path / 'traj.csv'
    pa, pb, ctl, plant, t_rel = _start_loop(th, traj)
    time.sleep(max(0.0, t_rel + 0.5 - time.monotonic()))
    cut1 = _cut(th, settling_s)
    fig1 = _check_cut(th, cut1, pa, pb, ctl, plant, f'{settling_s * 1e3:.0f} ms cut while settling')
    time.sleep(max(0.0, cut1['up'] + 5.0 - time.monotonic()))
    cut2 = _cut(th, rest_s)
    fig2 = _check_cut(th, cut2, pa, pb, ctl, plant, f'{rest_s * 1e3:.0f} ms cut at rest')
    time.sleep(max(0.0, cut2['up'] + 4.0 - time.monotonic()))
    assert plant.stop(signal.SIGINT) == 0, plant.output()
    data = np.loadtxt(traj, delimiter=',', skiprows=1)
    t, x, th_, u = data[:, 0], data[:, 1], data[:, 3], data[:, 5]
    first = int(np.nonzero(u != 0.0)[0][0])
    runs = _zero_runs(t, u, first)
    print(f'the plant applied 0 N over {[(round(a, 3), round(b - a, 3)) for a, b, _ in runs]} (sim time, length)')
    sim = _latest_diag(pb, 'seesaw_sim')
    overruns = sim['values']['overruns'] if sim else '?'
    print(f'the plant reported {overruns} overruns (ticks late by more than max_catchup_s)')
    # A stall of the plant's process over max_catchup_s drops that time from the simulation (logged, dropped_s):
    # a cut's 0 N run is then shorter in sim time than the cut by what was dropped during it.
    drops = [(float(w), int(ms) * 1e-3) for w, ms in DROP_LOG.findall(plant.output())]
    print(f'the plant dropped {[(round(w - cut1["w_down"], 3), d) for w, d in drops]} (s after the first cut began, '
          f's dropped; the second began {cut2["w_down"] - cut1["w_down"]:.3f} s after it)')
    recover_bound = th.arp_retrans_s('A') + RECOVER_SLACK_S
    for cut in (cut1, cut2):
        cut['dropped_s'] = sum(d for w, d in drops if cut['w_down'] <= w <= cut['w_up'] + recover_bound)

    def fits(run, cut) -> bool:
        return cut['s'] - 0.05 - cut['dropped_s'] <= run[1] - run[0] + PLANT_TIMEOUT_S <= cut['s'] + recover_bound
    # One 0 N run per cut - and at times a short one after it: when the kernel's ARP retry delivered the datagrams
    # it had queued for the other host (up to unres_qlen = 101), the plant took a burst of commands the stale
    # controller had sent meanwhile: 0 N (docs/two_hosts.md).  Runs closer than that retry to the previous one
    # belong to the same cut.
    groups = []
    for a, b, j in runs:
        if groups and a - groups[-1][1] <= recover_bound:
            groups[-1][1:] = [b, j]
        else:
            groups.append([a, b, j])
    # A run that is no cut's must be a stall's: the loop going stale for a moment (this 2-core VM stalls every
    # process for 37-74 ms now and then, bench/soak.py) is the safety path working, and then one side said so -
    # the plant counted an overrun or the controller a stale event beyond the cuts' own.  Each cut's run is the
    # one whose length fits it (as asserted below); nothing else may be longer than a stall.
    ctl_diags = _diags(pa, 'dsmfnnc_controller', -math.inf)
    ctl_stale = sum(int(st['values'].get('stale_events_in_window', 0)) for _t, st in ctl_diags)
    cut_groups, extra = [], []
    for g in groups:
        cut = (cut1, cut2)[len(cut_groups)] if len(cut_groups) < 2 else None
        (cut_groups if cut is not None and fits(g, cut) else extra).append(g)
    assert len(cut_groups) == 2, runs
    for a, b, _j in extra:
        assert b - a <= STALL_RUN_MAX_S and (overruns not in ('0', '?') or ctl_stale > 2), \
            (f'an unexplained 0 N run at sim time {a:.3f} s ({(b - a) * 1e3:.0f} ms; plant overruns {overruns}, '
             f'controller stale events {ctl_stale})', runs)
    groups = cut_groups
    for (a, b, j), cut, phase, end in zip(groups, (cut1, cut2), ('settling', 'rest'), (groups[1][0], t[-1] + 1)):
        k = int(np.searchsorted(t, a))
        in_bands = abs(x[k]) <= X_BAND and abs(th_[k]) <= TH_BAND
        assert in_bands == (phase == 'rest'), f'the cut at sim time {a:.3f} s was not while {phase}'
        # 0 N from command_timeout_s after the cut began until the commands came back
        assert fits((a, b), cut), (a, b, cut['s'], f'plant overruns {overruns}, dropped {cut["dropped_s"]} s')
        seg = (t >= b) & (t < end)
        ts = settling_time(t[seg], x[seg], th_[seg])
        print(f'after the cut while {phase}: settled {None if ts is None else round(ts - b, 3)} s after the '
              f'commands came back (state then {data[j, 1:5]})')
        assert ts is not None and ts - b <= SETTLE_BOUND_S, phase
    print(f'figures: {fig1}; {fig2}')


def _unanswered_arp(th, sender: str, seconds: float) -> float:
    """
    Leave ``sender``'s host unable to resolve the other one for ``seconds``; return time.monotonic() at the start.

    The other end stops answering ARP (``arp off``) and the sender's neighbour entries are flushed.  Its datagrams
    for the peer wait in the kernel's queue for the unresolved entry (INCOMPLETE), as on a link whose first ARP
    exchange after a re-plug goes unanswered.
    """
    other = 'B' if sender == 'A' else 'A'
    t0 = time.monotonic()
    th.ip(other, 'link', 'set', 'dev', th.host(other).dev, 'arp', 'off')
    th.ip(sender, 'neigh', 'flush', 'dev', th.host(sender).dev)
    time.sleep(seconds)
    th.ip(other, 'link', 'set', 'dev', th.host(other).dev, 'arp', 'on')
    return t0


@pytest.mark.timeout(120)
def test_an_unresolved_peer_never_blocks_a_node_with_the_kernels_default_arp_queue(two_hosts, tmp_path):
    """
    A peer host the kernel cannot resolve for 2 s, first seen from the controller's host, then from the plant's.

    While the peer cannot be resolved the kernel queues the datagrams for it (up to unres_qlen_bytes, 212992 by
    default - as much as a UDP socket's send buffer).  With Fast DDS's built-in UDPv4 transport the socket's send
    buffer filled and a synchronous publish() blocked until the peer answered; rclpy holds the GIL there, so the
    whole node stood still: the controller's loop 1.75-1.77 s in 6 of 6 runs (and 1.58-1.68 s in 3 of 3 again
    with the built-in transports of the previous packaged profile).  The packaged profile's own UDPv4 transport
    sends without blocking (a datagram that finds the buffer full is dropped): the controller (A, peer
    unresolved for 2 s) keeps its period, goes stale and resumes as for any lost link; then sim_plant (B, the
    same) never runs late.  The kernel's setting is left at its default: the profile alone must do it.
    """
    th = two_hosts
    qlen = {host: th.neigh(host, 'unres_qlen_bytes') for host in 'AB'}     # the kernel's default: 212992 here
    print(f'unres_qlen_bytes {qlen}')
    pa, pb, ctl, plant, t_rel = _start_loop(th, tmp_path / 'traj.csv')
    time.sleep(max(0.0, t_rel + 2.0 - time.monotonic()))
    t_a = _unanswered_arp(th, 'A', 2.0)
    time.sleep(2.0)
    t_b = _unanswered_arp(th, 'B', 2.0)
    time.sleep(2.5)
    ctl_reports = [st['values'] for _t, st in _diags(pa, 'dsmfnnc_controller', t_a)]
    longest = [float(v['period_max_ms']) for v in ctl_reports]
    sim = wait_until(lambda: _latest_diag(pb, 'seesaw_sim', t_b + 3.0), 5, what='a plant report after it')
    print(f'controller: longest period per report {longest} ms; plant: overruns {sim["values"]["overruns"]}, '
          f'dropped {sim["values"]["dropped_s"]} s')
    assert len(longest) >= 5 and max(longest) < 50.0, longest
    assert 'joint state fresh again' in ctl.output()
    assert sim['values']['overruns'] == '0' and sim['values']['dropped_s'] == '0.000', plant.output()
    assert any(e['d'][0] != 0.0 for e in pa.topic(CMD) if e['t'] > t_b + 2.5), 'the loop did not resume'


# -- HIL across hosts -------------------------------------------------------------------------------------
class Starved(Exception):
    """A HIL settling failed while the emulator reported itself starved of CPU: the run was not real time."""


def _late(emu, t0: float, t1: float) -> list[dict]:
    return [e for e in emu.read() if e.get('event') == 'late' and t0 <= e['t_mono'] <= t1]


def _settled_or_starved(emu, truth, t0: float, what: str) -> float:
    """Return the settling time of the 4.5 s from t0; raise Starved (or fail) if it missed the bound."""
    rows = _truth_rows(truth, t0, t0 + 4.5)
    ts = hil_settling_time(rows, t0)
    late = _late(emu, t0, t0 + 4.5)
    print(f'{what}: settled {ts} s (bound {HIL_SETTLE_BOUND_S} s); emulator starved {len(late)} times '
          f'(worst {max([e["by_s"] for e in late], default=0.0) * 1e3:.0f} ms)')
    if ts is None or ts > HIL_SETTLE_BOUND_S:
        if late:
            raise Starved(what)
        raise AssertionError(f'{what}: settling {ts} s > {HIL_SETTLE_BOUND_S} s')
    return ts


def _hil_attempt(th, tmp, link):
    truth = tmp / 'truth.csv'
    tmp.mkdir()
    pb = th.probe('B', (CMD, 'cmd'), (DRIVE_ENABLED, 'bool'), name='probe_b')
    emu = twohost.JsonLines(th.start('B', 'rig_emulator', params={
        'interface': 'serial', 'channel': link.path('rig'), 'log_csv': str(truth), 'log_every': 2}, nice=-10))
    th.start('B', 'can_bridge', params_file=CONFIG / 'can_bridge.yaml',
             params={'interface': 'serial', 'channel': link.path('bridge')}, nice=-10)
    wait_until(lambda: truth.exists() and truth.stat().st_size > 0, 15, what='emulator running')
    th.start('A', 'controller', params_file=CONFIG / 'controller.yaml', nice=-10)

    def drive(state, after):
        return [e for e in emu.read() if e.get('event') == 'drive' and e['t_mono'] > after and e['state'] == state]
    rel = wait_until(lambda: next((e for e in emu.read() if e.get('event') == 'released'), None), 30,
                     what='drive enabled by the closed loop across the link')
    wait_until(lambda: len(pb.topic(CMD)) > 10, 10, what='commands at probe B')
    time.sleep(5.0)
    _settled_or_starved(emu, truth, rel['t_mono'], 'HIL across hosts, from the release')
    assert any(e['d'] is True for e in pb.topic(DRIVE_ENABLED))
    cut = _cut(th, 1.0)
    # the disable that lasts until the link is back: the last change to state 0 (or 2) before 'up', with no
    # state 1 after it.  A watchdog trip just before the cut (a 50 ms stall of the emulator or the relay, seen
    # here as on one host) is followed by the bridge's own disable and re-arm while commands are still fresh.
    changes = [e for e in emu.read() if e.get('event') == 'drive' and cut['down'] < e['t_mono'] < cut['up']]
    offs = [i for i, e in enumerate(changes) if e['state'] != 1]
    assert offs, f'no drive disable during the cut: {changes}'
    i = max(offs)
    assert all(e['state'] != 1 for e in changes[i:]), changes
    # first of the last run of disabled states (0 after 2 when a watchdog trip came first)
    while i > 0 and changes[i - 1]['state'] != 1:
        i -= 1
    off = changes[i]
    last_cmd = max((e for e in pb.topic(CMD) if e['t'] <= off['t_mono']), key=lambda e: e['rx'])
    latency = off['t_mono'] - _mono(last_cmd)
    # the bridge says so: the last ~/drive_enabled before the link came back is false, published after the cut
    # (by a transient disable before the final one, if the drive was not reported enabled in between)
    told = [e for e in pb.topic(DRIVE_ENABLED) if e['t'] <= cut['up']]
    assert told and told[-1]['d'] is False and told[-1]['t'] > cut['down'], told[-3:]
    fell = told[-1]
    trips = [e for e in emu.read() if e.get('event') == 'drive' and e['state'] == 2]
    print(f'cut: drive state {off["state"]} {latency * 1e3:.1f} ms after the last command reached host B '
          f'({off["since_last_enable_s"] * 1e3:.1f} ms after the last enable frame; bound '
          f'{(BRIDGE_TIMEOUT_S + 2 * COMMAND_PERIOD_S + SLACK_S) * 1e3:.0f} ms); drive_enabled false '
          f'{(fell["t"] - off["t_mono"]) * 1e3:+.1f} ms from the final disable; drive watchdog trips in the run '
          f'(stalls) {len(trips)}; changes during the cut {[(e["state"], e["fault_code"]) for e in changes]}')
    assert_drive_rule(off, 'link cut')
    assert off['state'] == 0 and latency <= BRIDGE_TIMEOUT_S + 2 * COMMAND_PERIOD_S + SLACK_S
    again = wait_until(lambda: (drive(1, cut['up']) or [None])[0], 5, what='drive re-enabled after the link')
    rearm = again['t_mono'] - cut['up']
    wait_until(lambda: any(e['t'] > cut['up'] and e['d'] is True for e in pb.topic(DRIVE_ENABLED)), 2,
               what='drive_enabled true again')
    print(f'link back: drive re-enabled by the bridge {rearm * 1e3:.0f} ms later')
    assert rearm <= th.arp_retrans_s('A') + RECOVER_SLACK_S
    time.sleep(4.5)
    _settled_or_starved(emu, truth, again['t_mono'], 'HIL across hosts, after the re-arm')


@pytest.mark.timeout(150)
def test_hil_across_hosts_settles_and_a_cut_disables_the_drive(two_hosts, tmp_path):
    """
    rig_emulator + can_bridge in host B (their pty "cable" too), controller in host A.

    Settles within test_can_hil.py's bound; a 1 s cut at rest: the bridge (B) times out the last command that
    crossed and disables the drive cleanly (enable 0: state 0) within command_timeout_s + 2 command periods +
    SLACK_S of it (test_can_hil.py's bound) and under the drive rule (within the watchdog of the last enable
    frame), and publishes ``drive_enabled: false``; after the link is back the bridge re-arms by itself
    (auto_rearm true, the shipped setting: a clean disable latches nothing, docs/can.md) and the loop settles again.
    As in test_can_hil.py, an attempt whose settling failed while the emulator reported itself starved of CPU
    (late ticks: the run was not real time) is repeated with fresh processes; three starved attempts: skipped,
    saying so (a fresh-clone CI on a throttled VM failed here with two).
    """
    from dsmfnnc_ros.can.ptylink import PtyLinkProcess
    from dsmfnnc_ros.proc import stop_processes
    th = two_hosts
    attempts = 3
    for attempt in range(attempts):
        # the relay has no socket at all: it runs in this process's namespace; its ptys are host B's serial cable
        link = PtyLinkProcess(tmp_path / f'link{attempt}', nice=-10, env=node_env())
        started = len(th.procs)
        try:
            _hil_attempt(th, tmp_path / f'attempt{attempt}', link)
            return
        except Starved as exc:
            print(f'attempt {attempt}: {exc}: the emulator was starved of CPU')
            if attempt == attempts - 1:
                pytest.skip(f'{exc}: the emulator was starved of the CPU in {attempts} attempts: this machine gave no '
                            'real-time run to judge the loop by')
        finally:
            stop_processes([p.proc for p in th.procs[started:]])
            link.close()


def _truth_rows(path, t0, t1):
    import csv
    rows = []
    with open(path) as f:
        r = csv.reader(f)
        next(r, None)
        for row in r:
            if len(row) == 7 and t0 <= float(row[0]) <= t1:
                rows.append((float(row[0]), float(row[1]), float(row[3]), float(row[5]), int(row[6])))
    return rows


# -- bad input: a static peer that does not answer -----------------------------------------------------------
@pytest.mark.timeout(90)
def test_an_unanswering_static_peer_leaves_both_sides_at_0_n_and_says_so(two_hosts, tmp_path):
    """
    Both hosts point ROS_STATIC_PEERS at an address of the link that nobody has (.3): no participant is found.

    Controller (A), sim_plant and can_bridge (B; the bridge with rig_emulator on a pty link) start and keep
    running; the controller publishes only 0 N and its diagnostics say WARN 'no publisher of /joint_states
    discovered' with joint_state_publishers 0 (command_subscribers counts the local probe only); the plant holds
    x0 and says 'no publisher of ... discovered', command_publishers 0; the bridge's 'can link' WARN says the
    same, command_publishers 0, and the drive stays disabled.
    """
    from dsmfnnc_ros.can.ptylink import PtyLinkProcess
    th = two_hosts
    nobody = th.unanswered
    link = PtyLinkProcess(tmp_path / 'link', env=node_env())
    try:
        pa = th.probe('A', (CMD, 'cmd'), (DIAG, 'diag'), name='probe_a', peer=nobody)
        pb = th.probe('B', (DIAG, 'diag'), name='probe_b', peer=nobody)
        ctl = th.start('A', 'controller', params_file=CONFIG / 'controller.yaml', peer=nobody)
        plant = th.start('B', 'sim_plant', params_file=CONFIG / 'sim_plant.yaml', peer=nobody)
        emu = twohost.JsonLines(th.start('B', 'rig_emulator',
                                         params={'interface': 'serial', 'channel': link.path('rig')}))
        bridge = th.start('B', 'can_bridge', params_file=CONFIG / 'can_bridge.yaml', peer=nobody,
                          params={'interface': 'serial', 'channel': link.path('bridge')})
        wait_until(lambda: len(_diags(pa, 'dsmfnnc_controller', 0.0)) >= 3, 30, what='three controller reports')
        wait_until(lambda: len(_diags(pb, 'seesaw_sim', 0.0)) >= 3, 30, what='three plant reports')
        wait_until(lambda: len(_diags(pb, 'seesaw_can_bridge: can link', 0.0)) >= 3, 30, what='three bridge reports')
        cmds = [e['d'][0] for e in pa.topic(CMD)]
        c = _diags(pa, 'dsmfnnc_controller', 0.0)[-1][1]
        p = _diags(pb, 'seesaw_sim', 0.0)[-1][1]
        b = _diags(pb, 'seesaw_can_bridge: can link', 0.0)[-1][1]
        print(f'controller: {c["message"]} (joint_state_publishers {c["values"]["joint_state_publishers"]}, '
              f'command_subscribers {c["values"]["command_subscribers"]}); {len(cmds)} commands, all 0 N: '
              f'{all(f == 0.0 for f in cmds)}; plant: {p["message"]} (command_publishers '
              f'{p["values"]["command_publishers"]}); bridge: {b["message"]} (command_publishers '
              f'{b["values"]["command_publishers"]})')
        assert len(cmds) > 500 and all(f == 0.0 for f in cmds)
        assert c['level'] == 1 and 'no publisher of /joint_states discovered' in c['message']
        assert c['values']['joint_state_publishers'] == '0' and c['values']['command_subscribers'] == '1'
        assert 'no publisher of /effort_controller/commands discovered' in p['message']
        assert p['values']['command_publishers'] == '0' and p['values']['joint_state_subscribers'] == '0'
        assert b['level'] == 1 and 'no publisher of /effort_controller/commands discovered' in b['message']
        assert b['values']['command_publishers'] == '0' and b['values']['joint_state_subscribers'] == '0'
        assert not [e for e in emu.read() if e.get('event') == 'drive' and e['state'] == 1], 'drive enabled'
        assert ctl.alive() and plant.alive() and bridge.alive()
    finally:
        th.close()          # before the link: the bridge would re-open a vanished pty meanwhile
        link.close()
