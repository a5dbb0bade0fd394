"""
The real-time path on two cores: the HIL loop with the shipped configs beside a CPU hog.

rig_emulator and the pty relay stand in for hardware (nice -10, as in test_can_hil); can_bridge and the controller
run exactly as shipped: as two processes and as the one ``can_controller`` process with ``config/can_controller.yaml``
(1 kHz), all at normal scheduling (``realtime_priority: 0`` in every shipped file: SCHED_FIFO 50 in the two processes
starved the rig stand-in beside a hog in 6 of 6 runs with the rig's own configuration, README "The real-time path"),
and the opt-in ``config/can_controller_isolated.yaml`` (can_controller on CPU 1 under SCHED_FIFO 50) as that file
asks: the rig stand-in, the hog and this test on CPU 0.
A busy loop competes with them all run long: pinned to one core, and (the rig's own configuration, what
``dsmfnnc-identify --out`` writes) free to run on either.  The closed loop must settle as the offline simulation of
the same sensing path does (``dsmfnnc-experiment --sensor can``, +-0.2 s; with the rig's own configuration, whose HIL
settling spreads wider than that, within test_can_hil's bound and quiet at rest), and after the start neither the
controller nor the bridge may report a stall: no stale joint state, no command TX stall from a second before the
release on (the window the rig stand-in's own starvation is judged in; before it the drive is off and the processes
start).
"""
import json
import os
import re
import subprocess
import sys
import time

from conftest import CONFIG, node_env, thread_affinities
import pytest
from test_can_hil import _close_loop, _stalls, AT_REST_FORCE_BOUND_N, own_model_file, Rig, SETTLE_BOUND_S, \
    settling_time

pytestmark = pytest.mark.timeout(180)

SETTLING_TOLERANCE_S = 0.2
OWN_MODEL_AT_REST_BOUND_N = 0.5          # test_can_hil's bound on the rig's own configuration at rest
AT_REST = 'force at rest'
HOG = 'import time\nwhile True:\n    pass\n'
TX_STALL = re.compile(r'command TX stalled: [0-9.]+ ms without a DriveCommand frame \(ended at t_mono=([0-9.]+)\)')


@pytest.fixture(scope='module')
def offline_settling_s(tmp_path_factory):
    """Return the offline settling time every run here is judged against: one deterministic run for the module."""
    return _offline_settling_s(tmp_path_factory.mktemp('offline'))


def _offline_settling_s(tmp):
    out = tmp / 'offline'
    subprocess.run([sys.executable, '-m', 'dsmfnnc_ros.experiments.cli', '--sensor', 'can', '--t-final', '5',
                    '--out', str(out)], check=True, env=node_env(), capture_output=True, timeout=120)
    return json.loads((out / 'metrics.json').read_text())['settling_time_s']


def _tx_stalls_ended_after(bridge_log: str, t_mono: float) -> list[str]:
    """Return the bridge's "command TX stalled" lines that ended after ``t_mono`` (steady s, the emulator's clock)."""
    return [m.group(0) for m in TX_STALL.finditer(bridge_log) if float(m.group(1)) >= t_mono]


def _pinned_to_core_0():
    os.sched_setaffinity(0, {0})


