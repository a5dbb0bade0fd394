"""
Closed loop in real time of sim_plant + controller, then the plant is killed.

sim_plant + controller, both with the shipped config, in closed loop in real time; then the plant
is killed and the controller must fall back to 0 N and report ERROR.
"""
from __future__ import annotations

import math
import signal
import time

from conftest import CONFIG, diag_values, latest_diag, wait_until
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from dsmfnnc_ros.experiments.metrics import joint_settling_time
import numpy as np
import pytest
from std_msgs.msg import Float64MultiArray

SETTLE_BOUND_S = 2.0 + 0.5          # control-core bound for seesaw_lagrange + the real-time slack
CART_BAND_M = 0.01
WEDGE_BAND_RAD = math.radians(0.5)


def settling_time(t, x, th):
    """Latest entry into the bands (cart within 1 cm and wedge within 0.5 deg, staying); None if never."""
    return joint_settling_time(t, [(x, CART_BAND_M), (th, WEDGE_BAND_RAD)])


def read_trajectory(path):
    """Return (rows, t, u, index of the first command, settling time) of a sim_plant trajectory; assert it settled."""
    data = np.loadtxt(path, delimiter=',', skiprows=1)
    t, x, th, u = data[:, 0], data[:, 1], data[:, 3], data[:, 5]
    first_cmd = int(np.nonzero(u != 0.0)[0][0])
    ts = settling_time(t[first_cmd:], x[first_cmd:], th[first_cmd:])
    assert ts is not None, f'not settled: final state {data[-1, 1:5]}'
    return data, t, u, first_cmd, ts


def test_settling_time_helper():
    t = np.arange(5.0)
    assert settling_time(t, np.array([1, 0.5, 0, 0, 0]), np.zeros(5)) == 2.0
    assert settling_time(t, np.array([0, 0, 0, 0, 1]), np.zeros(5)) is None
    assert settling_time(t, np.zeros(5), np.array([0.1, 0, 0.1, 0, 0])) == 3.0


@pytest.mark.timeout(120)
def test_closed_loop_settles_and_plant_loss_zeroes_force(launch, probe, tmp_path):
    traj = tmp_path / 'traj.csv'
    cmds = probe.record('/effort_controller/commands', Float64MultiArray)
    diags = probe.record('/diagnostics', DiagnosticArray)
    launch('controller', params_file=CONFIG / 'controller.yaml')
    wait_until(lambda: len(cmds) > 10, 30, what='controller running (0 N while waiting for states)')
    assert all(m.data[0] == 0.0 for _t, m in cmds.snapshot()), 'non-zero force without joint states'
    plant = launch('sim_plant', params_file=CONFIG / 'sim_plant.yaml', params={'trajectory_file': str(traj)})
    wait_until(lambda: any(m.data[0] != 0.0 for _t, m in cmds.snapshot()), 30, what='first non-zero command')
    time.sleep(5.0)
    # ---- stop the plant gracefully (it writes its trajectory) and check the loop
    assert plant.stop(signal.SIGINT) == 0, plant.output()
    data, t, u, first_cmd, ts = read_trajectory(traj)
    settle = ts - t[first_cmd]
    forces = np.array([m.data[0] for _t, m in cmds.snapshot()])
    print(f'closed loop: settled {settle:.3f} s after the first command (bound {SETTLE_BOUND_S} s); '
          f'max |u| {np.abs(forces).max():.3f} N; final state {data[-1, 1:5]}; sim ran {t[-1]:.2f} s')
    assert settle <= SETTLE_BOUND_S
    assert np.isfinite(forces).all()
    assert np.abs(forces).max() <= 10.0
    assert np.abs(u).max() <= 10.0
    assert t[-1] > 4.5          # the simulation ran in real time (it starts at the first command)
    # commands went to 0 N after the plant stopped, and diagnostics say ERROR
    wait_until(lambda: (st := latest_diag(diags, 'dsmfnnc_controller')) is not None
               and st.level == DiagnosticStatus.ERROR, 5, what='diagnostics ERROR after plant stop')
    assert cmds.snapshot()[-1][1].data[0] == 0.0


# Slack on the stale reaction seen on the wire (last joint state the plant sent -> first 0 N the probe
# received, both DDS timestamps taken in the middleware, so the probe's own scheduling is not in it) over
# the state_timeout_s + 2 periods: two loopback DDS hops (< 1 ms each) and the delay before the
# controller's executor takes the plant's last state, which on this 2-core machine shared with another
# test run can be one scheduler latency period (CFS: 6-24 ms).  Same figure as test_controller_node.py.
WIRE_SLACK_S = 0.030
KILL_UPPER_S = 5.0                  # SIGKILL: Fast DDS was seen to stall the controller 1-3 s; a hang fails


