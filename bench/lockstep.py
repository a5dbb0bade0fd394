"""
Lockstep speed: a seesaw closed loop through ROS, wall time per simulated second.

sim_plant in lockstep and the controller on use_sim_time (optionally dsmfnnc-record beside them): the wall time of
a run from step 0 to its end against the simulated time, and the CPU time of each process meanwhile.  Not a test.

    python bench/lockstep.py [--seconds 10] [--runs 3] [--record]

Every process runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a private ROS_DOMAIN_ID (set here).
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path
import random
import re
import subprocess
import sys
import tempfile
import time

import psutil

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'config'


def env() -> dict:
    e = dict(os.environ)
    e['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    e.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(101, 200)))
    e['PYTHONUNBUFFERED'] = '1'
    e['PYTHONPATH'] = os.pathsep.join([str(ROOT)] + ([e['PYTHONPATH']] if e.get('PYTHONPATH') else []))
    return e


def cpu_s(p: psutil.Process) -> float:
    t = p.cpu_times()
    return t.user + t.system


def one_run(seconds: float, record: bool, e: dict, tmp: Path) -> dict:
    py = sys.executable
    procs = {'controller': subprocess.Popen(
        [py, '-m', 'dsmfnnc_ros.controller_node', '--ros-args', '--params-file', str(CONFIG / 'controller.yaml'),
         '-p', 'use_sim_time:=true', '-p', 'lockstep_state_wait_s:=0.5'],
        env=e, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)}
    if record:
        procs['recorder'] = subprocess.Popen(
            [py, '-m', 'dsmfnnc_ros.record.recorder_node', '--out', str(tmp / f'bag{time.monotonic_ns()}'),
             '--ros-args', '-p', 'use_sim_time:=true'], env=e, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    log = tmp / 'sim.log'
    with open(log, 'w') as f:
        procs['sim_plant'] = sim = subprocess.Popen(
            [py, '-m', 'sim_plant_node.node', '--ros-args', '--params-file', str(CONFIG / 'sim_plant.yaml'),
             '-p', 'lockstep:=true', '-p', 'publish_rate_hz:=500.0', '-p', 'physics_substeps:=4',
             '-p', f'duration_s:={seconds}'], env=e, stdout=f, stderr=subprocess.STDOUT)
        ps = {k: psutil.Process(p.pid) for k, p in procs.items()}
        t_start = cpu0 = None
        while sim.poll() is None:
            if t_start is None and 'starting at sim time' in log.read_text():
                t_start = time.monotonic()
                cpu0 = {k: cpu_s(p) for k, p in ps.items()}
            cpu_last = {k: cpu_s(p) for k, p in ps.items() if p.is_running()}
            time.sleep(0.01)
        t_end = time.monotonic()
    for k, p in procs.items():
        if p.poll() is None:
            p.send_signal(2)
    for p in procs.values():
        p.wait(20)
    text = log.read_text()
    if t_start is None or 'reached: stopping' not in text:
        raise SystemExit(f'the lockstep run did not complete:\n{text}')
    wall = t_end - t_start
    cpu = {k: cpu_last.get(k, cpu0[k]) - cpu0[k] for k in cpu0}
    return {'wall_s': wall, 'ratio': wall / seconds, 'cpu': cpu,
            'warnings': len(re.findall(r'WARN', text))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--seconds', type=float, default=10.0, help='simulated seconds per run')
    ap.add_argument('--runs', type=int, default=3)
    ap.add_argument('--record', action='store_true', help='dsmfnnc-record running beside the loop')
    args = ap.parse_args()
    e = env()
    with tempfile.TemporaryDirectory() as d:
        for k in range(args.runs):
            r = one_run(args.seconds, args.record, e, Path(d))
            cpu = ', '.join(f'{n} {v:.2f} s' for n, v in r['cpu'].items())
            print(f'run {k + 1}: {args.seconds:g} s simulated in {r["wall_s"]:.2f} s wall (ratio {r["ratio"]:.3f}); '
                  f'CPU {cpu}; sim warnings {r["warnings"]}', flush=True)


if __name__ == '__main__':
    main()
