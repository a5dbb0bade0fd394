"""
``dsmfnnc-commission``: from a rig balanced by the shipped defaults to its own configuration, in one command.

    dsmfnnc-commission --out DIR [--node /dsmfnnc_controller] [--excitation-s 25] [--sensor exact|rig|can]
                       [--tune-budget-s 300] [--no-tune] [--workers 2] [--dask ADDRESS] [--tune-verify-draws 1000]
                       [--apply] [--verify-s 20] [--preflight-timeout-s 30] [--rest-s 1]

Stages (each says what it waits for and gives up with the reason after a bound):

1. **preflight**: the controller answers, is active and controlling, the drive applies the force (or there is no
   drive: a simulator), and the loop has been at rest for ``--rest-s``;
2. **excite and record**: ``dsmfnnc-record`` writes ``DIR/excitation/`` while the controller's ``~/start_excitation``
   runs for ``--excitation-s`` of the rig's time (``/clock`` under a lockstep simulator); a stale state stops it
   for a moment (the controller at 0 N meanwhile): once the loop controls on fresh states again it goes on, up to
   ``EXCITATION_RESTARTS`` times; any other fault that stops it (the drive off, a failed step), or a loop that does
   not recover, stops the command (exit 4) with the controller's reason;
3. **identify**: ``dsmfnnc-identify`` on the bag writes ``DIR/identified.yaml`` (values and 95 % intervals); I, B, m
   or r2 not identified stops the command (exit 3) with identify's reason;
4. **design**: ``DIR/running.yaml`` (the running controller's parameters) and ``DIR/designed.yaml`` (the identified
   file on top of them: the law and the quiet model filter on the identified model, the surfaces placed on it);
5. **tune**: ``dsmfnnc-tune`` on the box of the identified 95 % intervals and the rig's sensing path (read from the
   running nodes: a bridge is ``can``, sim_plant's ``sensor_model``; ``--sensor`` overrides), for
   ``--tune-budget-s`` with a progress bar: ``DIR/tuned.yaml``, its study in ``DIR/tune.db`` (``--no-tune`` skips it);
6. **write**: each configuration predicted offline on the identified model and the sensing path (settling, force at
   rest), beside the LQR designed on the identified model (exact states); ``DIR/controller.yaml`` = the fastest of
   the designed and tuned ones that is quiet at rest (force std <= 0.05 N; else the quietest), complete (it loads as
   it is); ``DIR/report.md`` says which and why, with the stages' times, and ``DIR/report.png`` plots the runs.

7. **apply** (``--apply`` only): ``DIR/previous.yaml`` (the controller's parameters right before), ``--verify-s`` at
   rest and one kick with them, the switch (deactivate, every changed parameter at once, cleanup, configure,
   activate: the time without the law is measured and reported), the same verification with the new ones; when the
   new configuration does worse (the wedge lost, no settling after the kick, at-rest force or settling above 1.25 x
   the old), the previous parameters go back by the same switch, and the command says so (exit 5).  Interrupted or
   failed between the switch and the end of the verification, it restores the previous parameters too
   (``commission/apply.py``).

The stages done are kept in ``DIR/commission.json`` (with the running controller's parameters as the preflight
read them): after Ctrl-C (exit 130) or a failure the same command resumes at the first stage not done (the preflight
runs again before an excitation not yet recorded); a study recorded on another rig (its sensing path, the names of
its bridge or simulator nodes, their joint names, encoder or drive scales, sensor model or rates differ) is refused
(exit 1).  Without ``--apply`` the command never changes the running controller's parameters.  Exit codes: 0 done,
1 bad arguments or ``--out``, 2 the rig is not ready (preflight) or a ROS error, 3 not identified, 4 the excitation
was refused or stopped by a fault, 5 applied and restored (it did worse), 130 interrupted.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time
from typing import Any

from dsmfnnc_ros.commission.apply import ApplyError, changed, measure, switch, worse
from dsmfnnc_ros.commission.predict import choose, plot_predictions, predict, QUIET_STD_N
from dsmfnnc_ros.commission.rig_client import at_rest, RigClient, RigError
from dsmfnnc_ros.experiments.args import OneLineParser
from dsmfnnc_ros.experiments.identify import main as identify_main, read_identified
from dsmfnnc_ros.experiments.tune import main as tune_main
from dsmfnnc_ros.params import ALL_SPECS, CONTROLLER_SPECS, controller_yaml, validate
from dsmfnnc_ros.params.files import CI95_PREFIX, ParamsFileError, read_params_file

PROG = 'dsmfnnc-commission'
STATE_FILE = 'commission.json'
STATE_VERSION = 1
STAGES = ('preflight', 'excitation', 'identify', 'design', 'tune', 'write', 'apply')
#: the loop is "at rest" for the preflight inside these bands (cart m, wedge rad): twice the settling bands
REST_X_M = 0.02
REST_THETA_RAD = math.radians(1.0)
RECORDER_READY_S = 30.0          # bound on the recorder's start (its subscriptions matched)
#: a stale state stops the controller's excitation (0 N meanwhile); the command waits for the loop to control on fresh
#: states again (within EXCITATION_RECOVER_S) and goes on, up to EXCITATION_RESTARTS times, before it gives up (exit 4)
STALE_STOP = 'joint state stale'        # the controller's reason (control/loop.py)
EXCITATION_RESTARTS = 3
EXCITATION_RECOVER_S = 5.0
SERVICE_TIMEOUT_S = 5.0
RIG_DISCOVERY_S = 15.0           # a resumed study's rig nodes must show within this (the graph's discovery: a lost
#                                  announcement of Fast DDS is repeated after 3 s)
EXIT_NOT_READY, EXIT_NOT_IDENTIFIED, EXIT_EXCITATION_FAULT, EXIT_RESTORED, EXIT_INTERRUPTED = 2, 3, 4, 5, 130


#: the stages that compute (identification, predictions, the gain search and its workers) run at this niceness beside
#: a real-time rig, so that the rig's own nodes on the same machine keep the cores (a 2-core machine: the rig emulator
#: ran 50-90 ms late while the predictions ran beside it at the same priority); not beside a lockstep simulator
COMPUTE_NICE = 10
COMPUTE_STAGES = ('identify', 'design', 'tune', 'write')
_BASE_NICE = os.getpriority(os.PRIO_PROCESS, 0)


#: subprocess.Popen arguments: a process group of its own in this session (process_group is Python >= 3.11)
_OWN_PROCESS_GROUP = {'process_group': 0} if sys.version_info >= (3, 11) else {'preexec_fn': os.setpgrp}


def compute_priority(on: bool) -> None:
    """
    Lower the main thread's CPU priority for a computing stage (``COMPUTE_NICE``), back for the others.

    Linux: the nice value of the calling thread; processes it starts (the tuner's workers) inherit it, the ROS thread
    of the command keeps its own.  Raising it back needs CAP_SYS_NICE or RLIMIT_NICE: without, the later stages stay
    niced (they only watch the rig and call its services).
    """
    target = max(_BASE_NICE, COMPUTE_NICE) if on else _BASE_NICE
    try:
        if os.getpriority(os.PRIO_PROCESS, 0) != target:
            os.setpriority(os.PRIO_PROCESS, 0, target)
    except OSError:
        pass


class Stop(Exception):
    """A stage ended the command: ``code`` is the exit code, ``message`` the one line said."""

    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code, self.message = code, message


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived (a KeyboardInterrupt: dsmfnnc-tune keeps its study on one)."""


def say(text: str) -> None:
    print(f'{PROG}: {text}', flush=True)


# -- the study directory ---------------------------------------------------------------------------------
class Study:
    """``DIR`` and its ``commission.json``: which stages are done and what they found."""

    def __init__(self, out: Path, controller: str):
        self.dir = out
        self.path = out / STATE_FILE
        self.state: dict[str, Any] = {'version': STATE_VERSION, 'controller': controller, 'done': {}}

    def take_up(self) -> None:
        """Create DIR or take up the study in it; raise Stop for a directory that is not this command's study."""
        if self.path.exists():
            try:
                state = json.loads(self.path.read_text())
            except (OSError, ValueError) as exc:
                raise Stop(1, f'--out {self.dir}: {STATE_FILE} unreadable ({exc}); use a new directory') from None
            if state.get('version') != STATE_VERSION or state.get('controller') != self.state['controller']:
                raise Stop(1, f'--out {self.dir} holds the study of {state.get("controller")!r} (version '
                              f'{state.get("version")}), not of {self.state["controller"]}: use a new directory')
            self.state = state
            done = [s for s in STAGES if s in state['done']]
            say(f'resuming the study in {self.dir} (done: {", ".join(done) or "nothing yet"})')
        elif self.dir.exists() and any(self.dir.iterdir()):
            raise Stop(1, f'--out {self.dir} exists and is not a {PROG} study: use a new or empty directory')
        else:
            try:
                self.dir.mkdir(parents=True, exist_ok=True)
                self.save()
            except OSError as exc:
                raise Stop(1, f'--out {self.dir}: {exc.strerror or exc}') from None

    def done(self, stage: str) -> dict | None:
        return self.state['done'].get(stage)

    def mark(self, stage: str, **facts) -> None:
        self.state['done'][stage] = {**facts, 'at': time.strftime('%Y-%m-%dT%H:%M:%S')}
        self.save()

    def save(self) -> None:
        tmp = self.path.with_suffix('.tmp')
        tmp.write_text(json.dumps(self.state, indent=2) + '\n')
        os.replace(tmp, self.path)


# -- stages ----------------------------------------------------------------------------------------------
def wait_for_controller(rig, a) -> None:
    """Wait up to --preflight-timeout-s for the controller's diagnostics; Stop(2) with the reason."""
    try:
        rig.wait_for(f'diagnostics of {rig.controller} (is it running, in this ROS_DOMAIN_ID?)',
                     rig.controller_status, a.preflight_timeout_s)
    except Exception as exc:
        raise Stop(EXIT_NOT_READY, f'preflight: {exc}') from None


def preflight(rig, a) -> dict:
    """Wait until the controller is active and controlling, the drive on (or none), the loop at rest."""
    say(f"preflight: waiting for {rig.controller}'s diagnostics (up to {a.preflight_timeout_s:g} s)")
    wait_for_controller(rig, a)
    t_end = time.monotonic() + a.preflight_timeout_s
    why = ''
    rest_since = None
    while time.monotonic() < t_end:
        status = rig.controller_status() or {}
        lc = status.get('lifecycle_state', '?')
        drive = status.get('actuator_enabled', 'unknown')
        pos = rig.joint_positions()
        if lc != 'active':
            why, rest_since = f'the controller is {lc}, not active (activate it: lifecycle set active)', None
        elif status.get('message') != 'controlling':
            why, rest_since = f'the controller is not controlling: {status.get("message")!r}', None
        elif drive == 'false':
            why, rest_since = 'the drive does not apply the force (enable it, or rearm the bridge)', None
        elif not at_rest(pos, REST_X_M, REST_THETA_RAD):
            why, rest_since = (f'the loop at rest (|x| <= {REST_X_M} m, |theta| <= {math.degrees(REST_THETA_RAD):g} '
                               f'deg): joint state {pos}'), None
        else:
            rest_since = rest_since or time.monotonic()
            if time.monotonic() - rest_since >= a.rest_s:
                sensor = a.sensor or sensing_path(rig)
                say(f'preflight: {rig.controller} active and controlling, drive {drive}, at rest for '
                    f'{a.rest_s:g} s; sensing path {sensor}')
                return {'drive': drive, 'sensor': sensor, 'lockstep': rig.sim_time_s() is not None,
                        'rig': rig_signature(rig, sensor)}
            why = 'the loop at rest for long enough'
        time.sleep(0.05)
    raise Stop(EXIT_NOT_READY, f'preflight: gave up after {a.preflight_timeout_s:g} s: {why}')


def sensing_path(rig) -> str:
    """Return the sensing path the running nodes give the controller: can (a bridge), rig or exact (sim_plant)."""
    names = rig.node_names()
    if any(n.endswith('can_bridge') for n in names):
        return 'can'
    sims = sorted(n for n in names if n.endswith('seesaw_sim'))
    if sims:
        try:
            model = rig.parameters(sims[0]).get('sensor_model', 'exact')
        except Exception:
            model = 'exact'
        return 'rig' if model == 'rig' else 'exact'
    return 'can'


#: parameters of the sensing-path nodes that tell one rig's wiring from another's (never the plant: that is hidden)
RIG_WIRING_PARAMS = ('cart_joint', 'wedge_joint', 'cart_counts_per_m', 'wedge_counts_per_rad', 'force_n_per_unit',
                     'publish_divider', 'sensor_model', 'sensor_position_quantum', 'publish_rate_hz')


def rig_signature(rig, sensor: str) -> dict[str, Any]:
    """
    Return what tells this rig from another one without exciting it: the sensing path and its nodes' wiring.

    The sensing path (``sensing_path`` or ``--sensor``), the names of the bridge / simulator nodes and their
    ``RIG_WIRING_PARAMS`` (joint names, encoder and drive scales, sensor model and rates).  A study is taken up only
    on a rig with the same signature; what it cannot see is another plant behind the same wiring (only an excitation
    can).
    """
    nodes = sorted(n for n in rig.node_names() if n.endswith(('can_bridge', 'seesaw_sim')))
    wiring: dict[str, Any] = {}
    for n in nodes:
        try:
            values = rig.parameters(n)
        except Exception:                   # gone between the listing and the call: compared by name only
            values = {}
        wiring[n] = {k: values[k] for k in RIG_WIRING_PARAMS if k in values}
    return {'sensor': sensor, 'nodes': wiring}


def signature_difference(recorded: dict[str, Any], now: dict[str, Any]) -> str:
    """Return '' when two rig signatures match, else the first difference in words."""
    if recorded.get('sensor') != now.get('sensor'):
        return f"the sensing path was {recorded.get('sensor')}, is {now.get('sensor')} now"
    was, is_ = recorded.get('nodes', {}), now.get('nodes', {})
    if sorted(was) != sorted(is_):
        return f"the rig's nodes were {', '.join(was) or 'none'}, are {', '.join(is_) or 'none'} now"
    for n in was:
        for k in sorted(set(was[n]) | set(is_[n])):
            if was[n].get(k) != is_[n].get(k):
                return f'{n} {k} was {was[n].get(k)!r}, is {is_[n].get(k)!r} now'
    return ''


def check_same_rig(rig, study: Study, a) -> None:
    """Refuse (exit 1) to take up a study recorded on another rig: the signature of its preflight differs."""
    recorded = (study.done('preflight') or {}).get('rig')
    if recorded is None:
        return
    wait_for_controller(rig, a)
    # the graph fills in over discovery (the controller's diagnostics may come before the simulator's node shows):
    # the same rig's nodes show within RIG_DISCOVERY_S; a wiring value read from a node that is there differs at once
    end = time.monotonic() + RIG_DISCOVERY_S
    while True:
        now = rig_signature(rig, a.sensor or sensing_path(rig))
        why = signature_difference(recorded, now)
        if not why:
            return
        if time.monotonic() > end or not _may_be_discovery(recorded, now):
            raise Stop(1, f'--out {study.dir} holds the study of another rig ({why}): use a new directory')
        time.sleep(0.25)


def _may_be_discovery(recorded: dict[str, Any], now: dict[str, Any]) -> bool:
    """Return whether a signature difference may be the graph still filling in: a node or its parameters missing."""
    was, is_ = recorded.get('nodes', {}), now.get('nodes', {})
    return not set(was) <= set(is_) or any(not values for values in is_.values())


def excite_and_record(rig, study: Study, a) -> dict:
    """Record DIR/excitation while the controller's excitation runs for --excitation-s of the rig's time."""
    bag = study.dir / 'excitation'
    if bag.exists():
        shutil.rmtree(bag)                  # an interrupted attempt: excite again
    running = rig.parameters()
    limit = float(running.get('excitation_duration_s', 0.0))
    if a.excitation_s > limit:
        raise Stop(1, f"--excitation-s {a.excitation_s:g} is longer than the controller's excitation_duration_s "
                      f'{limit:g} s: the excitation would stop itself first (raise excitation_duration_s)')
    sim = rig.sim_time_s() is not None
    cmd = [sys.executable, '-m', 'dsmfnnc_ros.record.recorder_node', '--out', str(bag),
           '--params-of', rig.controller]
    if sim:
        cmd += ['--ros-args', '-p', 'use_sim_time:=true']
    log_path = study.dir / 'excitation.log'
    # a process group of its own (a Ctrl-C at the terminal reaches this command, which stops the recorder after the
    # excitation is stopped), in this session: a session of its own is a scheduler autogroup of its own on Linux,
    # weighed like the whole group of the rig's nodes started from one terminal (the recorder's start then starved
    # a HIL rig stand-in in that group by up to 85 ms)
    with open(log_path, 'w') as log:
        rec = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                               **_OWN_PROCESS_GROUP)
    started = False
    try:
        # the recorder's subscriptions are matched (discovery can take seconds: a lockstep rig runs meanwhile)
        needed = [f'{t}: first message recorded' for t in ('/joint_states', running.get('command_topic',
                                                                                        '/effort_controller/commands'))]
        rig.wait_for('the recorder to receive the joint states and the commands',
                     lambda: all(n in log_path.read_text() for n in needed) or rec.poll() is not None,
                     RECORDER_READY_S)
        if rec.poll() is not None:
            raise Stop(EXIT_NOT_READY, f'dsmfnnc-record exited ({rec.returncode}): {log_path.read_text()[-300:]}')
        time.sleep(0.5)                     # a little rest before the excitation in the bag
        before = (rig.controller_status() or {}).get('excitation', '')
        t_asked = time.monotonic()
        ok, message = rig.trigger('start_excitation', SERVICE_TIMEOUT_S)
        if not ok:
            raise Stop(EXIT_EXCITATION_FAULT, f'excitation refused: {message}')
        started = True
        t0 = rig.ros_time_s()
        say(f'excitation: {message}; recording {bag}')
        last_shown = -math.inf
        seen_running = False
        excited_s = 0.0                     # rig time excited before the current run of the excitation
        restarts = 0
        while True:
            elapsed = excited_s + rig.ros_time_s() - t0
            if elapsed >= a.excitation_s:
                break
            st = rig.controller_status() or {}
            fresh = st.get('received_monotonic', -math.inf) > t_asked     # a report from after the request
            exc_state = st.get('excitation', '') if fresh else ''
            seen_running = seen_running or exc_state.startswith('running')
            # a stop after the request: seen running first, or a stop that is not the one reported before it
            if exc_state.startswith('stopped') and (seen_running or exc_state != before):
                if STALE_STOP not in exc_state or restarts >= EXCITATION_RESTARTS:
                    raise Stop(EXIT_EXCITATION_FAULT, f'the excitation was {exc_state} after {elapsed:.1f} s '
                                                      '(the rig needs the loop at rest and fresh states to excite)'
                                                      + (f'; {restarts} restarts after stale states' if restarts
                                                         else ''))
                # a stale state (the controller went to 0 N and stopped the excitation): once the states are
                # fresh again and the loop controlling, the excitation goes on; what was recorded stays
                restarts += 1
                excited_s = elapsed
                say(f'excitation: {exc_state} after {elapsed:.1f} s: going on once the controller controls on '
                    f'fresh states again (restart {restarts} of {EXCITATION_RESTARTS})')
                t_asked = _restart_after_stale(rig, f'the excitation was {exc_state} after {elapsed:.1f} s')
                before, seen_running, t0 = exc_state, False, rig.ros_time_s()
                continue
            if rec.poll() is not None:
                raise Stop(EXIT_NOT_READY, f'dsmfnnc-record exited ({rec.returncode}) during the excitation')
            if time.monotonic() - last_shown >= 2.0:
                say(f'excitation: {elapsed:5.1f} / {a.excitation_s:g} s')
                last_shown = time.monotonic()
            time.sleep(0.05)
        rig.trigger('stop_excitation', SERVICE_TIMEOUT_S)
        started = False
        t_stop = rig.ros_time_s()
        rig.wait_for('0.5 s at rest after the excitation', lambda: rig.ros_time_s() - t_stop >= 0.5, 30.0)
    finally:
        if started:                          # interrupted or failed mid-excitation: the law alone again
            try:
                rig.trigger('stop_excitation', SERVICE_TIMEOUT_S)
            except Exception as exc:         # the controller stops it by itself at its excitation_duration_s
                say(f'could not stop the excitation: {exc}')
        if rec.poll() is None:
            rec.send_signal(signal.SIGINT)
        try:
            code = rec.wait(timeout=30)
        except subprocess.TimeoutExpired:
            rec.kill()
            code = rec.wait()
    if code != 0:
        raise Stop(EXIT_NOT_READY, f'dsmfnnc-record exited {code} (log: {log_path})')
    say(f'excitation: {a.excitation_s:g} s recorded in {bag}'
        + (f' ({restarts} restarts after stale states)' if restarts else ''))
    return {'bag': str(bag), 'excitation_s': a.excitation_s, 'restarts_after_stale': restarts}


