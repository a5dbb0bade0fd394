"""
CAN hardware-in-the-loop without hardware: emulator, bridge and controller as processes.

CAN hardware-in-the-loop without hardware: rig_emulator, can_bridge and controller as three
processes; emulator and bridge joined by python-can's ``serial`` interface over a pty pair
(``dsmfnnc_ros.can.ptylink``, relayed by this test process).

The plant's truth comes from the emulator's CSV (``t_mono_s`` on CLOCK_MONOTONIC, the clock of this
process too); drive state changes from its JSON event lines on stdout.

Timing slack, once for all asserts below: the emulator runs its drive model on a 1 ms tick
(``TICK_S``), and the processes share two cores with other work (stalls of tens of ms were seen under
load), so a wall-clock latency bound gets +20 ms (``SLACK_S``) on top of the rule it checks.  Bounds on
the emulator's own clock (``since_last_*_s`` in its drive events, measured by the drive model itself)
get only one tick plus ``TICK_EPS_S``: the tick that sees the deadline runs late by its own scheduling
lateness (time.sleep overshoot and the tick's work; the event reports it as ``tick_late_s``, measured
at 0.09-0.17 ms in the bridge-kill trips here, under load), and the exact rule
``<= watchdog + tick + tick_late_s`` is asserted as well.
The emulator and the pty relay, which stand in for hardware, bridge and controller run at nice -10
when allowed (as real-time processes on a rig PC would), the relay in its own process.

The bridge logs every gap between its DriveCommand frames longer than ``tx_stall_warn_s`` (20 ms) as
"command TX stalled: ... (ended at t_mono=...)"; ``bridge_stalls`` reads them, so a failed bridge
timeout says whether the bridge process itself was frozen (docs/can.md, "The bridge and DDS").
"""
from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path
import re
import signal
import subprocess
import sys
import threading
import time

from conftest import CONFIG, diag_values, latest_diag, node_env, own_config_values, thread_affinities, wait_until
from dsmfnnc_ros.experiments.metrics import joint_settling_time
import numpy as np
import pytest

pytestmark = pytest.mark.timeout(120)

X_BAND, TH_BAND = 0.01, math.radians(0.5)
SETTLE_BOUND_S = 3.5          # simulated-plant bound 2.5 s + 1 s
# at rest (from 3 s after the release to the end of the 5 s window) the force stays below issue 8's HIL bar;
# bench/hil_bursts.py --runs 10 --seconds 30 measured max |F| 0.82-1.08 N after 3 s with the shipped gains
AT_REST_FORCE_BOUND_N = 2.0
SLACK_S = 0.02
WATCHDOG_S = 0.05             # the drive rule (docs/can.md, "Drive rules"), the emulator's default watchdog_s
TICK_S = 0.001                # the emulator's drive-model tick (encoder_rate_hz 1 kHz)
TICK_EPS_S = 0.002            # lateness budget of that tick (see the module docstring)
BRIDGE_TIMEOUT_S = 0.05       # command_timeout_s in config/can_bridge.yaml
COMMAND_PERIOD_S = 1 / 500.0  # command_rate_hz


def _renice(pid: int, value: int) -> None:
    try:
        os.setpriority(os.PRIO_PROCESS, pid, value)
    except (PermissionError, OSError):
        pass


class Proc:
    def __init__(self, name, cmd, log_dir: Path, nice=0, events=False):
        self.name = name
        self.log_path = log_dir / f'{name}.log'
        self.events: list[dict] = []
        self._log = open(self.log_path, 'w')
        self.proc = subprocess.Popen(cmd, env=node_env(), stdout=subprocess.PIPE if events else self._log,
                                     stderr=subprocess.STDOUT if not events else self._log,
                                     stdin=subprocess.DEVNULL, text=True)
        _renice(self.proc.pid, nice)
        if events:
            self._reader = threading.Thread(target=self._read, daemon=True)
            self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            self._log.write(line)
            try:
                self.events.append(json.loads(line))
            except ValueError:
                pass

    def alive(self):
        return self.proc.poll() is None

    def kill(self, sig):
        t = time.monotonic()
        self.proc.send_signal(sig)
        return t

    def stop(self):
        if self.alive():
            self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
        self._log.flush()

    def output(self):
        self._log.flush()
        return self.log_path.read_text()[-3000:]


