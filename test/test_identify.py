"""
dsmfnnc-identify: the seesaw's physical parameters from recorded closed-loop runs.

The runs are offline closed loops with the rig's sensing path (``RigSensor``: integer encoder counts at 1 kHz, the
CAN latency, the 2 ms actuation delay) written into a bag as the nodes publish them: joint states (the counts as
positions, the bridge's velocities) stamped with their encoder frame's time, one command per tick.  The fit sees
what a rig's recorder sees and nothing of the hidden plant.
"""
from __future__ import annotations

import math
from pathlib import Path

from dsmfnnc_ros.control import build_controller
from dsmfnnc_ros.control.model import lqr_sliding_poles
from dsmfnnc_ros.experiments.identify import (identify, IdentifyError, main as identify_main, read_identified,
                                              read_record, REQUIRED)
from dsmfnnc_ros.experiments.simulate import SimConfig, simulate
from dsmfnnc_ros.models import make_plant
from dsmfnnc_ros.models.sensor import RIG_ACTUATION_DELAY_S, RIG_MEASUREMENT_LATENCY_S, RigSensor
from dsmfnnc_ros.params.files import controller_values_from_files, read_params_file
from dsmfnnc_ros.record.bag import BagWriter
import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

pytestmark = pytest.mark.offline   # judges nothing by the wall clock (conftest.py)

T0_NS = 1_700_000_000_000_000_000
CONFIG_DIR = Path(__file__).resolve().parents[1] / 'config'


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
    got, held = read_identified(str(out))
    print({k: v['value'] for k, v in got.items()})
    truth = {**make_plant('seesaw_lagrange').params.__dict__, **hidden}
    for name in ('I', 'B', 'm'):
        assert got[name]['value'] == pytest.approx(hidden[name], rel=0.05), (name, got[name])
        lo, hi = got[name]['ci95']
        assert lo < got[name]['value'] < hi
    assert {'B', 'I', 'm', 'r2'} <= set(got)          # the file is written only when these have a value
    for name, est in got.items():
        assert est['value'] == pytest.approx(truth[name], rel=0.2), (name, est)
    assert held == {'r1': 0.121, 'g': 9.81, 'M': 1.41}
    if 'mu' not in got:                             # too small to identify: a comment, the loaded config keeps it
        assert '# model_params.mu: not identified' in out.read_text()
    # beside the model: the law on it, its poles the LQR's on the identified model, every value read back typed
    values = read_params_file(str(out), 'dsmfnnc_controller')
    model = make_plant('seesaw_lagrange', **{k: v['value'] for k, v in got.items()}, **held)
    assert values['equivalent_control'] == 'model' and values['surface_design'] == 'model'
    assert values['sliding_poles_per_s'] == lqr_sliding_poles(model, [100.0, 1.0, 100.0, 1.0], 0.1)
    assert values['estimator_force_psd_n2s'] == 1e-5 and values['estimator_accel_psd'] == [1e-9, 1e-9]


def test_a_run_without_excitation_names_what_it_cannot_identify(tmp_path, capsys):
    """
    Name what the paper's transient alone cannot determine, and write no file.

    What the fit cannot determine has no number, the reason names the signal, and no parameter file is written (a
    controller must not load a model with a guessed value).
    """
    run, samples = rig_run(t_final_s=8.0, excitation_at_s=None, I=0.2, B=4.0)
    write_rig_bag(tmp_path / 'run', run, samples)
    out = tmp_path / 'identified.yaml'
    code = identify_main([str(tmp_path / 'run'), '--out', str(out)])
    err = capsys.readouterr().err
    res = identify(read_record(tmp_path / 'run'))
    missing = [name for name, est in res.estimates.items() if est.value is None]
    print({k: v.value for k, v in res.estimates.items()}, missing)
    assert missing, 'an 8 s transient should not determine every parameter'
    for name in missing:
        assert f'WARNING {name}: not identified' in err
        assert 'the run does not excite it enough' in res.estimates[name].reason
    # the wedge's inertia and instability stand or fall together (r2 0.154 +- 0.02 once, I unidentified)
    assert (res.estimates['I'].value is None) == (res.estimates['r2'].value is None), res.estimates
    truth = {'I': 0.2, 'B': 4.0, 'm': 0.46, 'mu': 0.02, 'r2': 0.095}
    for name, est in res.estimates.items():        # no confident wrong number
        if est.value is not None:
            assert est.value == pytest.approx(truth[name], rel=0.2), (name, est)
    required = [name for name in missing if name in REQUIRED]
    assert required, 'the transient alone should leave I or r2 undetermined'
    assert code == 3 and not out.exists()
    assert f'--out {out} not written: {", ".join(required)} not identified' in err and '--known NAME=VALUE' in err


EXCITED_RIG = ['--sensor', 'can', '--param', 'I=0.2', '--param', 'B=3']