def _restart_after_stale(rig, what: str) -> float:
    """Wait for the controller to control on fresh states again, start the excitation; return when it was asked."""
    t_stale = time.monotonic()

    def controlling_again() -> bool:
        got = rig.controller_status() or {}
        return (got.get('received_monotonic', 0.0) > t_stale and got.get('message') == 'controlling'
                and got.get('actuator_enabled') != 'false')
    try:
        rig.wait_for('the controller controlling on fresh states again', controlling_again, EXCITATION_RECOVER_S)
    except Exception as exc:                 # noqa: BLE001 - said as the excitation's fault
        raise Stop(EXIT_EXCITATION_FAULT, f'{what} and the loop did not recover: {exc}') from None
    t_asked = time.monotonic()
    ok, message = rig.trigger('start_excitation', SERVICE_TIMEOUT_S)
    if not ok:
        raise Stop(EXIT_EXCITATION_FAULT, f'{what}; restarting it was refused: {message}')
    return t_asked


def identify_stage(study: Study) -> dict:
    """Run dsmfnnc-identify on the bag; DIR/identified.yaml or Stop(3)."""
    out = study.dir / 'identified.yaml'
    code = identify_main([str(study.dir / 'excitation'), '--out', str(out)])
    if code != 0 or not out.exists():
        raise Stop(EXIT_NOT_IDENTIFIED if code == 3 else EXIT_NOT_READY,
                   f'identify: not identified (dsmfnnc-identify exit {code}, its reason above); the same command '
                   'excites the rig again after rm -r ' + str(study.dir / 'excitation'))
    identified, held = read_identified(str(out))
    return {'identified': {k: v['value'] for k, v in identified.items()},
            'ci95': {k: list(v['ci95']) for k, v in identified.items()}, 'held': held}


