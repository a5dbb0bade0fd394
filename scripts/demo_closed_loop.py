"""
Closed-loop demo: sim_plant and controller in real time, then settling metrics and a plot.

Closed-loop demo: the sim_plant and controller executables (shipped configs) for a few seconds in
real time, then the settling metrics and a PNG plot from the plant's own trajectory log.

    python scripts/demo_closed_loop.py [--seconds 5] [--out demo_out] [--controller-params FILE]

Runs the nodes with localhost-only discovery on a private ROS_DOMAIN_ID (this script sets both for
its child processes; it does not start rclpy itself).
"""
from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
import random
import subprocess
import sys
import time

from dsmfnnc_ros.experiments.metrics import joint_settling_time
from dsmfnnc_ros.proc import stop_processes
import numpy as np

REPO = Path(__file__).resolve().parents[1]


def config_file(name: str) -> Path:
    """Return the shipped config: the repo's, else the installed share/dsmfnnc_ros/config."""
    p = REPO / 'config' / name
    if p.exists():
        return p
    return Path(sys.prefix) / 'share' / 'dsmfnnc_ros' / 'config' / name


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--seconds', type=float, default=5.0, help='closed-loop run time (s), default 5')
    ap.add_argument('--out', default='demo_out', help='output directory (plot, trajectory, metrics)')
    ap.add_argument('--controller-params', default=str(config_file('controller.yaml')))
    ap.add_argument('--plant-params', default=str(config_file('sim_plant.yaml')))
    a = ap.parse_args(argv)
    if not a.seconds > 0:
        ap.error('--seconds must be > 0')
    out = Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    traj = out / 'trajectory.csv'
    traj.unlink(missing_ok=True)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_DOMAIN_ID=os.environ.get('DSMFNNC_DOMAIN_ID') or str(random.randint(1, 100)),
               PYTHONUNBUFFERED='1')
    print(f'ROS_DOMAIN_ID={env["ROS_DOMAIN_ID"]} (localhost only); logs in {out}')
    logs = {n: open(out / f'{n}.log', 'w') for n in ('controller', 'sim_plant')}
    ctrl = subprocess.Popen([sys.executable, '-m', 'dsmfnnc_ros.controller_node', '--ros-args', '--params-file',
                             a.controller_params], env=env, stdout=logs['controller'], stderr=subprocess.STDOUT)
    time.sleep(3.0)              # controller up and subscribed (it publishes 0 N until states arrive)
    plant = subprocess.Popen([sys.executable, '-m', 'sim_plant_node.node', '--ros-args', '--params-file',
                              a.plant_params, '-p', f'trajectory_file:={traj}'], env=env,
                             stdout=logs['sim_plant'], stderr=subprocess.STDOUT)
    try:
        time.sleep(a.seconds + 2.5)   # + start-up of the plant process
    finally:
        stop_processes([plant, ctrl], timeout_s=15.0)
    if not traj.exists():
        print('no trajectory written; see the logs in', out, file=sys.stderr)
        return 1
    data = np.loadtxt(traj, delimiter=',', skiprows=1, ndmin=2)
    u_all = data[:, 5]
    nz = np.nonzero(u_all != 0.0)[0]
    if len(nz) == 0:
        print('the controller never commanded a force; see', out / 'controller.log', file=sys.stderr)
        return 1
    d = data[nz[0]:]
    t = d[:, 0] - d[0, 0]
    x, th, u = d[:, 1], d[:, 3], d[:, 5]
    settle = joint_settling_time(t, [(x, 0.01), (th, math.radians(0.5))])
    metrics = {'settling_time_s': settle, 'bands': {'cart_m': 0.01, 'wedge_deg': 0.5},
               'max_abs_force_n': float(np.abs(u).max()), 'max_abs_cart_m': float(np.abs(x).max()),
               'max_abs_angle_deg': float(np.degrees(np.abs(th).max())),
               'final_state': {'x_m': float(x[-1]), 'x_dot_m_s': float(d[-1, 2]),
                               'theta_deg': float(np.degrees(th[-1])),
                               'theta_dot_deg_s': float(np.degrees(d[-1, 4]))},
               'run_time_s': float(t[-1]), 'time_origin': 'first non-zero force command applied by the plant'}
    (out / 'metrics.json').write_text(json.dumps(metrics, indent=2))
    print(f"settling time: {'not settled' if settle is None else f'{settle:.3f} s'} "
          '(cart within 1 cm and wedge within 0.5 deg, staying; from the first command)')
    print(f"max |force|:   {metrics['max_abs_force_n']:.3f} N")
    fs = metrics['final_state']
    print(f"final state:   x = {fs['x_m'] * 1e3:.2f} mm, x_dot = {fs['x_dot_m_s'] * 1e3:.2f} mm/s, "
          f"theta = {fs['theta_deg']:.3f} deg, theta_dot = {fs['theta_dot_deg_s']:.3f} deg/s")
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    ax[0].plot(t, x * 100)
    ax[0].axhspan(-1, 1, color='g', alpha=0.15)
    ax[0].set_ylabel('cart x [cm]')
    ax[1].plot(t, np.degrees(th))
    ax[1].axhspan(-0.5, 0.5, color='g', alpha=0.15)
    ax[1].set_ylabel('wedge theta [deg]')
    ax[2].plot(t, u)
    ax[2].set_ylabel('force u [N]')
    ax[2].set_xlabel('time since the first command [s]')
    for a_ in ax:
        a_.grid(True, alpha=0.3)
        if settle is not None:
            a_.axvline(settle, color='k', ls='--', lw=0.8)
    fig.suptitle('sim_plant + controller (ROS 2, real time): seesaw from x = 0.25 m, theta = -10 deg')
    fig.tight_layout()
    fig.savefig(out / 'closed_loop.png', dpi=110)
    print(f'plot: {out / "closed_loop.png"}; metrics: {out / "metrics.json"}')
    return 0 if settle is not None else 3


if __name__ == '__main__':
    sys.exit(main())