class Rig:
    """
    ptylink + rig_emulator + can_bridge (+ controller).

    ``one_process``: the bridge and the controller are one ``can_controller`` process with the shipped three files
    (``config/can_controller.yaml`` last: 1 kHz), started by ``start_controller`` (``bridge`` and ``controller``
    are then both that process).  ``emu_params``: more emulator parameters (a hidden plant: ``plant_params.I``).
    """

    def __init__(self, tmp: Path, node_nice: int = -10, one_process: bool = False, emu_params: dict | None = None,
                 controller_files: tuple = ()):
        from dsmfnnc_ros.can.ptylink import PtyLinkProcess
        self.tmp = tmp
        # more controller parameter files, after the shipped ones (a rig's own configuration)
        self.controller_files = [a for f in controller_files for a in ('--params-file', str(f))]
        self.node_nice = node_nice          # of the bridge and the controller (the emulator and the relay: -10)
        self.link = PtyLinkProcess(tmp / 'link', nice=-10, env=node_env())   # the cable: never the bottleneck
        self.truth = tmp / 'truth.csv'
        self.procs: list[Proc] = []
        py = sys.executable
        self.emu = self._start('rig_emulator', [py, '-m', 'dsmfnnc_ros.can.rig_emulator', '--ros-args',
                                                '-p', 'interface:=serial', '-p', f'channel:={self.link.path("rig")}',
                                                '-p', f'log_csv:={self.truth}', '-p', 'log_every:=2',
                                                *[a for k, v in (emu_params or {}).items()
                                                  for a in ('-p', f'{k}:={v}')]],
                               nice=-10, events=True)
        self.one_process = one_process
        self.bridge = None if one_process else self.start_bridge()
        self.controller = None

    def _start(self, name, cmd, nice=0, events=False):
        p = Proc(name, cmd, self.tmp, nice, events)
        self.procs.append(p)
        return p

    def start_bridge(self):
        return self._start('can_bridge', [sys.executable, '-m', 'dsmfnnc_ros.can.bridge_node', '--ros-args',
                                          '--params-file', str(CONFIG / 'can_bridge.yaml'),
                                          '-p', 'interface:=serial', '-p', f'channel:={self.link.path("bridge")}'],
                           nice=self.node_nice)

    def start_controller(self):
        if self.one_process:
            self.controller = self.bridge = self._start(
                'can_controller', [sys.executable, '-m', 'dsmfnnc_ros.can.can_controller', '--ros-args',
                                   '--params-file', str(CONFIG / 'can_bridge.yaml'),
                                   '--params-file', str(CONFIG / 'controller.yaml'),
                                   '--params-file', str(CONFIG / 'can_controller.yaml'), *self.controller_files,
                                   '-p', 'seesaw_can_bridge:interface:=serial',
                                   '-p', f'seesaw_can_bridge:channel:={self.link.path("bridge")}'],
                nice=self.node_nice)
            return self.controller
        self.controller = self._start('controller', [sys.executable, '-m', 'dsmfnnc_ros.controller_node',
                                                     '--ros-args', '--params-file', str(CONFIG / 'controller.yaml'),
                                                     *self.controller_files],
                                      nice=self.node_nice)
        return self.controller

    def close(self):
        for p in reversed(self.procs):
            p.stop()
        self.link.close()
        for p in self.procs:
            print(f'----- {p.name} -----\n{p.output()}')

    # -- reading the emulator ---------------------------------------------------------------------
    def drive_events(self, after=0.0, state=None):
        return [e for e in list(self.emu.events) if e.get('event') == 'drive' and e['t_mono'] > after
                and (state is None or e['state'] == state)]

    def wait_drive(self, state, after, timeout, what):
        return wait_until(lambda: (self.drive_events(after, state) or [None])[0], timeout, what=what)

    def truth_rows(self, t0=0.0, t1=math.inf):
        rows = []
        with open(self.truth) as f:
            r = csv.reader(f)
            next(r, None)
            for row in r:
                if len(row) != 7:
                    continue             # a row being written
                t = float(row[0])
                if t0 <= t <= t1:
                    rows.append((t, float(row[1]), float(row[3]), float(row[5]), int(row[6])))
        return rows


def bridge_stalls(rig: Rig, t0: float, t1: float) -> list[tuple[float, float]]:
    """(gap_s, end t_mono) of the TX stalls the bridge logged that overlap [t0, t1]."""
    out = []
    for m in re.finditer(r'command TX stalled: ([0-9.]+) ms .*?t_mono=([0-9.]+)', rig.bridge.log_path.read_text()):
        gap, end = float(m.group(1)) * 1e-3, float(m.group(2))
        if end >= t0 and end - gap <= t1:
            out.append((gap, end))
    return out