def _header(study: Study, what: str) -> list[str]:
    return [f'{PROG} {study.dir}: {what}', 'complete: loads as it is (controller --ros-args --params-file THIS_FILE)']


def design_stage(study: Study, running: dict[str, Any]) -> dict:
    """Write DIR/running.yaml (the controller as it ran) and DIR/designed.yaml (it with the identified file on top)."""
    try:
        ident = read_params_file(str(study.dir / 'identified.yaml'), 'dsmfnnc_controller')
    except ParamsFileError as exc:
        raise Stop(EXIT_NOT_READY, f'design: {exc}') from None
    before = {k: v for k, v in running.items() if k in ALL_SPECS}
    after = validate({**before, **{k: v for k, v in ident.items() if k in ALL_SPECS}}, ALL_SPECS)
    (study.dir / 'running.yaml').write_text(controller_yaml(before, header=_header(
        study, "the running controller's parameters as the preflight read them")))
    header = _header(study, 'running.yaml with identified.yaml on top: the law and the model filter on the '
                            'identified model, surfaces placed on it (surface_design: model)')
    header += [f'identified {k[len(CI95_PREFIX):]} 95 %: [{v[0]:.6g}, {v[1]:.6g}]'
               for k, v in ident.items() if k.startswith(CI95_PREFIX)]
    (study.dir / 'designed.yaml').write_text(controller_yaml(after, header=header))
    say(f'design: {study.dir / "designed.yaml"}')
    return {}


