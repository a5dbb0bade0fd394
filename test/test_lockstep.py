"""
Lockstep simulated time: sim_plant owns /clock and steps once per command; the controller runs on use_sim_time.

The ROS closed loop in lockstep, with the shipped files (sim_plant at 1 kHz x 2 RK4 steps, the controller at
500 Hz), steps exactly as ``dsmfnnc-experiment`` at the controller's rate with the same RK4 step: states and forces
agree within 1e-9, and two runs give identical recordings.  Another rate steps on its tick too; a lockstep rate the
controller does not tick at is refused at once.
"""
from __future__ import annotations

import json
import signal
import time

from conftest import CONFIG, diag_values, identified_file, LOCKSTEP_SIM, SIM_TIME_CONTROLLER, wait_until
from dsmfnnc_ros.experiments.cli import build_parser, configure
from dsmfnnc_ros.experiments.simulate import simulate
from dsmfnnc_ros.record.bag import read_messages
from dsmfnnc_ros.record.report import main as report_main
import numpy as np
import pytest

SECONDS = 6.0                               # settled by ~1.5 s; "at rest" is from 3 s on
RATE_HZ = 500.0
TOPICS = ('/joint_states', '/effort_controller/commands', '/dsmfnnc_controller/signals', '/clock')
# LOCKSTEP_SIM, SIM_TIME_CONTROLLER (conftest.py): the sim as shipped, 1 kHz x 2 RK4 steps (h 0.5 ms)
OFFLINE_SUBSTEPS = 4                        # the same h at the controller's 500 Hz


def lockstep_run(launch, bag, extra_sim=None, sensor_args=()):
    """
    Run SECONDS simulated seconds in lockstep, recorded; return the wall time from step 0 to the end.

    The order a user follows: the lockstep sim (it waits for a controller), the recorder (it subscribes to the sim's
    topics), then the controller; the sim starts lockstep_start_delay_s after the controller appears.
    """
    sim = launch('sim_plant', params_file=CONFIG / 'sim_plant.yaml',
                 params={**LOCKSTEP_SIM, 'duration_s': SECONDS, **(extra_sim or {})})
    rec = launch('dsmfnnc-record', cli_args=['--out', str(bag), *[a for t in TOPICS for a in ('--topic', t)]],
                 ros_args=['-p', 'use_sim_time:=true'])
    wait_until(lambda: '/joint_states (' in rec.output() and '/clock (' in rec.output(), 30,
               what='the recorder on the sim topics')
    ctl = launch('controller', params_file=CONFIG / 'controller.yaml', params=SIM_TIME_CONTROLLER)
    wait_until(lambda: 'starting at sim time' in sim.output(), 30, what='the lockstep start')
    t0 = time.monotonic()
    assert sim.wait(120) == 0, sim.output()
    wall = time.monotonic() - t0            # (the exit of the sim and this test's polling included)
    for p in (rec, ctl):
        assert p.stop(signal.SIGINT) == 0, p.output()
    assert 'WARN' not in sim.output() and 'holding' not in sim.output(), sim.output()
    return wall


def by_topic(bag):
    out = {t: [] for t in TOPICS}
    for m in read_messages(bag, topics=TOPICS):
        out[m.topic].append(m.data)
    return out


