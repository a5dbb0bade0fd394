"""
``dsmfnnc-tune``: robust DSMFNNC gains for a box of plant parameters, scored on a Monte-Carlo batch.

The plant's parameters are uncertain within a box (``--param-box I=0.08:0.25 ...``, or the values ``dsmfnnc-identify``
wrote, +- their 95 % intervals: ``--from-identified``).  Every candidate gain set is simulated on the same batch of
plants from that box -- the nominal plant, the box's corners and a Latin-hypercube sample -- with the rig's sensing
path (``--sensor``), by the batch simulator (``experiments.batch``), and scored

    score = P_q(settling time) + w_nominal * settling(nominal) + w_chatter * P_c(force std at rest)
            [+ 100 s/N * max(0, P_c(force std at rest) - --quiet-std-n)]

(a case that does not settle, touches a track end or diverges counts as 2 x ``--t-final``; q = ``--percentile``,
c = ``--chatter-percentile``, by default the median: the settling term already answers for the rare rough case).
The candidates: the three sliding poles, turned into c1, c2 and z_max/phi_z by the pole-placement helper
(``design_decoupled_surface``, eqs. 2, 3, 12, on the nominal plant's linearisation), phi_z, the boundary layer phi1,
the adaptation gains (eqs. 28, 30), K_hat(0), the FNN's input ranges and the adaptation dead zone, searched by optuna
(TPE).  The first candidate is the shipped gain set (then any ``--start-from`` files), so the result never scores
worse on the tuning batch than they do.  A surface whose C B (d(s1_dot)/du) changes sign on a corner of the box is
rejected without a simulation (it pushes the wrong way there).  Early
stopping: a candidate whose nominal-and-corners stage scores worse than the median of the earlier ones is pruned
before the rest of the batch; the study stops after ``--patience`` candidates without an
improvement.  The study lives in an SQLite file: the same command again resumes it.

At the end the best gains and the shipped ones are both run on a second, independent batch (``--draws`` plants, the
"verification batch"), beside the reference LQR on the nominal plant; ``--out controller.yaml`` gets the whole
controller parameter file (loadable with ``--params-file`` as it is) and ``controller.tune.md`` / ``.json`` / ``.png``
the score distributions.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import hashlib
import json
import math
from pathlib import Path
import signal
import sys
import time
from typing import Any, Mapping, Sequence

import numpy as np

from .args import OneLineParser
from .batch import BatchCase, BatchRunner, SENSORS
from .identify import read_identified
from .simulate import SimConfig, simulate
from ..control import build_controller
from ..control.model import design_surface, make_model
from ..control.surfaces import design_decoupled_surface, linear_surface_row, sliding_poles
from ..models import make_plant
from ..models.disturbance import parse_disturbance
from ..models.seesaw_lagrange import SeesawParams
from ..models.sensor import RIG_ACTUATION_DELAY_S, RIG_MEASUREMENT_LATENCY_S, RigSensor
from ..params import CONTROLLER_SPECS, controller_yaml, defaults, validate
from ..params.files import CI95_PREFIX, controller_values_from_files, ParamsFileError, read_params_file

PLANTS = ('seesaw_lagrange',)
#: parameters a box may span (the seesaw's physics; the rig's limits are not uncertain)
BOX_NAMES = ('m', 'M', 'r1', 'r2', 'I', 'B', 'mu', 'g')

#: the search space: name -> (low, high, log scale).  The poles are the sliding motion's on the nominal plant, 1/s:
#: one real pole and a pair around ``pole_pair_per_s`` split by ``pole_pair_split`` (>= 0: real, at (1 +- split)
#: times; < 0: complex, imaginary part |split| times).  Why complex pairs up to 2.5: the surfaces whose sliding motion
#: stays fastest over the whole I x B x m box (a scan of 20 000 linear surfaces on the box's corners: slowest sliding
#: pole 1.3-1.6 1/s) have nominal poles like -2.9 +- 5.5j, -1.7.
SPACE: dict[str, tuple[float, float, bool]] = {
    'pole_real_per_s': (1.0, 9.0, False),
    'pole_pair_per_s': (1.0, 9.0, False),
    'pole_pair_split': (-2.5, 0.9, False),
    'phi_z': (0.5, 10.0, False),
    'phi1': (0.03, 1.0, True),
    'eta_theta_per_s': (5.0, 500.0, True),
    'eta_k_per_s': (0.0, 20.0, False),
    'k_hat_init_n': (0.0, 10.0, False),
    'fnn_s1_range': (0.5, 4.0, False),
    'fnn_s1_dot_range': (2.0, 20.0, False),
    'dead_zone': (0.0, 0.3, False),
    's1_dot_filter_tau_s': (0.002, 0.05, True),
}
#: gains written with this many significant digits (and scored as written)
DIGITS = 4
SPACE_VERSION = 4


class TuneError(ValueError):
    """Bad input: the message is the one line the CLI prints."""


# -- the box -------------------------------------------------------------------------------------------
def _finite(text: str, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise TuneError(f'{what}: {text!r} is not a number') from None
    if not math.isfinite(v):
        raise TuneError(f'{what}: {text!r} is not finite')
    return v


def parse_box(items: Sequence[str]) -> dict[str, tuple[float, float]]:
    """``['I=0.08:0.25', 'B=5']`` -> {'I': (0.08, 0.25), 'B': (5.0, 5.0)}: names checked, lo <= hi, finite."""
    box: dict[str, tuple[float, float]] = {}
    for item in items:
        name, sep, rng = item.partition('=')
        name = name.strip()
        if not sep or not name:
            raise TuneError(f'--param-box {item!r}: expected NAME=LO:HI')
        if name not in BOX_NAMES:
            raise TuneError(f'--param-box {item!r}: unknown parameter {name!r} (one of {", ".join(BOX_NAMES)})')
        lo_text, colon, hi_text = rng.partition(':')
        lo = _finite(lo_text, f'--param-box {name}')
        hi = _finite(hi_text, f'--param-box {name}') if colon else lo
        if lo > hi:
            raise TuneError(f'--param-box {name}: min {lo:g} > max {hi:g}')
        box[name] = (lo, hi)
    return box


def _read_yaml(path: str, option: str):
    import yaml
    try:
        with open(path) as fh:
            return yaml.safe_load(fh)
    except OSError as exc:
        raise TuneError(f'{option} {path}: {exc.strerror or exc}') from None
    except yaml.YAMLError as exc:
        raise TuneError(f'{option} {path}: not YAML ({str(exc).splitlines()[0]})') from None


def box_from_identified(path: str, ci_scale: float = 1.0) -> tuple[dict, dict, list[str]]:
    """
    Read ``dsmfnnc-identify --out``: (box value +- ci_scale x its 95 % interval, nominal values, notes).

    The file is the controller parameter file it writes (``model_params.<field>`` and ``model_params_ci95.<field>``;
    a held value is nominal without a span) or the earlier ``{name: {value, ci95}}``.  A parameter the
    identification could not determine (null value) keeps the plant's default and is said so.
    """
    data = _read_yaml(path, '--from-identified')
    held: dict[str, float] = {}
    if isinstance(data, dict) and any(isinstance(v, dict) and 'ros__parameters' in v for v in data.values()):
        try:
            data, held = read_identified(path)
        except ValueError as exc:
            raise TuneError(f'--from-identified {exc}') from None
    if not isinstance(data, dict) or not data:
        raise TuneError(f'--from-identified {path}: expected {{name: {{value, ci95}}}} as dsmfnnc-identify writes')
    box, nominal, notes = {}, {}, []
    for name, entry in data.items():
        if name not in BOX_NAMES:
            raise TuneError(f'--from-identified {path}: unknown parameter {name!r}')
        if not isinstance(entry, dict) or 'value' not in entry:
            raise TuneError(f'--from-identified {path}: {name}: expected {{value, ci95}}')
        if entry['value'] is None:
            notes.append(f'{name} was not identified ({entry.get("reason", "no reason given")}): '
                         f'held at the default {getattr(SeesawParams, name):g}')
            continue
        value = _finite(str(entry['value']), f'--from-identified {name}')
        ci = entry.get('ci95')
        if not (isinstance(ci, (list, tuple)) and len(ci) == 2):
            raise TuneError(f'--from-identified {path}: {name}: ci95 must be [low, high]')
        lo_ci, hi_ci = (_finite(str(v), f'--from-identified {name} ci95') for v in ci)
        if not lo_ci <= value <= hi_ci:
            raise TuneError(f'--from-identified {path}: {name}: value {value:g} outside its ci95 '
                            f'[{lo_ci:g}, {hi_ci:g}]')
        nominal[name] = value
        box[name] = (value - ci_scale * (value - lo_ci), value + ci_scale * (hi_ci - value))
    for name, value in held.items():
        if name in BOX_NAMES:
            nominal[name] = _finite(str(value), f'--from-identified {name}')
    return box, nominal, notes


def box_cases(box: Mapping[str, tuple[float, float]], nominal: Mapping[str, float], draws: int, seed: int,
              corners: bool, disturbance: str = 'none') -> list[BatchCase]:
    """Return the nominal plant, then (``corners``) every corner of the box, then ``draws`` Latin-hypercube plants."""
    from scipy.stats import qmc
    names = sorted(box)
    cases = [BatchCase(plant_params=dict(nominal), disturbance=disturbance)]
    spans = [n for n in names if box[n][0] < box[n][1]]
    if corners and spans:
        for bits in range(2 ** len(spans)):
            p = dict(nominal)
            p.update({n: box[n][(bits >> j) & 1] for j, n in enumerate(spans)})
            cases.append(BatchCase(plant_params=p, disturbance=disturbance))
    if draws > 0:
        lo = np.array([box[n][0] for n in names])
        hi = np.array([box[n][1] for n in names])
        unit = qmc.LatinHypercube(d=max(1, len(names)), seed=seed).random(draws)
        for row in lo + unit[:, :len(names)] * (hi - lo):
            p = dict(nominal)
            p.update({n: float(v) for n, v in zip(names, row)})
            cases.append(BatchCase(plant_params=p, disturbance=disturbance))
    return cases


# -- candidates ----------------------------------------------------------------------------------------------
def _round(v: float) -> float:
    return float(f'{v:.{DIGITS}g}')


def poles_of(point: Mapping[str, float]) -> list[complex]:
    a, b, s = point['pole_real_per_s'], point['pole_pair_per_s'], point['pole_pair_split']
    if s >= 0.0:
        return [complex(-a), complex(-b * (1.0 + s)), complex(-b * (1.0 - s))]
    return [complex(-a), complex(-b, b * abs(s)), complex(-b, -b * abs(s))]


def gains_from_point(point: Mapping[str, float], A: np.ndarray, B: np.ndarray, main_pair: int = 1) -> dict:
    """
    One candidate's gain set (rounded to ``DIGITS``): the surfaces designed for its poles, the rest as drawn.

    Raises ValueError when the poles give no decoupled surface or a gain is out of its range.
    """
    d = design_decoupled_surface(A, B, poles_of(point), main_pair)
    phi_z = _round(point['phi_z'])
    g = {'law': 'dsmfnnc', 'main_pair': main_pair, 'c1': _round(d.c1), 'c2': _round(d.c2), 'z_sign': d.z_sign,
         'b1_sign': d.b1_sign, 'phi_z': phi_z, 'z_max': _round(d.z_max_for(phi_z))}
    for name in ('phi1', 'eta_theta_per_s', 'eta_k_per_s', 'k_hat_init_n', 'fnn_s1_range', 'fnn_s1_dot_range',
                 'dead_zone', 's1_dot_filter_tau_s'):
        g[name] = _round(point[name])
    build_controller({**defaults(), **g})           # every range check of the schema and the law
    return g


def surface_margins(gains: Mapping[str, Any], linearisations) -> tuple[float, float]:
    """
    Return (smallest b1_sign C B, slowest sliding pole's speed in 1/s) of the gains' linear surface over plants.

    C B is d(s1_dot)/du in the linear region (eq. 2 with eq. 12 unsaturated); where its sign is not ``b1_sign`` the
    hitting control pushes s1 the wrong way, so a surface with a margin <= 0 on a corner of the box cannot hold it.
    """
    k = gains['z_sign'] * gains['z_max'] / gains['phi_z']
    C = linear_surface_row(gains['c1'], gains['c2'], k, gains['main_pair'])
    margin, speed = math.inf, math.inf
    for A, B in linearisations:
        cb = gains['b1_sign'] * float(C @ np.asarray(B).reshape(4))
        margin = min(margin, cb)
        if cb > 0:
            speed = min(speed, float(-sliding_poles(A, B, C).real.max()))
    return margin, speed


def point_of_gains(gains: Mapping[str, Any], A: np.ndarray, B: np.ndarray) -> dict[str, float]:
    """Return a gain set's search-space point (its sliding poles on this linearisation), clipped into the space."""
    k = gains['z_sign'] * gains['z_max'] / gains['phi_z']
    poles = sliding_poles(A, B, linear_surface_row(gains['c1'], gains['c2'], k, gains['main_pair']))
    real = sorted((p for p in poles if abs(p.imag) < 1e-9), key=lambda p: -p.real)
    if len(real) == 3:
        a, p2, p3 = -real[0].real, -real[1].real, -real[2].real
        b = (p2 + p3) / 2.0
        split = (p3 - p2) / (2.0 * b)
    else:
        a = -real[0].real
        pair = [p for p in poles if abs(p.imag) >= 1e-9][0]
        b, split = -pair.real, -abs(pair.imag) / -pair.real
    point = {'pole_real_per_s': a, 'pole_pair_per_s': b, 'pole_pair_split': split}
    point.update({n: float(gains[n]) for n in SPACE if n in gains})
    return {n: float(min(max(v, SPACE[n][0]), SPACE[n][1])) for n, v in point.items()}


# -- scoring -------------------------------------------------------------------------------------------------
@dataclass
class Evaluation:
    settling_s: np.ndarray          # per case; inf where it did not settle (or touched a track end, or diverged)
    force_std_at_rest_n: np.ndarray   # per case; nan where it did not settle
    max_abs_force_at_rest_n: np.ndarray
    nominal_at: tuple = (0,)        # the nominal plant's cases (one per sensing path); () if none

    @property
    def failures(self) -> int:
        return int(np.count_nonzero(~np.isfinite(self.settling_s)))

    @property
    def nominal_settling_s(self) -> float:
        """Return the nominal plant's settling time, the slowest over the sensing paths (inf if one did not settle)."""
        return float(max(self.settling_s[i] for i in self.nominal_at)) if self.nominal_at else math.nan

    def summary(self, percentile: float) -> dict:
        ts = self.settling_s
        std, fmax = self.force_std_at_rest_n, self.max_abs_force_at_rest_n

        def pct(a, q):
            a = a[~np.isnan(a)]
            return float(np.percentile(a, q, method='higher')) if a.size else None

        def settle(q):                    # None: the cases at that percentile did not settle
            v = np.percentile(ts, q, method='higher')
            return float(v) if math.isfinite(v) else None

        return {'cases': int(ts.size), 'failures': self.failures,
                'settling_nominal_s': self.nominal_settling_s if math.isfinite(self.nominal_settling_s) else None,
                'settling_p50_s': settle(50), f'settling_p{percentile:g}_s': settle(percentile),
                'settling_p95_s': settle(95), 'settling_p99_s': settle(99), 'settling_max_s': settle(100),
                'force_std_at_rest_median_n': pct(std, 50), 'force_std_at_rest_p95_n': pct(std, 95),
                'force_std_at_rest_max_n': pct(std, 100), 'max_abs_force_at_rest_p95_n': pct(fmax, 95),
                'max_abs_force_at_rest_max_n': pct(fmax, 100)}


def concat(evaluations: Sequence[Evaluation]) -> Evaluation:
    """Join evaluations case after case (each one's nominal cases stay the nominal)."""
    offsets = np.cumsum([0] + [e.settling_s.size for e in evaluations[:-1]])
    nominal_at = tuple(int(o + i) for o, e in zip(offsets, evaluations) for i in e.nominal_at)
    return Evaluation(*(np.concatenate([getattr(e, f) for e in evaluations])
                        for f in ('settling_s', 'force_std_at_rest_n', 'max_abs_force_at_rest_n')),
                      nominal_at=nominal_at)


def evaluation_of(metrics: Sequence[Mapping], nominal_first: bool = True) -> Evaluation:
    ts = np.array([m['settling_time_s'] if m['stable'] and m['settling_time_s'] is not None else math.inf
                   for m in metrics])
    std = np.array([m['force_std_at_rest_n'] if m['force_std_at_rest_n'] is not None else math.nan for m in metrics])
    fmax = np.array([m['max_abs_force_at_rest_n'] if m['max_abs_force_at_rest_n'] is not None else math.nan
                     for m in metrics])
    return Evaluation(ts, std, fmax, nominal_at=(0,) if nominal_first else ())


@dataclass(frozen=True)
class Scoring:
    percentile: float = 95.0         # of the settling times over the batch
    nominal_weight: float = 1.0      # times the nominal plant's settling time (the slowest sensing path's), s/s
    chatter_weight: float = 1.0      # times the chatter percentile of the at-rest force std, s/N
    chatter_percentile: float = 50.0
    fail_s: float = 12.0             # a case that does not settle counts as this settling time, s
    quiet_std_n: float = 0.0         # > 0: a chatter percentile above this costs quiet_weight per N more (0: off)
    quiet_weight: float = 100.0      # s/N

    def score(self, ev: Evaluation) -> float:
        ts = np.where(np.isfinite(ev.settling_s), ev.settling_s, self.fail_s)
        std = ev.force_std_at_rest_n[np.isfinite(ev.force_std_at_rest_n)]
        chatter = float(np.percentile(std, self.chatter_percentile, method='higher')) if std.size else 10.0
        nominal = max((ts[i] for i in ev.nominal_at), default=ts[0])
        loud = self.quiet_weight * max(0.0, chatter - self.quiet_std_n) if self.quiet_std_n > 0.0 else 0.0
        return float(np.percentile(ts, self.percentile, method='higher') + self.nominal_weight * nominal
                     + self.chatter_weight * chatter + loud)

    def key_fields(self) -> dict:
        """Return what names a study: the quiet bound only when it is on (studies before it keep their names)."""
        return {k: v for k, v in self.__dict__.items() if self.quiet_std_n > 0.0 or not k.startswith('quiet')}


def lqr_reference(nominal: Mapping[str, float], sensor: str, t_final_s: float) -> dict:
    """Run the reference LQR (the schema's lqr_q, lqr_r) on the nominal plant with the same sensing: its metrics."""
    plant = make_plant('seesaw_lagrange', **dict(nominal))
    values = {**defaults(), 'law': 'lqr'}
    ctrl = build_controller(values, model=plant)
    can = sensor == 'can'
    rig = RigSensor.for_plant(plant, latency_s=RIG_MEASUREMENT_LATENCY_S if can else 0.0) if sensor != 'exact' else None
    cfg = SimConfig(t_final_s=t_final_s, control_rate_hz=values['rate_hz'], sensor=rig,
                    actuation_delay_s=RIG_ACTUATION_DELAY_S if can else 0.0)
    return simulate(plant, ctrl, plant.x0_paper(), cfg).metrics


# -- the study -----------------------------------------------------------------------------------------------
@dataclass
class TuneSettings:
    box: dict
    nominal: dict
    sensor: str = 'rig'             # one of SENSORS, or several joined by '+': every case runs on each
    t_final_s: float = 6.0
    tune_draws: int = 200
    draws: int = 1000
    seed: int = 0
    scoring: Scoring = Scoring()
    disturbance: str = 'none'
    corners: bool = True
    base: dict = field(default_factory=dict)   # the values every run takes besides the tuned gains (--params-file)

    def key(self) -> str:
        """Return the study's name: the same settings resume the same study."""
        fields_ = {'box': {k: list(v) for k, v in sorted(self.box.items())}, 'nominal': self.nominal,
                   'sensor': self.sensor, 't_final_s': self.t_final_s, 'tune_draws': self.tune_draws,
                   'seed': self.seed, 'scoring': self.scoring.key_fields(), 'disturbance': self.disturbance,
                   'corners': self.corners, 'space': SPACE_VERSION}
        if self.base:
            fields_['base'] = self.base
        text = json.dumps(fields_, sort_keys=True)
        return 'dsmfnnc-tune-' + hashlib.sha1(text.encode()).hexdigest()[:12]


class Tuner:
    """Hold the objective and its batches (ROS-free; ``main`` is the CLI around it)."""

    def __init__(self, settings: TuneSettings, runner: BatchRunner):
        self.s = settings
        self.runner = runner
        self.A, self.B = make_plant('seesaw_lagrange', **settings.nominal).linearize()
        cases = box_cases(settings.box, settings.nominal, settings.tune_draws, settings.seed, settings.corners,
                          settings.disturbance)
        n_first = 1 + (2 ** sum(lo < hi for lo, hi in settings.box.values()) if settings.corners else 0)
        self.stage1, self.stage2 = cases[:n_first], cases[n_first:]
        self.verify_cases = box_cases(settings.box, settings.nominal, settings.draws, settings.seed + 1, False,
                                      settings.disturbance)
        self.corner_linearisations = [make_plant('seesaw_lagrange', **c.plant_params).linearize()
                                      for c in self.stage1]

    def run(self, gains: Mapping, cases: Sequence[BatchCase], nominal_first: bool = True) -> Evaluation:
        """Evaluate the cases on each sensing path, one after the other (the nominal first, unless told not)."""
        return concat([evaluation_of(self.runner.run(cases, gains={**defaults(), **self.s.base, **gains}, sensor=sensor,
                                                     t_final_s=self.s.t_final_s, keep='metrics').metrics,
                                     nominal_first)
                       for sensor in self.s.sensor.split('+')])

    def objective(self, trial) -> float:
        import optuna
        point = {}
        for name, (lo, hi, log) in SPACE.items():
            point[name] = trial.suggest_float(name, lo, hi, log=log)
        try:
            gains = gains_from_point(point, self.A, self.B)
        except ValueError as exc:
            trial.set_user_attr('rejected', str(exc))
            return 3.0 * self.s.scoring.fail_s
        trial.set_user_attr('gains', gains)
        margin, speed = surface_margins(gains, self.corner_linearisations)
        trial.set_user_attr('slowest_sliding_pole_per_s', speed)
        if margin <= 0.0 and not trial.user_attrs.get('shipped'):
            trial.set_user_attr('rejected', f'C B changes sign in the box (margin {margin:.3g})')
            return 3.0 * self.s.scoring.fail_s
        first = self.run(gains, self.stage1)
        s1 = self.s.scoring.score(first)
        trial.report(s1, 0)
        if trial.should_prune():
            trial.set_user_attr('stage1_failures', first.failures)
            raise optuna.TrialPruned()
        if not self.stage2:
            return s1
        ev = concat([first, self.run(gains, self.stage2, nominal_first=False)])
        trial.set_user_attr('summary', ev.summary(self.s.scoring.percentile))
        return self.s.scoring.score(ev)


def shipped_gains() -> dict:
    g = defaults()
    return {k: g[k] for k in ('main_pair', 'c1', 'c2', 'z_sign', 'b1_sign', 'phi_z', 'z_max', 'phi1',
                              'eta_theta_per_s', 'eta_k_per_s', 'k_hat_init_n', 'fnn_s1_range',
                              'fnn_s1_dot_range', 'dead_zone', 's1_dot_filter_tau_s')}


def read_gains_file(path: str, option: str = '--start-from') -> dict:
    """
    Return the tunable gains of a controller parameter file (``--start-from``; missing ones are the shipped).

    A file with ``surface_design: model`` gives the surfaces designed on its model (``design_surface``, as the
    controller places them at configure), so that a search starts from a per-rig design, not from the file's manual
    c1 and c2 the design overrides.
    """
    doc = _read_yaml(path, option)
    nodes = [v['ros__parameters'] for v in (doc or {}).values() if isinstance(v, dict)
             and isinstance(v.get('ros__parameters'), dict)] if isinstance(doc, dict) else []
    if len(nodes) != 1:
        raise TuneError(f'{option} {path}: expected one NODE: {{ros__parameters: ...}} (a --params-file)')
    values = nodes[0]
    if values.get('law', 'dsmfnnc') != 'dsmfnnc':
        raise TuneError(f'{option} {path}: law {values["law"]!r}, dsmfnnc-tune tunes dsmfnnc')
    gains = shipped_gains()
    try:
        gains.update(validate({k: v for k, v in values.items() if k in gains}))
        if values.get('surface_design') == 'model':
            merged = {**defaults(), **validate({k: v for k, v in values.items() if k in CONTROLLER_SPECS})}
            gains.update(design_surface(merged, make_model(merged)))
    except ValueError as exc:
        raise TuneError(f'{option} {path}: {exc}') from None
    return gains


def open_study(settings: TuneSettings, storage_path: Path, tuner: Tuner, start_from: Sequence[dict] = ()):
    import optuna
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    # another reader of the study file (a progress poll, sqlite3 on the command line) holds its lock for a moment:
    # wait for it (up to 30 s) instead of failing the commit with 'database is locked'
    storage = optuna.storages.RDBStorage(f'sqlite:///{storage_path}', engine_kwargs={'connect_args': {'timeout': 30.0}})
    sampler = optuna.samplers.TPESampler(seed=settings.seed, multivariate=True, n_startup_trials=12)
    pruner = optuna.pruners.MedianPruner(n_startup_trials=8, n_warmup_steps=0)
    study = optuna.create_study(study_name=settings.key(), storage=storage, direction='minimize', sampler=sampler,
                                pruner=pruner, load_if_exists=True)
    if not study.trials:
        study.enqueue_trial(point_of_gains(shipped_gains(), tuner.A, tuner.B), user_attrs={'shipped': True})
        for gains in start_from:
            study.enqueue_trial(point_of_gains(gains, tuner.A, tuner.B))
    return study


def done_trials(study) -> list:
    import optuna
    return [t for t in study.trials if t.state in (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)]


# -- the CLI ----------------------------------------------------------------------------------------------
def _report(path_stem: Path, info: dict, tuned: Evaluation, shipped: Evaluation, scoring: Scoring) -> list[Path]:
    """Write <stem>.tune.json, .md and .png (settling and at-rest force distributions, tuned against shipped)."""
    out = []
    js = path_stem.with_suffix('.tune.json')
    data = dict(info)
    data['settling_s'] = {'tuned': [None if not math.isfinite(v) else v for v in tuned.settling_s.tolist()],
                          'shipped': [None if not math.isfinite(v) else v for v in shipped.settling_s.tolist()]}
    js.write_text(json.dumps(data, indent=1) + '\n')
    out.append(js)
    s_t, s_s = info['tuned']['verification'], info['shipped']['verification']
    rows = [('score', 'score', '{:.3f}'), ('not settled (of %d runs)' % s_t['cases'], 'failures', '{}'),
            ('settling, nominal (s)', 'settling_nominal_s', '{:.3f}'),
            ('settling, median (s)', 'settling_p50_s', '{:.3f}'),
            ('settling, p95 (s)', 'settling_p95_s', '{:.3f}'), ('settling, p99 (s)', 'settling_p99_s', '{:.3f}'),
            ('settling, worst (s)', 'settling_max_s', '{:.3f}'),
            ('force std at rest, median (N)', 'force_std_at_rest_median_n', '{:.4f}'),
            ('force std at rest, p95 (N)', 'force_std_at_rest_p95_n', '{:.4f}'),
            ('max abs force at rest, p95 (N)', 'max_abs_force_at_rest_p95_n', '{:.3f}')]

    def cell(summary, key, fmt):
        v = summary.get(key)
        if v is None:
            return 'not settled' if key.startswith('settling') else '-'
        return fmt.format(v)

    lines = [f'# dsmfnnc-tune: {info["out"]}', '', f'`{info["command"]}`', '',
             f'Box ({info["plant"]}, sensor {info["sensor"]}, {info["t_final_s"]} s runs): '
             + ', '.join(f'{k} in [{lo:g}, {hi:g}]' for k, (lo, hi) in sorted(info['box'].items()))
             + f'; nominal {info["nominal"] or "the plant defaults"}.', '',
             f'Study `{info["study"]}` in `{info["storage"]}`: {info["trials_done"]} candidates '
             f'({info["trials_pruned"]} pruned), best #{info["best_trial"]} with tuning score '
             f'{info["best_score"]:.3f} (the shipped gains: {info["shipped_tuning_score"]:.3f}).', '',
             f'Verification batch: the nominal plant and {info["draws"]} Latin-hypercube draws (seed '
             f'{info["seed"] + 1}, not the tuning batch), on each sensing path ({info["sensor"]}); '
             f'score = P{scoring.percentile:g}(settling) + '
             f'{scoring.nominal_weight:g} x nominal + {scoring.chatter_weight:g} x '
             f'P{scoring.chatter_percentile:g}(force std at rest)'
             + (f' + {scoring.quiet_weight:g} x max(0, that - {scoring.quiet_std_n:g} N)' if scoring.quiet_std_n > 0
                else '') + ', a case that does not settle counts '
             f'{scoring.fail_s:g} s.', '',
             '| | tuned | shipped |', '|---|---|---|']
    for label, key, fmt in rows:
        lines.append(f'| {label} | {cell(s_t, key, fmt)} | {cell(s_s, key, fmt)} |')
    lqr = info['lqr_nominal_settling_s']
    ratios = info['tuned']['nominal_over_lqr'], info['shipped']['nominal_over_lqr']
    lines += ['', f'Reference LQR on the nominal plant, same sensing: settling {lqr:.3f} s; the tuned nominal is '
              f'{ratios[0]:.3f} x that, the shipped {ratios[1]:.3f} x.'
              if lqr else 'Reference LQR on the nominal plant: did not settle.', '', '## Tuned gains', '']
    lines += [f'- `{k}`: {v}' for k, v in info['tuned']['gains'].items()]
    md = path_stem.with_suffix('.tune.md')
    md.write_text('\n'.join(lines) + '\n')
    out.append(md)
    try:
        import matplotlib
        matplotlib.use('Agg')
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
        top = scoring.fail_s
        for ev, label in ((shipped, 'shipped'), (tuned, 'tuned')):
            ts = np.where(np.isfinite(ev.settling_s), ev.settling_s, top)
            ax[0].hist(ts, bins=60, range=(0, top), histtype='step', label=f'{label} ({ev.failures} not settled)')
            std = ev.force_std_at_rest_n[np.isfinite(ev.force_std_at_rest_n)]
            ax[1].hist(std, bins=60, histtype='step', label=label)
        ax[0].set_xlabel(f'settling time, s (not settled: {top:g})')
        ax[1].set_xlabel('force std at rest, N')
        for a in ax:
            a.set_ylabel('cases')
            a.legend()
        fig.tight_layout()
        png = path_stem.with_suffix('.tune.png')
        fig.savefig(png, dpi=90)
        plt.close(fig)
        out.append(png)
    except ImportError:
        pass
    return out


def main(argv: Sequence[str] | None = None) -> int:
    ap = OneLineParser(prog='dsmfnnc-tune',
                       description='Robust DSMFNNC gains for a box of plant parameters, scored on a Monte-Carlo '
                       "batch with the rig's sensors; writes a controller.yaml the node loads as it is.")
    ap.add_argument('--plant', default='seesaw_lagrange', help='plant model (seesaw_lagrange)')
    ap.add_argument('--param-box', action='append', default=[], metavar='NAME=LO:HI',
                    help=f'uncertain parameter range ({", ".join(BOX_NAMES)}); NAME=VALUE fixes it')
    ap.add_argument('--from-identified', metavar='FILE.yaml',
                    help='the box from dsmfnnc-identify --out: each identified value +- its 95 %% interval')
    ap.add_argument('--ci-scale', type=float, default=1.0, help='widen (>1) or narrow the identified intervals')
    ap.add_argument('--sensor', choices=SENSORS, action='append',
                    help='sensing path simulated (default: rig); given twice or more, every plant runs on each')
    ap.add_argument('--t-final', type=float, default=6.0, help='simulated time per case, s')
    ap.add_argument('--disturbance', default='none', help='disturbance on every case (dsmfnnc-experiment syntax)')
    ap.add_argument('--tune-draws', type=int, default=200, help='plants per candidate (besides nominal and corners)')
    ap.add_argument('--draws', type=int, default=1000, help='plants in the verification batch')
    ap.add_argument('--no-corners', action='store_true', help="leave the box's corners out of the tuning batch")
    ap.add_argument('--trials', type=int, default=100, help='candidates in the study (a resumed study counts its own)')
    ap.add_argument('--patience', type=int, default=40, help='stop after this many candidates without improvement')
    ap.add_argument('--timeout-s', type=float, default=None, help='stop searching after this long (wall clock)')
    ap.add_argument('--percentile', type=float, default=95.0, help='percentile of the batch that is scored')
    ap.add_argument('--nominal-weight', type=float, default=1.0, help="weight of the nominal case's settling time")
    ap.add_argument('--chatter-weight', type=float, default=1.0, help='weight of the at-rest force std, s/N')
    ap.add_argument('--chatter-percentile', type=float, default=50.0, help='percentile of the at-rest force std')
    ap.add_argument('--quiet-std-n', type=float, default=0.0,
                    help='a bound on that percentile, N: each N above it costs 100 s more (0: none; '
                    'dsmfnnc-commission passes the 0.05 N its choice asks)')
    ap.add_argument('--workers', type=int, default=1, help='processes on this machine')
    ap.add_argument('--dask', metavar='ADDRESS', help='run the batches on this Dask scheduler instead')
    ap.add_argument('--seed', type=int, default=0, help='seed of the draws and of the sampler')
    ap.add_argument('--params-file', action='append', default=[], metavar='FILE.yaml',
                    help='the configuration the node runs (the shipped config, the file dsmfnnc-identify writes): '
                    'every run takes its values, its gains are tried first, its identified intervals give the box '
                    'unless --from-identified or --param-box does, and the result carries its values')
    ap.add_argument('--start-from', action='append', default=[], metavar='controller.yaml',
                    help='also try these gains first (a --params-file, e.g. an earlier result); new studies only')
    ap.add_argument('--storage', metavar='FILE.db', help='the study (SQLite); default: next to --out')
    ap.add_argument('--quiet', action='store_true', help='no progress bar')
    ap.add_argument('--out', required=True, metavar='controller.yaml', help='controller parameter file to write')
    a = ap.parse_args(argv)
    a.argv = list(sys.argv[1:] if argv is None else argv)
    try:
        settings, notes = _settings(a)
        a.start_gains = [read_gains_file(p) for p in a.start_from]
        a.start_gains += [g for g in (read_gains_file(p, '--params-file') for p in a.params_file)
                          if g != shipped_gains()]
    except TuneError as exc:
        print(f'dsmfnnc-tune: {exc}', file=sys.stderr)
        return 1
    try:
        import optuna  # noqa: F401
        import tqdm  # noqa: F401
    except ImportError:
        print("dsmfnnc-tune: needs optuna and tqdm (pip install 'dsmfnnc_ros[tune]')", file=sys.stderr)
        return 1
    out = Path(a.out)
    storage = Path(a.storage) if a.storage else out.with_suffix('.study.db')
    for p in (out, storage):
        if not p.parent.is_dir():
            print(f'dsmfnnc-tune: {p}: no such directory {p.parent}', file=sys.stderr)
            return 1
    for n in notes:
        print(f'note: {n}', file=sys.stderr)
    try:
        runner = BatchRunner(a.workers, a.dask)
    except ValueError as exc:
        print(f'dsmfnnc-tune: {exc}', file=sys.stderr)
        return 1

    def terminate(signum, frame):      # SIGTERM as Ctrl-C: the workers are stopped, the study is kept
        raise KeyboardInterrupt

    import threading
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, terminate) if main_thread else None
    try:
        return _tune(a, settings, runner, out, storage)
    except KeyboardInterrupt:
        print(f'\ndsmfnnc-tune: interrupted; the study is kept in {storage}: the same command resumes it',
              file=sys.stderr)
        return 130
    finally:
        runner.close()
        if main_thread:
            signal.signal(signal.SIGTERM, previous)


