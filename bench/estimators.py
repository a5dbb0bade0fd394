"""
The state estimators side by side on the rig's sensing path (docs/estimators.md prints its table).

Each row: one ``state_estimator`` (and law gains), DSMFNNC on seesaw_lagrange from the paper's initial state,
|u| <= 10 N, 500 Hz, 8 s, on the CAN sensing path of ``dsmfnnc-experiment --sensor can``: ``RigSensor``
(integer encoder counts in 1 kHz frames, the bridge's differentiator for ``none``) 0.3 ms to the controller,
commands 2 ms to the drive (model filters are told: ``estimator_actuation_delay_s`` 2 ms).  Columns: settling
time and the force at rest (std, max |F|, after max(settling, 3 s)) nominal; TV(u) over the run against the
same run on exact states without an estimator; the worst settling time and at-rest figures over the I x B
grid and the 0.5 N disturbance (the disturbance case is left out of the at-rest columns: the force there must
follow d); the median cost of one estimator step (update + output + command, in process).  Not a test.

    python bench/estimators.py            # the markdown table
"""
from __future__ import annotations

import argparse
import math
from multiprocessing import Pool
import time

from dsmfnnc_ros.control import build_controller
from dsmfnnc_ros.control.estimators import build_estimator
from dsmfnnc_ros.control.loop import LoopConfig
from dsmfnnc_ros.experiments.reproduce import DISTURBANCE, GRID_B, GRID_I
from dsmfnnc_ros.experiments.simulate import SimConfig, simulate
from dsmfnnc_ros.models import make_plant
from dsmfnnc_ros.models.seesaw_lagrange import X0_PAPER
from dsmfnnc_ros.models.sensor import RIG_ACTUATION_DELAY_S, RIG_MEASUREMENT_LATENCY_S, RigSensor
import numpy as np

CASES = [({'I': I, 'B': B}, 'none') for I in GRID_I for B in GRID_B] + [({}, DISTURBANCE)]  # noqa: E741

#: the gains shipped until issue 8 (docs/seesaw_analysis.md section 3), for comparison
OLD_GAINS = {'c1': 3.51, 'c2': 8.44, 'phi_z': 3.13, 'z_max': 0.619, 'k_hat_init_n': 6.25, 'eta_k_per_s': 1.64,
             'eta_theta_per_s': 65.3, 'phi1': 0.0926, 'dead_zone': 0.05, 'fnn_s1_range': 2.1, 'fnn_s1_dot_range': 9.2}
#: a main surface whose input gain C B stays >= 0.57 on the whole I x B grid (bench/model_robustness.py)
STIFF_SURFACE = {'c1': 2.783, 'c2': 5.06, 'phi_z': 2.77, 'z_max': 0.881}
MODEL = {'state_estimator': 'model'}
QUIET = {'state_estimator': 'model', 'estimator_accel_psd': [1e-9, 1e-9]}

#: (label, parameter overrides of the shipped defaults)
ROWS = [
    ('gains until issue 8, none', OLD_GAINS),
    ('none (shipped: the bridge filter)', {}),
    ('filtered_difference 40 Hz', {'state_estimator': 'filtered_difference'}),
    ('filtered_difference 20 Hz', {'state_estimator': 'filtered_difference', 'estimator_velocity_bandwidth_hz': 20.0}),
    ('kinematic q_a = 1e-3, 1e-2', {'state_estimator': 'kinematic'}),
    ('kinematic q_a = 1e-1, 1', {'state_estimator': 'kinematic', 'estimator_accel_psd': [0.1, 1.0]}),
    ('model q_F = 10, q_a = 1e-3, 1e-2', MODEL),
    ('model q_a = 1e-6, 1e-5', {**MODEL, 'estimator_accel_psd': [1e-6, 1e-5]}),
    ('model q_a = 1e-9', QUIET),
    ('model q_a = 1e-6, 1e-5, wedge q_d = 1', {**MODEL, 'estimator_accel_psd': [1e-6, 1e-5],
                                               'estimator_disturbance_psd': [0.0, 1.0]}),
    ('levant L = 50, 200', {'state_estimator': 'levant'}),
    ('levant L = 10, 50', {'state_estimator': 'levant', 'levant_accel_bound': [10.0, 50.0]}),
    ('none, phi1 = 0.2', {'phi1': 0.2}),
    ('model q_a = 1e-9, phi1 = 0.2', {**QUIET, 'phi1': 0.2}),
    ('model q_a = 1e-9, q_F = 0.01', {**QUIET, 'estimator_force_psd_n2s': 0.01}),
    ('none, surface with worst C B 0.58 (c1 2.78, c2 5.06)', STIFF_SURFACE),
    ('model q_a = 1e-9, the same surface', {**QUIET, **STIFF_SURFACE}),
]