@pytest.mark.offline
@pytest.mark.timeout(300)
def test_lockstep_equals_the_offline_experiment_and_repeats_bit_for_bit(launch, tmp_path):
    walls = [lockstep_run(launch, tmp_path / f'run{k}') for k in (1, 2)]
    print(f'lockstep: {SECONDS:g} s simulated in {walls[0]:.2f} / {walls[1]:.2f} s wall including start-up')

    # the offline experiment with the same law, plant, sensor and rate
    args = build_parser().parse_args(['--t-final', str(SECONDS), '--rate', str(RATE_HZ),
                                      '--substeps', str(OFFLINE_SUBSTEPS)])
    plant, controller, x0, cfg = configure(args)
    offline = simulate(plant, controller, x0, cfg)
    n = len(offline.t)
    msgs = {t: [m.message for m in read_messages(tmp_path / 'run1', topics=[t], decode=True)] for t in TOPICS}
    js, cmds = msgs['/joint_states'], msgs['/effort_controller/commands']
    assert len(js) == n and len(cmds) == n, (len(js), len(cmds), n)
    period_ns = int(1e9 / RATE_HZ)
    stamps = np.array([m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for m in js])
    np.testing.assert_array_equal(stamps, (np.arange(n) + 1) * period_ns)         # step k at (k + 1) periods
    states = np.array([[m.position[0], m.velocity[0], m.position[1], m.velocity[1]] for m in js])
    np.testing.assert_allclose(states, offline.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose([m.data[0] for m in cmds], offline.u, rtol=0, atol=1e-9)
    assert offline.metrics['settling_time_s'] is not None                           # a run that did something
    clocks = [m.clock.sec * 1_000_000_000 + m.clock.nanosec for m in msgs['/clock']]
    assert clocks == list(stamps)
    # dsmfnnc-report on the lockstep bag gives the offline run's metrics
    assert report_main([str(tmp_path / 'run1'), '--out', str(tmp_path / 'report')]) == 0
    m = json.loads((tmp_path / 'report' / 'run1' / 'metrics.json').read_text())
    for key in ('settling_time_s', 'tv_force', 'force_std_at_rest_n', 'max_abs_force_at_rest_n', 'max_abs_cart_m'):
        assert m[key] == pytest.approx(offline.metrics[key], rel=1e-9, abs=1e-9), key

    # determinism: the second run's messages are the first one's, byte for byte, on every recorded topic
    # (only the recorder's receipt times and the MCAP chunking, both on the wall clock, may differ)
    one, two = by_topic(tmp_path / 'run1'), by_topic(tmp_path / 'run2')
    for topic in TOPICS:
        assert len(one[topic]) == len(two[topic]) > 0, topic
        assert one[topic] == two[topic], f'{topic}: the two lockstep runs differ'


@pytest.mark.offline
@pytest.mark.timeout(120)
def test_lockstep_on_the_rig_s_encoders_with_its_identified_model_equals_the_offline_experiment(launch, tmp_path):
    """
    Run the per-rig configuration through the real nodes as dsmfnnc-experiment runs it.

    A hidden plant (I 0.12, B 6.5) on the rig's integer counts, the controller on the shipped config plus the file
    dsmfnnc-identify writes, with the model filter; the offline experiment with the same two files: the same states
    and forces within 1e-9.
    """
    seconds = 2.0
    traj = tmp_path / 'traj.csv'
    ident = identified_file(tmp_path)
    hidden = {'plant_params.I': 0.12, 'plant_params.B': 6.5}
    sim = launch('sim_plant', params_file=CONFIG / 'sim_plant.yaml',
                 params={**LOCKSTEP_SIM, **hidden, 'duration_s': seconds, 'trajectory_file': str(traj),
                         'sensor_model': 'rig', 'lockstep_start_delay_s': 0.5})
    ctl = launch('controller', params_file=CONFIG / 'controller.yaml',
                 params={**SIM_TIME_CONTROLLER, 'state_estimator': 'model'}, ros_args=['--params-file', str(ident)])
    assert sim.wait(60) == 0, sim.output()
    assert ctl.stop(signal.SIGINT) == 0, ctl.output()
    args = build_parser().parse_args(['--t-final', str(seconds), '--rate', str(RATE_HZ), '--substeps',
                                      str(OFFLINE_SUBSTEPS), '--sensor', 'rig', '--param', 'I=0.12', '--param', 'B=6.5',
                                      '--params-file', str(CONFIG / 'controller.yaml'), '--params-file', str(ident),
                                      '--gain', 'state_estimator=model'])
    plant, controller, x0, cfg = configure(args)
    assert controller.gains['model_params.I'] == 0.12 and controller.gains['model_params.m'] == 0.47
    offline = simulate(plant, controller, x0, cfg)
    rows = np.loadtxt(traj, delimiter=',', skiprows=1)            # after step k: t, x_(k+1), u_k, d
    assert len(rows) == len(offline.t) - 1
    np.testing.assert_allclose(rows[:, 1:5], offline.x[1:], rtol=0, atol=1e-9)
    np.testing.assert_allclose(rows[:, 5], offline.u[:-1], rtol=0, atol=1e-9)
    assert np.abs(offline.u).max() > 1.0                            # a run that did something


@pytest.mark.offline
@pytest.mark.timeout(120)
def test_a_model_far_off_says_warn_in_diagnostics_and_the_loop_settles_on_the_fallback(launch, probe, tmp_path):
    """
    Run the quiet model filter on a model whose wedge inertia is 1.6x the plant's, through the real nodes.

    Offline the filter alone never settles this rig; the health check hands the law the measured state within
    0.3 s: diagnostics say WARN with the reason and count the fallback, and the wedge settles.  The law is a rig's
    own configuration on that model (its equivalent control, the LQR's poles): on the fallback it goes model-free,
    and diagnostics say so and count the switch.
    """
    from dsmfnnc_ros.control.model import own_model_values
    from dsmfnnc_ros.models import make_plant
    own = {k: v for k, v in own_model_values(make_plant('seesaw_lagrange', I=0.24)).items()
           if not k.startswith('estimator') and k != 'state_estimator'}
    from diagnostic_msgs.msg import DiagnosticArray
    diags = probe.record('/diagnostics', DiagnosticArray)
    traj = tmp_path / 'traj.csv'

    def controller_reports():
        return [st for _t, arr in diags.snapshot() for st in arr.status if st.name.startswith('dsmfnnc_controller')]
    # the controller first, and its reports reaching the probe before the run (a fresh-clone CI once matched the
    # probe only after the 5 s lockstep run was over: it saw two reports, both after the fallback had ended)
    ctl = launch('controller', params_file=CONFIG / 'controller.yaml',
                 params={**SIM_TIME_CONTROLLER, 'state_estimator': 'model', 'estimator_accel_psd': [1e-9, 1e-9],
                         'model_params.I': 0.24, 'diagnostics_period_s': 0.1, **own})
    wait_until(controller_reports, 30, what="the controller's diagnostics at the probe")
    sim = launch('sim_plant', params_file=CONFIG / 'sim_plant.yaml',
                 params={**LOCKSTEP_SIM, 'duration_s': 5.0, 'trajectory_file': str(traj), 'sensor_model': 'rig',
                         'lockstep_start_delay_s': 0.5})
    assert sim.wait(60) == 0, sim.output()
    wait_until(lambda: any(diag_values(st).get('estimator_model_fallbacks', '0') not in ('0', '0.0')
                           for st in controller_reports()), 5, what='a counted fallback in diagnostics')
    assert ctl.stop(signal.SIGINT) == 0, ctl.output()
    warned = [st.message for st in controller_reports() if 'model filter off its model' in st.message]
    assert warned and 'does not fit' in warned[0], [st.message for st in controller_reports()][:10]
    assert 'the model-free fallback law' in warned[0]
    switches = max(int(diag_values(st).get('law_switches', '0')) for st in controller_reports())
    assert switches >= 1
    rows = np.loadtxt(traj, delimiter=',', skiprows=1)            # t, x, x_dot, theta, theta_dot, u, d
    last = rows[rows[:, 0] >= rows[-1, 0] - 1.0]
    assert np.abs(last[:, 1]).max() < 0.01 and np.abs(last[:, 3]).max() < 0.01, last[-1]


@pytest.mark.offline
@pytest.mark.timeout(120)
def test_lockstep_steps_on_the_tick_of_a_controller_at_another_rate(launch, tmp_path):
    """A controller at 300 Hz (a third of the sim's 1 kHz, not a divisor): one step per tick, as offline."""
    seconds, rate = 2.0, 300.0
    traj = tmp_path / 'traj.csv'
    sim = launch('sim_plant', params_file=CONFIG / 'sim_plant.yaml',
                 params={**LOCKSTEP_SIM, 'duration_s': seconds, 'trajectory_file': str(traj),
                         'lockstep_start_delay_s': 0.5})
    ctl = launch('controller', params_file=CONFIG / 'controller.yaml', params={**SIM_TIME_CONTROLLER, 'rate_hz': rate})
    assert sim.wait(60) == 0, sim.output()
    assert ctl.stop(signal.SIGINT) == 0, ctl.output()
    out = sim.output()
    assert 'stepping at 300 Hz (rate_hz of /dsmfnnc_controller), 7 RK4 steps' in out, out
    assert 'WARN' not in out and 'holding' not in out, out
    # 2 * 1000 / 300 = 6.7 -> 7 RK4 steps a tick: no coarser than the sim's real-time 0.5 ms
    args = build_parser().parse_args(['--t-final', str(seconds), '--rate', str(rate), '--substeps', '7'])
    plant, controller, x0, cfg = configure(args)
    offline = simulate(plant, controller, x0, cfg)
    rows = np.loadtxt(traj, delimiter=',', skiprows=1)            # after step k: t, x_(k+1), u_k, d
    assert len(rows) == len(offline.t) - 1
    np.testing.assert_allclose(rows[:, 0], offline.t[1:], rtol=0, atol=1e-9)
    # the tick period on the ROS clock is rclpy's int(1e9 / 300) ns, offline 1/300 s: dt differs by 1e-7
    np.testing.assert_allclose(rows[:, 1:5], offline.x[1:], rtol=0, atol=1e-6)
    np.testing.assert_allclose(rows[:, 5], offline.u[:-1], rtol=0, atol=1e-5)
    assert offline.metrics['settling_time_s'] is not None


@pytest.mark.timeout(60)
def test_lockstep_refuses_at_once_a_rate_the_controller_does_not_tick_at(launch):
    """
    The start delay is not waited for: the rates are compared once the controller answers.

    The delay is made long here (20 s, 3.5 s shipped): the controller's discovery alone took 3 s in a CI run (Fast DDS
    re-announces a participant every 3 s when its first announcements were missed), longer than the shipped delay.
    """
    sim = launch('sim_plant', params_file=CONFIG / 'sim_plant.yaml',
                 params={**LOCKSTEP_SIM, 'lockstep_rate_hz': 400.0, 'lockstep_start_delay_s': 20.0})
    launch('controller', params_file=CONFIG / 'controller.yaml', params=SIM_TIME_CONTROLLER)
    t0 = time.monotonic()
    assert sim.wait(30) == 1, sim.output()
    refused_s = time.monotonic() - t0
    out = sim.output()
    assert 'lockstep_rate_hz 400 Hz is not the rate_hz 500 Hz of /dsmfnnc_controller' in out, out
    assert 'starting at sim time' not in out
    print(f'refused {refused_s:.2f} s after the controller was started')
    assert refused_s < 10.0                  # discovery and one parameter request, not the 20 s start delay


@pytest.mark.timeout(120)
def test_lockstep_holds_and_says_so_when_the_controller_is_gone_and_resumes(launch, probe):
    from rosgraph_msgs.msg import Clock
    clock = probe.record('/clock', Clock)
    sim = launch('sim_plant', params_file=CONFIG / 'sim_plant.yaml',
                 params={**LOCKSTEP_SIM, 'lockstep_timeout_s': 0.5, 'lockstep_start_delay_s': 0.3})
    ctl = launch('controller', params_file=CONFIG / 'controller.yaml', params=SIM_TIME_CONTROLLER)
    wait_until(lambda: len(clock) > 500, 30, what='the lockstep run going')
    ctl.send(signal.SIGKILL)
    ctl.wait(10)
    wait_until(lambda: 'holding (controller gone?)' in sim.output(), 5, what='the sim saying it holds')
    held = clock.snapshot()[-1][1].clock
    time.sleep(1.0)
    assert clock.snapshot()[-1][1].clock == held                # sim time stands still (resent, not advanced)
    launch('controller', params_file=CONFIG / 'controller.yaml', params=SIM_TIME_CONTROLLER)
    wait_until(lambda: 'lockstep: commands again, resuming' in sim.output(), 30, what='the run resuming')
    n = len(clock)
    wait_until(lambda: len(clock) > n + 200, 10, what='sim time advancing again')
    assert sim.alive()


@pytest.mark.offline
@pytest.mark.timeout(300)
def test_a_hidden_plant_is_identified_from_a_recorded_lockstep_run_with_the_excitation_service(
        launch, probe, tmp_path):
    """
    The whole path a rig user takes, through the real nodes: record, ~/start_excitation, dsmfnnc-identify.

    sim_plant in lockstep with the rig's sensors (integer counts) and a plant the controller does not know
    (I 0.12, B 6.5); the controller on its shipped configuration; the excitation requested over its service once
    3 s of simulated time have passed; the bag alone gives I and B within 5 %.
    """
    from dsmfnnc_ros.experiments.identify import main as identify_main, read_identified
    from rosgraph_msgs.msg import Clock
    from std_srvs.srv import Trigger
    clock = probe.record('/clock', Clock)
    bag = tmp_path / 'ident'
    sim = launch('sim_plant', params_file=CONFIG / 'sim_plant.yaml',
                 params={**LOCKSTEP_SIM, 'duration_s': 25.0, 'sensor_model': 'rig', 'plant_params.I': 0.12,
                         'plant_params.B': 6.5})
    rec = launch('dsmfnnc-record', cli_args=['--out', str(bag)], ros_args=['-p', 'use_sim_time:=true'])
    wait_until(lambda: '/joint_states (' in rec.output(), 30, what='the recorder')
    launch('controller', params_file=CONFIG / 'controller.yaml', params=SIM_TIME_CONTROLLER)

    def sim_time_s():
        last = clock.snapshot()[-1][1].clock if len(clock) else None
        return last.sec + last.nanosec * 1e-9 if last is not None else 0.0
    wait_until(lambda: sim_time_s() >= 3.0, 60, what='3 s of simulated time')
    r = probe.call(Trigger, '/dsmfnnc_controller/start_excitation')
    assert r.success, r.message
    started = sim_time_s()
    assert sim.wait(120) == 0, sim.output()
    assert rec.stop(signal.SIGINT) == 0, rec.output()
    out = tmp_path / 'identified.yaml'
    assert identify_main([str(bag), '--out', str(out)]) == 0
    got, _ = read_identified(str(out))
    print(f'excitation from sim time {started:.2f} s; identified {({k: v["value"] for k, v in got.items()})}')
    assert got['I']['value'] == pytest.approx(0.12, rel=0.05), got['I']
    assert got['B']['value'] == pytest.approx(6.5, rel=0.05), got['B']
    assert got['m']['value'] == pytest.approx(0.46, rel=0.05), got['m']
