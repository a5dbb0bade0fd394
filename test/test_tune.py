"""
dsmfnnc-tune: robust gains for a box of plant parameters, from the pole-placement design and an optuna study.

Small studies (a handful of candidates, short runs) so the suite stays quick; what is checked is what a user relies
on: the written file is a complete controller parameter file the node loads as it is, its figures are those of the
gains it holds, the first candidate is the shipped gain set (the result never scores worse on the tuning batch), the
same command resumes the study, the result is the same through a Dask cluster, and every bad input is one line.
"""
from __future__ import annotations

import json
import math

from conftest import identified_file, wait_until
from dsmfnnc_ros.control.model import design_surface, make_model
from dsmfnnc_ros.experiments.batch import BatchCase, simulate_batch
from dsmfnnc_ros.experiments.tune import (box_cases, box_from_identified, Evaluation, evaluation_of, gains_from_point,
                                          main, parse_box, point_of_gains, read_gains_file, Scoring, shipped_gains,
                                          TuneError, TuneSettings)
from dsmfnnc_ros.models import make_plant
from dsmfnnc_ros.params import CONTROLLER_PARAMS, CONTROLLER_SPECS, defaults, NODE_PARAMS, validate
from dsmfnnc_ros.params.files import read_params_file
import numpy as np
import pytest
import yaml

pytestmark = pytest.mark.offline   # judges nothing by the wall clock (conftest.py)

SMALL = ['--param-box', 'I=0.12:0.18', '--param-box', 'B=4:6', '--t-final', '4', '--tune-draws', '6',
         '--draws', '12', '--quiet', '--seed', '3']


def tune(tmp_path, *extra, name='tuned.yaml'):
    out = tmp_path / name
    rc = main(SMALL + list(extra) + ['--out', str(out)])
    return rc, out


def test_the_pole_placement_point_of_the_shipped_gains_gives_them_back():
    A, B = make_plant('seesaw_lagrange').linearize()
    shipped = shipped_gains()
    point = point_of_gains(shipped, A, B)
    assert point['pole_pair_split'] < 0                 # the shipped sliding motion: one real pole and a complex pair
    again = gains_from_point(point, A, B)
    for name in ('c1', 'c2', 'phi_z', 'phi1', 'eta_theta_per_s', 'k_hat_init_n', 'fnn_s1_range', 'dead_zone'):
        assert again[name] == pytest.approx(shipped[name], rel=2e-3), name
    assert again['z_max'] == pytest.approx(shipped['z_max'], rel=5e-3)     # |k| phi_z, rounded to 3 digits when shipped
    assert (again['z_sign'], again['b1_sign']) == (shipped['z_sign'], shipped['b1_sign'])
    with pytest.raises(ValueError):
        gains_from_point({**point, 'pole_real_per_s': 0.0, 'pole_pair_per_s': 0.0}, A, B)


def test_a_study_writes_a_complete_parameter_file_whose_figures_are_its_own(tmp_path, capsys):
    rc, out = tune(tmp_path, '--trials', '5')
    assert rc == 0, capsys.readouterr().err
    doc = yaml.safe_load(out.read_text())
    values = doc['dsmfnnc_controller']['ros__parameters']
    assert set(values) == {s.name for s in CONTROLLER_PARAMS + NODE_PARAMS}      # every parameter, as shipped
    validate({k: v for k, v in values.items() if k in {s.name for s in CONTROLLER_PARAMS}})
    report = json.loads(out.with_suffix('.tune.json').read_text())
    tuned = report['tuned']['gains']
    assert {k: values[k] for k in tuned} == tuned
    assert all(values[k] == v for k, v in defaults().items() if k not in tuned)       # the rest is the shipped
    # the first candidate is the shipped gain set: the best never scores worse on the tuning batch
    assert report['best_score'] <= report['shipped_tuning_score']
    assert report['trials_done'] == 5
    # the verification figures are those of the written gains on the verification batch (seed + 1, no corners)
    cases = box_cases({'I': (0.12, 0.18), 'B': (4.0, 6.0)}, {'I': 0.15, 'B': 5.0}, 12, 4, False)
    again = evaluation_of(simulate_batch(cases, gains={**defaults(), **tuned}, sensor='rig', t_final_s=4.0).metrics)
    settled = [None if not math.isfinite(v) else v for v in again.settling_s]
    assert report['settling_s']['tuned'] == settled
    ver = report['tuned']['verification']
    assert ver['settling_max_s'] == (max(settled) if None not in settled else None)
    assert ver['settling_nominal_s'] == settled[0]
    md = out.with_suffix('.tune.md').read_text()
    assert '| settling, worst (s) |' in md and 'Reference LQR' in md
    assert out.with_suffix('.tune.png').stat().st_size > 1000
    printed = capsys.readouterr().out
    assert 'verification batch' in printed and f'written: {out}' in printed


