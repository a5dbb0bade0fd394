"""
The batch simulator (dsmfnnc_ros.experiments.batch) against the scalar simulate(), case by case.

Same law, plant, contacts, sensors and metrics: the trajectories must agree within 1e-9 (they agree bit for bit: the
batch code does the scalar arithmetic in the same order) and the metrics must be equal.
"""
from __future__ import annotations

from dsmfnnc_ros.experiments.batch import BatchCase, simulate_batch
from dsmfnnc_ros.experiments.cli import configure, parse_args
from dsmfnnc_ros.experiments.simulate import simulate
import numpy as np
import pytest

CASES = [
    BatchCase({'I': 0.08, 'B': 2.0}),                                   # the grid's light corner, on the tilt stop
    BatchCase({'I': 0.25, 'B': 10.0}, disturbance='const:0.5'),         # heavy corner with the 0.5 N disturbance
    BatchCase({}, x0=(-0.3, 0.0, 0.2, 0.0)),                            # the other side, tilt stop first
    BatchCase({'m': 0.55, 'mu': 0.05}, x0=(0.35, 0.5, -0.1, 0.0), disturbance='sin:0.5,3'),
    BatchCase({'I': 0.15, 'B': 0.5}, x0=(0.39, 1.5, 0.0, 0.0)),         # toward the track end at speed
]


def scalar_run(case: BatchCase, sensor: str, seconds: float, gains: dict):
    argv = ['--sensor', sensor, '--t-final', str(seconds), '--disturbance', case.disturbance]
    argv += [a for k, v in case.plant_params.items() for a in ('--param', f'{k}={v}')]
    argv += [a for k, v in gains.items() for a in ('--gain', f'{k}={v}')]
    if case.x0 is not None:
        argv += ['--x0', ','.join(repr(float(v)) for v in case.x0)]
    plant, controller, x0, cfg = configure(parse_args(argv))
    return simulate(plant, controller, x0, cfg)


@pytest.mark.parametrize('sensor', ['exact', 'rig', 'can'])
def test_batch_equals_the_scalar_simulator_case_by_case(sensor):
    seconds = 6.0
    gains = {'eta_k_per_s': 6.0} if sensor == 'can' else {}          # a non-default gain set goes through too
    batch = simulate_batch(CASES, gains=gains, sensor=sensor, t_final_s=seconds)
    for i, case in enumerate(CASES):
        ref = scalar_run(case, sensor, seconds, gains)
        n = len(ref.t)
        assert batch.diverged[i] == ref.diverged
        np.testing.assert_allclose(batch.x[i][:n], ref.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(batch.u[i][:n], ref.u, rtol=0, atol=1e-9)
        assert batch.metrics[i] == ref.metrics, (i, sensor)
    contacts = [m['contacts'] + m['limit_violations'] for m in batch.metrics]
    assert any(c for c in contacts), 'the cases should touch a stop'


def test_a_gain_set_that_fails_hits_the_track_ends_as_the_scalar_simulator_does():
    cases = [BatchCase({}), BatchCase({'I': 0.15}, x0=(0.0, 0.0, 0.05, 0.0))]
    failing = {'c1': 0.5, 'eta_theta_per_s': 0.0, 'k_hat_init_n': 0.0, 'eta_k_per_s': 0.0}
    batch = simulate_batch(cases, gains=failing, t_final_s=4.0)
    for i, case in enumerate(cases):
        ref = scalar_run(case, 'exact', 4.0, failing)
        assert batch.metrics[i] == ref.metrics
        assert not ref.metrics['stable'] and ref.metrics['limit_violations'][0].startswith('track_end touched')


@pytest.mark.parametrize('kw,reason', [
    ({'sensor': 'camera'}, 'sensor'), ({'gains': {'law': 'lqr'}}, 'dsmfnnc'),
    ({'gains': {'state_estimator': 'model'}}, 'state_estimator none'), ({'keep': 'all'}, 'keep'),
    ({'gains': {'c1': -1.0}}, 'c1'),
])
def test_bad_arguments_are_refused_with_a_reason(kw, reason):
    with pytest.raises(ValueError, match=reason):
        simulate_batch([BatchCase()], t_final_s=0.1, **kw)
    with pytest.raises(ValueError, match='I'):
        simulate_batch([BatchCase({'I': -1.0})], t_final_s=0.1)
    with pytest.raises(ValueError, match='no cases'):
        simulate_batch([], t_final_s=0.1)