def assert_drive_rule(ev: dict, what: str) -> None:
    """
    Check the drive disabled itself within the watchdog of the last enable = 1 frame.

    The drive disabled itself (or was disabled) within the watchdog of the last enable = 1 frame,
    on the emulator's clock: the safety property that holds whatever the bridge did.
    """
    since = ev['since_last_enable_s']
    assert since is not None
    assert since <= WATCHDOG_S + TICK_S + ev['tick_late_s'] + 1e-4, f'{what}: the drive rule itself: {ev}'
    assert since <= WATCHDOG_S + TICK_S + TICK_EPS_S, f'{what}: {since * 1e3:.2f} ms after the last enable frame'


def in_band(row):
    return abs(row[1]) <= X_BAND and abs(row[2]) <= TH_BAND


def settling_time(rows, t_start):
    """
    Return the seconds from t_start to the last entry into both bands.

    Seconds from t_start to the last entry into both bands (metrics.joint_settling_time, the one
    definition the simulations and the ROS closed loop use); None if the last sample is outside.
    """
    if not rows:
        return None
    t, x, th = (np.array(col) for col in list(zip(*rows))[:3])
    ts = joint_settling_time(t, [(x, X_BAND), (th, TH_BAND)])
    return None if ts is None else max(0.0, ts - t_start)


@pytest.fixture
def rig(tmp_path):
    r = Rig(tmp_path)
    yield r
    r.close()


@pytest.fixture
def settled_rig(tmp_path):
    holder = {}
    yield lambda: holder.setdefault('run', _settle_run(tmp_path))
    if 'run' in holder:
        holder['run'][0].close()


def _stalls(rig: Rig, t0: float, t1: float) -> list:
    return [e for e in list(rig.emu.events) if e.get('event') == 'late' and t0 <= e['t_mono'] <= t1]


def _settle_run(tmp: Path, probe_diag_rec=None, attempts: int = 3, one_process: bool = False,
                controller_files: tuple = ()):
    """
    Start rig + controller and check the settling, repeating only starved runs.

    Start rig + controller and check the settling; a failed attempt is repeated (fresh processes)
    only when the emulator itself reported being starved of CPU (late ticks) meanwhile: then the run
    was not real time and says nothing about the loop.  Every attempt unsettled and starved: skipped, saying so
    (as test_realtime; seen in a fresh-clone CI on a VM throttled every ~100 ms: the rig stand-in's ticks 10-98 ms
    late 37-41 times in 5 s, in both attempts).
    """
    for attempt in range(attempts):
        rig = Rig(tmp / f'attempt{attempt}', one_process=one_process, controller_files=controller_files)
        try:
            t_rel = _close_loop(rig)
            time.sleep(5.0)
            rows = rig.truth_rows(t_rel, t_rel + 5.0)
            ts = settling_time(rows, t_rel)
            stalls = _stalls(rig, t_rel, t_rel + 5.0)
            print(f'attempt {attempt}: closed-loop settling over CAN {ts} s; emulator starved {len(stalls)} times '
                  f'(worst {max([e["by_s"] for e in stalls], default=0.0) * 1e3:.0f} ms); '
                  f'watchdog trips {len(rig.drive_events(t_rel, 2))}')
            if (ts is not None and ts <= SETTLE_BOUND_S) or not stalls:
                return rig, t_rel, rows, ts
        except BaseException:
            rig.close()
            raise
        rig.close()
    pytest.skip(f'the rig stand-in was starved of the CPU (its own late ticks) in {attempts} runs, none settled '
                'within the bound: this machine gave no real-time run to judge the loop by')


def _close_loop(rig: Rig):
    """Start the controller; returns the time the emulator released the plant (drive enabled)."""
    wait_until(lambda: rig.truth.exists() and rig.truth.stat().st_size > 0, 15, what='emulator running')
    rig.start_controller()
    ev = wait_until(lambda: next((e for e in list(rig.emu.events) if e.get('event') == 'released'), None), 30,
                    what='drive enabled by the closed loop')
    assert ev['x'][0] == pytest.approx(0.25, abs=1e-9) and ev['x'][2] == pytest.approx(math.radians(-10), abs=1e-9)
    return ev['t_mono']


