"""
Throughput of the batch closed-loop simulator against the scalar one, in one run.  Not a test.

    python bench/bench_batch.py [--seconds 2] [--sizes 1,10,100,1000,10000] [--sensor rig]

DSMFNNC on seesaw_lagrange (its I x B box, random initial states) with the rig's sensor model, 500 Hz, 4 RK4 sub-steps;
prints closed-loop control steps per second (cases x ticks / wall time) for ``simulate()`` on one case and for
``simulate_batch`` at each batch size, on one core (no threads: OPENBLAS/OMP set to 1 before numpy loads), with
the numpy backend or the numba one (``--backend``; the same numbers).
"""
from __future__ import annotations

import os

for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

import argparse  # noqa: E402, I100
import time  # noqa: E402

from dsmfnnc_ros.control import build_controller  # noqa: E402
from dsmfnnc_ros.experiments.batch import BatchCase, HAVE_NUMBA, simulate_batch  # noqa: E402
from dsmfnnc_ros.experiments.simulate import SimConfig, simulate  # noqa: E402
from dsmfnnc_ros.models import make_plant  # noqa: E402
from dsmfnnc_ros.models.sensor import RigSensor  # noqa: E402
import numpy as np  # noqa: E402


def draws(n: int, seed: int = 0) -> list[BatchCase]:
    rng = np.random.default_rng(seed)
    return [BatchCase({'I': float(rng.uniform(0.08, 0.25)), 'B': float(rng.uniform(2.0, 10.0)),
                       'm': float(rng.uniform(0.4, 0.55))},
                      x0=(float(rng.uniform(-0.3, 0.3)), 0.0, float(rng.uniform(-0.17, 0.17)), 0.0))
            for _ in range(n)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--seconds', type=float, default=2.0, help='simulated time per case, s')
    ap.add_argument('--sizes', default='1,10,100,1000,10000')
    ap.add_argument('--sensor', default='rig', choices=('exact', 'rig', 'can'))
    ap.add_argument('--backend', default='auto', choices=('auto', 'numpy', 'numba'))
    a = ap.parse_args()
    ticks = int(round(a.seconds * 500)) + 1
    plant = make_plant('seesaw_lagrange')
    sensor = RigSensor.for_plant(plant) if a.sensor != 'exact' else None
    t0 = time.perf_counter()
    simulate(plant, build_controller({}), plant.x0_paper(), SimConfig(t_final_s=a.seconds, sensor=sensor))
    scalar = ticks / (time.perf_counter() - t0)
    print(f'scalar simulate(): {scalar:,.0f} control steps/s ({a.seconds:g} s simulated, sensor {a.sensor}); '
          f'batch backend {a.backend}{" (numba installed)" if HAVE_NUMBA else ""}')
    if a.backend != 'numpy' and HAVE_NUMBA:
        simulate_batch(draws(2), t_final_s=0.01, backend='numba')           # compiled (or loaded) before timing
    for n in [int(v) for v in a.sizes.split(',')]:
        cases = draws(n)
        t0 = time.perf_counter()
        res = simulate_batch(cases, sensor=a.sensor, t_final_s=a.seconds, keep='none', backend=a.backend)
        wall = time.perf_counter() - t0
        print(f'batch N = {n:>6}: {res.steps / wall:>12,.0f} control steps/s ({wall:.2f} s wall, '
              f'{res.steps / wall / scalar:.0f}x scalar)')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