def test_the_same_command_resumes_the_study(tmp_path, capsys):
    rc, out = tune(tmp_path, '--trials', '3')
    assert rc == 0
    capsys.readouterr()
    rc, out = tune(tmp_path, '--trials', '5')
    assert rc == 0
    err = capsys.readouterr().err
    assert 'resuming' in err and '3 candidates done' in err, err
    assert json.loads(out.with_suffix('.tune.json').read_text())['trials_done'] == 5
    # other settings: another study in the same file, from the start
    rc, _ = tune(tmp_path, '--trials', '2', '--chatter-weight', '2')
    assert rc == 0
    assert 'resuming' not in capsys.readouterr().err
    # nothing left to do: it reports again without searching
    rc, _ = tune(tmp_path, '--trials', '5')
    assert rc == 0 and '5 candidates done' in capsys.readouterr().err


@pytest.mark.timeout(240)
def test_a_dask_cluster_gives_the_local_result(tmp_path):
    distributed = pytest.importorskip('distributed')
    rc, local = tune(tmp_path, '--trials', '3', name='local.yaml')
    assert rc == 0
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  host='127.0.0.1') as cluster:
        rc, remote = tune(tmp_path, '--trials', '3', '--dask', cluster.scheduler_address, name='remote.yaml')
    assert rc == 0
    a = json.loads(local.with_suffix('.tune.json').read_text())
    b = json.loads(remote.with_suffix('.tune.json').read_text())
    assert a['tuned'] == b['tuned'] and a['settling_s'] == b['settling_s']
    rc, _ = tune(tmp_path, '--trials', '2', '--dask', 'tcp://127.0.0.1:9', name='x.yaml')
    assert rc == 1


def test_the_box_from_an_identification(tmp_path):
    ident = tmp_path / 'plant.yaml'
    ident.write_text(yaml.safe_dump({
        'm': {'value': 0.47, 'ci95': [0.465, 0.476]},
        'B': {'value': 6.0, 'ci95': [5.5, 6.4]},
        'I': {'value': 0.13, 'ci95': [0.12, 0.141]},
        'mu': {'value': None, 'ci95': None, 'reason': 'ci95 +-60 % of the estimate'}}))
    box, nominal, notes = box_from_identified(str(ident), ci_scale=2.0)
    assert box['B'] == pytest.approx((5.0, 6.8)) and box['I'] == pytest.approx((0.11, 0.152))
    assert nominal == {'m': 0.47, 'B': 6.0, 'I': 0.13}
    assert 'mu' not in box and len(notes) == 1 and 'mu was not identified' in notes[0] and '0.02' in notes[0]
    cases = box_cases(box, nominal, 5, 0, True)
    assert len(cases) == 1 + 8 + 5 and cases[0].plant_params == nominal
    for c in cases:
        for k, (lo, hi) in box.items():
            assert lo - 1e-12 <= c.plant_params[k] <= hi + 1e-12


