"""
The batch simulator (dsmfnnc_ros.experiments.batch) against the scalar simulate(), case by case.

Same law, plant, contacts, sensors and metrics: the trajectories must agree within 1e-9 (they agree bit for bit: the
batch code does the scalar arithmetic in the same order) and the metrics must be equal.
"""
from __future__ import annotations

from dsmfnnc_ros.control.model import own_model_values
from dsmfnnc_ros.experiments.batch import BatchCase, HAVE_NUMBA, simulate_batch
from dsmfnnc_ros.experiments.cli import configure, parse_args
from dsmfnnc_ros.experiments.simulate import simulate
from dsmfnnc_ros.models import make_plant
import numpy as np
import pytest

pytestmark = pytest.mark.offline   # judges nothing by the wall clock (conftest.py)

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


def assert_bit_for_bit_on_the_can_path(batch, cases, seconds: float, cli_gains: dict) -> list:
    """Assert each case's batch trajectory, force and metrics equal simulate()'s on the CAN path; return its runs."""
    refs = []
    for i, case in enumerate(cases):
        ref = scalar_run(case, 'can', seconds, cli_gains)
        n = len(ref.t)
        np.testing.assert_array_equal(batch.x[i][:n], ref.x)
        np.testing.assert_array_equal(batch.u[i][:n], ref.u)
        assert batch.metrics[i] == ref.metrics, i
        refs.append(ref)
    return refs


NO_NUMBA = "numba not installed (the 'fast' extra)"
BACKENDS = ['numpy', pytest.param('numba', marks=pytest.mark.skipif(not HAVE_NUMBA, reason=NO_NUMBA))]