def tune_stage(study: Study, a, sensor: str) -> dict:
    """Run dsmfnnc-tune on the identified box within --tune-budget-s: DIR/tuned.yaml (its study DIR/tune.db)."""
    # the search starts from the designed surfaces too, and scores against the quiet bound the write stage's choice
    # asks (QUIET_STD_N): on two of five rigs (2026-12-24) 300 s from the shipped surfaces found configurations
    # faster than the design but 0.054-0.068 N at rest, so the design (1.33 and 2.15 x the LQR) was commissioned;
    # with both, 120 s found 0.76 and 1.19 x the LQR on the true rigs at 0.034 N
    argv = ['--params-file', str(study.dir / 'running.yaml'), '--params-file', str(study.dir / 'identified.yaml'),
            '--start-from', str(study.dir / 'designed.yaml'), '--quiet-std-n', f'{QUIET_STD_N:g}', '--sensor', sensor,
            '--timeout-s', f'{a.tune_budget_s:g}', '--workers', str(a.workers),
            '--draws', str(a.tune_verify_draws), '--storage', str(study.dir / 'tune.db'),
            '--out', str(study.dir / 'tuned.yaml')]
    if a.dask:
        argv += ['--dask', a.dask]
    say(f'tune: dsmfnnc-tune for {a.tune_budget_s:g} s on the identified box ({sensor} sensing)')
    code = tune_main(argv)
    if code == EXIT_INTERRUPTED:
        raise Interrupted()
    if code != 0:
        raise Stop(EXIT_NOT_READY, f'tune: dsmfnnc-tune exited {code} (its reason above)')
    return {'tuned': str(study.dir / 'tuned.yaml')}