@pytest.mark.parametrize('args, why', [
    (['--param-box', 'I=0.25:0.08'], 'min 0.25 > max 0.08'),
    (['--param-box', 'J=1:2'], "unknown parameter 'J'"),
    (['--param-box', 'I=0.1:nan'], 'not finite'),
    (['--param-box', 'I=0.1:x'], 'not a number'),
    (['--param-box', 'I'], 'expected NAME=LO:HI'),
    (['--param-box', 'I=-0.1:0.2'], 'low corner'),
    ([], 'no box'),
    (['--param-box', 'I=0.1:0.2', '--plant', 'cart_pole'], 'batch simulator'),
    (['--param-box', 'I=0.1:0.2', '--draws', '0'], '--draws 0'),
    (['--param-box', 'I=0.1:0.2', '--percentile', '120'], '--percentile'),
    (['--param-box', 'I=0.1:0.2', '--workers', '0'], '--workers'),
    (['--param-box', 'I=0.1:0.2', '--disturbance', 'bogus'], '--disturbance'),
    (['--param-box', 'I=0.1:0.2', '--from-identified', '/nonexistent.yaml'], 'No such file'),
    (['--param-box', 'I=0.1:0.2', '--trials', 'many'], 'invalid int value'),
])
def test_bad_input_is_one_line_and_exit_1(tmp_path, capsys, args, why):
    try:
        rc = main(args + ['--out', str(tmp_path / 'c.yaml')])
    except SystemExit as exc:          # argparse's own refusals
        rc = exc.code
    err = capsys.readouterr().err.strip()
    assert rc == 1
    assert err.startswith('dsmfnnc-tune: ') and why in err and '\n' not in err, err
    assert not (tmp_path / 'c.yaml').exists()


def test_bad_identification_files_and_an_unwritable_output(tmp_path, capsys):
    for text, why in (('[1, 2]', 'expected {name'), ('I: {value: 0.1, ci95: [0.2, 0.3]}', 'outside its ci95'),
                      ('K: {value: 1, ci95: [0, 2]}', "unknown parameter 'K'"),
                      ('I: {value: .inf, ci95: [0, 1]}', 'not finite'), ('I: [', 'not YAML')):
        f = tmp_path / 'i.yaml'
        f.write_text(text)
        with pytest.raises(TuneError, match=why.replace('[', r'\[').replace('{', r'\{')):
            box_from_identified(str(f))
    assert main(['--param-box', 'I=0.1:0.2', '--out', str(tmp_path / 'no' / 'c.yaml')]) == 1
    assert 'no such directory' in capsys.readouterr().err
    with pytest.raises(TuneError, match='min 2 > max 1'):
        parse_box(['B=2:1'])


@pytest.mark.timeout(90)
def test_the_controller_node_loads_the_written_file_as_it_is(tmp_path, launch, probe):
    rc, out = tune(tmp_path, '--trials', '3')
    assert rc == 0
    tuned = json.loads(out.with_suffix('.tune.json').read_text())['tuned']['gains']
    proc = launch('controller', params_file=out)
    wait_until(lambda: not proc.alive() or probe.get_state('dsmfnnc_controller') == 'active', 30,
               what='controller active')
    assert proc.alive(), proc.output()
    names = sorted(tuned)
    assert probe.get_params('dsmfnnc_controller', names) == [tuned[n] for n in names]


def test_the_box_from_the_file_dsmfnnc_identify_writes(tmp_path):
    box, nominal, notes = box_from_identified(str(identified_file(tmp_path)), ci_scale=2.0)
    assert box['I'] == pytest.approx((0.1176, 0.1224)) and box['B'] == pytest.approx((6.11, 6.89))
    assert nominal == pytest.approx({'m': 0.47, 'B': 6.5, 'I': 0.12, 'mu': 0.03, 'r2': 0.09, 'r1': 0.121, 'g': 9.81,
                                     'M': 1.41})
    assert set(box) == {'m', 'B', 'I', 'mu', 'r2'} and not notes        # held values are nominal, without a span