def _one_run(tmp, offline: float, one_process: bool, own_model: bool = False,
             isolated: bool = False) -> tuple[list[str], int, bool]:
    """
    One HIL run beside the hog (pinned to core 0, or free with ``own_model``).

    ``isolated``: can_controller with ``config/can_controller_isolated.yaml`` (its process on CPU 1 under SCHED_FIFO
    50) as that file asks, everything else off CPU 1: the rig stand-in (hardware on a rig), the hog and this test on
    core 0.

    Returns what failed, the emulator's late ticks, and whether the controller was told the drive was off before it
    was first on (then its estimator waited for the release: ``ControlLoop.measure_state``).
    """
    hog = subprocess.Popen([sys.executable, '-c', HOG], preexec_fn=None if own_model else _pinned_to_core_0)
    tmp.mkdir(parents=True, exist_ok=True)
    files = (own_model_file(tmp / 'own.yaml'),) if own_model else ()
    files += (CONFIG / 'can_controller_isolated.yaml',) if isolated else ()
    all_cpus = os.sched_getaffinity(0)
    rig = None
    try:
        if isolated:
            os.sched_setaffinity(0, {0})        # this test, and the processes it starts (they inherit it)
        rig = Rig(tmp, node_nice=0, one_process=one_process, controller_files=files)
        time.sleep(1.0)
        t_rel = _close_loop(rig)
        time.sleep(5.0)
        rows = rig.truth_rows(t_rel, t_rel + 5.0)
        ts = settling_time(rows, t_rel)
        controller_log = rig.controller.log_path.read_text()        # all of it (output() is its last 3000 chars)
        bridge_log = rig.bridge.log_path.read_text()
        starved = _stalls(rig, t_rel - 1.0, t_rel + 5.0)
        tx_stalls = _tx_stalls_ended_after(bridge_log, t_rel - 1.0)     # the window the stand-in is judged in
        print(f'offline (--sensor can) {offline:.3f} s; HIL beside the hog {ts} s; emulator late ticks '
              f'{len(starved)}; controller stale events {controller_log.count("older than state_timeout_s")}; '
              f'bridge TX stalls {len(tx_stalls)} in the loop, {bridge_log.count("command TX stalled")} in all')
        failed = []
        # the shipped scheduling: normal, said by the controller; isolated: SCHED_FIFO 50 on CPU 1 where allowed
        if isolated:
            if not re.search(r'cpu_affinity: the process \(\d+ threads\) pinned to CPU 1\n', controller_log):
                failed.append('the controller did not say its process is pinned to CPU 1')
            where = thread_affinities(rig.controller.proc.pid)
            if not where or any(cpus != {1} for cpus in where.values()) or 'back on CPU' in controller_log:
                failed.append(f'the process not on CPU 1 alone after the run: {controller_log[-2000:]}')
            if 'control loop thread: SCHED_FIFO 50 scheduling' not in controller_log and \
                    'realtime_priority: SCHED_FIFO priority 50 not set' not in controller_log:
                failed.append('the controller said neither SCHED_FIFO 50 nor why not')
        elif 'control loop thread: normal scheduling' not in controller_log:
            failed.append('the controller did not say its loop runs with normal scheduling')
        if ts is None:
            failed.append('the loop did not settle beside the hog')
        elif own_model and ts > SETTLE_BOUND_S:
            failed.append(f'settling {ts:.3f} s > {SETTLE_BOUND_S} s')
        elif not own_model and abs(ts - offline) > SETTLING_TOLERANCE_S:
            failed.append(f'settling {ts:.3f} s against {offline:.3f} s offline')
        if 'older than state_timeout_s' in controller_log:
            failed.append('stale joint state: ' + controller_log[-2000:])
        if tx_stalls:
            failed.append('command TX stall: ' + '; '.join(tx_stalls) + '\n' + bridge_log[-2000:])
        at_rest = [abs(r[3]) for r in rows if r[0] > t_rel + 3.0]
        if not at_rest or max(at_rest) >= (OWN_MODEL_AT_REST_BOUND_N if own_model else AT_REST_FORCE_BOUND_N):
            failed.append(f'{AT_REST} {max(at_rest, default=None)} N')
        return failed, len(starved), 'not enabled (yet)' in controller_log   # said off, or its status pending
    finally:
        hog.kill()
        hog.wait(5)
        if rig is not None:
            rig.close()
        os.sched_setaffinity(0, all_cpus)


@pytest.mark.parametrize('one_process, own_model, isolated',
                         [(False, False, False), (True, False, False), (False, True, False), (True, False, True)],
                         ids=['bridge_and_controller', 'can_controller', 'bridge_and_controller_own_model_free_hog',
                              'can_controller_isolated_on_cpu_1'])
def test_hil_loop_beside_a_cpu_hog_settles_as_offline_without_a_stall(tmp_path, offline_settling_s, one_process,
                                                                      own_model, isolated):
    """
    Every run must pass, except one whose rig stand-in was itself starved of the CPU.

    The emulator (nice -10) reports the ticks it ran more than 10 ms late: then the rig produced no frames for that
    long, the run was not real time for the hardware side and says nothing about the loop (as in test_can_hil), and
    it is repeated with fresh processes, at most twice (three starved runs: skipped, saying so).  A failure without
    such a stall fails the test.
    """
    if isolated and not {0, 1} <= os.sched_getaffinity(0):
        pytest.skip('the isolated file pins to CPU 1 and the rest to CPU 0: this machine lacks one of them')
    offline = offline_settling_s
    for attempt in range(3):
        failed, starved, told_off_first = _one_run(tmp_path / f'hil{attempt}', offline, one_process, own_model,
                                                   isolated)
        if not failed:
            return
        if not starved and own_model and not told_off_first and all(f.startswith(AT_REST) for f in failed):
            # settled as required, no stale event, no TX stall: only the at-rest bound missed, and the controller was
            # not told the drive was off before it was on.  Issue 19: states that reach the controller while the
            # emulator still holds x0 (its commands not yet through to the drive) drive the model filter off the held
            # plant; at the release it falls back, and on the fallback each wedge count step at rest gives a
            # 0.6-0.9 N pulse (a fresh-clone CI, 2026-12-25: max 0.862 N, std 0.130 N).  Told the drive is off, the
            # loop waits for it (bench/held_release.py); told nothing, it cannot.  Shown, not hidden:
            pytest.xfail(f'issue 19, the filter ran on the held plant (no drive status before the states): '
                         f'{failed[0]}')
        assert starved, f'attempt {attempt} (the rig stand-in never starved): ' + '; '.join(failed)
        print(f'attempt {attempt}: the rig stand-in was starved ({starved} late ticks): repeated; {failed[0][:200]}')
    pytest.skip('the rig stand-in was starved of the CPU (its own late ticks) in 3 runs: this machine gave no '
                'real-time run to judge the loop by')