def write_stage(study: Study, sensor: str) -> dict:
    """Predict each configuration on the identified model; DIR/controller.yaml = the one chosen; DIR/report.md."""
    files = {'running': 'running.yaml', 'designed': 'designed.yaml', 'tuned': 'tuned.yaml'}
    configs = []
    for label, name in files.items():
        if (study.dir / name).exists():
            values = read_params_file(str(study.dir / name), 'dsmfnnc_controller')
            configs.append((label, {k: v for k, v in values.items() if k in ALL_SPECS}))
    model_values = dict(configs)['designed']            # the identified model is in it
    say(f'write: predicting {", ".join(c[0] for c in configs)} and the LQR on the identified model ({sensor}) ...')
    rows = predict(configs, model_values, sensor)
    by_label = dict(zip([c[0] for c in configs], rows))
    best = choose([r for label, r in by_label.items() if label != 'running'])
    if best is None:
        raise Stop(EXIT_NOT_READY, 'write: neither the designed nor the tuned configuration settles on the '
                                   'identified model (the rig identified is outside what the law handles)')
    chosen = next(label for label, r in by_label.items() if r is best)
    # the law's and the loop's parameters of the file chosen; the node's own (topics, scheduling, lockstep, ...) as
    # the controller ran (dsmfnnc-tune writes its defaults there)
    node_values = {k: v for k, v in dict(configs)['running'].items() if k not in CONTROLLER_SPECS}
    law_values = {k: v for k, v in dict(configs)[chosen].items() if k in CONTROLLER_SPECS}
    (study.dir / 'controller.yaml').write_text(controller_yaml({**node_values, **law_values}, header=_header(
        study, f"the {chosen} configuration ({files[chosen]}: the law and the loop) with the node's own parameters "
               'as the controller ran (running.yaml)')))
    facts = study.done('identify') or {}
    lines = [f'# {PROG} report', '', f'Controller {study.state["controller"]}; sensing path {sensor}; '
             f'commissioned: **{chosen}** ({files[chosen]}: the law and loop parameters of controller.yaml).', '',
             '## Identified', '', '| parameter | value | 95 % interval |', '|---|---|---|']
    for k, v in (facts.get('identified') or {}).items():
        ci = (facts.get('ci95') or {}).get(k, [math.nan, math.nan])
        lines.append(f'| {k} | {v:.6g} | [{ci[0]:.6g}, {ci[1]:.6g}] |')
    lines += ['', "## Predicted on the identified model (offline, the paper's initial state, 8 s)", '',
              '| configuration | settling [s] | force std at rest [N] | max abs force at rest [N] |',
              '|---|---|---|---|', *[r.row() for r in rows], '',
              'Chosen: the fastest of the designed and tuned configurations with a force std at rest <= 0.05 N '
              '(else the quietest).', '',
              'Stage times (s): ' + ', '.join(f'{s} {v["seconds"]:.1f}' for s, v in study.state['done'].items()
                                              if 'seconds' in v), '']
    plot_predictions(str(study.dir / 'report.png'), rows, model_values)
    lines.insert(len(lines) - 2, '![the predicted runs](report.png)\n')       # before the stage times
    (study.dir / 'report.md').write_text('\n'.join(lines))
    for r in rows:
        say(f'  {r.label}: settling {_fmt(r.settling_time_s, "s")}, at rest std {_fmt(r.force_std_at_rest_n, "N")}, '
            f'max {_fmt(r.max_abs_force_at_rest_n, "N")}')
    say(f'write: commissioned the {chosen} configuration')
    return {'chosen': chosen, 'predicted': {r.label: {'settling_time_s': r.settling_time_s,
                                                      'force_std_at_rest_n': r.force_std_at_rest_n,
                                                      'max_abs_force_at_rest_n': r.max_abs_force_at_rest_n}
                                            for r in rows}}