def _settings(a) -> tuple[TuneSettings, list[str]]:
    if a.plant not in PLANTS:
        raise TuneError(f'--plant {a.plant!r}: the batch simulator has {", ".join(PLANTS)}')
    box, nominal, notes = {}, {}, []
    base = _base_values(a.params_file)
    if not a.from_identified and not a.param_box:
        a.from_identified = next((p for p in reversed(a.params_file) if _has_intervals(p)), None)
    if a.from_identified:
        if not (math.isfinite(a.ci_scale) and a.ci_scale >= 0):
            raise TuneError(f'--ci-scale {a.ci_scale}: must be a finite number >= 0')
        box, nominal, notes = box_from_identified(a.from_identified, a.ci_scale)
    explicit = parse_box(a.param_box)
    box.update(explicit)
    for name, (lo, hi) in explicit.items():
        if name in nominal and not lo <= nominal[name] <= hi:
            nominal[name] = (lo + hi) / 2.0
    if not box:
        raise TuneError('no box: give --param-box NAME=LO:HI (e.g. I=0.08:0.25) or --from-identified FILE.yaml')
    for name, (lo, hi) in box.items():     # the nominal plant: identified, else the default if inside, else the centre
        default = getattr(SeesawParams, name)
        nominal.setdefault(name, default if lo <= default <= hi else (lo + hi) / 2.0)
    for where, values in (('the nominal plant', nominal), ('the box low corner', {k: v[0] for k, v in box.items()}),
                          ('the box high corner', {k: v[1] for k, v in box.items()})):
        try:
            make_plant(a.plant, **{**nominal, **values})
        except (TypeError, ValueError) as exc:
            raise TuneError(f'{where}: {exc}') from None
    for name, v, ok in (('--t-final', a.t_final, a.t_final > 0 and math.isfinite(a.t_final)),
                        ('--tune-draws', a.tune_draws, a.tune_draws >= 0), ('--draws', a.draws, a.draws >= 1),
                        ('--trials', a.trials, a.trials >= 1), ('--patience', a.patience, a.patience >= 1),
                        ('--percentile', a.percentile, 0 < a.percentile <= 100),
                        ('--chatter-percentile', a.chatter_percentile, 0 < a.chatter_percentile <= 100),
                        ('--nominal-weight', a.nominal_weight, 0 <= a.nominal_weight < math.inf),
                        ('--chatter-weight', a.chatter_weight, 0 <= a.chatter_weight < math.inf),
                        ('--quiet-std-n', a.quiet_std_n, 0 <= a.quiet_std_n < math.inf),
                        ('--workers', a.workers, a.workers >= 1)):
        if not ok:
            raise TuneError(f'{name} {v}: out of range')
    try:
        parse_disturbance(a.disturbance)
    except ValueError as exc:
        raise TuneError(f'--disturbance: {exc}') from None
    scoring = Scoring(percentile=a.percentile, nominal_weight=a.nominal_weight, chatter_weight=a.chatter_weight,
                      chatter_percentile=a.chatter_percentile, fail_s=2.0 * a.t_final, quiet_std_n=a.quiet_std_n)
    sensors = list(dict.fromkeys(a.sensor or ['rig']))
    return TuneSettings(box=box, nominal=nominal, sensor='+'.join(sensors), t_final_s=a.t_final,
                        tune_draws=a.tune_draws, draws=a.draws, seed=a.seed, scoring=scoring, disturbance=a.disturbance,
                        corners=not a.no_corners, base=base), notes