@pytest.fixture(scope='module')
def excited_rig_identified(tmp_path_factory):
    """dsmfnnc-experiment of a rig (I 0.2, B 3) with the excitation from 3 s, and dsmfnnc-identify --out of its CSV."""
    from dsmfnnc_ros.experiments.cli import main as experiment_main
    tmp = tmp_path_factory.mktemp('excited')
    assert experiment_main(EXCITED_RIG + ['--excitation-at', '3', '--t-final', '23', '--out', str(tmp / 'exp')]) == 0
    assert identify_main([str(tmp / 'exp' / 'trajectory.csv'), '--out', str(tmp / 'id.yaml')]) == 0
    return tmp / 'id.yaml'


def test_a_trajectory_csv_of_dsmfnnc_experiment_gives_the_plant_and_the_actuation_delay(excited_rig_identified):
    """dsmfnnc-experiment --sensor can --excitation-at: the true states (CSV) and the 2 ms drive delay."""
    got, _ = read_identified(str(excited_rig_identified))
    for name, value in {'I': 0.2, 'B': 3.0, 'm': 0.46, 'mu': 0.02, 'r2': 0.095}.items():
        assert got[name]['value'] == pytest.approx(value, rel=0.01), (name, got[name])
    loaded = controller_values_from_files([str(excited_rig_identified)])
    assert loaded['estimator_actuation_delay_s'] == pytest.approx(0.002, abs=1e-9)


def test_dsmfnnc_experiment_runs_the_identified_file_as_the_node_loads_it(tmp_path, capsys, excited_rig_identified):
    """
    Run the model estimator on the identified model: faster and as quiet as the 0.05 N target at rest.

    The rig (I 0.2, B 3) identified from its own excited run; then the same rig from the paper's start with the quiet
    model filter (docs/estimators.md: q_a = 1e-9), once on the shipped config alone (the nominal model, I 0.15, the
    filter asked for) and once with the identified file after it, as the node would load them (the file asks for it).
    """
    from dsmfnnc_ros.experiments.cli import main as experiment_main
    import json
    rig = EXCITED_RIG
    ident = excited_rig_identified
    shipped = str(CONFIG_DIR / 'controller.yaml')
    runs = {}
    # the identified file switches the quiet filter on by itself: the pair is the rig's whole configuration
    for name, files, gains in (('nominal', [shipped], ['state_estimator=model', 'estimator_accel_psd=1e-9,1e-9']),
                               ('identified', [shipped, str(ident)], [])):
        args = rig + [a for f in files for a in ('--params-file', f)] + [a for g in gains for a in ('--gain', g)]
        args += ['--t-final', '10', '--out', str(tmp_path / name)]
        assert experiment_main(args) == 0
        runs[name] = m = json.loads((tmp_path / name / 'metrics.json').read_text())
        assert m['stable'], (name, m)
    print({k: (m['settling_time_s'], m['force_std_at_rest_n'], m['max_abs_force_at_rest_n']) for k, m in runs.items()})
    ident_run, nominal_run = runs['identified'], runs['nominal']
    assert ident_run['settling_time_s'] < 0.75 * nominal_run['settling_time_s']        # here 1.81 s against 2.95 s
    assert ident_run['force_std_at_rest_n'] <= 0.05 and ident_run['max_abs_force_at_rest_n'] <= 0.3
    capsys.readouterr()
    bad = tmp_path / 'bad.yaml'
    bad.write_text('dsmfnnc_controller:\n  ros__parameters:\n    model_params.I: -1.0\n')
    assert experiment_main(['--params-file', str(bad)]) != 0
    err = capsys.readouterr().err.strip()
    assert 'model_params.I' in err and '\n' not in err, err


def test_known_parameters_are_held_and_reported(tmp_path):
    """
    Hold m; identify I, B and r2 from a run whose transient lands the wedge on its stop (at 0.33 s).

    The impact's acceleration, smeared by the zero-phase filter into the samples beside it, is left out with the
    filter's memory either side: without that I was not identified on this run (ci95 +-24 %) and r2 5 % off.
    """
    run, samples = rig_run(I=0.12, B=6.0)
    assert any(name == 'tilt_stop' for _, name in run.contacts)
    write_rig_bag(tmp_path / 'run', run, samples)
    out = tmp_path / 'id.yaml'
    assert identify_main([str(tmp_path / 'run'), '--known', 'm=0.46', '--out', str(out)]) == 0
    got, held = read_identified(str(out))
    assert 'm' not in got and held['m'] == 0.46
    assert got['I']['value'] == pytest.approx(0.12, rel=0.01) and got['B']['value'] == pytest.approx(6.0, rel=0.01)
    assert got['r2']['value'] == pytest.approx(0.095, rel=0.02)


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