def _switch_said(without_s: float, steps: dict[str, float]) -> str:
    """How a switch went: live (the law never off) or the lifecycle way (the law off so long, step by step)."""
    if 'switch' in steps:
        return f'switched live between two steps in {steps["switch"] * 1e3:.0f} ms, the law never off'
    return (f'the law was off {without_s * 1e3:.0f} ms (deactivate to active: '
            + ', '.join(f'{k} {v * 1e3:.0f}' for k, v in steps.items()) + ' ms)')


def _fmt(v, unit: str) -> str:
    return 'not settled' if v is None else f'{v:.3g} {unit}'


def apply_stage(rig, study: Study, a) -> dict:
    """Load DIR/controller.yaml into the running controller, verify before and after, restore if it does worse."""
    current = {k: v for k, v in rig.parameters().items() if k in ALL_SPECS}
    (study.dir / 'previous.yaml').write_text(controller_yaml(current, header=_header(
        study, "the controller's parameters right before --apply (what a restore sets back)")))
    new = {k: v for k, v in read_params_file(str(study.dir / 'controller.yaml'), 'dsmfnnc_controller').items()
           if k in ALL_SPECS}
    diff, restart = changed(new, current)
    if restart:
        say(f'apply: left as they are (a change needs a restart of the controller): {", ".join(restart)}')
    tilt = float(new.get('model_params.tilt_limit', math.radians(12.0)))
    topic = str(current.get('command_topic', '/effort_controller/commands'))
    say(f'apply: the running configuration, {a.verify_s:g} s at rest and one kick ...')
    period_s = float(current.get('diagnostics_period_s', 1.0))
    before = measure(rig, topic, a.verify_s, tilt, say, period_s)
    if before['lost']:
        raise Stop(EXIT_NOT_READY, f'apply: nothing applied: with the running configuration {before["lost"]}')
    back = {k: current[k] for k in diff if k in current}
    applied = restored = False
    try:
        steps: dict[str, float] = {}
        without_s = switch(rig, diff, steps)
        applied = True
        say(f'apply: {len(diff)} parameters set; ' + _switch_said(without_s, steps))
        # a report of a diagnostics window wholly after the switch (the switch's own stale state is not the new
        # configuration's), controlling, the drive on again
        t_switched = time.monotonic() + period_s + 0.1

        def controlling_after_the_switch() -> bool:
            st = rig.controller_status() or {}
            return (st.get('received_monotonic', 0.0) > t_switched and st.get('level') == 0
                    and st.get('actuator_enabled') != 'false')
        rig.wait_for('a report of the new configuration: controlling, no ERROR, the drive on',
                     controlling_after_the_switch, 15.0)
        say(f'apply: the new configuration, {a.verify_s:g} s at rest and one kick ...')
        after = measure(rig, topic, a.verify_s, tilt, say, period_s)
        why = worse(after, before)
        back_s = None
        if why:
            say(f'apply: the new configuration does worse ({why}): restoring the previous parameters')
            back_steps: dict[str, float] = {}
            back_s = switch(rig, back, back_steps)
            restored = True
            say(f'apply: previous parameters restored ({_switch_said(back_s, back_steps)})')
    except BaseException as exc:
        if applied and not restored:         # interrupted or failed with the new ones in: the old ones back
            try:
                switch(rig, back)
                say('apply: stopped before the verification ended: the previous parameters are restored')
            except Exception as exc2:        # noqa: BLE001 - said, and the original error goes on
                say(f'apply: could not restore the previous parameters ({exc2}): {study.dir / "previous.yaml"} '
                    'holds them')
        if isinstance(exc, ApplyError):
            raise Stop(EXIT_NOT_READY, f'apply: {exc}') from None
        raise
    facts = {'before': before, 'after': after, 'kept': not restored, 'why': why, 'without_law_s': without_s,
             'switch_steps_s': steps,
             'restore_without_law_s': back_s, 'changed': sorted(diff), 'not_changed_restart': restart}
    lines = ['', '## Applied to the running controller (--apply)', '',
             f'{len(diff)} parameters changed; {_switch_said(without_s, steps)}.', '',
             '| | force std at rest [N] | peak at rest [N] | settling after the kick [s] |', '|---|---|---|---|']
    for label, m in (('before', before), ('after', after)):
        ts = m.get('kick_settling_s')
        lines.append(f'| {label} | {m["force_std_at_rest_n"]:.4f} | {m["max_abs_force_at_rest_n"]:.3f} | '
                     f'{"not settled" if ts is None else f"{ts:.2f}"} |')
    lines += ['', (f'**Restored** the previous parameters: {why}.' if restored else 'Kept.'), '']
    with open(study.dir / 'report.md', 'a') as fh:
        fh.write('\n'.join(lines))
    return facts


