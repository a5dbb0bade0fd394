"""
dsmfnnc-commission (issue 20) against the lockstep simulator: a rig whose plant the command is never told.

sim_plant in lockstep with the rig's sensors (integer counts) and a hidden plant (I 0.12, B 6.5: plant_params only
on the sim's command line), the controller on its shipped configuration; the command as a user runs it, a process of
its own.  It is interrupted once during its excitation (SIGINT: exit 130, the excitation stopped, the controller's
parameters untouched), then the same command with ``--apply`` resumes and finishes: the identified I and B, a
complete controller.yaml that a controller starts on, the report, and the running controller switched to it and
verified.  The refusals run without a rig.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
import re
import shutil
import signal
import time

from conftest import CONFIG, diag_values, latest_diag, LOCKSTEP_SIM, SIM_TIME_CONTROLLER, wait_until
from dsmfnnc_ros.params import ALL_SPECS, CONTROLLER_SPECS
from dsmfnnc_ros.params.files import read_params_file
import pytest

HIDDEN = {'plant_params.I': 0.12, 'plant_params.B': 6.5}
EXCITATION_S = 12.0


@pytest.mark.offline
@pytest.mark.timeout(300)
def test_commission_identifies_a_hidden_lockstep_rig_resumes_after_ctrl_c_and_writes_its_config(
        launch, probe, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    diags = probe.record('/diagnostics', DiagnosticArray)
    sim = launch('sim_plant', params_file=CONFIG / 'sim_plant.yaml',
                 params={**LOCKSTEP_SIM, 'sensor_model': 'rig', **HIDDEN})
    ctl = launch('controller', params_file=CONFIG / 'controller.yaml', params=SIM_TIME_CONTROLLER)
    wait_until(lambda: 'starting at sim time' in sim.output(), 30, what='the lockstep start')
    out = tmp_path / 'study'
    args = ['--out', str(out), '--excitation-s', str(EXCITATION_S), '--tune-budget-s', '8', '--workers', '1',
            '--tune-verify-draws', '20']
    first = launch('dsmfnnc-commission', cli_args=args)
    wait_until(lambda: 'excitation:   ' in first.output() or first.proc.poll() is not None, 90,
               what='the excitation under way')
    assert first.proc.poll() is None, first.output()
    first.proc.send_signal(signal.SIGINT)
    assert first.wait(30) == 130, first.output()
    assert 'the same command resumes' in first.output()

    def excitation_state():
        st = latest_diag(diags, 'dsmfnnc_controller')
        return st is not None and diag_values(st).get('excitation', '')
    wait_until(lambda: str(excitation_state()).startswith('stopped: stopped by ~/stop_excitation'), 10,
               what='the excitation stopped by the interrupted command')
    state = json.loads((out / 'commission.json').read_text())
    assert 'preflight' in state['done'] and 'excitation' not in state['done'], state['done'].keys()

    t0 = time.monotonic()
    second = launch('dsmfnnc-commission', cli_args=[*args, '--apply', '--verify-s', '3'])
    assert second.wait(240) == 0, second.output()
    wall = time.monotonic() - t0
    text = second.output()
    assert 'resuming the study' in text, text
    print(text[-2500:])
    print(f'the resumed command took {wall:.1f} s')
    state = json.loads((out / 'commission.json').read_text())
    assert set(state['done']) == {'preflight', 'excitation', 'identify', 'design', 'tune', 'write', 'apply'}
    # the states of the whole excitation in the bag: lockstep publishes one per command.  Before the command waited
    # for the recorder's first messages (its discovery took ~2 s of a lockstep run at twice real time) the bag
    # missed about half of them; the joint states are best effort, and under the load of this test a few are lost
    # (0.80-1.03 of the commands in 5 runs): identification takes the gaps
    closed = next(ln for ln in (out / 'excitation.log').read_text().splitlines() if ' closed: ' in ln)
    counts = {t: int(n) for t, n in re.findall(r'(/[\w/]+) (\d+)', closed.split(' closed: ')[1])}
    print(f'recorded: {counts}')
    assert counts['/joint_states'] >= 0.7 * counts['/effort_controller/commands'], counts
    ident = state['done']['identify']['identified']
    assert ident['I'] == pytest.approx(0.12, rel=0.05) and ident['B'] == pytest.approx(6.5, rel=0.05), ident
    assert state['done']['preflight']['sensor'] == 'rig'      # read from sim_plant's sensor_model

    # controller.yaml is complete and loads as it is: every controller parameter, the identified model in it
    values = read_params_file(str(out / 'controller.yaml'), 'dsmfnnc_controller')
    assert set(ALL_SPECS) <= set(values), sorted(set(ALL_SPECS) - set(values))
    assert values['model_params.I'] == pytest.approx(ident['I']) and values['state_estimator'] == 'model'
    chosen_file = {'designed': 'designed.yaml', 'tuned': 'tuned.yaml'}[state['done']['write']['chosen']]
    chosen_values = read_params_file(str(out / chosen_file), 'dsmfnnc_controller')
    assert {k: v for k, v in values.items() if k in CONTROLLER_SPECS} == \
        {k: v for k, v in chosen_values.items() if k in CONTROLLER_SPECS}
    assert values['lockstep_state_wait_s'] == SIM_TIME_CONTROLLER['lockstep_state_wait_s']    # the node's own as it ran
    report = (out / 'report.md').read_text()
    png = (out / 'report.png').read_bytes()
    assert png[:8] == b'\x89PNG\r\n\x1a\n' and len(png) > 20000 and '](report.png)' in report
    for row in ('running (rig)', 'designed (rig)', 'tuned (rig)', 'LQR on the identified model'):
        assert row in report, report
    predicted = state['done']['write']['predicted']
    chosen = predicted[f"{state['done']['write']['chosen']} (rig)"]
    print(f"commissioned: {state['done']['write']['chosen']}; predicted {predicted}")
    assert chosen['settling_time_s'] is not None and chosen['force_std_at_rest_n'] <= 0.05, predicted
    # --apply: the running controller switched to it, verified before and after (or restored, and said so)
    applied = state['done']['apply']
    print(f"applied: kept {applied['kept']} ({applied['why'] or 'not worse'}), law off "
          f"{applied['without_law_s'] * 1e3:.0f} ms; before {applied['before']}; after {applied['after']}")
    assert '## Applied to the running controller' in report
    assert applied['kept'] and not applied['after']['lost'], applied
    assert applied['without_law_s'] == 0.0 and 'switched live between two steps' in report, applied
    assert applied['after']['force_std_at_rest_n'] < applied['before']['force_std_at_rest_n'], applied
    assert sorted(applied['changed']) and applied['not_changed_restart'] == []
    assert (out / 'previous.yaml').exists()

    def on_the_model_filter():
        st = latest_diag(diags, 'dsmfnnc_controller')
        return st if st is not None and diag_values(st).get('state_estimator') == 'model' else None
    st = wait_until(on_the_model_filter, 10, what='the running controller on the model filter')
    assert st.message == 'controlling' and ctl.proc.poll() is None
    # lockstep went on through the switch: the loop ticked on (a lifecycle re-activation once waited for ever)
    assert 'holding' not in sim.output(), sim.output()[-2000:]
    # the file alone starts a controller on the identified model (the lockstep sim holds while none is there)
    assert ctl.stop(signal.SIGINT) == 0, ctl.output()
    t_new = time.monotonic()
    launch('controller', params_file=out / 'controller.yaml', params=SIM_TIME_CONTROLLER)

    def on_the_file():
        st = latest_diag(diags, 'dsmfnnc_controller')
        v = diag_values(st) if st is not None else {}
        return st is not None and diags.snapshot()[-1][0] > t_new and v.get('state_estimator') == 'model' and \
            st.message == 'controlling' and v
    v = wait_until(on_the_file, 30, what='the controller on the commissioned file, controlling')
    print(f"commissioned controller: surface {v.get('surface_designed', 'manual')}; model fallback "
          f"{v.get('estimator_model_fallback')}")
    assert v.get('estimator_model_fallback') in ('0', '0.0', None), v

    # the finished study taken up again on the same rig: every stage kept.  The same study with another rig's
    # wiring recorded (its simulator at 500 Hz): refused in one line before any stage
    again = launch('dsmfnnc-commission', cli_args=[*args, '--apply'])
    assert again.wait(60) == 0, again.output()
    assert again.output().count('done before, kept') == 7, again.output()
    other = tmp_path / 'other_rig'
    shutil.copytree(out, other)
    state = json.loads((other / 'commission.json').read_text())
    wiring = state['done']['preflight']['rig']['nodes']
    assert list(wiring) == ['/seesaw_sim'] and wiring['/seesaw_sim']['sensor_model'] == 'rig', wiring
    wiring['/seesaw_sim']['publish_rate_hz'] = 500.0
    (other / 'commission.json').write_text(json.dumps(state))
    refused = launch('dsmfnnc-commission', cli_args=['--out', str(other), '--apply'])
    assert refused.wait(60) == 1, refused.output()
    line = [ln for ln in refused.output().splitlines() if ln.startswith('dsmfnnc-commission:')][-1]
    assert 'holds the study of another rig (/seesaw_sim publish_rate_hz was 500.0, is 1000.0 now)' in line, line
    assert 'done before, kept' not in refused.output(), refused.output()


@pytest.mark.offline
def test_commission_refuses_bad_input_in_one_line_without_touching_anything(launch, tmp_path):
    """No controller in the domain, an --out holding something else, an unwritable --out, a zero excitation."""
    other = tmp_path / 'other'
    other.mkdir()
    (other / 'notes.txt').write_text('not a study')
    no_controller = 'gave up after 1.5 s waiting for diagnostics of /dsmfnnc_controller'
    cases = [
        (['--out', str(tmp_path / 'a'), '--preflight-timeout-s', '1.5'], 2, no_controller),
        (['--out', str(other)], 1, 'is not a dsmfnnc-commission study'),
        (['--out', '/proc/no_such_dir/study'], 1, '--out /proc/no_such_dir/study:'),
        (['--out', str(tmp_path / 'b'), '--excitation-s', '0'], 1, '--excitation-s must be > 0'),
    ]
    for cli, code, words in cases:
        p = launch('dsmfnnc-commission', cli_args=cli)
        assert p.wait(30) == code, (cli, p.output())
        lines = [ln for ln in p.output().splitlines() if ln.startswith('dsmfnnc-commission:')]
        assert words in lines[-1], (cli, p.output())
    assert (other / 'notes.txt').read_text() == 'not a study' and sorted(p.name for p in other.iterdir()) == [
        'notes.txt']


#: (exit code, what the command says) of a commissioning that a starved rig stand-in (its own late ticks while the
#: command ran) made fail: each is repeated, never judged (fresh-clone CIs, 2026-12-25 and before)
STARVED_OUTCOMES = (
    # the stand-in stopped sending while starved: the controller's states went stale, which stops the excitation
    # (82 ms late at 18.9 s of 20), more often than the command restarts it or for longer than it waits
    (4, 'joint state stale'),
    # the excitation went on after stale states, but the stand-in's catch-ups (the latest command's force over its
    # late ticks, which a real plant never does) left a record the identification refused (8 stalls of 10-99 ms in
    # 20 s, I and m "not identified")
    (3, 'restarts after stale states'),
    # a stall as the apply stage kicked the running configuration: no fresh state, the kick refused, nothing
    # applied (a 95 ms stall at that moment; the identification itself within 0.3 %)
    (2, 'the kick was refused: excitation refused: no fresh joint state'),
    # the same during the verification: the stale states read as a lost wedge, the command restored the previous
    # parameters from a disturbed rig (the restore's switch then began 16 mm and 1.5 deg out, beyond the bands)
    (5, 'joint state went stale'),
)


@pytest.mark.timeout(560)
def test_commission_over_the_can_hil_identifies_the_emulator_and_switches_within_the_drive_rule(tmp_path):
    """
    The HIL path: rig_emulator (a hidden plant: I 0.13, B 6.0) + can_bridge over a pty link + the controller.

    ``--apply`` switches the controller live under a running drive (``~/switch_parameters``, between two steps: the
    law never off, so the drive's 50 ms command timeout never disables it for the switch); a disable (a starved
    process) keeps the drive rule (within the watchdog of the last enable frame) and is followed by an enable; no
    force while the drive is disabled; the wedge and the cart stay inside their settling bands from 0.1 s before the
    switch to 1 s after; the outcome is kept, or restored and said so (exit 5).

    The identification is judged on a real-time run only: a rig stand-in starved of the CPU (its own late ticks)
    catches up afterwards with the force of the latest command, which a real plant never does, so the recorded
    force no longer matches the motion (a fresh-clone CI: one 94 ms stall in the excitation, I off by 5.5 %).
    So is the excitation: the stand-in's states stop while it is starved, the controller's go stale, and that stops
    the excitation; the command restarts it, but a stand-in starved again and again ends it (exit 4, as on a rig),
    or leaves a record the identification refuses (exit 3); a stall as the apply stage kicks the running
    configuration refuses the kick (exit 2, nothing applied); in the verification a stale state reads as a lost
    wedge and the command restores (exit 5) from a disturbed rig (``STARVED_OUTCOMES``).
    Such a run is repeated once with fresh processes, then skipped, saying so (as test_can_hil's settling runs).
    """
    starved = []
    for attempt in range(2):
        ident, stalls = _commission_over_the_can_hil(tmp_path / f'attempt{attempt}')
        if ident is not None and ident['I'] == pytest.approx(0.13, rel=0.05) \
                and ident['B'] == pytest.approx(6.0, rel=0.05):
            return
        assert stalls, f'identified {ident} in a run whose rig stand-in was never starved'
        outcome = 'the excitation or the verification stopped by a stale state' if ident is None else \
            f'I {ident["I"]:.4f}, B {ident["B"]:.3f}'
        starved.append(f'{outcome} with {len(stalls)} stalls (worst {max(e["by_s"] for e in stalls) * 1e3:.0f} ms)')
    pytest.skip(f'the rig stand-in was starved of the CPU in both runs ({"; ".join(starved)}): this machine gave '
                'no real-time excitation to identify from')


def _commission_over_the_can_hil(tmp: Path) -> tuple[dict | None, list]:
    """
    One commissioning over the HIL path; asserts the switch; returns the identified values and the rig's stalls.

    The identified values are None when the excitation was stopped, or the verification judged the wedge lost, by a
    stale state while the rig stand-in starved.
    """
    from conftest import NodeProcess
    from test_can_hil import _close_loop, _stalls, assert_drive_rule, Rig, TH_BAND, X_BAND
    rig = Rig(tmp / 'rig', emu_params={'plant_params.I': 0.13, 'plant_params.B': 6.0})
    cmd = None
    try:
        t_rel = _close_loop(rig)
        time.sleep(4.0)
        out = tmp / 'study'
        t_start = time.monotonic()
        cmd = NodeProcess('dsmfnnc-commission', cli_args=['--out', str(out), '--excitation-s', '20', '--no-tune',
                                                          '--apply', '--verify-s', '3'])
        code = cmd.wait(240)
        print(cmd.output()[-3000:])
        stalls = _stalls(rig, t_start, time.monotonic())
        if stalls and any(c == code and said in cmd.output() for c, said in STARVED_OUTCOMES):
            return None, stalls                 # the stand-in starved, the command said so: not a real-time run
        assert code in (0, 5), cmd.output()
        state = json.loads((out / 'commission.json').read_text())
        ident = state['done']['identify']['identified']
        print(f'identified {ident}; sensing {state["done"]["preflight"]["sensor"]}; apply {state["done"]["apply"]}; '
              f'rig stand-in starved {len(stalls)} times')
        assert state['done']['preflight']['sensor'] == 'can'
        if code == 0:                # kept: the rig's own configuration at rest over the HIL (issue 20: <= 0.08 N)
            after = state['done']['apply']['after']
            assert state['done']['apply']['kept'] and after['force_std_at_rest_n'] <= 0.08, state['done']['apply']
        rows = rig.truth_rows(t_rel)
        # the switch: live, between two steps of the loop (the controller's log, on the system clock); before
        # 2026-12-25 the lifecycle way, with the law off 30-120 ms and the drive disabled meanwhile (its 50 ms
        # command timeout), and a 90 ms one once let the wedge out of its band (0.53 deg)
        assert state['done']['apply']['without_law_s'] == 0.0, state['done']['apply']
        switches = _live_switches(rig.controller.output(), t_start)
        assert switches, f'no live switch in the controller log: {rig.controller.output()[-2000:]}'
        for off in [e for e in rig.drive_events(t_start) if e['state'] != 1]:
            assert_drive_rule(off, 'a stall')           # only a starved process disables it now
            on = next((e for e in rig.drive_events(off['t_mono'], 1)), None)
            assert on is not None, f'the drive never re-enabled after {off}'
            print(f'drive off {off["t_mono"] - t_start:.2f} s, on again {on["t_mono"] - off["t_mono"]:.3f} s later')
        for t_switch in switches:
            window = [r for r in rows if t_switch - 0.1 <= r[0] <= t_switch + 1.0]
            worst_x, worst_th = max(abs(r[1]) for r in window), max(abs(r[2]) for r in window)
            drive = 'disabled meanwhile' if any(r[4] != 1 for r in window) else 'enabled throughout'
            print(f'switch: live at {t_switch - t_start:.2f} s; the drive {drive}; worst |x| {worst_x * 1e3:.1f} '
                  f'mm, |theta| {math.degrees(worst_th):.3f} deg')
            assert worst_x <= X_BAND and worst_th <= TH_BAND, (worst_x, worst_th)
            assert drive == 'enabled throughout' or _stalls(rig, t_switch - 0.2, t_switch + 1.0), \
                'the drive was disabled at a live switch, and the rig stand-in was not starved meanwhile'
        assert all(r[3] == 0.0 for r in rows if r[4] != 1 and r[0] >= t_start), 'a force while the drive was off'
        return ident, stalls
    finally:
        if cmd is not None and cmd.proc.poll() is None:
            cmd.proc.kill()
        rig.close()


def _live_switches(controller_log: str, since_monotonic: float) -> list[float]:
    """Return the time.monotonic() of each live switch (``~/switch_parameters``) in a controller's log after since."""
    to_monotonic = time.monotonic() - time.time()
    return [t for m in re.finditer(r'\[(\d+\.\d+)\] \[dsmfnnc_controller\]: switched between two steps',
                                   controller_log)
            if (t := float(m.group(1)) + to_monotonic) >= since_monotonic]


@pytest.mark.timeout(240)
def test_commission_on_the_real_time_sim_plant_identifies_it_and_applies(launch, probe, tmp_path):
    """
    Real-time sim_plant (rig sensing, a hidden plant: I 0.18, B 4.0) and the controller on the wall clock.

    The command runs as on a rig: wall-clock excitation, identification, the designed configuration (no tuning
    here: the lockstep test tunes), ``--apply``: the running controller ends on the model filter, quieter at rest.
    Mid-excitation sim_plant stops for 80 ms (SIGSTOP: the controller's states go stale, it goes to 0 N and stops
    the excitation; sim_plant's own command timeout is 100 ms): the command goes on once the loop controls again.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    diags = probe.record('/diagnostics', DiagnosticArray)
    sim = launch('sim_plant', params_file=CONFIG / 'sim_plant.yaml',
                 params={'sensor_model': 'rig', 'plant_params.I': 0.18, 'plant_params.B': 4.0})
    ctl = launch('controller', params_file=CONFIG / 'controller.yaml')
    wait_until(lambda: latest_diag(diags, 'dsmfnnc_controller') is not None, 30, what='the controller running')
    time.sleep(4.0)
    out = tmp_path / 'study'
    cmd = launch('dsmfnnc-commission', cli_args=['--out', str(out), '--excitation-s', '15', '--no-tune', '--apply',
                                                 '--verify-s', '3'])
    wait_until(lambda: 'excitation:   4.' in cmd.output() or cmd.proc.poll() is not None, 60,
               what='the excitation 4 s under way')
    sim.proc.send_signal(signal.SIGSTOP)
    time.sleep(0.08)
    sim.proc.send_signal(signal.SIGCONT)
    assert cmd.wait(200) == 0, cmd.output()
    assert 'stopped: joint state stale after' in cmd.output() and '(restart 1 of 3)' in cmd.output(), cmd.output()
    state = json.loads((out / 'commission.json').read_text())
    ident = state['done']['identify']['identified']
    applied = state['done']['apply']
    print(f"identified {ident}; before {applied['before']}; after {applied['after']}; law off "
          f"{applied['without_law_s'] * 1e3:.0f} ms")
    assert ident['I'] == pytest.approx(0.18, rel=0.05) and ident['B'] == pytest.approx(4.0, rel=0.05), ident
    assert state['done']['preflight']['sensor'] == 'rig' and applied['kept'] and applied['without_law_s'] == 0.0
    assert applied['after']['force_std_at_rest_n'] < applied['before']['force_std_at_rest_n']
    st = latest_diag(diags, 'dsmfnnc_controller')
    assert diag_values(st).get('state_estimator') == 'model' and ctl.proc.poll() is None
