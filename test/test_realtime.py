"""
The real-time path on two cores: the HIL loop with the shipped configs beside a CPU hog.

rig_emulator and the pty relay stand in for hardware (nice -10, as in test_can_hil); can_bridge and the controller
run exactly as shipped: as two processes (nice 0, ``realtime_priority: 50`` in both files: their loop threads under
SCHED_FIFO where the process may take it), and as the one ``can_controller`` process with
``config/can_controller.yaml`` (1 kHz, normal scheduling: SCHED_FIFO threads in that one process starved the rig
stand-in beside the hog, docs/can.md). A busy loop pinned to one core competes with them all run long. The closed
loop must settle as the offline simulation of the same sensing path does (``dsmfnnc-experiment --sensor can``, +-0.2
s), and after the start neither the controller nor the bridge may report a stall: no stale joint state, no command
TX stall.
"""
import json
import os
import subprocess
import sys
import time

from conftest import node_env
import pytest
from test_can_hil import _close_loop, _stalls, AT_REST_FORCE_BOUND_N, Rig, settling_time

pytestmark = pytest.mark.timeout(180)

SETTLING_TOLERANCE_S = 0.2
HOG = 'import time\nwhile True:\n    pass\n'


def _offline_settling_s(tmp):
    out = tmp / 'offline'
    subprocess.run([sys.executable, '-m', 'dsmfnnc_ros.experiments.cli', '--sensor', 'can', '--t-final', '5',
                    '--out', str(out)], check=True, env=node_env(), capture_output=True, timeout=120)
    return json.loads((out / 'metrics.json').read_text())['settling_time_s']


def _pinned_to_core_0():
    os.sched_setaffinity(0, {0})


def _one_run(tmp, offline: float, one_process: bool) -> tuple[list[str], int]:
    """One HIL run beside the hog: (what failed, the emulator's late ticks meanwhile)."""
    hog = subprocess.Popen([sys.executable, '-c', HOG], preexec_fn=_pinned_to_core_0)
    rig = Rig(tmp, node_nice=0, one_process=one_process)
    try:
        time.sleep(1.0)
        t_rel = _close_loop(rig)
        time.sleep(5.0)
        rows = rig.truth_rows(t_rel, t_rel + 5.0)
        ts = settling_time(rows, t_rel)
        controller_log = rig.controller.log_path.read_text()        # all of it (output() is its last 3000 chars)
        bridge_log = rig.bridge.log_path.read_text()
        starved = _stalls(rig, t_rel - 1.0, t_rel + 5.0)
        print(f'offline (--sensor can) {offline:.3f} s; HIL beside the hog {ts} s; emulator late ticks '
              f'{len(starved)}; controller stale events {controller_log.count("older than state_timeout_s")}; '
              f'bridge TX stalls {bridge_log.count("command TX stalled")}')
        failed = []
        # the shipped scheduling: SCHED_FIFO 50 (or a refusal) for two processes, normal for can_controller
        said = ('control loop thread: normal scheduling' in controller_log if one_process else
                'SCHED_FIFO 50' in controller_log or 'not set' in controller_log)
        if not said:
            failed.append('the controller did not say its loop scheduling')
        if ts is None:
            failed.append('the loop did not settle beside the hog')
        elif abs(ts - offline) > SETTLING_TOLERANCE_S:
            failed.append(f'settling {ts:.3f} s against {offline:.3f} s offline')
        if 'older than state_timeout_s' in controller_log:
            failed.append('stale joint state: ' + controller_log[-2000:])
        if 'command TX stalled' in bridge_log:
            failed.append('command TX stall: ' + bridge_log[-2000:])
        at_rest = [abs(r[3]) for r in rows if r[0] > t_rel + 3.0]
        if not at_rest or max(at_rest) >= AT_REST_FORCE_BOUND_N:
            failed.append(f'force at rest {max(at_rest, default=None)} N')
        return failed, len(starved)
    finally:
        hog.kill()
        hog.wait(5)
        rig.close()


@pytest.mark.parametrize('one_process', [False, True], ids=['bridge_and_controller', 'can_controller'])
def test_hil_loop_beside_a_cpu_hog_settles_as_offline_without_a_stall(tmp_path, one_process):
    """
    Every run must pass, except one whose rig stand-in was itself starved of the CPU.

    The emulator (nice -10) reports the ticks it ran more than 10 ms late: then the rig produced no frames for that
    long, the run was not real time for the hardware side and says nothing about the loop (as in test_can_hil), and
    it is repeated with fresh processes, at most twice (three starved runs: skipped, saying so).  A failure without
    such a stall fails the test.
    """
    offline = _offline_settling_s(tmp_path)
    for attempt in range(3):
        failed, starved = _one_run(tmp_path / f'hil{attempt}', offline, one_process)
        if not failed:
            return
        assert starved, f'attempt {attempt} (the rig stand-in never starved): ' + '; '.join(failed)
        print(f'attempt {attempt}: the rig stand-in was starved ({starved} late ticks): repeated; {failed[0][:200]}')
    pytest.skip('the rig stand-in was starved of the CPU (its own late ticks) in 3 runs: this machine gave no '
                'real-time run to judge the loop by')