# -- the command -------------------------------------------------------------------------------------------
def parse_args(argv):
    ap = OneLineParser(prog=PROG, description=__doc__.strip().splitlines()[0])
    ap.add_argument('--out', required=True, help='study directory (created; an existing study resumes)')
    ap.add_argument('--node', default='/dsmfnnc_controller', help='the controller node (default %(default)s)')
    ap.add_argument('--excitation-s', type=float, default=25.0,
                    help="excitation length in the rig's time, s (default %(default)s)")
    ap.add_argument('--sensor', choices=('exact', 'rig', 'can'), default=None,
                    help='sensing path of the predictions (default: read from the running nodes)')
    ap.add_argument('--preflight-timeout-s', type=float, default=30.0,
                    help='bound of each preflight wait, s (default %(default)s)')
    ap.add_argument('--rest-s', type=float, default=1.0,
                    help='the loop must have been at rest this long before the excitation, s (default %(default)s)')
    ap.add_argument('--tune-budget-s', type=float, default=300.0,
                    help='wall time of the gain search, s (default %(default)s)')
    ap.add_argument('--no-tune', action='store_true', help='no gain search: the designed configuration only')
    ap.add_argument('--tune-verify-draws', type=int, default=1000,
                    help="plants of the tuner's verification batch (default %(default)s)")
    ap.add_argument('--workers', type=int, default=2, help='processes of the gain search (default %(default)s)')
    ap.add_argument('--dask', metavar='ADDRESS', help='run the gain search on this Dask scheduler instead')
    ap.add_argument('--apply', action='store_true',
                    help='load controller.yaml into the running controller, verify it, restore the old on worse')
    ap.add_argument('--verify-s', type=float, default=20.0,
                    help='--apply: at-rest time of each verification, before and after, s (default %(default)s)')
    a = ap.parse_args(argv)
    if a.workers < 1 or a.tune_verify_draws < 1:
        ap.error(f'--workers and --tune-verify-draws must be >= 1, got {a.workers} and {a.tune_verify_draws}')
    for name in ('excitation_s', 'preflight_timeout_s', 'tune_budget_s', 'verify_s'):
        v = getattr(a, name)
        if not (math.isfinite(v) and v > 0):
            ap.error(f'--{name.replace("_", "-")} must be > 0, got {v:g}')
    if not (math.isfinite(a.rest_s) and a.rest_s >= 0):
        ap.error(f'--rest-s must be >= 0, got {a.rest_s:g}')
    return a