@pytest.mark.parametrize('backend', BACKENDS)
@pytest.mark.parametrize('sensor', ['exact', 'rig', 'can'])
def test_batch_equals_the_scalar_simulator_case_by_case(sensor, backend):
    seconds = 6.0
    gains = {'eta_k_per_s': 6.0} if sensor == 'can' else {}          # a non-default gain set goes through too
    batch = simulate_batch(CASES, gains=gains, sensor=sensor, t_final_s=seconds, backend=backend)
    for i, case in enumerate(CASES):
        ref = scalar_run(case, sensor, seconds, gains)
        n = len(ref.t)
        assert batch.diverged[i] == ref.diverged
        np.testing.assert_allclose(batch.x[i][:n], ref.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(batch.u[i][:n], ref.u, rtol=0, atol=1e-9)
        assert batch.metrics[i] == ref.metrics, (i, sensor)
    contacts = [m['contacts'] + m['limit_violations'] for m in batch.metrics]
    assert any(c for c in contacts), 'the cases should touch a stop'


def test_the_model_filter_and_its_health_check_run_in_the_batch_as_in_the_scalar_simulator():
    """
    state_estimator model on arrays: the same numbers as simulate(), bit for bit, fallbacks included.

    The filter's model is the nominal plant with I 0.24 (x1.6): far enough off for some cases that the health check
    hands their law the measured state.
    """
    cases = CASES[:3] + [BatchCase({'I': 0.08, 'B': 2.0}), BatchCase({'I': 0.25, 'B': 10.0})]
    gains = {'state_estimator': 'model', 'estimator_accel_psd': [1e-9, 1e-9], 'model_params.I': 0.24}
    batch = simulate_batch(cases, gains=gains, sensor='can', t_final_s=4.0)
    refs = assert_bit_for_bit_on_the_can_path(batch, cases, 4.0, {**gains, 'estimator_accel_psd': '1e-9,1e-9'})
    fallbacks = sum(ref.estimator.health.fallbacks for ref in refs)
    impacts = sum(ref.estimator.impacts for ref in refs)
    assert fallbacks >= 1, 'some case should fall back'
    assert impacts >= 1, 'the estimates should reach a stop (and the equal trajectories show the impact path)'


@pytest.mark.parametrize('backend', BACKENDS)
def test_the_equivalent_control_on_the_model_runs_in_the_batch_as_in_the_scalar_simulator(backend):
    """
    equivalent_control model on arrays: simulate()'s numbers bit for bit, the model dropped on the fallback included.

    The model is the nominal plant with I 0.24 (x1.6, the light and nominal wedges fall back) or its right I (the
    heavy corner); the model filter and its health check run as the node's loop has them; the surfaces designed on
    the model for the law's sliding poles and, on the fallback, for fallback_sliding_poles_per_s.
    """
    cases = [BatchCase({'I': 0.24}), BatchCase({}), BatchCase({'I': 0.08, 'B': 2.0}),
             BatchCase({'I': 0.24, 'B': 10.0}, x0=(-0.3, 0.0, 0.2, 0.0))]
    gains = {'equivalent_control': 'model', 'reach_rate_per_s': 5.0, 'state_estimator': 'model',
             'estimator_accel_psd': [1e-9, 1e-9], 'estimator_force_psd_n2s': 1e-3, 'model_params.I': 0.24,
             'surface_design': 'model', 'sliding_poles_per_s': [6.0, 4.5, 3.0]}
    batch = simulate_batch(cases, gains=gains, sensor='can', t_final_s=4.0, backend=backend)
    cli_gains = {**gains, 'estimator_accel_psd': '1e-9,1e-9', 'sliding_poles_per_s': '6.0,4.5,3.0'}
    refs = assert_bit_for_bit_on_the_can_path(batch, cases, 4.0, cli_gains)
    fallbacks = sum(ref.estimator.health.fallbacks for ref in refs)
    assert fallbacks >= 1, 'some case should fall back (and its law drop the model)'


def test_a_return_from_the_fallback_runs_in_the_batch_as_in_the_scalar_simulator():
    """
    A rig's own configuration on a model 15 % off (I x0.85, B x0.7 on the light wedge): it falls back, returns.

    The return is judged on the short average (model_health_recover_window_s) and restarts the long one: the
    batch does both as ModelHealth does, bit for bit.
    """
    model = {'I': 0.068, 'B': 1.4}
    values = {**{f'model_params.{k}': v for k, v in model.items()},
              **own_model_values(make_plant('seesaw_lagrange', **model)), 'estimator_actuation_delay_s': 0.002}
    cases = [BatchCase({'I': 0.08, 'B': 2.0})]
    batch = simulate_batch(cases, gains=values, sensor='can', t_final_s=6.0)
    cli = {k: (','.join(str(e) for e in v) if isinstance(v, list) else v) for k, v in values.items()}
    (ref,) = assert_bit_for_bit_on_the_can_path(batch, cases, 6.0, cli)
    health = ref.estimator.health
    assert health.fallbacks == 1 and not health.fallback, 'it should fall back once and be back on the model'
    assert ref.metrics['settling_time_s'] is not None


@pytest.mark.parametrize('backend', BACKENDS)
def test_a_gain_set_that_fails_hits_the_track_ends_as_the_scalar_simulator_does(backend):
    cases = [BatchCase({}), BatchCase({'I': 0.15}, x0=(0.0, 0.0, 0.05, 0.0))]
    failing = {'c1': 0.5, 'eta_theta_per_s': 0.0, 'k_hat_init_n': 0.0, 'eta_k_per_s': 0.0}
    batch = simulate_batch(cases, gains=failing, t_final_s=4.0, backend=backend)
    for i, case in enumerate(cases):
        ref = scalar_run(case, 'exact', 4.0, failing)
        assert batch.metrics[i] == ref.metrics
        assert not ref.metrics['stable'] and ref.metrics['limit_violations'][0].startswith('track_end touched')


@pytest.mark.skipif(not HAVE_NUMBA, reason=NO_NUMBA)
def test_the_numba_backend_gives_the_numpy_numbers_on_a_random_box():
    rng = np.random.default_rng(3)
    cases = [BatchCase({'I': float(rng.uniform(0.08, 0.25)), 'B': float(rng.uniform(2, 10)),
                        'm': float(rng.uniform(0.4, 0.55))},
                       x0=(float(rng.uniform(-0.35, 0.35)), 0.0, float(rng.uniform(-0.2, 0.2)), 0.0))
             for _ in range(200)]
    a = simulate_batch(cases, sensor='can', t_final_s=3.0, backend='numpy')
    b = simulate_batch(cases, sensor='can', t_final_s=3.0, backend='numba')
    assert np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u) and a.metrics == b.metrics
    assert sum(1 for m in a.metrics if m['contacts']) > 50                    # the stops are exercised
    from dsmfnnc_ros.experiments._batch_numba import pairwise_rows
    for width in (4, 9, 25, 128):
        rows = rng.standard_normal((1000, width)) * 10 ** rng.uniform(-6, 6, (1000, width))
        assert np.array_equal(pairwise_rows(rows), rows.sum(axis=1)), width  # numpy's own summation order
    with pytest.raises(ValueError, match='at most 128 FNN rules'):
        simulate_batch([BatchCase()], gains={'fnn_terms_s1': 15, 'fnn_terms_s1_dot': 15}, t_final_s=0.1,
                       backend='numba')