def test_closed_loop_over_can_settles_then_survives_garbage_link_loss_and_controller_kill(settled_rig, probe):
    from diagnostic_msgs.msg import DiagnosticArray

    from dsmfnnc_ros.can.ptylink import serial_frame
    diag = probe.record('/diagnostics', DiagnosticArray)

    def link_diag_after(t):
        """Values of the first bridge 'can link' status received after time.monotonic() t."""
        for t_rx, arr in diag.snapshot():
            if t_rx > t:
                for st in arr.status:
                    if st.name.startswith('seesaw_can_bridge: can link'):
                        return diag_values(st)
        return None

    # 1. closed loop from the paper's initial state (x = 0.25 m, theta = -10 deg)
    rig, t_rel, rows, ts = settled_rig()
    assert rows[0][1] == pytest.approx(0.25, abs=0.002) and rows[0][2] == pytest.approx(math.radians(-10), abs=0.002)
    assert ts is not None and ts <= SETTLE_BOUND_S, f'settling {ts} s > {SETTLE_BOUND_S} s'
    at_rest = [r[3] for r in rows if r[0] >= t_rel + 3.0]
    peak = max(abs(f) for f in at_rest)
    print(f'drive watchdog trips during the run (load stalls): {len(rig.drive_events(t_rel, 2))}; at rest after 3 s '
          f'({len(at_rest)} samples): max |F| {peak:.2f} N, std {np.std(at_rest):.3f} N')
    assert peak <= AT_REST_FORCE_BOUND_N, f'force burst at rest: {peak:.2f} N'
    # the controller hears the bridge's ~/drive_enabled over DDS (latched): it learns while the drive is on
    t_d = time.monotonic()
    ctl = wait_until(lambda: next((diag_values(st) for t, arr in diag.snapshot() if t > t_d for st in arr.status
                                   if st.name.startswith('dsmfnnc_controller: control loop')), None), 3.0,
                     what='a controller report')
    assert ctl['actuator_enabled'] == 'true' and ctl['adaptation_held'] == 'false', ctl

    # 2. garbage on the line toward the bridge: unknown ids, wrong DLCs, bytes that break the framing.
    # Counted exactly, as differences to a report taken just before: 50 unknown ids, 100 wrong DLCs
    # (50 EncoderState with 4 bytes + 50 DriveStatus with 8), 10 framing errors (the DLC-12 frames).
    # The 10 runs of non-frame bytes carry no 0xAA start byte: python-can's serial reader skips them
    # silently, so they count nowhere.
    keys = ('rejected_unknown_id', 'rejected_wrong_dlc', 'rx_framing_errors', 'rejected_out_of_range',
            'rejected_unexpected_frame', 'rx_errors')
    expected = dict(zip(keys, (50, 100, 10, 0, 0, 0)))
    t_pre = time.monotonic()
    base = wait_until(lambda: link_diag_after(t_pre), 3.0, what='a bridge report before the garbage')
    t_g0 = time.monotonic()
    for k in range(50):
        rig.link.inject('bridge', serial_frame(0x333, bytes(8)))            # unknown id
        rig.link.inject('bridge', serial_frame(0x101, bytes(4)))            # EncoderState, 4 bytes
        rig.link.inject('bridge', serial_frame(0x181, bytes(8)))            # DriveStatus, 8 bytes
        if k % 5 == 0:
            rig.link.inject('bridge', b'\x01\x02garbage\x00')               # not a frame at all
            rig.link.inject('bridge', b'\xaa\x00\x00\x00\x00\x0c\x00\x00\x00\x00')   # DLC 12: garbled
        time.sleep(0.02)
    time.sleep(1.2)
    t_g1 = time.monotonic()

    def delta(v):
        return {k: int(v.get(k, 0)) - int(base.get(k, 0)) for k in keys}

    def counted():
        st = latest_diag(diag, 'seesaw_can_bridge: can link')
        v = diag_values(st) if st is not None else {}
        return v if all(delta(v)[k] >= n for k, n in expected.items()) else None
    wait_until(counted, 5.0, what='injected frames counted in the bridge diagnostics')
    t_c = time.monotonic()
    v = wait_until(lambda: link_diag_after(t_c + 0.05), 3.0, what='a later bridge report')   # nothing more came
    print(f'before the garbage: { {k: base.get(k) for k in keys} }; counted: {delta(v)}')
    assert delta(v) == expected
    garbage_rows = rig.truth_rows(t_g0, t_g1)
    worst_x = max(abs(r[1]) for r in garbage_rows)
    worst_th = max(abs(r[2]) for r in garbage_rows)
    print(f'during the garbage: |x| <= {worst_x * 1e3:.1f} mm, |theta| <= {math.degrees(worst_th):.2f} deg, '
          f'watchdog trips {len(rig.drive_events(t_g0, 2))}')
    # stable: near the equilibrium throughout, inside the settling bands (the quieter loop of issue 8 holds
    # |x| <= 0.9 mm, |theta| <= 0.05 deg here; twice the bands were allowed for the bursts of the old gains) and
    # back inside the bands at the end
    assert worst_x <= X_BAND and worst_th <= TH_BAND, 'loop disturbed by the garbage'
    assert in_band(garbage_rows[-1])
    assert rig.bridge.alive()

    # 3. break the link (the bridge's pty vanishes, as an unplugged adapter) and restore it
    t_break = time.monotonic()
    rig.link.break_link('bridge', 'vanish')
    trip = rig.wait_drive(2, t_break, 2.0, 'drive watchdog trip while the link is down')
    time.sleep(0.5)
    t_restore = time.monotonic()
    rig.link.restore('bridge')
    again = rig.wait_drive(1, t_restore, 5.0, 'drive enabled again after the link came back')
    reconnect_s = again['t_mono'] - t_restore
    print(f'link break: watchdog trip {trip["t_mono"] - t_break:.3f} s after the break; '
          f'drive re-enabled {reconnect_s:.3f} s after the restore')
    assert reconnect_s < 2.0
    time.sleep(4.5)
    rows = rig.truth_rows(again['t_mono'], again['t_mono'] + 4.5)
    ts = settling_time(rows, again['t_mono'])
    print(f'recovery settling after reconnect: {ts} s')
    assert ts is not None and ts <= SETTLE_BOUND_S
    st = latest_diag(diag, 'seesaw_can_bridge: can link')
    v = diag_values(st)
    print(f'encoder samples too old to publish (max_sample_age_s): {v["encoder_samples_late"]} '
          '(frames the tty held while the bridge re-opened it)')
    assert int(v['reconnects']) >= 1 and int(v['link_losses']) >= 1 and rig.bridge.alive()

    # 4. kill the controller: the bridge sends force 0 / enable 0 within command_timeout_s (0.05 s).
    # Two properties: (a) the safety property, which holds even if the bridge froze: the drive was
    # disabled within the watchdog of the last enable = 1 frame, on the emulator's clock; (b) the
    # bridge's own timeout: the drive was disabled cleanly (state 0, by enable 0 frames) within
    # command_timeout_s + 2 command periods + SLACK_S of the kill.  (b) failed about 1 kill in 8 while
    # topics went over Fast DDS shared memory: the bridge froze for 1.0 s in publish() (docs/can.md,
    # "The bridge and DDS"); topics now use UDPv4 locators (dsmfnnc_ros.dds).  A frozen bridge logs the
    # TX stall when it wakes, so the log is read 1.3 s after the kill, after any such stall ended.
    t_kill = rig.controller.kill(signal.SIGKILL)
    off = wait_until(lambda: min(rig.drive_events(t_kill, 0) + rig.drive_events(t_kill, 2),
                                 key=lambda e: e['t_mono'], default=None), 2.0,
                     what='drive disabled after the controller died')
    latency = off['t_mono'] - t_kill
    time.sleep(max(0.3, t_kill + 1.3 - time.monotonic()))
    stalls = bridge_stalls(rig, t_kill - 0.1, off['t_mono'])
    print(f'controller SIGKILL -> drive state {off["state"]} after {latency * 1e3:.1f} ms '
          f'({off["since_last_enable_s"] * 1e3:.1f} ms after the last enable frame); bridge TX stalls {stalls}')
    assert_drive_rule(off, 'controller SIGKILL')                                         # (a)
    assert off['state'] == 0 and latency <= BRIDGE_TIMEOUT_S + 2 * COMMAND_PERIOD_S + SLACK_S, \
        f'bridge timeout missed: {off}, {latency * 1e3:.1f} ms; the bridge logged TX stalls {stalls}'   # (b)
    assert not rig.drive_events(off['t_mono'], 1), 'the drive must stay disabled without a controller'
    assert not rig.drive_events(t_kill, 2), 'stale commands disable cleanly (state 0), not by the watchdog'
    assert all(r[3] == 0.0 for r in rig.truth_rows(off['t_mono'] + 0.002))