def main(argv=None) -> int:
    from rclpy.utilities import remove_ros_args
    argv = sys.argv[1:] if argv is None else argv
    a = parse_args(remove_ros_args(['x', *argv])[1:])
    node = a.node if a.node.startswith('/') else '/' + a.node
    study = Study(Path(a.out), node)
    signals: list[int] = []

    def on_signal(signum, _frame):
        signals.append(signum)
        if len(signals) == 1:               # the first one stops the stage where it is (its clean-up runs)
            raise Interrupted()
    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    rig = None
    try:
        study.take_up()
        rig = RigClient(node)
        check_same_rig(rig, study, a)
        for stage in STAGES:
            if signals:
                raise Interrupted()
            # the preflight again before each excitation attempt; any other stage done is kept
            if study.done(stage) and (stage != 'preflight' or study.done('excitation')):
                say(f'{stage}: done before, kept')
                continue
            t0 = time.monotonic()
            # niced beside a real-time rig; a lockstep simulator only slows down when it shares the cores
            compute_priority(stage in COMPUTE_STAGES and not (study.done('preflight') or {}).get('lockstep', False))
            if stage == 'preflight':
                facts = preflight(rig, a)
                facts['running'] = rig.parameters()
            elif stage == 'excitation':
                facts = excite_and_record(rig, study, a)
            elif stage == 'identify':
                facts = identify_stage(study)
            elif stage == 'design':
                facts = design_stage(study, study.done('preflight')['running'])
            elif stage == 'tune':
                if a.no_tune:
                    say('tune: skipped (--no-tune)')
                    continue
                facts = tune_stage(study, a, a.sensor or study.done('preflight')['sensor'])
            elif stage == 'write':
                facts = write_stage(study, a.sensor or study.done('preflight')['sensor'])
            else:
                if not a.apply:
                    continue
                facts = apply_stage(rig, study, a)
            study.mark(stage, seconds=time.monotonic() - t0, **facts)
        applied = study.done('apply')
        if applied and not applied['kept']:
            print(f'{PROG}: applied, did worse ({applied["why"]}), and restored the previous parameters; '
                  f'report: {study.dir / "report.md"}', file=sys.stderr, flush=True)
            return EXIT_RESTORED
        say(f'done: {study.dir / "controller.yaml"} (report: {study.dir / "report.md"})'
            + ('; running in the controller now' if applied else
               f'; load it with --params-file {study.dir / "controller.yaml"}, or run again with --apply'))
        return 0
    except Stop as stop:
        print(f'{PROG}: {stop.message}', file=sys.stderr, flush=True)
        return stop.code
    except Interrupted:
        print(f'{PROG}: interrupted; the controller keeps its parameters; the same command resumes',
              file=sys.stderr, flush=True)
        return EXIT_INTERRUPTED
    except Exception as exc:                 # a ROS error (a service gone), reported in one line
        if not isinstance(exc, RigError):
            raise
        print(f'{PROG}: {exc}', file=sys.stderr, flush=True)
        return EXIT_NOT_READY
    finally:
        if rig is not None:
            rig.close()
        for s, h in previous.items():
            signal.signal(s, h)


if __name__ == '__main__':
    raise SystemExit(main())
