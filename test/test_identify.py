"""
dsmfnnc-identify: the seesaw's physical parameters from recorded closed-loop runs.

The runs are offline closed loops with the rig's sensing path (``RigSensor``: integer encoder counts at 1 kHz, the
CAN latency, the 2 ms actuation delay) written into a bag as the nodes publish them: joint states (the counts as
positions, the bridge's velocities) stamped with their encoder frame's time, one command per tick.  The fit sees
what a rig's recorder sees and nothing of the hidden plant.
"""
from __future__ import annotations

import math

from dsmfnnc_ros.control import build_controller
from dsmfnnc_ros.experiments.identify import IdentifyError, main as identify_main, read_record
from dsmfnnc_ros.experiments.simulate import SimConfig, simulate
from dsmfnnc_ros.models import make_plant
from dsmfnnc_ros.models.sensor import RIG_ACTUATION_DELAY_S, RIG_MEASUREMENT_LATENCY_S, RigSensor
from dsmfnnc_ros.record.bag import BagWriter
import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
import yaml

T0_NS = 1_700_000_000_000_000_000


class RecordingSensor:
    """The rig sensor, remembering every sample the controller got (what the bridge would have published)."""

    def __init__(self, inner):
        self.inner = inner
        self.samples = []              # (stamp_s, measured state)

    def observe(self, t, x):
        self.inner.observe(t, x)

    @property
    def stamp_s(self):
        return self.inner.stamp_s

    def measure(self, x):
        y = self.inner.measure(x)
        self.samples.append(None if y is None else (self.inner.stamp_s, y.copy()))     # one per tick
        return y


def rig_run(t_final_s=23.0, excitation_at_s=3.0, x0=None, gains=None, **plant):
    """
    Run a closed loop on the rig's sensing path; return (run, sensor samples).

    The paper's start (x = 0.25 m, theta = -10 deg), then from ``excitation_at_s`` the controller's identification
    excitation with its defaults (multisine, 1 N peak, 0.2-3 Hz) until the end.
    """
    p = make_plant('seesaw_lagrange', **plant)
    sensor = RecordingSensor(RigSensor.for_plant(p, latency_s=RIG_MEASUREMENT_LATENCY_S))
    cfg = SimConfig(t_final_s=t_final_s, sensor=sensor, actuation_delay_s=RIG_ACTUATION_DELAY_S,
                    excitation_at_s=excitation_at_s)
    run = simulate(p, build_controller(gains or {}), p.x0_paper() if x0 is None else x0, cfg)
    return run, sensor.samples


def write_rig_bag(path, run, samples):
    """Joint states at their frame's stamp (received 0.3 ms later), each tick's command 0.5 ms after its tick."""
    w = BagWriter(path)
    w.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
    w.add_topic('/effort_controller/commands', 'std_msgs/msg/Float64MultiArray')
    for k, t in enumerate(run.t):
        t_ns = T0_NS + int(round(t * 1e9))
        if samples[k] is not None:
            stamp_s, y = samples[k]
            s_ns = T0_NS + int(round(stamp_s * 1e9))
            js = JointState(name=['cart_joint', 'wedge_joint'], position=[y[0], y[2]], velocity=[y[1], y[3]])
            js.header.stamp.sec, js.header.stamp.nanosec = divmod(s_ns, 1_000_000_000)
            w.write('/joint_states', t_ns - 100_000, serialize_message(js))
        w.write('/effort_controller/commands', t_ns + 500_000, serialize_message(Float64MultiArray(data=[run.u[k]])))
    w.close()


HIDDEN = [{'I': 0.08, 'B': 2.0, 'm': 0.40}, {'I': 0.15, 'B': 5.0, 'm': 0.46}, {'I': 0.25, 'B': 10.0, 'm': 0.55},
          {'I': 0.11, 'B': 8.0, 'm': 0.50, 'mu': 0.05}]


