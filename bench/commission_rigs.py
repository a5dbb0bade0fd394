"""
Issue 20's end-to-end figures: ``dsmfnnc-commission --apply`` on lockstep rigs whose plant it is never told.

    python bench/commission_rigs.py [--rigs 5] [--seed 1] [--tune-budget-s 60] [--workers 2] [--excitation-s 25]

Each rig: a seeded draw from the box (I 0.08-0.25, B 2-10, m 0.40-0.55), sim_plant in lockstep with the rig's
sensors (integer counts) and that plant (``plant_params`` on the sim's command line only), the controller on the
shipped configuration, then the command as a user runs it.  Printed per rig: the identified I and B against the
truth, the configuration chosen and its predicted settling against the LQR on the identified model, the predicted
force std at rest, the verification before and after the switch (force std at rest, settling after the kick), the
time without the law, and the wall time of every stage.  The network rule and the DDS defaults come
from bench/benchlib.py (``DSMFNNC_DOMAIN_ID`` picks the domain id).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
import random
import subprocess
import sys
import tempfile
import time

import benchlib  # noqa: I100 - the network rule and the DDS defaults, before anything imports rclpy

from dsmfnnc_ros.proc import stop_processes

BOX = {'I': (0.08, 0.25), 'B': (2.0, 10.0), 'm': (0.40, 0.55)}
ROOT = Path(__file__).resolve().parent.parent


def one_rig(truth: dict, work: Path, a) -> dict:
    work.mkdir(parents=True)
    cfg = ROOT / 'config'
    sim_args = ['sim_plant_node.node', '--ros-args', '--params-file', str(cfg / 'sim_plant.yaml'), '-p',
                'lockstep:=true', '-p', 'sensor_model:=rig', *[x for k, v in truth.items()
                                                               for x in ('-p', f'plant_params.{k}:={v}')]]
    ctl_args = ['dsmfnnc_ros.controller_node', '--ros-args', '--params-file', str(cfg / 'controller.yaml'),
                '-p', 'use_sim_time:=true', '-p', 'lockstep_state_wait_s:=0.5']
    with open(work / 'sim.log', 'w') as s_log, open(work / 'ctl.log', 'w') as c_log:
        sim = benchlib.spawn(['-m', *sim_args], s_log, new_session=True)
        ctl = benchlib.spawn(['-m', *ctl_args], c_log, new_session=True)
        try:
            time.sleep(4.0)
            t0 = time.monotonic()
            with open(work / 'commission.log', 'w') as log:
                code = subprocess.call([sys.executable, '-m', 'dsmfnnc_ros.commission.cli', '--out',
                                        str(work / 'study'), '--excitation-s', str(a.excitation_s),
                                        '--tune-budget-s', str(a.tune_budget_s), '--workers', str(a.workers),
                                        '--apply', '--verify-s', str(a.verify_s)], stdout=log,
                                       stderr=subprocess.STDOUT)
            wall = time.monotonic() - t0
        finally:
            stop_processes([ctl, sim], timeout_s=15.0)
    state = json.loads((work / 'study' / 'commission.json').read_text())
    out = {'code': code, 'wall_s': wall, 'state': state}
    if (work / 'study' / 'controller.yaml').exists():
        out['ros'] = paper_start_run(truth, work, ['--params-file', str(work / 'study' / 'controller.yaml')])
        out['ros_shipped'] = paper_start_run(truth, work, [], tag='shipped')
    return out


def paper_start_run(truth: dict, work: Path, ctl_files: list[str], tag: str = 'commissioned') -> dict:
    """Run the closed loop through ROS in lockstep from the paper's initial state: settling, the force at rest."""
    import numpy as np
    from dsmfnnc_ros.experiments.metrics import at_rest_chatter, joint_settling_time
    cfg = ROOT / 'config'
    traj = work / f'{tag}_trajectory.csv'
    sim_args = ['sim_plant_node.node', '--ros-args', '--params-file', str(cfg / 'sim_plant.yaml'), '-p',
                'lockstep:=true', '-p', 'sensor_model:=rig', '-p', 'duration_s:=8.0', '-p', f'trajectory_file:={traj}',
                *[x for k, v in truth.items() for x in ('-p', f'plant_params.{k}:={v}')]]
    ctl_args = ['dsmfnnc_ros.controller_node', '--ros-args', '--params-file', str(cfg / 'controller.yaml'),
                *ctl_files, '-p', 'use_sim_time:=true', '-p', 'lockstep_state_wait_s:=0.5']
    with open(work / f'{tag}_sim.log', 'w') as s_log, open(work / f'{tag}_ctl.log', 'w') as c_log:
        sim = benchlib.spawn(['-m', *sim_args], s_log, new_session=True)
        ctl = benchlib.spawn(['-m', *ctl_args], c_log, new_session=True)
        try:
            sim.wait(120)
        finally:
            stop_processes([ctl, sim], timeout_s=15.0)
    d = np.loadtxt(traj, delimiter=',', skiprows=1)
    t, x, th, u = d[:, 0], d[:, 1], d[:, 3], d[:, 5]
    ts = joint_settling_time(t, [(x, 0.01), (th, np.radians(0.5))])
    rest = at_rest_chatter(t, u, ts)
    return {'settling_time_s': ts, **rest}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--rigs', type=int, default=5)
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--tune-budget-s', type=float, default=60.0)
    ap.add_argument('--workers', type=int, default=2)
    ap.add_argument('--excitation-s', type=float, default=25.0)
    ap.add_argument('--verify-s', type=float, default=5.0)
    a = ap.parse_args()
    rng = random.Random(a.seed)
    work = Path(tempfile.mkdtemp(prefix='commission_rigs_'))
    print(f'work in {work}; tune budget {a.tune_budget_s:g} s, {a.workers} workers, excitation {a.excitation_s:g} s')
    for n in range(a.rigs):
        truth = {k: round(rng.uniform(*BOX[k]), 4) for k in sorted(BOX)}
        r = one_rig(truth, work / f'rig{n}', a)
        done = r['state']['done']
        ident = done.get('identify', {}).get('identified', {})
        err = {k: f'{100 * (ident[k] / truth[k] - 1):+.2f} %' for k in ('I', 'B') if k in ident}
        line = f'rig {n} {truth}: exit {r["code"]}, {r["wall_s"]:.0f} s; identified {err}'
        if 'write' in done:
            chosen = done['write']['chosen']
            pred = done['write']['predicted']
            sensor = done['preflight']['sensor']
            mine, lqr = pred[f'{chosen} ({sensor})'], pred['LQR on the identified model (exact states)']
            ratio = (mine['settling_time_s'] / lqr['settling_time_s']) if mine['settling_time_s'] else float('nan')
            line += (f'; {chosen}: predicted {mine["settling_time_s"]:.2f} s = {ratio:.2f} x LQR, '
                     f'{mine["force_std_at_rest_n"]:.3f} N at rest')
        if 'apply' in done:
            ap_ = done['apply']
            b, f = ap_['before'], ap_['after']
            steps = ap_.get('switch_steps_s', {})
            how = (f'switched live in {steps["switch"] * 1e3:.0f} ms' if 'switch' in steps else
                   f'law off {ap_["without_law_s"] * 1e3:.0f} ms')
            line += (f'; applied ({"kept" if ap_["kept"] else "restored: " + ap_["why"]}), {how}: at rest '
                     f'{b["force_std_at_rest_n"]:.3f} -> '
                     f'{f["force_std_at_rest_n"]:.3f} N, kick {b.get("kick_settling_s")} -> '
                     f'{f.get("kick_settling_s")} s')
        if 'ros' in r:
            from dsmfnnc_ros.commission.predict import predict
            lqr = predict([], {'model_plant': 'seesaw_lagrange', **{f'model_params.{k}': v for k, v in truth.items()}},
                          'exact')[-1].settling_time_s
            for tag in ('ros', 'ros_shipped'):
                m = r[tag]
                ts = m['settling_time_s']
                line += (f'; through ROS ({"commissioned" if tag == "ros" else "shipped"}): {ts} s = '
                         f'{(ts or float("nan")) / lqr:.2f} x the LQR on the truth ({lqr:.2f} s), at rest '
                         f'{m["force_std_at_rest_n"]} N std, max {m["max_abs_force_at_rest_n"]} N')
        stages = ', '.join(f'{s} {v["seconds"]:.0f}' for s, v in done.items() if 'seconds' in v)
        print(line + f'; stages (s) {stages}', flush=True)


if __name__ == '__main__':
    main()