def test_a_study_on_the_rig_s_own_file_tunes_for_that_rig_and_carries_its_model(tmp_path, capsys):
    """--params-file identified.yaml alone: the box is its intervals, and the result holds its model_params."""
    ident = identified_file(tmp_path)
    out = tmp_path / 'rig.yaml'
    rc = main(['--params-file', str(ident), '--t-final', '4', '--tune-draws', '3', '--draws', '4', '--no-corners',
               '--quiet', '--trials', '2', '--out', str(out)])
    assert rc == 0, capsys.readouterr().err
    report = json.loads(out.with_suffix('.tune.json').read_text())
    assert report['box']['I'] == pytest.approx([0.1188, 0.1212]) and report['nominal']['I'] == 0.12
    values = yaml.safe_load(out.read_text())['dsmfnnc_controller']['ros__parameters']
    assert values['model_params.I'] == 0.12 and values['model_params.B'] == 6.5
    assert values['estimator_actuation_delay_s'] == 0.002
    assert {k: values[k] for k in report['tuned']['gains']} == report['tuned']['gains']
    bad = tmp_path / 'model.yaml'
    bad.write_text('dsmfnnc_controller:\n  ros__parameters:\n    state_estimator: kinematic\n')
    capsys.readouterr()
    assert main(SMALL + ['--params-file', str(bad), '--out', str(tmp_path / 'c.yaml')]) == 1
    err = capsys.readouterr().err
    assert 'state_estimator' in err and 'batch simulator' in err and '\n' not in err.strip()


def test_the_tuning_batch_holds_the_nominal_plant_and_the_corners_first():
    cases = box_cases({'I': (0.08, 0.25), 'B': (2.0, 10.0), 'm': (0.4, 0.4)}, {'I': 0.15, 'B': 5.0, 'm': 0.4}, 50, 1,
                      True)
    corners = {(c.plant_params['I'], c.plant_params['B']) for c in cases[1:5]}
    assert corners == {(0.08, 2.0), (0.08, 10.0), (0.25, 2.0), (0.25, 10.0)}
    draws = np.array([[c.plant_params['I'], c.plant_params['B']] for c in cases[5:]])
    assert len(draws) == 50 and all(c.plant_params['m'] == 0.4 for c in cases)
    # a Latin hypercube: one draw in each of 50 equal slices of each range
    for j, (lo, hi) in enumerate(((0.08, 0.25), (2.0, 10.0))):
        assert sorted(np.floor((draws[:, j] - lo) / (hi - lo) * 50).astype(int)) == list(range(50))
    assert isinstance(cases[0], BatchCase)


def test_a_study_can_start_from_an_earlier_result(tmp_path, capsys):
    import optuna
    rc, first = tune(tmp_path, '--trials', '2', name='a.yaml')
    assert rc == 0
    earlier = json.loads(first.with_suffix('.tune.json').read_text())['tuned']['gains']
    rc, second = tune(tmp_path, '--trials', '3', '--seed', '5', '--start-from', str(first), name='b.yaml')
    assert rc == 0
    report = json.loads(second.with_suffix('.tune.json').read_text())
    study = optuna.load_study(study_name=report['study'], storage=f'sqlite:///{report["storage"]}')
    assert study.trials[0].user_attrs.get('shipped') is True
    tried = study.trials[1].user_attrs['gains']
    for name, value in earlier.items():
        assert tried[name] == (value if isinstance(value, str) else pytest.approx(value, rel=2e-3)), name
    assert report['best_score'] <= study.trials[1].value
    capsys.readouterr()
    for text, why in (('x: 1', 'expected one NODE'), ('n:\n  ros__parameters:\n    law: lqr\n', "law 'lqr'"),
                      ('n:\n  ros__parameters:\n    c1: -1.0\n', 'c1')):
        bad = tmp_path / 'bad.yaml'
        bad.write_text(text)
        assert main(SMALL + ['--start-from', str(bad), '--out', str(tmp_path / 'c.yaml')]) == 1
        err = capsys.readouterr().err.strip()
        assert err.startswith('dsmfnnc-tune: --start-from') and why in err and '\n' not in err, err


