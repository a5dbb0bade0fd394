"""Closed-loop outcomes the control core must reach (issue 2), measured in simulation."""
import json
import subprocess
import sys

from dsmfnnc_ros.control import build_controller
from dsmfnnc_ros.experiments.presets import preset
from dsmfnnc_ros.experiments.simulate import SimConfig, simulate
from dsmfnnc_ros.models import make_plant
import numpy as np
import pytest

pytestmark = [pytest.mark.timeout(300), pytest.mark.offline]   # offline: see conftest.py


def run(plant_name, law='dsmfnnc', t_final=6.0, disturbance='none', **truth):
    nominal = make_plant(plant_name)
    plant = make_plant(plant_name, **truth)
    ctrl = build_controller(preset(plant_name, law, nominal.force_limit_n), model=nominal)
    res = simulate(plant, ctrl, plant.x0_paper(), SimConfig(t_final_s=t_final, disturbance=disturbance))
    assert np.all(np.abs(res.u) <= nominal.force_limit_n + 1e-9)
    return res.metrics


def test_paper_seesaw_paper_structure_settles_within_3s():
    g = preset('seesaw_paper', 'dsmfnnc', 10.0)
    assert g['main_pair'] == 1 and g['c1'] == 5.0 and g['z_max'] == 0.9425 and g['phi_z'] == 15.0
    m = run('seesaw_paper')
    assert m['stable'] and m['settling_time_s'] <= 3.0


def test_lagrangian_seesaw_dsmfnnc_within_2s_and_within_1_6_times_lqr():
    dsmfnnc = run('seesaw_lagrange', 'dsmfnnc')
    g = preset('seesaw_lagrange', 'lqr', 10.0)
    assert g['lqr_q'] == [100.0, 1.0, 100.0, 1.0] and g['lqr_r'] == 0.1
    lqr = run('seesaw_lagrange', 'lqr')
    assert dsmfnnc['stable'] and lqr['stable']
    assert dsmfnnc['settling_time_s'] <= 2.0
    assert dsmfnnc['settling_time_s'] <= 1.6 * lqr['settling_time_s']
    assert dsmfnnc['max_abs_cart_m'] < 0.4 and dsmfnnc['limit_violations'] == []


@pytest.mark.parametrize('I', [0.08, 0.15, 0.25])
@pytest.mark.parametrize('B', [2.0, 5.0, 10.0])
def test_same_gains_settle_over_the_inertia_friction_grid(I, B):  # noqa: E741
    m = run('seesaw_lagrange', I=I, B=B)
    assert m['stable'], m['limit_violations']
    assert m['settling_time_s'] <= 3.5


def test_settles_under_a_bounded_disturbance():
    m = run('seesaw_lagrange', disturbance='sin:0.5,3')
    assert m['stable'] and m['settling_time_s'] <= 3.5


def test_reference_lqr_fails_where_the_adaptive_law_does_not():
    """
    Check LQR designed on nominal does not settle at I = 0.08 with B <= 5.

    docs/control_law.md section 8.2: LQR designed on nominal does not settle at I = 0.08 with B <= 5 (the gap an
    adaptive law is for); DSMFNNC with the same gains does (previous tests).
    """
    assert not run('seesaw_lagrange', 'lqr', I=0.08, B=2.0)['stable']


@pytest.mark.parametrize('plant_name,t_final', [('cart_pole', 10.0), ('ball_beam', 10.0), ('tora', 40.0)])
def test_paper_plants_are_stabilised_from_the_papers_initial_state(plant_name, t_final):
    m = run(plant_name, t_final=t_final)
    assert m['stable'], m
    for name, st in m['states'].items():
        assert abs(st['final']) <= st['band']


def _cli(*args):
    return subprocess.run([sys.executable, '-m', 'dsmfnnc_ros.experiments.cli', *args], capture_output=True,
                          text=True, timeout=120)


def test_experiment_cli_writes_the_contracted_outputs(tmp_path):
    out = tmp_path / 'run'
    p = _cli('--plant', 'seesaw_lagrange', '--controller', 'dsmfnnc', '--x0', '0.25,0,-0.1745,0',
             '--t-final', '4', '--param', 'I=0.1', '--gain', 'c1=3.51', '--disturbance', 'sin:0.2,3',
             '--out', str(out))
    assert p.returncode == 0, p.stderr
    m = json.loads((out / 'metrics.json').read_text())
    for key in ('stable', 'settling_time_s', 'max_abs_force_n', 'tv_force', 'itae', 'max_abs_cart_m',
                'max_abs_angle_rad', 'limit_violations'):
        assert key in m
    assert m['stable'] and m['max_abs_force_n'] <= 10.0
    rows = (out / 'trajectory.csv').read_text().splitlines()
    assert rows[0].startswith('t,x,x_dot,theta,theta_dot,u,d,s1')
    assert len(rows) == 4 * 500 + 2
    assert (out / 'plot.png').stat().st_size > 10000