def own_model_file(path: Path) -> Path:
    """Write the rig's own configuration for the emulator's plant (the nominal seesaw), as identify --out has it."""
    from dsmfnnc_ros.models import make_plant
    from dsmfnnc_ros.params import yaml_value
    values = own_config_values(make_plant('seesaw_lagrange'))
    path.write_text('dsmfnnc_controller:\n  ros__parameters:\n'
                    + ''.join(f'    {k}: {yaml_value(k, v)}\n' for k, v in values.items()))
    return path


@pytest.mark.timeout(240)
def test_closed_loop_over_can_on_the_rig_s_own_model_is_quiet_at_rest(tmp_path):
    """
    The shipped configs plus the rig's own (model = the emulator's plant): settled, then at most 0.5 N, 0.08 N std.

    Issue 19's HIL figures, from 3 s after the release for 10 s (bench/hil_bursts.py --config with the same file:
    0.013-0.014 N std, max 0.05-0.07 N in 10 runs of 30 s).
    """
    rig, t_rel, rows, ts = _settle_run(tmp_path, controller_files=(own_model_file(tmp_path / 'own.yaml'),))
    try:
        assert ts is not None and ts <= SETTLE_BOUND_S, f'settling {ts} s > {SETTLE_BOUND_S} s'
        time.sleep(8.5)
        at_rest = [r[3] for r in rig.truth_rows(t_rel + 3.0, t_rel + 13.0)]
        assert len(at_rest) > 1000, len(at_rest)
        peak, std = max(abs(f) for f in at_rest), float(np.std(at_rest))
        stalls = _stalls(rig, t_rel + 3.0, t_rel + 13.0)
        print(f'own model over CAN: settled {ts} s; at rest max |F| {peak:.3f} N, std {std:.4f} N; emulator starved '
              f'{len(stalls)} times meanwhile')
        if (peak > 0.5 or std > 0.08) and stalls:       # as _settle_run: a starved stand-in says nothing of the loop
            pytest.skip(f'the rig stand-in was starved of the CPU {len(stalls)} times at rest (its own late ticks): '
                        f"max |F| {peak:.2f} N, std {std:.3f} N are not the loop's")
        assert peak <= 0.5 and std <= 0.08, (peak, std)
    finally:
        rig.close()