def test_a_start_from_file_with_a_designed_surface_starts_from_that_design(tmp_path):
    """
    A --start-from file with ``surface_design: model`` gives the surfaces designed on its model.

    (What identify --out and the commission's designed.yaml set.)  As the controller places them, not the file's
    manual c1 and c2 that the design overrides.

    The commission's tune started from the shipped surfaces alone: on a light wedge (I 0.080, B 8.1) 300 s found
    nothing better than the design (2.15 x the LQR); started from the design too, 120 s found 0.99 x (on the true rig
    0.91 x, but 0.060 N std at rest: above the 0.05 N the commission's choice asks, so the design stays chosen).
    """
    path = identified_file(tmp_path, I=0.09, B=3.0)
    values = {**defaults(), **{k: v for k, v in read_params_file(str(path), 'dsmfnnc_controller').items()
                               if k in CONTROLLER_SPECS}}
    assert values['surface_design'] == 'model'
    gains = read_gains_file(str(path))
    designed = design_surface(values, make_model(values))
    assert {k: gains[k] for k in designed} == designed
    assert gains['c1'] != pytest.approx(shipped_gains()['c1'], rel=0.01)
    # on the tuner's linearisation of that model the start point is the design's sliding poles
    A, B = make_model(values).linearize()
    point = point_of_gains(gains, A, B)
    a, b, _w = values['sliding_poles_per_s']
    assert point['pole_real_per_s'] == pytest.approx(a, rel=1e-3) or point['pole_pair_per_s'] == pytest.approx(b,
                                                                                                               rel=1e-3)


def test_a_quiet_bound_makes_a_louder_candidate_score_worse_and_names_its_own_studies():
    """
    --quiet-std-n: each N of at-rest force std above the bound costs 100 s, so a fast candidate louder than it loses.

    dsmfnnc-commission passes the 0.05 N its choice asks: without it, on two of five rigs the search's best were
    faster than the design but 0.054-0.068 N at rest, and the design was commissioned (1.33 and 2.15 x the LQR);
    with it, 120 s found 0.76 and 1.19 x at 0.034 N (true rigs, the CAN path).
    """
    fast_loud = Evaluation(np.array([0.8, 0.8, 0.8]), np.full(3, 0.065), np.full(3, 0.2))
    slow_quiet = Evaluation(np.array([1.5, 1.5, 1.5]), np.full(3, 0.030), np.full(3, 0.1))
    plain, bound = Scoring(), Scoring(quiet_std_n=0.05)
    assert plain.score(fast_loud) < plain.score(slow_quiet)
    assert bound.score(fast_loud) > bound.score(slow_quiet)
    assert bound.score(fast_loud) == pytest.approx(plain.score(fast_loud) + 100.0 * 0.015)
    assert bound.score(slow_quiet) == plain.score(slow_quiet)           # under the bound: no cost
    # a study's name: as before without the bound (resumed studies keep theirs), another one with it
    box, nominal = {'I': (0.1, 0.2)}, {'I': 0.15}
    off, on = TuneSettings(box, nominal, scoring=plain), TuneSettings(box, nominal, scoring=bound)
    assert 'quiet_std_n' not in plain.key_fields() and off.key() != on.key()


@pytest.mark.timeout(180)
def test_sigterm_stops_the_workers_and_the_same_command_resumes(tmp_path):
    import subprocess
    import sys

    import psutil
    from conftest import node_env
    out = tmp_path / 'tuned.yaml'
    cmd = [sys.executable, '-m', 'dsmfnnc_ros.experiments.tune'] + SMALL + ['--workers', '2', '--trials', '10000',
                                                                            '--patience', '10000', '--out', str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=node_env())
    try:
        me = psutil.Process(proc.pid)
        db = out.with_suffix('.study.db')
        wait_until(lambda: db.exists() and len(me.children()) >= 2 and _completed(db) >= 3, 90,
                   what='three candidates scored by two workers')
        workers = me.children(recursive=True)
        proc.send_signal(15)
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert 'interrupted' in err and 'the same command resumes it' in err, err
    psutil.wait_procs(workers, timeout=10)
    assert not [w for w in workers if w.is_running() and w.status() != psutil.STATUS_ZOMBIE]
    assert not out.exists()
    done = _completed(out.with_suffix('.study.db'))
    rc = main(SMALL + ['--trials', str(done + 1), '--out', str(out)])
    assert rc == 0
    assert json.loads(out.with_suffix('.tune.json').read_text())['trials_done'] == done + 1