@pytest.mark.parametrize('args,needle', [
    (['--plant', 'moon'], '--plant'),
    (['--controller', 'pid'], '--controller'),
    (['--x0', '1,2,3'], '--x0'),
    (['--x0', '1,2,nan,4'], '--x0'),
    (['--param', 'I=abc'], '--param'),
    (['--param', 'Q=1'], 'unknown plant parameter'),
    (['--gain', 'c1=-2'], 'c1'),
    (['--gain', 'nope=1'], 'nope'),
    (['--gain', 'c1'], 'NAME=VALUE'),
    (['--disturbance', 'sin:a'], '--disturbance'),
    (['--t-final', '-1'], 't_final'),
    (['--t-final', 'x'], 't-final'),
    (['--x0', '-1,2,3'], 'expected 4'),                 # negative values reach our checks, not argparse's
    (['--noise', '-0.1,0,0,0'], 'noise_std must be'),
    (['--quantum', '-1,0,0,0'], 'position_quantum and'),
    (['--rate', '-5'], 'control_rate_hz'),
    (['--substeps', '-2'], 'physics_substeps'),
    (['--x0', '--plant', 'tora'], 'expected one argument'),   # a missing value is still reported
    (['--weights-in', '/nonexistent.npz'], 'weights'),
    (['--sensor', 'rig', '--quantum', '1e-3,0,0,0'], '--sensor rig'),
    (['--sensor', 'rig', '--plant', 'tora'], '--sensor rig'),
    (['--sensor', 'perfect'], '--sensor'),
])
def test_experiment_cli_bad_arguments_exit_nonzero_with_one_line(args, needle):
    p = _cli(*args)
    assert p.returncode != 0
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and 'Traceback' not in p.stderr
    assert needle in lines[0]


def test_experiment_cli_rig_sensor_shows_the_chatter_at_rest(tmp_path):
    """
    Check that --sensor rig shows the chatter at rest that exact states do not have.

    Integer counts and the bridge's velocity filter: the force chatters at rest where exact states leave it
    still (the baseline issue 8 starts from: results.md section 3).
    """
    at_rest = {}
    for sensor in ('exact', 'rig'):
        p = _cli('--sensor', sensor, '--t-final', '6', '--out', str(tmp_path / sensor))
        assert p.returncode == 0, p.stderr
        m = json.loads((tmp_path / sensor / 'metrics.json').read_text())
        assert m['stable'] and m['settling_time_s'] <= 1.5
        at_rest[sensor] = m['force_std_at_rest_n']
    assert at_rest['exact'] < 0.01 and at_rest['rig'] > 0.1, at_rest


def _summary(stdout):
    line = stdout.strip().splitlines()[-1]
    return line, dict(kv.split('=', 1) for kv in line.split(' -- ')[0].split() if '=' in kv)


def test_experiment_cli_takes_negative_values_as_written():
    from dsmfnnc_ros.experiments.cli import build_parser, join_negative_values, parse_args
    joined = join_negative_values(build_parser(), ['--x0', '-0.2,0,0.12,0', '--t-fin', '-1', '--quantum', '-1e-3,0,0,0',
                                                   '--noise=-1,0,0,0', '--delay', '--x0', '--plant', 'tora'])
    assert joined == ['--x0=-0.2,0,0.12,0', '--t-fin=-1', '--quantum=-1e-3,0,0,0', '--noise=-1,0,0,0', '--delay',
                      '--x0', '--plant', 'tora']
    args = parse_args(['--x0', '-0.2,0,0.12,0', '--noise', '-0.5,0,0,0', '--quantum', '-1,0,0,0', '--param', 'B=-1'])
    assert (args.x0, args.noise, args.quantum, args.param) == ('-0.2,0,0.12,0', '-0.5,0,0,0', '-1,0,0,0', ['B=-1'])
    spaced = _cli('--x0', '-0.2,0,0.12,0', '--t-final', '3')
    equals = _cli('--x0=-0.2,0,0.12,0', '--t-final=3')
    assert spaced.returncode == 0 and equals.returncode == 0, spaced.stderr + equals.stderr
    assert spaced.stdout == equals.stdout and _summary(spaced.stdout)[1]['stable'] == 'True'


