"""
Issue 19's lead, measured, not in the package: the model filter's prediction plus the plant's nonlinear residual.

    python bench/nonlinear_prediction.py linear|nl BENCH [BENCH's arguments]
    e.g. python bench/nonlinear_prediction.py nl bench/per_rig.py --seed 5
         python bench/nonlinear_prediction.py nl bench/own_model_off.py

``ModelKalman`` predicts with the model's linearisation; a right model errs through a pass at speed (the coupling
terms of the seesaw: Coriolis, centripetal, the inertia m x^2), 50-90 counts of wedge innovation, and the health
check falls back with the right model (docs/estimators.md, "False alarms").  ``nl`` adds, over each prediction
interval, the difference between the model's own accelerations (``free_accelerations``) and the linearisation's,
taken at the interval's start (Euler: dt on the velocities, dt^2/2 on the positions), then runs BENCH in this
process (its pools fork from it, so their filters predict the same).  ``linear`` runs BENCH unchanged.  The batch
filter (``BatchModelFilter``, dsmfnnc-tune's) is not patched: a bench that uses it sees the linear prediction.
"""
from __future__ import annotations

import runpy
import sys

from dsmfnnc_ros.control import estimators

_linear_propagate = estimators.ModelKalman._propagate


def _propagate_with_the_nonlinear_residual(self, x, t0: float, t1: float, out) -> None:
    x0 = [float(v) for v in x[:4]]
    _linear_propagate(self, x, t0, t1, out)
    if self.plant is None:
        return
    dt = t1 - t0
    u, _ = self._force_at(t0)
    accelerations = self.plant.free_accelerations(x0, u, 0.0)
    for j, (ip, iv) in enumerate(zip(self.pos_idx, self.vel_idx)):
        linear = sum(self.A[iv][k] * x0[k] for k in range(4)) + self.B[iv] * u
        residual = accelerations[j] - linear
        out[iv] += residual * dt
        out[ip] += 0.5 * residual * dt * dt


def main() -> None:
    if len(sys.argv) < 3 or sys.argv[1] not in ('linear', 'nl'):
        sys.exit(__doc__.split('\n\n')[1])
    mode, bench = sys.argv[1], sys.argv[2]
    if mode == 'nl':
        estimators.ModelKalman._propagate = _propagate_with_the_nonlinear_residual
    sys.argv = [bench, *sys.argv[3:]]
    runpy.run_path(bench, run_name='__main__')


if __name__ == '__main__':
    main()