@pytest.mark.timeout(120)
@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGKILL], ids=['SIGTERM', 'SIGKILL'])
def test_stopped_plant_commands_zero_within_timeout(launch, probe, sig):
    """
    Stop the plant and check the controller falls back to 0 N in time.

    Stop the plant (SIGTERM: it leaves the DDS graph cleanly; SIGKILL: it vanishes).  Asserted: the
    controller's own measure (receipt of the last state to the first 0 N published, in /diagnostics) and
    the wire's (DDS source time of the plant's last joint state to the DDS receipt of the first 0 N by the
    probe) within state_timeout_s + 2 periods (+ WIRE_SLACK_S on the wire); the stream ends in 0 N,
    diagnostics ERROR.  SIGKILL: the same, but the timing only within KILL_UPPER_S (see below).
    """
    from sensor_msgs.msg import JointState
    cmds = probe.record('/effort_controller/commands', Float64MultiArray, with_info=True)
    states = probe.record('/joint_states', JointState, with_info=True)
    diags = probe.record('/diagnostics', DiagnosticArray)
    launch('controller', params_file=CONFIG / 'controller.yaml')
    plant = launch('sim_plant', params_file=CONFIG / 'sim_plant.yaml')
    wait_until(lambda: any(m.data[0] != 0.0 for _t, m in cmds.snapshot()), 30, what='closed loop running')
    # the probe needs its own match with the plant (discovery may lag under load) to see the last state
    wait_until(lambda: len(states) > 0, 10, what='joint states at the probe')
    time.sleep(1.0)
    plant.send(sig)
    plant.wait(10)
    bound = 0.05 + 2 / 500.0
    st = wait_until(lambda: (st := latest_diag(diags, 'dsmfnnc_controller')) is not None
                    and st.level == DiagnosticStatus.ERROR and st, 5 + KILL_UPPER_S,
                    what='diagnostics ERROR after plant stop')
    internal = float(diag_values(st)['last_stale_reaction_ms']) * 1e-3
    # the probe may still be working through a backlog: wait for the stream to end in 0 N
    wait_until(lambda: (c := cmds.snapshot()) and c[-1][0] > time.monotonic() - 0.05 and c[-1][1].data[0] == 0.0,
               5, what='0 N commands')
    sent = states.snapshot_dds()
    assert sent, 'the probe recorded no joint states'
    t_sent = sent[-1][0]
    after = [(r, m.data[0]) for _s, r, m in cmds.snapshot_dds() if r >= t_sent]
    i = len(after)
    while i > 0 and after[i - 1][1] == 0.0:
        i -= 1
    assert i < len(after), after[-5:]
    wire = (after[i][0] - t_sent) * 1e-9
    print(f'plant {signal.Signals(sig).name}: controller published 0 N {internal * 1e3:.1f} ms after the last state; '
          f'on the wire {wire * 1e3:.1f} ms from the last state sent to the first 0 N received '
          f'(bound {bound * 1e3:.0f} ms, + {WIRE_SLACK_S * 1e3:.0f} ms on the wire)')
    if sig == signal.SIGKILL:
        # Fast DDS was seen to block the controller's executor for whole seconds (1-3 s) in a few runs
        # right after a peer vanished; the bound is kept for the clean stop, the kill must still
        # end in 0 N and ERROR, and within KILL_UPPER_S, so that a hang fails.
        assert internal <= KILL_UPPER_S
        assert wire <= KILL_UPPER_S
        return
    assert internal <= bound
    assert wire <= bound + WIRE_SLACK_S


# The quiet model filter as dsmfnnc-identify's file sets it, on integer encoder counts (docs/estimators.md): offline
# the force at rest has std 0.017 N on the nominal seesaw; through ROS in real time it must stay as quiet - issue
# 19's bound for this path, 0.08 N std.  It was 0.22-0.36 N (q_F 10, phi1 0.2) until sim_plant stamped its states
# with their sample times and applied each command from its arrival (docs/estimators.md); now 0.017 N.
QUIET = {'state_estimator': 'model', 'estimator_accel_psd': [1e-9, 1e-9], 'estimator_force_psd_n2s': 1e-3}
AT_REST_STD_BOUND_N = 0.08          # issue 19: real-time sim_plant with rig sensing (measured 0.017)
AT_REST_MAX_BOUND_N = 0.5