def test_experiment_cli_default_duration_is_the_reproductions_per_plant():
    from dsmfnnc_ros.experiments import presets, reproduce
    from dsmfnnc_ros.experiments.cli import configure, parse_args
    assert reproduce.T_FINAL_S is presets.T_FINAL_S and set(presets.T_FINAL_S) == set(presets.PRESETS)
    for plant_name, t_final in presets.T_FINAL_S.items():
        assert configure(parse_args(['--plant', plant_name]))[3].t_final_s == t_final
    assert configure(parse_args(['--plant', 'tora', '--t-final', '7']))[3].t_final_s == 7.0   # explicit wins


@pytest.mark.parametrize('plant_name', ['tora', 'cart_pole'])
def test_experiment_cli_paper_plants_settle_with_the_default_duration(plant_name):
    """
    Check the paper plants settle within the default duration.

    tora settles at ~26.5 s and cart_pole at ~5.1 s: the old 5 s default reported both as unstable.
    """
    from dsmfnnc_ros.experiments.presets import T_FINAL_S
    p = _cli('--plant', plant_name)
    assert p.returncode == 0, p.stderr
    line, kv = _summary(p.stdout)
    assert kv['stable'] == 'True', line
    assert 5.0 < float(kv['settling_time_s']) < T_FINAL_S[plant_name] and 'not settled' not in line


def test_experiment_cli_says_not_settled_within_t_when_time_runs_out():
    p = _cli('--plant', 'tora', '--t-final', '5')
    assert p.returncode == 0, p.stderr
    line, kv = _summary(p.stdout)
    assert kv['stable'] == 'False' and kv['settling_time_s'] == 'none'
    assert 'not settled within 5 s' in line and 'violations=' not in line


def test_warm_start_resumes_learning_and_settles_faster():
    """The light, damped wedge, where the FNN has the most to learn: 3.21 s cold, 2.46 s warm."""
    from dsmfnnc_ros.experiments.reproduce import warm_start_runs
    first, second = warm_start_runs('seesaw_lagrange', {'I': 0.08, 'B': 10.0}, 2)
    assert first['stable'] and second['stable']
    assert second['settling_time_s'] < first['settling_time_s'] - 0.5


def _drive_outage_recovery_s(hold: bool, outage_s: float = 3.0, t_off: float = 6.0) -> tuple[float, float, float]:
    """
    Simulate the Lagrangian seesaw with a drive outage.

    Lagrangian seesaw from the paper's x0 with the shipped gains; the drive applies no force during
    [t_off, t_off + outage_s) while the controller keeps running on fresh states (a tripped drive
    waiting for a re-arm); ``hold`` = adaptation_hold during the outage, as the node does when the
    bridge reports the drive disabled.  Returns (settling time after the drive is back, K_hat at
    t_off, K_hat when the drive is back).
    """
    from dsmfnnc_ros.control import SIGNAL_NAMES
    from dsmfnnc_ros.experiments.metrics import joint_settling_time
    from dsmfnnc_ros.models.seesaw_lagrange import X0_PAPER
    plant = make_plant('seesaw_lagrange')
    t_on = t_off + outage_s
    r = simulate(plant, build_controller({}, model=plant), X0_PAPER,
                 SimConfig(t_final_s=t_on + 5.0, actuator_off=(t_off, t_on), hold_adaptation_when_off=hold))
    k_hat = r.signals[:, SIGNAL_NAMES.index('k_hat')]
    k_off, k_on = int(np.searchsorted(r.t, t_off)), int(np.searchsorted(r.t, t_on))
    after = slice(k_on, None)
    ts = joint_settling_time(r.t[after], [(r.x[after, 0], 0.01), (r.x[after, 2], np.radians(0.5))])
    return ts - t_on, k_hat[k_off - 1], k_hat[k_on - 1]       # K_hat as it was before those steps


def test_holding_the_adaptation_while_the_drive_is_off_keeps_it_and_recovers():
    """
    Check adaptation hold during a 3 s drive outage: nothing is learnt from forces not applied.

    A drive off for 3 s (the wedge falls onto its stop while the controller watches): learning from
    errors the force did not cause winds K_hat up.  Held, K_hat is the one before the outage and the re-armed loop
    settles within 2 s.  (With the gains shipped before issue 19 the wound-up loop overshot and took 0.5 s longer;
    with today's it recovers 1.27 s against 1.77 s held: the hold keeps the adaptation honest, not faster.)
    """
    held, k_off, k_on = _drive_outage_recovery_s(hold=True)
    running, _, k_on_running = _drive_outage_recovery_s(hold=False)
    print(f'recovery after a 3 s drive outage: {held:.2f} s with adaptation held, {running:.2f} s learning '
          f'throughout (K_hat {k_off:.2f} N before, {k_on_running:.2f} N after)')
    assert k_on == k_off and k_on_running > k_off
    assert held <= 2.0 and running <= 5.0