def _completed(db) -> int:
    import contextlib
    import sqlite3
    try:                                # closed at once: an open reader would hold the study's lock
        with contextlib.closing(sqlite3.connect(f'file:{db}?mode=ro', uri=True, timeout=1.0)) as con:
            return con.execute("SELECT COUNT(*) FROM trials WHERE state IN ('COMPLETE', 'PRUNED')").fetchone()[0]
    except sqlite3.Error:
        return 0


def test_the_corner_screen_finds_a_surface_pushing_the_wrong_way_on_the_light_wedge():
    """The gains shipped before issue 19 lose the light wedge with the heavy cart; the corner screen says so."""
    from dsmfnnc_ros.experiments.tune import surface_margins
    box = {'I': (0.08, 0.25), 'B': (2.0, 10.0), 'm': (0.4, 0.55)}
    corners = [make_plant('seesaw_lagrange', **c.plant_params).linearize()
               for c in box_cases(box, {'I': 0.15, 'B': 5.0, 'm': 0.46}, 0, 0, True)]
    before = {**shipped_gains(), 'c1': 3.51, 'c2': 8.17, 'phi_z': 4.17, 'z_max': 0.881, 'z_sign': -1, 'b1_sign': 1}
    margin, _ = surface_margins(before, corners)
    assert margin < 0                  # C B < 0 at I 0.08, B 2, m 0.55: those gains lose that corner
    light = make_plant('seesaw_lagrange', I=0.08, B=2.0, m=0.55).linearize()
    assert surface_margins(before, [light])[0] < 0
    margin, speed = surface_margins(shipped_gains(), corners)
    assert margin > 0.1 and speed > 0.5                 # the shipped surface holds every corner


def test_the_nominal_plant_scores_on_its_slowest_sensing_path():
    from dsmfnnc_ros.experiments.tune import concat, Evaluation, Scoring
    exact = Evaluation(np.array([1.2, 2.0, 3.0]), np.full(3, 0.1), np.full(3, 0.2))
    rig = Evaluation(np.array([1.6, 2.0, 3.0]), np.full(3, 0.1), np.full(3, 0.2))
    draws = Evaluation(np.array([1.0, 1.0]), np.full(2, 0.1), np.full(2, 0.2), nominal_at=())
    ev = concat([concat([exact, rig]), draws])
    assert ev.nominal_at == (0, 3) and ev.nominal_settling_s == 1.6
    assert ev.summary(95)['settling_nominal_s'] == 1.6
    only_exact = Scoring(percentile=50, chatter_weight=0).score(concat([exact, exact, draws]))
    assert Scoring(percentile=50, chatter_weight=0).score(ev) == pytest.approx(only_exact + 0.4)
    lost = concat([exact, Evaluation(np.array([math.inf, 2.0, 3.0]), np.full(3, 0.1), np.full(3, 0.2))])
    assert lost.summary(95)['settling_nominal_s'] is None


def test_several_sensing_paths_score_every_plant_on_each(tmp_path):
    rc, out = tune(tmp_path, '--trials', '2', '--sensor', 'rig', '--sensor', 'exact')
    assert rc == 0
    report = json.loads(out.with_suffix('.tune.json').read_text())
    assert report['sensor'] == 'rig+exact'
    cases = box_cases({'I': (0.12, 0.18), 'B': (4.0, 6.0)}, {'I': 0.15, 'B': 5.0}, 12, 4, False)
    gains = {**defaults(), **report['tuned']['gains']}
    expected = []
    for sensor in ('rig', 'exact'):
        ev = evaluation_of(simulate_batch(cases, gains=gains, sensor=sensor, t_final_s=4.0).metrics)
        expected += [None if not math.isfinite(v) else v for v in ev.settling_s]
    assert report['settling_s']['tuned'] == expected                  # 13 plants on the rig path, then exactly
    assert report['tuned']['verification']['cases'] == 26
