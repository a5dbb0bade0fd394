"""
What ``dsmfnnc-commission`` predicts for the identified rig, offline (no ROS): settling and the force at rest.

Each configuration runs from the paper's initial state on the identified model, |u| <= force_limit_n, on the sensing
path the rig has (``exact``: the states; ``rig``: the encoders' counts; ``can``: the counts with the CAN path's
measurement latency and actuation delay, models/sensor.py), as ``dsmfnnc-experiment`` runs it.  The LQR is designed
on the identified model and runs on exact states: the reference issue 19's figures compare with.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

from dsmfnnc_ros.control import build_controller
from dsmfnnc_ros.experiments.simulate import SimConfig, simulate
from dsmfnnc_ros.models import make_plant
from dsmfnnc_ros.models.sensor import RIG_ACTUATION_DELAY_S, RIG_MEASUREMENT_LATENCY_S, RigSensor
from dsmfnnc_ros.params.controller import CONTROLLER_SPECS, model_overrides

SENSORS = ('exact', 'rig', 'can')
PREDICT_T_FINAL_S = 8.0
#: force std at rest (N) under which a configuration counts as quiet (issue 19's per-rig bound)
QUIET_STD_N = 0.05


@dataclass
class Prediction:
    """One configuration's figures on the identified model (None: it did not settle)."""

    label: str
    settling_time_s: float | None
    force_std_at_rest_n: float | None
    max_abs_force_at_rest_n: float | None
    fallbacks: int = 0
    trace: Any = field(default=None, repr=False)      # (t, x, u) of the run, for the report's plot

    def row(self) -> str:
        def f(v, fmt):
            return 'not settled' if v is None else format(v, fmt)
        return (f'| {self.label} | {f(self.settling_time_s, ".2f")} | {f(self.force_std_at_rest_n, ".3f")} | '
                f'{f(self.max_abs_force_at_rest_n, ".2f")} |')


def _run(plant, values: Mapping[str, Any], sensor: str, label: str) -> Prediction:
    rig = None
    if sensor != 'exact':
        rig = RigSensor.for_plant(plant, latency_s=RIG_MEASUREMENT_LATENCY_S if sensor == 'can' else 0.0)
    cfg = SimConfig(t_final_s=PREDICT_T_FINAL_S, sensor=rig,
                    actuation_delay_s=RIG_ACTUATION_DELAY_S if sensor == 'can' else 0.0)
    law = {k: v for k, v in values.items() if k in CONTROLLER_SPECS}     # the node's own (topics ...) left out
    r = simulate(plant, build_controller(law), plant.x0_paper(), cfg)
    m = r.metrics
    ok = bool(m['stable']) and m['settling_time_s'] is not None
    health = getattr(r.estimator, 'health', None)
    return Prediction(label, m['settling_time_s'] if ok else None, m['force_std_at_rest_n'] if ok else None,
                      m['max_abs_force_at_rest_n'] if ok else None,
                      int(health.fallbacks) if health is not None else 0, (r.t, r.x, r.u))


def predict(configs: Sequence[tuple[str, Mapping[str, Any]]], model_values: Mapping[str, Any],
            sensor: str) -> list[Prediction]:
    """
    Return the figures of each (label, controller parameter set) on the model of ``model_values``, then the LQR's.

    The plant is ``model_values``' ``model_plant`` with its ``model_params`` (the identified rig); the LQR is designed
    on it and runs on exact states.
    """
    if sensor not in SENSORS:
        raise ValueError(f'sensor must be one of {SENSORS}, got {sensor!r}')
    model = model_overrides(model_values)
    name = str(model_values.get('model_plant', 'seesaw_lagrange'))
    plant = make_plant(name, **model)
    lqr = {'law': 'lqr', 'model_plant': name, **{f'model_params.{k}': v for k, v in model.items()}}
    rows = [_run(plant, values, sensor, f'{label} ({sensor})') for label, values in configs]
    return rows + [_run(plant, lqr, 'exact', 'LQR on the identified model (exact states)')]


def choose(rows: Sequence[Prediction], quiet_std_n: float = QUIET_STD_N) -> Prediction | None:
    """
    Return the configuration to commission: the fastest of those quiet at rest, else the quietest settled one.

    Quiet: force std at rest <= ``quiet_std_n`` (issue 19's per-rig bound).  None when none settled.
    """
    settled = [r for r in rows if r.settling_time_s is not None]
    quiet = [r for r in settled if r.force_std_at_rest_n <= quiet_std_n]
    if quiet:
        return min(quiet, key=lambda r: r.settling_time_s)
    return min(settled, key=lambda r: r.force_std_at_rest_n, default=None)


def plot_predictions(path: str, rows: Sequence[Prediction], model_values: Mapping[str, Any]) -> None:
    """Write a PNG of the predicted runs: cart position, wedge angle and force against time, one line each."""
    import math

    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    plant = make_plant(str(model_values.get('model_plant', 'seesaw_lagrange')), **model_overrides(model_values))
    bands = plant.settle_bands()
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for r in rows:
        if r.trace is None:
            continue
        t, x, u = r.trace
        axes[0].plot(t, x[:, 0], lw=1.0, label=r.label)
        axes[1].plot(t, [math.degrees(v) for v in x[:, 2]], lw=1.0)
        axes[2].plot(t, u, lw=0.6)
    for ax, i, k in ((axes[0], 0, 1.0), (axes[1], 2, 180.0 / math.pi)):
        for sgn in (-1, 1):
            ax.axhline(sgn * bands[i] * k, color='grey', lw=0.6, ls='--')
    axes[0].set_ylabel('cart x [m]')
    axes[1].set_ylabel('wedge theta [deg]')
    axes[2].set_ylabel('force [N]')
    axes[2].set_xlabel('t [s]')
    axes[0].legend(fontsize=8)
    axes[0].set_title("predicted on the identified model, from the paper's initial state (dashed: settling bands)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