@pytest.mark.parametrize('kw,reason', [
    ({'sensor': 'camera'}, 'sensor'), ({'gains': {'law': 'lqr'}}, 'dsmfnnc'),
    ({'gains': {'state_estimator': 'kinematic'}}, 'state_estimator none or model'), ({'keep': 'all'}, 'keep'),
    ({'gains': {'c1': -1.0}}, 'c1'), ({'backend': 'jax'}, 'backend'),
])
def test_bad_arguments_are_refused_with_a_reason(kw, reason):
    with pytest.raises(ValueError, match=reason):
        simulate_batch([BatchCase()], t_final_s=0.1, **kw)
    with pytest.raises(ValueError, match='I'):
        simulate_batch([BatchCase({'I': -1.0})], t_final_s=0.1)
    with pytest.raises(ValueError, match='no cases'):
        simulate_batch([], t_final_s=0.1)


def _box(n, seed=5):
    rng = np.random.default_rng(seed)
    return [BatchCase({'I': float(rng.uniform(0.08, 0.25)), 'B': float(rng.uniform(2, 10))},
                      x0=(float(rng.uniform(-0.3, 0.3)), 0.0, float(rng.uniform(-0.17, 0.17)), 0.0),
                      disturbance=('const:0.5' if k % 3 == 0 else 'none')) for k in range(n)]


def test_several_processes_give_the_numbers_of_one_call():
    from dsmfnnc_ros.experiments.batch import simulate_many
    cases = _box(40)
    one = simulate_batch(cases, sensor='rig', t_final_s=2.0)
    many = simulate_many(cases, workers=2, chunk=7, sensor='rig', t_final_s=2.0)
    assert np.array_equal(one.x, many.x) and np.array_equal(one.u, many.u)
    assert one.metrics == many.metrics and one.steps == many.steps
    with pytest.raises(ValueError, match='workers'):
        simulate_many(cases, workers=0)


@pytest.mark.timeout(180)
def test_a_dask_local_cluster_of_processes_gives_the_numbers_of_the_local_run():
    distributed = pytest.importorskip('distributed', reason="dask.distributed not installed (the 'cluster' extra)")
    from dsmfnnc_ros.experiments.batch import simulate_many
    cases = _box(24)
    local = simulate_many(cases, workers=1, sensor='can', t_final_s=2.0)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  host='127.0.0.1') as cluster:
        remote = simulate_many(cases, dask=cluster.scheduler_address, chunk=5, sensor='can', t_final_s=2.0)
    assert np.array_equal(local.x, remote.x) and np.array_equal(local.u, remote.u)
    assert local.metrics == remote.metrics
    with pytest.raises(ValueError, match='not reachable'):
        simulate_many(cases[:2], dask='tcp://127.0.0.1:9', t_final_s=0.1)
