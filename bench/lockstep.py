"""
Lockstep speed: a seesaw closed loop through ROS against the same loop offline, wall time per simulated second.

sim_plant in lockstep and the controller on use_sim_time, both from the shipped files (optionally dsmfnnc-record
beside them): the wall time of a run from step 0 to its end against the simulated time, the CPU time of each
process meanwhile, and the wall time of the same closed loop offline (``dsmfnnc-experiment``'s ``simulate``, in
this process: the controller's 500 Hz, RK4 steps of the sim's 0.5 ms; the median of three), timed before each
run.  Issue 18's target: the ROS run <= 2x the offline one.  Not a test.

    python bench/lockstep.py [--seconds 10] [--runs 3] [--record]

Every process runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a private ROS_DOMAIN_ID (benchlib).
"""
from __future__ import annotations

import argparse
from pathlib import Path
import re
import statistics
import subprocess
import sys
import tempfile
import time

import benchlib  # noqa: F401 - the network rule and the DDS defaults, before anything imports rclpy
import psutil

CONFIG = benchlib.REPO / 'config'


def env() -> dict:
    return benchlib.node_env()


def offline_s(seconds: float, repeats: int = 3) -> float:
    """
    Wall time of the same closed loop offline (in this process): the controller's rate, the sim's RK4 step.

    The median of ``repeats`` runs: one run varied by 60 % within minutes on a shared VM.
    """
    from dsmfnnc_ros.experiments.cli import build_parser, configure
    from dsmfnnc_ros.experiments.simulate import simulate
    args = build_parser().parse_args(['--t-final', str(seconds), '--rate', '500', '--substeps', '4'])
    times = []
    for _ in range(repeats):
        plant, controller, x0, cfg = configure(args)
        t0 = time.perf_counter()
        simulate(plant, controller, x0, cfg)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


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
             '-p', 'lockstep:=true', '-p', f'duration_s:={seconds}'], env=e, stdout=f, stderr=subprocess.STDOUT)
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
            off = offline_s(args.seconds)
            r = one_run(args.seconds, args.record, e, Path(d))
            cpu = ', '.join(f'{n} {v:.2f} s' for n, v in r['cpu'].items())
            print(f'run {k + 1}: {args.seconds:g} s simulated in {r["wall_s"]:.2f} s wall (ratio {r["ratio"]:.3f}); '
                  f'offline {off:.2f} s -> ROS/offline {r["wall_s"] / off:.2f} (target <= 2); CPU {cpu}; '
                  f'sim warnings {r["warnings"]}', flush=True)


if __name__ == '__main__':
    main()