def test_sigkill_bridge_drive_disables_within_50_ms(rig):
    t_rel = _close_loop(rig)
    time.sleep(1.5)
    assert not rig.drive_events(t_rel, 2)
    t_kill = rig.bridge.kill(signal.SIGKILL)
    trip = rig.wait_drive(2, t_kill, 2.0, 'drive watchdog trip after SIGKILL of the bridge')
    latency = trip['t_mono'] - t_kill
    since = trip['since_last_command_s']
    print(f'bridge SIGKILL -> drive fault {latency * 1e3:.1f} ms later (since last command {since * 1e3:.2f} ms, '
          f'tick late {trip["tick_late_s"] * 1e3:.2f} ms)')
    assert trip['fault_code'] == 1                     # command_timeout
    # the rule on the rig's own clock: 50 ms after the last command frame, at the next 1 ms tick
    assert since <= WATCHDOG_S + TICK_S + trip['tick_late_s'] + 1e-4
    assert all(r[3] == 0.0 for r in rig.truth_rows(trip['t_mono'] + 0.002))
    if trip['tick_late_s'] > TICK_EPS_S:
        # the rig stand-in's own tick ran late (a fresh-clone CI: 73.8 ms): the bound is the rig's, not ours
        pytest.skip(f'the rig stand-in ran the tick that tripped {trip["tick_late_s"] * 1e3:.1f} ms late (starved of '
                    'the CPU): the 50 ms bound cannot be judged on this run; the rule on its own clock held')
    assert since <= WATCHDOG_S + TICK_S + TICK_EPS_S
    assert_drive_rule(trip, 'bridge SIGKILL')
    assert latency <= WATCHDOG_S + SLACK_S             # secondary: wall time from the kill (test's clock)