def _base_values(paths: Sequence[str]) -> dict:
    """
    Return the law and loop values of the ``--params-file`` files minus the tuned gains.

    Refuses (TuneError) what the batch simulator cannot run.
    """
    try:
        values = controller_values_from_files(paths)
    except ParamsFileError as exc:
        raise TuneError(f'--params-file {exc}') from None
    if values.get('law', 'dsmfnnc') != 'dsmfnnc':
        raise TuneError(f'--params-file: law {values["law"]!r}: the batch simulator runs law dsmfnnc')
    if values.get('state_estimator', 'none') not in ('none', 'model'):
        raise TuneError(f'--params-file: state_estimator {values["state_estimator"]!r}: the batch simulator runs '
                        'none or model')
    # tune designs the surface itself, on the identified nominal plant: the result sets it (surface_design manual)
    tuned = set(shipped_gains()) | {'surface_design', 'sliding_poles_per_s'}
    return {k: v for k, v in values.items() if k not in tuned}


def _has_intervals(path: str) -> bool:
    return any(k.startswith(CI95_PREFIX) for k in read_params_file(path, 'dsmfnnc_controller'))


def _tune(a, settings: TuneSettings, runner: BatchRunner, out: Path, storage: Path) -> int:
    from tqdm import tqdm
    tuner = Tuner(settings, runner)
    study = open_study(settings, storage, tuner, a.start_gains)
    done = len(done_trials(study))
    if done:
        print(f'resuming {settings.key()} in {storage}: {done} candidates done', file=sys.stderr)
    remaining = max(0, a.trials - done)
    bar = tqdm(total=a.trials, initial=done, disable=a.quiet, file=sys.stderr, unit='candidate', dynamic_ncols=True)

    def best_number():
        try:
            return study.best_trial.number
        except ValueError:
            return None

    def callback(study_, trial):
        bar.update(1)
        best = best_number()
        if best is not None:
            bar.set_postfix_str(f'best {study_.best_value:.3f} (#{best})')
            if trial.number - best >= a.patience:
                bar.write(f'no improvement in {a.patience} candidates: stopping')
                study_.stop()

    t0 = time.monotonic()
    best = best_number()
    if remaining and not (best is not None and len(study.trials) - 1 - best >= a.patience):
        study.optimize(tuner.objective, n_trials=remaining, timeout=a.timeout_s, callbacks=[callback],
                       catch=())
    bar.close()
    if best_number() is None:
        print('dsmfnnc-tune: no candidate completed (every one was pruned or rejected)', file=sys.stderr)
        return 1
    best_trial = study.best_trial
    tuned = best_trial.user_attrs['gains']
    shipped_trials = [t for t in study.trials if t.user_attrs.get('shipped') and t.value is not None]
    print(f'searched {time.monotonic() - t0:.0f} s; best candidate #{best_trial.number}, tuning score '
          f'{best_trial.value:.3f}; verifying on {settings.draws + 1} plants', file=sys.stderr)
    ev_tuned = tuner.run(tuned, tuner.verify_cases)
    # the search kept the shipped gains (its candidate #0): the same batch would give the same figures
    ev_shipped = ev_tuned if tuned == shipped_gains() else tuner.run(shipped_gains(), tuner.verify_cases)
    lqr = lqr_reference(settings.nominal, settings.sensor.split('+')[0], settings.t_final_s)
    lqr_ts = lqr['settling_time_s'] if lqr['stable'] else None
    info = {'out': str(out), 'command': 'dsmfnnc-tune ' + ' '.join(a.argv),
            'plant': a.plant, 'sensor': settings.sensor, 't_final_s': settings.t_final_s, 'box': settings.box,
            'nominal': settings.nominal, 'seed': settings.seed, 'draws': settings.draws, 'study': settings.key(),
            'storage': str(storage),
            'trials_done': len(done_trials(study)),
            'trials_pruned': sum(t.state.name == 'PRUNED' for t in study.trials),
            'best_trial': best_trial.number, 'best_score': best_trial.value,
            'shipped_tuning_score': shipped_trials[0].value if shipped_trials else math.nan,
            'lqr_nominal_settling_s': lqr_ts, 'scoring': settings.scoring.__dict__}
    for name, gains, ev in (('tuned', tuned, ev_tuned), ('shipped', shipped_gains(), ev_shipped)):
        summ = ev.summary(settings.scoring.percentile)
        summ['score'] = settings.scoring.score(ev)
        nominal_ts = summ['settling_nominal_s']
        info[name] = {'gains': gains, 'verification': summ,
                      'nominal_over_lqr': nominal_ts / lqr_ts if nominal_ts and lqr_ts else math.nan}
    v = info['tuned']['verification']
    header = [f'dsmfnnc-tune: gains for {a.plant}, box '
              + ', '.join(f'{k} [{lo:g}, {hi:g}]' for k, (lo, hi) in sorted(settings.box.items()))
              + f', sensor {settings.sensor}',
              f'verification ({settings.draws + 1} plants): settling worst {_s(v["settling_max_s"])}, p95 '
              f'{_s(v["settling_p95_s"])}, nominal {_s(v["settling_nominal_s"])}, {v["failures"]} not settled; '
              f'report: {out.with_suffix(".tune.md").name}',
              ('Every other parameter is from ' + ', '.join(a.params_file) + ' or the shipped default.'
               if a.params_file else 'Every other parameter is the shipped default.')
              + f'  Load it with: ros2 run dsmfnnc_ros controller --ros-args --params-file {out.name}']
    out.write_text(controller_yaml({**settings.base, **tuned}, header=header))
    written = [out] + _report(out, info, ev_tuned, ev_shipped, settings.scoring)
    _print_table(info)
    for p in written:
        print(f'written: {p}')
    if info['tuned']['verification']['score'] > info['shipped']['verification']['score']:
        print('WARNING the shipped gains score better on the verification batch '
              f'({info["shipped"]["verification"]["score"]:.3f} vs {info["tuned"]["verification"]["score"]:.3f}): '
              'the tuning batch was too small or the study too short', file=sys.stderr)
    return 0