def run(values: dict, case=({}, 'none'), rig: bool = True) -> dict:
    overrides, dist = case
    if values.get('state_estimator') == 'model':
        values = {'estimator_actuation_delay_s': RIG_ACTUATION_DELAY_S, **values}
    plant = make_plant('seesaw_lagrange', **overrides)
    ctrl = build_controller(values, model=make_plant('seesaw_lagrange'))
    cfg = SimConfig(t_final_s=8.0, disturbance=dist,
                    sensor=RigSensor.for_plant(plant, latency_s=RIG_MEASUREMENT_LATENCY_S) if rig else None,
                    actuation_delay_s=RIG_ACTUATION_DELAY_S if rig else 0.0)
    m = simulate(plant, ctrl, X0_PAPER, cfg).metrics
    settled = m['stable'] and m['settling_time_s'] is not None
    return {'ts': m['settling_time_s'] if settled else math.inf,
            'std': m['force_std_at_rest_n'] if settled else math.inf,
            'max': m['max_abs_force_at_rest_n'] if settled else math.inf, 'tv': m['tv_force']}


def step_cost_us(values: dict) -> float:
    est = build_estimator(LoopConfig.from_values(values), make_plant('seesaw_lagrange').joints)
    if est is None:
        return 0.0
    state = [0.0, 0.0, 0.0, 0.0]
    times = []
    for k in range(5000):
        t = k * 0.002
        state[0] = round(0.01 * math.sin(t) * 20000) / 20000
        state[2] = round(0.02 * math.cos(t) * 2607.6) / 2607.6
        t0 = time.perf_counter_ns()
        est.update(state, t)
        est.output(t + 0.002)
        est.command(0.1 * math.sin(t), t + 0.002)
        times.append(time.perf_counter_ns() - t0)
    return float(np.median(times)) / 1000.0


def _job(args):
    values, case, rig = args
    return run(values, case, rig)


def _f(v: float, nd: int = 2) -> str:
    return 'fail' if not math.isfinite(v) else f'{v:.{nd}f}'


def main() -> None:
    argparse.ArgumentParser(description=__doc__.strip().splitlines()[0]).parse_args()
    exact_tv = run({}, rig=False)['tv']
    jobs = []
    for _, values in ROWS:
        jobs.append((values, ({}, 'none'), True))
        jobs += [(values, c, True) for c in CASES]
    with Pool(2) as pool:
        res = pool.map(_job, jobs)
    print(f'TV(u) of the same run on exact states without an estimator: {exact_tv:.1f} N\n')
    print('| estimator, gains | settling nominal [s] | at rest std [N] | at rest max [N] | TV / exact | '
          'grid worst settling [s] | grid worst at-rest std [N] | grid worst at-rest max [N] | step [µs] |')
    print('|---|---|---|---|---|---|---|---|---|')
    n = 1 + len(CASES)
    for k, (label, values) in enumerate(ROWS):
        nom, grid = res[k * n], res[k * n + 1:(k + 1) * n]
        rest = grid[:-1]                      # the disturbance case holds a force by design
        print(f"| {label} | {_f(nom['ts'])} | {_f(nom['std'], 3)} | {_f(nom['max'])} | "
              f"{nom['tv'] / exact_tv:.1f} | {_f(max(g['ts'] for g in grid))} | "
              f"{_f(max(g['std'] for g in rest), 3)} | {_f(max(g['max'] for g in rest))} | "
              f'{step_cost_us(values):.1f} |')


if __name__ == '__main__':
    main()