@pytest.mark.parametrize('hidden', HIDDEN, ids=[f'I{h["I"]}-B{h["B"]}' for h in HIDDEN])
def test_parameters_of_hidden_plants_recovered_within_5_percent(tmp_path, hidden):
    run, samples = rig_run(**hidden)
    write_rig_bag(tmp_path / 'run', run, samples)
    out = tmp_path / 'identified.yaml'
    code = identify_main([str(tmp_path / 'run'), '--out', str(out)])
    assert code == 0
    got = yaml.safe_load(out.read_text())
    print({k: v['value'] for k, v in got.items()})
    truth = {**make_plant('seesaw_lagrange').params.__dict__, **hidden}
    for name in ('I', 'B', 'm'):
        assert got[name]['value'] == pytest.approx(hidden[name], rel=0.05), (name, got[name])
        lo, hi = got[name]['ci95']
        assert lo < got[name]['value'] < hi
    for name, est in got.items():        # every other one: near the truth, or said to be not identified
        if est['value'] is None:
            assert 'not' in est['reason'] or 'ci95' in est['reason']
        else:
            assert est['value'] == pytest.approx(truth[name], rel=0.2), (name, est)
    assert '# held: r1=0.121, g=9.81, M=1.41' in out.read_text()


def test_a_run_without_excitation_names_what_it_cannot_identify(tmp_path, capsys):
    """The paper's transient alone: what the fit cannot determine has no number, and the reason names the signal."""
    run, samples = rig_run(t_final_s=8.0, excitation_at_s=None, I=0.2, B=4.0)
    write_rig_bag(tmp_path / 'run', run, samples)
    out = tmp_path / 'identified.yaml'
    code = identify_main([str(tmp_path / 'run'), '--out', str(out)])
    got = yaml.safe_load(out.read_text())
    err = capsys.readouterr().err
    missing = [name for name, est in got.items() if est['value'] is None]
    print({k: v['value'] for k, v in got.items()}, missing)
    assert missing, 'an 8 s transient should not determine every parameter'
    for name in missing:
        assert f'WARNING {name}: not identified' in err
        assert 'the run does not excite it enough' in got[name]['reason']
    truth = {'I': 0.2, 'B': 4.0, 'm': 0.46, 'mu': 0.02, 'r2': 0.095}
    for name, est in got.items():        # no confident wrong number
        if est['value'] is not None:
            assert est['value'] == pytest.approx(truth[name], rel=0.2), (name, est)
    assert code == (0 if len(missing) < len(got) else 3)


def test_a_trajectory_csv_of_dsmfnnc_experiment_gives_the_plant_and_the_actuation_delay(tmp_path):
    """dsmfnnc-experiment --sensor can --excitation-at: the true states (CSV) and the 2 ms drive delay."""
    from dsmfnnc_ros.experiments.cli import main as experiment_main
    assert experiment_main(['--sensor', 'can', '--param', 'I=0.2', '--param', 'B=3', '--excitation-at', '3',
                            '--t-final', '23', '--out', str(tmp_path / 'exp')]) == 0
    assert identify_main([str(tmp_path / 'exp' / 'trajectory.csv'), '--out', str(tmp_path / 'id.yaml')]) == 0
    got = yaml.safe_load((tmp_path / 'id.yaml').read_text())
    for name, value in {'I': 0.2, 'B': 3.0, 'm': 0.46, 'mu': 0.02, 'r2': 0.095}.items():
        assert got[name]['value'] == pytest.approx(value, rel=0.01), (name, got[name])
    assert 'the force acts 0.00200 s after it is recorded' in (tmp_path / 'id.yaml').read_text()