def _s(v: float | None) -> str:
    return 'not settled' if v is None else f'{v:.3f} s'


def _print_table(info: dict) -> None:
    t, s = info['tuned']['verification'], info['shipped']['verification']
    print(f'{"verification batch":<34}{"tuned":>12}{"shipped":>12}')
    for label, key in (('score', 'score'), ('not settled', 'failures'), ('settling nominal (s)', 'settling_nominal_s'),
                       ('settling p95 (s)', 'settling_p95_s'), ('settling worst (s)', 'settling_max_s'),
                       ('force std at rest p95 (N)', 'force_std_at_rest_p95_n')):
        cells = []
        for summ in (t, s):
            v = summ.get(key)
            cells.append(('not settled' if key.startswith('settling') else '-') if v is None else
                         (f'{v:12.4g}' if isinstance(v, float) else f'{v:12d}'))
        print(f'{label:<34}' + ''.join(f'{c:>12}' for c in cells))
    lqr = info['lqr_nominal_settling_s']
    print(f'{"LQR nominal (s)":<34}{_s(lqr):>12}   tuned/LQR {info["tuned"]["nominal_over_lqr"]:.3f}, '
          f'shipped/LQR {info["shipped"]["nominal_over_lqr"]:.3f}')


if __name__ == '__main__':
    raise SystemExit(main())