def test_latched_fault_holds_the_adaptation_until_the_operator_rearms(rig, probe):
    """
    Check the rig setting (auto_rearm false) through a link loss and a re-arm.

    The rig setting (auto_rearm false): a link loss trips the drive, the fault stays latched after
    the link is back, the controller watches the wedge fall onto its stop with fresh states -- and,
    told by the bridge's ~/drive_enabled, learns nothing meanwhile (K_hat, |Theta| unchanged on
    ~/signals).  After ~/rearm the loop settles again within the bound.
    """
    from std_msgs.msg import Float64MultiArray
    from std_srvs.srv import Trigger

    from dsmfnnc_ros.control.base import SIGNAL_NAMES
    sigs = probe.record('/dsmfnnc_controller/signals', Float64MultiArray)
    _close_loop(rig)
    wait_until(lambda: len(sigs) > 0, 30, what="the probe on the controller's signals")
    time.sleep(2.0)
    assert all(r.successful for r in probe.set_params('seesaw_can_bridge', {'auto_rearm': False}))
    rig.link.break_link('bridge', 'vanish')
    t_break = time.monotonic()
    rig.wait_drive(2, t_break, 2.0, 'drive watchdog trip while the link is down')
    time.sleep(0.3)
    rig.link.restore('bridge')
    t_restore = time.monotonic()
    time.sleep(2.5)                                   # link back, states flowing, fault latched
    assert not rig.drive_events(t_restore, 1), 'auto_rearm false: the drive must stay disabled'
    k, th = SIGNAL_NAMES.index('k_hat'), SIGNAL_NAMES.index('theta_norm')
    held = [(m.data[k], m.data[th]) for t, m in sigs.snapshot() if t_restore + 1.0 <= t <= t_restore + 2.5]
    assert len(held) > 50, 'the controller kept stepping on fresh states while the drive was off'
    assert len(set(held)) == 1, f'adaptation moved while the drive was off: {held[0]} .. {held[-1]}'
    tilt = list(rig.truth_rows(t_restore + 2.0, t_restore + 2.5))
    print(f'drive off for {time.monotonic() - t_break:.1f} s: wedge at {math.degrees(tilt[-1][2]):+.1f} deg, '
          f'K_hat {held[0][0]:.3f} N and |Theta| {held[0][1]:.3f} N held over {len(held)} steps')
    t_rearm = time.monotonic()                        # the drive may be enabled before the answer is back
    res = probe.call(Trigger, '/seesaw_can_bridge/rearm')
    assert res.success, res.message
    again = rig.wait_drive(1, t_rearm, 3.0, 'drive enabled after ~/rearm')
    time.sleep(4.5)
    rows = rig.truth_rows(again['t_mono'], again['t_mono'] + 4.5)
    ts = settling_time(rows, again['t_mono'])
    moved = [(m.data[k], m.data[th]) for t, m in sigs.snapshot() if t > again['t_mono'] + 0.2]
    print(f're-armed: drive enabled {again["t_mono"] - t_rearm:.3f} s after ~/rearm, settled {ts} s later')
    assert len(set(moved)) > 1, 'learning resumed once the drive applied the force again'
    if not (ts is not None and ts <= SETTLE_BOUND_S) and _stalls(rig, again['t_mono'], again['t_mono'] + 4.5):
        # (a fresh-clone CI: 3.76 s with the emulator's ticks 19-91 ms late meanwhile)
        pytest.skip(f'settling {ts} s after the re-arm while the rig stand-in was starved of the CPU (its own late '
                    'ticks): this run cannot judge the bound; the latch and the held adaptation were checked')
    assert ts is not None and ts <= SETTLE_BOUND_S


def test_can_controller_one_process_settles_is_observed_and_stops_the_drive_cleanly(tmp_path, probe):
    """
    ``can_controller``: bridge and controller in one process, the loop path without DDS.

    It settles as the two processes do; the topics still carry the run for observers (joint states, commands,
    both nodes' diagnostics); SIGINT disables the drive by its frames (state 0, not the watchdog) and exits 0.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    states = probe.record('/joint_states', JointState)
    commands = probe.record('/effort_controller/commands', Float64MultiArray)
    diags = probe.record('/diagnostics', DiagnosticArray)
    rig, t_rel, rows, ts = _settle_run(tmp_path, one_process=True)
    try:
        assert ts is not None and ts <= SETTLE_BOUND_S, f'settling {ts} s (bound {SETTLE_BOUND_S} s)'
        wait_until(lambda: len(states) > 100 and len(commands) > 100, 10, what='the loop seen on its topics')
        names = wait_until(lambda: (n := {st.name for _t, arr in diags.snapshot() for st in arr.status})
                           >= {'dsmfnnc_controller: control loop', 'seesaw_can_bridge: can link'} and n, 10,
                           what="both nodes' diagnostics")
        print(f'can_controller: settled in {ts:.3f} s; diagnostics {sorted(names)}')
        v = diag_values(latest_diag(diags, 'seesaw_can_bridge: can link'))
        assert v['command_publishers'] == '1' and int(v['commands_accepted']) > 1000, v
        t_int = rig.controller.kill(signal.SIGINT)
        off = rig.wait_drive(0, t_int, 2.0, 'drive disabled by the exit frames')
        assert rig.controller.proc.wait(10) == 0
        log = rig.controller.log_path.read_text()
        assert 'published 0 N before exit' in log and 'sent force 0 / enable 0 and closed the bus' in log, log[-2000:]
        assert not rig.drive_events(t_int, 2), 'the exit disables the drive by its frames, not by the watchdog'
        assert off['t_mono'] - t_int < 1.0
    finally:
        rig.close()


@pytest.mark.offline   # starts no loop (conftest.py)
def test_the_bridges_cpu_affinity_pins_every_thread_of_its_process(tmp_path):
    """``cpu_affinity`` on can_bridge (shipped ''): its receive and command threads, the middleware's too."""
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip('needs two CPUs to pin to one of them')
    cpu = max(os.sched_getaffinity(0))
    p = Proc('can_bridge', [sys.executable, '-m', 'dsmfnnc_ros.can.bridge_node', '--ros-args',
                            '--params-file', str(CONFIG / 'can_bridge.yaml'), '-p', 'interface:=virtual',
                            '-p', 'channel:=affinity', '-p', f'cpu_affinity:={cpu}'], tmp_path)
    try:
        wait_until(lambda: 'CAN bus up' in p.output() or not p.alive(), 30, what='the bus up')
        assert f'pinned to CPU {cpu}' in p.output(), p.output()
        cpus = thread_affinities(p.proc.pid)
        names = {open(f'/proc/{p.proc.pid}/task/{t}/comm').read().strip() for t in cpus}
        assert {'can-command'} <= names, names
        assert all(c == {cpu} for c in cpus.values()), cpus
    finally:
        p.stop()