def test_known_parameters_are_held_and_reported(tmp_path):
    run, samples = rig_run(I=0.12, B=6.0)
    write_rig_bag(tmp_path / 'run', run, samples)
    out = tmp_path / 'id.yaml'
    assert identify_main([str(tmp_path / 'run'), '--known', 'm=0.46', '--out', str(out)]) == 0
    got = yaml.safe_load(out.read_text())
    assert 'm' not in got
    assert got['I']['value'] == pytest.approx(0.12, rel=0.05) and got['B']['value'] == pytest.approx(6.0, rel=0.05)
    assert 'm=0.46' in out.read_text().splitlines()[1]


@pytest.mark.parametrize('args,reason', [
    (['{missing}'], 'no such file or directory'),
    (['{csv_no_theta}'], 'no column(s) theta'),
    (['{bag_no_commands}'], 'no commands on /effort_controller/commands'),
    (['{csv}', '--known', 'Q=1'], '--known Q: not a parameter identification knows'),
    (['{csv}', '--known', 'I=nan'], '--known I=nan: not a finite number'),
    (['{csv}', '--known', 'I'], '--known I: expected NAME=VALUE'),
    (['{csv}', '--cutoff-hz', '400'], 'cutoff_hz 400 must be below 0.45 x the sample rate'),
    (['{csv_stray}'], 'stray time stamps'),
    (['{csv_repeated}'], 'distinct sample times, too few'),
    (['{csv}', '--known', 'm=0.46', '--known', 'B=5', '--known', 'I=0.1', '--known', 'mu=0.02', '--known',
      'r2=0.1'], 'nothing left to identify'),
])
def test_bad_input_gives_one_line_and_exit_1(tmp_path, capsys, args, reason):
    csv = tmp_path / 'run.csv'
    t = np.arange(0, 20, 0.002)
    np.savetxt(csv, np.column_stack([t, 0.01 * np.sin(t), np.zeros_like(t), 0.01 * np.cos(t), np.zeros_like(t),
                                     np.sin(3 * t), np.zeros_like(t)]),
               delimiter=',', header='t_s,x,x_dot,theta,theta_dot,u_n,d', comments='')
    no_theta = tmp_path / 'no_theta.csv'
    no_theta.write_text('t_s,x,u_n\n0,0,0\n')
    bag = tmp_path / 'states_only'
    w = BagWriter(bag)
    w.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
    for k in range(100):
        js = JointState(name=['cart_joint', 'wedge_joint'], position=[0.0, 0.0], velocity=[0.0, 0.0])
        js.header.stamp.sec = k
        w.write('/joint_states', T0_NS + k, serialize_message(js))
    w.close()
    stray = tmp_path / 'stray.csv'
    stray.write_text(csv.read_text() + '1.7e9,0,0,0,0,0,0\n')          # one wall-clock stamp in a sim-time run
    repeated = tmp_path / 'repeated.csv'
    repeated.write_text('t_s,x,x_dot,theta,theta_dot,u_n,d\n' + '1.0,0,0,0,0,0,0\n' * 50)
    paths = {'missing': tmp_path / 'nope', 'csv_no_theta': no_theta, 'bag_no_commands': bag, 'csv': csv,
             'csv_stray': stray, 'csv_repeated': repeated}
    code = identify_main([a.format(**paths) for a in args])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1
    assert len(err) == 1 and reason in err[0], err


def test_read_record_of_a_bag_relates_each_command_to_the_state_it_answers(tmp_path):
    run, samples = rig_run(t_final_s=2.0, excitation_at_s=None)
    write_rig_bag(tmp_path / 'run', run, samples)
    rec = read_record(tmp_path / 'run')
    first = next(k for k, sample in enumerate(samples) if sample is not None)   # commands before any state: none
    assert rec.plant == 'seesaw_lagrange' and rec.u.size == run.u.size - first
    assert np.array_equal(rec.u, run.u[first:])
    assert math.isclose(rec.u_start[1] - rec.u_start[0], 0.002, abs_tol=1e-9)
    with pytest.raises(IdentifyError, match='no such file'):
        read_record(tmp_path / 'absent.mcap')
