"""
Force chatter at equilibrium from encoder quantisation, and what the boundary layer phi1 trades for it.

The rig's encoders (``cart_counts_per_m`` 20000, ``wedge_counts_per_rad`` 4096*4/2pi: 50 um and
0.022 deg per count) feed the CAN bridge's velocity filter (``FilteredDifferentiator``, 1 kHz
frames); the controller steps at 500 Hz on those states (``RigSensor`` in ``simulate()``, the same as
``dsmfnnc-experiment --sensor rig``).  The quantised velocities go through s1
into the hitting term K_hat sat(s1 / phi1), so the force chatters around equilibrium although the
plant has settled.  A wider boundary layer (phi1) or a lower velocity bandwidth calms it; the price
is paid in the robustness grid (docs/control_law.md section 8.2: I x B, same gains).  Prints one line per
setting.  Not a test.

    python bench/chatter_quantisation.py
"""
from __future__ import annotations

import argparse
import math

from dsmfnnc_ros.control import build_controller
from dsmfnnc_ros.experiments.simulate import SimConfig, simulate
from dsmfnnc_ros.models import make_plant
from dsmfnnc_ros.models.seesaw_lagrange import X0_PAPER
from dsmfnnc_ros.models.sensor import RigSensor
from dsmfnnc_ros.params import CONTROLLER_SPECS
import numpy as np

GRID = [{'I': I, 'B': B} for I in (0.08, 0.15, 0.25) for B in (2.0, 5.0, 10.0)]  # noqa: E741


def chatter(gains: dict, bandwidth_hz: float, t_final_s: float = 8.0, t_settled_s: float = 3.0):
    """(std, max |F|) of the force after t_settled_s with the rig's sensing path (RigSensor)."""
    plant = make_plant('seesaw_lagrange')
    r = simulate(plant, build_controller(gains, model=plant), X0_PAPER,
                 SimConfig(t_final_s=t_final_s, control_rate_hz=500.0, physics_substeps=4,
                           sensor=RigSensor(velocity_bandwidth_hz=bandwidth_hz)))
    f = r.u[r.t >= t_settled_s]
    return float(f.std()), float(np.abs(f).max())


def settling(gains: dict, **plant_params) -> float:
    plant = make_plant('seesaw_lagrange', **plant_params)
    r = simulate(plant, build_controller(gains, model=plant), X0_PAPER, SimConfig(t_final_s=8.0))
    ts = r.metrics.get('settling_time_s')
    return math.inf if ts is None or not r.metrics.get('stable', True) else float(ts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--phi1-factors', default='1,1.5,2', help='multiples of the shipped phi1')
    ap.add_argument('--bandwidths', default='20,40,80', help='velocity_bandwidth_hz values')
    a = ap.parse_args()
    phi1 = CONTROLLER_SPECS['phi1'].default
    print(f'shipped phi1 = {phi1}; settling: nominal and worst over the I x B grid, exact sensing')
    for f in (float(v) for v in a.phi1_factors.split(',')):
        g = {'phi1': phi1 * f}
        worst = max(settling(g, **case) for case in GRID)
        for bw in (float(v) for v in a.bandwidths.split(',')):
            std, peak = chatter(g, bw)
            print(f'phi1 x{f:<4g} velocity bandwidth {bw:3.0f} Hz: force at equilibrium std {std:.3f} N, '
                  f'max |F| {peak:.2f} N;  settling nominal {settling(g):.2f} s, grid worst {worst:.2f} s')


if __name__ == '__main__':
    main()