@pytest.mark.offline   # starts no loop (conftest.py)
def test_can_controller_with_the_isolated_file_stays_on_cpu_1_once_the_bridge_started(tmp_path):
    """config/can_controller_isolated.yaml sets the controller's list only: the bridge's '' must leave the pin alone."""
    if not {0, 1} <= os.sched_getaffinity(0):
        pytest.skip('needs CPUs 0 and 1')
    p = Proc('can_controller', [sys.executable, '-m', 'dsmfnnc_ros.can.can_controller', '--ros-args',
                                '--params-file', str(CONFIG / 'can_bridge.yaml'),
                                '--params-file', str(CONFIG / 'controller.yaml'),
                                '--params-file', str(CONFIG / 'can_controller.yaml'),
                                '--params-file', str(CONFIG / 'can_controller_isolated.yaml'),
                                '-p', 'seesaw_can_bridge:interface:=virtual',
                                '-p', 'seesaw_can_bridge:channel:=isolated'], tmp_path)
    try:
        wait_until(lambda: 'CAN bus up' in p.output() or not p.alive(), 30, what='the bus up (the bridge started)')
        time.sleep(0.5)
        out = p.output()
        assert 'pinned to CPU 1' in out and 'back on CPU' not in out, out
        cpus = thread_affinities(p.proc.pid)
        assert cpus and all(c == {1} for c in cpus.values()), cpus
    finally:
        p.stop()


@pytest.mark.offline   # starts no loop (conftest.py)
def test_can_controller_refuses_two_different_cpu_lists_for_its_one_process(tmp_path):
    """``cpu_affinity`` pins the whole process: the two nodes of can_controller may give one list, not two."""
    if os.cpu_count() < 2:
        pytest.skip('needs two CPUs for two different lists')
    p = Proc('can_controller', [sys.executable, '-m', 'dsmfnnc_ros.can.can_controller', '--ros-args',
                                '--params-file', str(CONFIG / 'can_bridge.yaml'),
                                '--params-file', str(CONFIG / 'controller.yaml'),
                                '-p', 'seesaw_can_bridge:interface:=virtual',
                                '-p', 'seesaw_can_bridge:channel:=affinity',
                                '-p', 'seesaw_can_bridge:cpu_affinity:=0',
                                '-p', f'dsmfnnc_controller:cpu_affinity:={os.cpu_count() - 1}'], tmp_path)
    try:
        rc = p.proc.wait(30)
        out = p.output()
        assert rc == 2, out
        assert ('cpu_affinity pins the one process of both nodes, and they differ: dsmfnnc_controller:cpu_affinity '
                f"'{os.cpu_count() - 1}', seesaw_can_bridge:cpu_affinity '0' (set one)") in out, out
    finally:
        p.stop()


def test_can_controller_refuses_sim_time(tmp_path):
    """The in-process loop runs on the steady clock: ``use_sim_time`` fails the configure with the reason."""
    p = Proc('can_controller', [sys.executable, '-m', 'dsmfnnc_ros.can.can_controller', '--ros-args',
                                '--params-file', str(CONFIG / 'can_bridge.yaml'),
                                '--params-file', str(CONFIG / 'controller.yaml'),
                                '-p', 'seesaw_can_bridge:interface:=virtual',
                                '-p', 'seesaw_can_bridge:channel:=simtime',
                                '-p', 'dsmfnnc_controller:use_sim_time:=true'], tmp_path)
    try:
        wait_until(lambda: 'configure failed' in p.output(), 20, what='the refusal')
        assert 'steady clock only' in p.output() and p.alive(), p.output()
    finally:
        p.stop()