@pytest.mark.timeout(120)
def test_closed_loop_on_encoder_counts_is_quiet_at_rest(launch, probe, tmp_path):
    traj = tmp_path / 'traj.csv'
    diags = probe.record('/diagnostics', DiagnosticArray)
    launch('controller', params_file=CONFIG / 'controller.yaml', params=QUIET)
    plant = launch('sim_plant', params_file=CONFIG / 'sim_plant.yaml',
                   params={'trajectory_file': str(traj), 'sensor_model': 'rig'})
    wait_until(lambda: latest_diag(diags, 'dsmfnnc_controller') is not None, 30, what='controller diagnostics')
    # the window opens on the plant's release (its first command): the two may take 3 s to match (a lost DDS
    # announcement is repeated after 3 s)
    wait_until(lambda: 'released' in plant.output(), 30, what="the plant's release")
    time.sleep(8.0)
    assert plant.stop(signal.SIGINT) == 0, plant.output()
    data, t, u, first_cmd, ts = read_trajectory(traj)
    rest = t >= max(ts, t[first_cmd] + 3.0)
    assert rest.sum() > 500, f'{rest.sum()} samples at rest'
    std, peak = float(u[rest].std()), float(np.abs(u[rest]).max())
    print(f'encoder counts over ROS, model filter: settled {ts - t[first_cmd]:.2f} s, at rest std {std:.4f} N, '
          f'max |F| {peak:.3f} N over {t[rest][-1] - t[rest][0]:.1f} s')
    assert std <= AT_REST_STD_BOUND_N and peak <= AT_REST_MAX_BOUND_N
    reports = [diag_values(st) for _t, arr in diags.snapshot() for st in arr.status
               if st.name.startswith('dsmfnnc_controller') and 'estimator_position_steps_wedge' in diag_values(st)]
    assert reports and all(v['state_estimator'] == 'model' for v in reports)
    # whole counts: the rig's scales and the controller's agree, and the diagnostics say so (in every report whose
    # window saw the wedge move: at rest the loop may hold it on one count for a whole report)
    moved = [v for v in reports if float(v['estimator_position_steps_wedge']) > 0]
    assert moved and all(float(v['estimator_step_divisor_counts_wedge']) == 1.0 for v in moved)


@pytest.mark.timeout(120)
def test_a_mis_set_encoder_scale_shows_in_the_controller_diagnostics(launch, probe):
    # the rig's wedge encoder has 16384 counts/rev; the controller is told twice that: every real count is two
    # counts of the assumed resolution, which the diagnostics must say at once (WARN, in words)
    from dsmfnnc_ros.models.sensor import WEDGE_COUNTS_PER_RAD
    diags = probe.record('/diagnostics', DiagnosticArray)
    launch('controller', params_file=CONFIG / 'controller.yaml',
           params={'state_estimator': 'kinematic', 'wedge_counts_per_rad': 2 * WEDGE_COUNTS_PER_RAD})
    # the WARN needs a window with motion (the transient): the probe must hear the controller before the plant
    # moves - a late DDS match (one lost participant announcement: 3 s) had it miss the transient half the time
    wait_until(lambda: latest_diag(diags, 'dsmfnnc_controller'), 30, what="the controller's diagnostics")
    launch('sim_plant', params_file=CONFIG / 'sim_plant.yaml', params={'sensor_model': 'rig'})

    def warned():
        st = latest_diag(diags, 'dsmfnnc_controller')
        return st if st is not None and st.level == DiagnosticStatus.WARN and 'steps of' in st.message else None
    st = wait_until(warned, 20, what='a WARN on the encoder scale')
    values = diag_values(st)
    print(f'{st.message}; {[(k, v) for k, v in values.items() if k.startswith("estimator_")]}')
    assert 'wedge positions move in steps of 2 counts' in st.message
    assert values['state_estimator'] == 'kinematic'
    assert float(values['estimator_step_divisor_counts_wedge']) == 2.0
    # the cart's scale is right: whole counts with the divisor 1, though a window of the fast start may hold no
    # step of a single count (that gave a false 'cart positions move in steps of 2 counts' before the divisor)
    assert 'cart positions' not in st.message, st.message
    assert float(values['estimator_position_steps_cart']) < 20 or \
        float(values['estimator_step_divisor_counts_cart']) == 1.0, values
