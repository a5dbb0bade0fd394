"""
Identification of the seesaw's physical parameters from a recorded closed-loop run (ROS-free core).

The Lagrangian model (``dsmfnnc_ros.models.seesaw_lagrange``, docs/seesaw_analysis.md) is linear in its physical
parameters.  With theta_p = (m, B, I, M r2, mu) and the geometry r1, g known::

    cart:   m (x'' + r1 th'' - x th'^2 - g sin th) + B x'                                     = u
    wedge:  m (r1^2 th'' + x^2 th'' + r1 x'' + 2 x x' th' - g (r1 sin th + x cos th))
            + I th'' - (M r2) g sin th + mu th'                                               = 0

(the wedge equation has no input: its scale comes from the cart's, through m).  Positions are resampled onto a
uniform grid, low-passed without phase (a Butterworth filter run forwards and backwards, ``cutoff_hz``) and
differentiated twice by central differences; the force gets the same filter, so that the two sides of each equation
are filtered alike.  Raw differentiated counts are never used.  Samples near a contact (tilt stop, track end, where a
force the model does not have acts), the filter's memory around them (an impact's acceleration, smeared by the filter
into the samples beside it) and the filter's edges are left out.  The two equations are weighted by the
inverse of their residual's standard deviation (iterated once) and solved by least squares together.

Confidence intervals: a moving-block bootstrap over the run (blocks of ``block_s``, longer than the filter's
memory, so that the serial correlation of the filtered residuals is kept), percentile 95 % intervals.  A parameter
whose interval is wider than ``max_relative_ci`` of its value, or whose estimate is not physical (negative), is not
identified: it is reported without a value and with the reason (which signal the run did not excite); I and r2,
which only the wedge's acceleration separates, are reported together or not at all (``TOGETHER``).
Parameters can be fixed at known values (``known``: e.g. the cart weighed on a scale); r2 is reported from M r2
with M at its known (by default nominal) value.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
from pathlib import Path

import numpy as np

from .args import OneLineParser
from ..control.model import own_model_values
from ..models import make_plant, Plant
from ..models.seesaw_lagrange import SeesawParams
from ..params import CONTROLLER_SPECS, model_overrides, MODEL_PARAM_PREFIX, validate, yaml_value
from ..params.files import CI95_PREFIX, read_params_file

#: the parameters the regression can estimate, in regressor order; 'Mr2' is reported as the plant's r2
FREE = ('m', 'B', 'I', 'Mr2', 'mu')
#: which signal excites each parameter (for the warning when one is not identified)
EXCITED_BY = {'m': 'cart acceleration (force changes)', 'B': 'cart velocity', 'I': 'wedge acceleration',
              'Mr2': 'wedge angle away from 0', 'mu': 'wedge velocity'}


#: regressors that only the same excitation separates: the wedge's inertia and its instability (th'' against sin th in
#: the wedge equation).  When one is not identified the other has absorbed its error (an 8 s transient without the
#: excitation gave r2 0.154 +- 0.02 on a rig of r2 0.095 with I unidentified), so it is not reported either.
TOGETHER = {'I': 'Mr2', 'Mr2': 'I'}


class IdentifyError(ValueError):
    """A record or an option that identification cannot use; the message is the one-line reason."""


@dataclass
class Record:
    """Positions and force of one run: states sampled at ``t`` (s), the force as a zero-order hold."""

    t: np.ndarray                  # (N,) s, sample times of the positions (increasing)
    x: np.ndarray                  # (N,) m, cart position
    theta: np.ndarray              # (N,) rad, wedge angle
    u_start: np.ndarray            # (K,) s, time from which each force value acts
    u: np.ndarray                  # (K,) N, the force
    plant: str = 'seesaw_lagrange'
    source: str = ''


@dataclass
class Estimate:
    value: float | None
    ci95: tuple[float, float] | None
    reason: str = ''               # why there is no value

    def as_dict(self) -> dict:
        d = {'value': None if self.value is None else float(self.value),
             'ci95': None if self.ci95 is None else [float(self.ci95[0]), float(self.ci95[1])]}
        if self.reason:
            d['reason'] = self.reason
        return d


@dataclass
class IdentifyResult:
    estimates: dict[str, Estimate]                       # under the plant's parameter names
    fixed: dict[str, float]                              # the values held (geometry, known ones)
    samples_used: int = 0
    residual_std: tuple[float, float] = (math.nan, math.nan)   # N (cart), N m (wedge)
    warnings: list[str] = field(default_factory=list)
    actuation_delay_s: float = 0.0                       # recorded force -> its action, as fitted or given

    def as_dict(self) -> dict:
        return {name: est.as_dict() for name, est in self.estimates.items()}


# -- reading records ------------------------------------------------------------------------------------
def read_csv(path: Path) -> Record:
    """
    Read a trajectory CSV: sim_plant's ``trajectory_file`` or ``dsmfnnc-experiment``'s ``trajectory.csv``.

    sim_plant: ``t_s,x,x_dot,theta,theta_dot,u_n,d``, row k's force is the mean of what acted over the period that
    ends at t_k;
    dsmfnnc-experiment: ``t,x,...,u,d,...``, row k's force is commanded at t_k and acts over the next period.
    """
    try:
        with open(path) as fh:
            header = fh.readline().strip().split(',')
        data = np.loadtxt(path, delimiter=',', skiprows=1, ndmin=2)
    except (OSError, ValueError) as exc:
        raise IdentifyError(f'{path}: not a readable trajectory CSV ({exc})') from None
    cols: dict[str, int] = {}
    for i, name in enumerate(header):        # the first of a name: dsmfnnc-experiment's signals repeat 'u'
        if i < data.shape[1]:
            cols.setdefault(name, i)
    tname, uname = ('t_s', 'u_n') if 't_s' in cols else ('t', 'u')
    missing = [c for c in (tname, 'x', 'theta', uname) if c not in cols]
    if missing:
        raise IdentifyError(f'{path}: no column(s) {", ".join(missing)} (header: {",".join(header)})')
    if data.shape[0] < 10:
        raise IdentifyError(f'{path}: {data.shape[0]} rows, too few to identify anything')
    t = data[:, cols[tname]]
    u = data[:, cols[uname]]
    if uname == 'u_n':       # acted over (t_(k-1), t_k]: starts one sample earlier
        start = np.r_[t[0] - (t[1] - t[0]), t[:-1]]
    else:
        start = t.copy()
    return Record(t=t, x=data[:, cols['x']], theta=data[:, cols['theta']], u_start=start, u=u, source=str(path))


def read_bag(path: Path, progress=None) -> Record:
    """Read a ``dsmfnnc-record`` bag: joint state positions at their stamps, each command from its state's stamp."""
    from ..record.bag import BagError
    from ..record.report import RecordedRun, ReportError
    try:
        run = RecordedRun(path, progress=progress)
    except (BagError, ReportError) as exc:
        raise IdentifyError(str(exc)) from None
    if run.plant.name != 'seesaw_lagrange':
        raise IdentifyError(f'{path}: plant {run.plant.name}: identification knows the seesaw_lagrange equations only')
    return Record(t=run.t, x=run.x[:, 0], theta=run.x[:, 2], u_start=run.t_cmd, u=run.u_cmd,
                  plant=run.plant.name, source=str(path))


def read_record(path, progress=None) -> Record:
    """Read a bag directory, an ``.mcap`` file or a trajectory ``.csv``."""
    p = Path(path)
    if not p.exists():
        raise IdentifyError(f'{p}: no such file or directory')
    if p.suffix == '.csv':
        return read_csv(p)
    return read_bag(p, progress)


# -- signal processing -----------------------------------------------------------------------------------
def _uniform(rec: Record) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Positions on a uniform grid (the median sample interval; linear interpolation); the force held over each step."""
    t = np.asarray(rec.t, dtype=float)
    ok = np.isfinite(t) & np.isfinite(rec.x) & np.isfinite(rec.theta)
    t, x, th = t[ok], np.asarray(rec.x, float)[ok], np.asarray(rec.theta, float)[ok]
    if t.size < 10:
        raise IdentifyError(f'{rec.source}: {t.size} usable samples, too few to identify anything')
    order = np.argsort(t, kind='stable')
    t, x, th = t[order], x[order], th[order]
    keep = np.r_[True, np.diff(t) > 0]
    t, x, th = t[keep], x[keep], th[keep]
    if t.size < 10:
        raise IdentifyError(f'{rec.source}: {t.size} distinct sample times, too few to identify anything')
    dt = round(float(np.median(np.diff(t))) * 1e6) / 1e6        # to the microsecond: no drift over the grid
    if not dt > 0:
        raise IdentifyError(f'{rec.source}: sample times do not increase')
    if (t[-1] - t[0]) / dt > 4 * t.size:
        raise IdentifyError(f'{rec.source}: {t.size} samples spread over {t[-1] - t[0]:.6g} s at a median interval '
                            f'of {dt:g} s: stray time stamps (e.g. a 0 or a wall-clock stamp in a sim-time run)')
    grid = t[0] + np.arange(int((t[-1] - t[0]) / dt + 0.5) + 1) * dt
    us = np.asarray(rec.u_start, float)
    uv = np.asarray(rec.u, float)
    good = np.isfinite(us) & np.isfinite(uv)
    us, uv = us[good], uv[good]
    if uv.size == 0:
        raise IdentifyError(f'{rec.source}: no force values')
    o = np.argsort(us, kind='stable')
    us, uv = us[o], uv[o]
    # sampled in the middle of each step (a force that starts at a grid point is never read one step late)
    j = np.searchsorted(us, grid + 0.5 * dt, side='right') - 1
    u = np.where(j >= 0, uv[np.clip(j, 0, None)], 0.0)
    return grid, np.interp(grid, t, x), np.interp(grid, t, th), u


def _lowpass(signal: np.ndarray, cutoff_hz: float, fs_hz: float) -> np.ndarray:
    from scipy.signal import butter, sosfiltfilt
    sos = butter(4, cutoff_hz, fs=fs_hz, output='sos')
    return sosfiltfilt(sos, signal)


# -- the regression ----------------------------------------------------------------------------------------
def _regressors(x, xd, xdd, th, thd, thdd, r1, g):
    """Rows of the cart and wedge equations (module docstring), columns in ``FREE`` order."""
    s, c = np.sin(th), np.cos(th)
    z = np.zeros_like(x)
    cart = np.column_stack([xdd + r1 * thdd - x * thd ** 2 - g * s, xd, z, z, z])
    wedge = np.column_stack([r1 ** 2 * thdd + x ** 2 * thdd + r1 * xdd + 2.0 * x * xd * thd
                             - g * (r1 * s + x * c), z, thdd, -g * s, thd])
    return cart, wedge


def identify(rec: Record, known: dict[str, float] | None = None, cutoff_hz: float = 3.0,
             block_s: float = 0.5, bootstrap: int = 400, max_relative_ci: float = 0.2, seed: int = 0,
             contact_margin: float = 0.9, delay_s: float | None = None, max_delay_s: float = 0.01) -> IdentifyResult:
    """
    Estimate (m, B, I, r2, mu) of the seesaw from a record (see the module docstring).

    ``known``: plant parameters held at a value (any of m, B, I, mu, r2, and the geometry r1, g, M; the geometry
    defaults to the nominal plant's).  ``contact_margin``: samples beyond this fraction of the tilt stop or the track
    end are left out, with the filter's memory (3 / ``cutoff_hz``) either side.  ``delay_s``: the time from a
    recorded force to its action (the drive's path); by default the delay in [0, ``max_delay_s``] that fits best (a
    delay left out biases B by about -m w^2 delay).
    """
    known = dict(known or {})
    nominal = SeesawParams()
    allowed = {'m', 'B', 'I', 'mu', 'r2', 'r1', 'g', 'M'}
    for name, value in known.items():
        if name not in allowed:
            raise IdentifyError(f'--known {name}: not a parameter identification knows ({", ".join(sorted(allowed))})')
        if not (isinstance(value, (int, float)) and math.isfinite(value)):
            raise IdentifyError(f'--known {name}={value!r}: not a finite number')
    for name, value, lo in (('cutoff_hz', cutoff_hz, 0.0), ('block_s', block_s, 0.0),
                            ('max_relative_ci', max_relative_ci, 0.0)):
        if not (math.isfinite(value) and value > lo):
            raise IdentifyError(f'{name} must be a finite number > {lo:g}, got {value!r}')
    if delay_s is not None and not (math.isfinite(delay_s) and 0.0 <= delay_s <= 1.0):
        raise IdentifyError(f'delay_s must be in [0, 1] s, got {delay_s!r}')
    if not (math.isfinite(max_delay_s) and 0.0 <= max_delay_s <= 1.0):
        raise IdentifyError(f'max_delay_s must be in [0, 1] s, got {max_delay_s!r}')
    r1 = float(known.get('r1', nominal.r1))
    g = float(known.get('g', nominal.g))
    M = float(known.get('M', nominal.M))
    fixed = {'r1': r1, 'g': g, 'M': M}
    held = {}                                   # regressor name -> value
    for name in ('m', 'B', 'I', 'mu'):
        if name in known:
            held[name] = float(known[name])
    if 'r2' in known:
        held['Mr2'] = M * float(known['r2'])
    free = [p for p in FREE if p not in held]
    if not free:
        raise IdentifyError('every parameter is --known: nothing left to identify')
    if 'm' in held and held['m'] <= 0:
        raise IdentifyError('--known m must be > 0')

    t, x, th, u = _uniform(rec)
    dt = float(t[1] - t[0])
    fs = 1.0 / dt
    if cutoff_hz >= 0.45 * fs:
        raise IdentifyError(f'cutoff_hz {cutoff_hz:g} must be below 0.45 x the sample rate ({fs:.0f} Hz)')
    edge = int(math.ceil(3.0 / cutoff_hz * fs))         # the filter's memory at each end, left out
    if t.size < 2 * edge + int(4 * block_s * fs):
        raise IdentifyError(f'{rec.source}: {t[-1] - t[0]:.2f} s of data, too short (needs > '
                            f'{(2 * edge + 4 * block_s * fs) * dt:.1f} s at cutoff_hz {cutoff_hz:g})')
    xf, thf, uf = _lowpass(x, cutoff_hz, fs), _lowpass(th, cutoff_hz, fs), _lowpass(u, cutoff_hz, fs)
    xd, thd = np.gradient(xf, dt), np.gradient(thf, dt)
    xdd, thdd = np.gradient(xd, dt), np.gradient(thd, dt)
    use = np.zeros(t.size, dtype=bool)
    use[edge:t.size - edge] = True
    near = (np.abs(th) >= contact_margin * nominal.tilt_limit) | (np.abs(x) >= contact_margin * nominal.track_limit)
    if near.any():                  # and the filter's memory either side: the impact's force smeared by the filter
        near = np.convolve(near.astype(float), np.ones(2 * edge + 1), mode='same') > 0.0
    use &= ~near
    warnings = []
    if use.sum() < 4 * block_s * fs:
        raise IdentifyError(f'{rec.source}: {use.sum()} samples away from the stops and the filter edges: too few')
    cart, wedge = _regressors(xf[use], xd[use], xdd[use], thf[use], thd[use], thdd[use], r1, g)
    held_cart, y_wedge = np.zeros(int(use.sum())), np.zeros(int(use.sum()))
    cols = [FREE.index(p) for p in free]
    for name, value in held.items():               # known parameters move to the right-hand side
        k = FREE.index(name)
        held_cart -= cart[:, k] * value
        y_wedge -= wedge[:, k] * value
    A_c, A_w = cart[:, cols], wedge[:, cols]
    if not np.any(A_c) and not np.any(uf[use] + held_cart):
        raise IdentifyError(f'{rec.source}: the run has no force and no cart motion: nothing to identify')

    # the force acts delay_s after it is recorded (the drive's path): estimated by the best fit unless given
    def force_at(delay):          # the held force sampled at each step's start stands for the step's middle
        return np.interp(t[use] - delay - 0.5 * dt, t, uf)
    if delay_s is None:
        grid = np.arange(0.0, max_delay_s + 1e-12, 0.00025)
        fits = [_weighted_fit(A_c, A_w, force_at(d) + held_cart, y_wedge)[3] for d in grid]
        delay_s = float(grid[int(np.argmin(fits))])
        if delay_s >= max_delay_s - 1e-9:
            warnings.append(f'actuation delay at the end of the range searched ({max_delay_s * 1e3:g} ms): '
                            "the record's force and states may not be aligned")
    y_cart = force_at(delay_s) + held_cart
    theta, w_c, w_w, _ = _weighted_fit(A_c, A_w, y_cart, y_wedge)
    res_c = y_cart - A_c @ theta
    res_w = y_wedge - A_w @ theta

    # the two halves of the run, fitted alone: a parameter they disagree on is not determined by the run (an edge,
    # a transient the model does not follow, or no excitation in one half)
    mid = A_c.shape[0] // 2
    halves = [_weighted_fit(A_c[sl], A_w[sl], y_cart[sl], y_wedge[sl])[0] for sl in (slice(0, mid), slice(mid, None))]

    # moving-block bootstrap on per-block normal equations
    n = A_c.shape[0]
    L = max(2, int(round(block_s * fs)))
    nblocks = n // L
    if nblocks < 4:
        raise IdentifyError(f'{rec.source}: fewer than 4 blocks of {block_s:g} s: too short for intervals')
    Ac_w, Aw_w = A_c * w_c, A_w * w_w
    yc_w, yw_w = y_cart * w_c, y_wedge * w_w
    p = len(free)
    G = np.empty((nblocks, p, p))
    h = np.empty((nblocks, p))
    for i in range(nblocks):
        sl = slice(i * L, (i + 1) * L)
        G[i] = Ac_w[sl].T @ Ac_w[sl] + Aw_w[sl].T @ Aw_w[sl]
        h[i] = Ac_w[sl].T @ yc_w[sl] + Aw_w[sl].T @ yw_w[sl]
    rng = np.random.default_rng(seed)
    draws = []
    for _ in range(int(bootstrap)):
        pick = rng.integers(0, nblocks, nblocks)
        try:
            draws.append(np.linalg.solve(G[pick].sum(0), h[pick].sum(0)))
        except np.linalg.LinAlgError:
            continue
    draws = np.array(draws) if draws else np.full((1, p), np.nan)
    lo, hi = np.nanpercentile(draws, 2.5, axis=0), np.nanpercentile(draws, 97.5, axis=0)

    estimates: dict[str, Estimate] = {}
    rms = {'m': np.sqrt(np.mean(xdd[use] ** 2)), 'B': np.sqrt(np.mean(xd[use] ** 2)),
           'I': np.sqrt(np.mean(thdd[use] ** 2)), 'Mr2': np.sqrt(np.mean(thf[use] ** 2)),
           'mu': np.sqrt(np.mean(thd[use] ** 2))}
    units = {'m': 'm/s^2', 'B': 'm/s', 'I': 'rad/s^2', 'Mr2': 'rad', 'mu': 'rad/s'}
    scales = {name: M if name == 'Mr2' else 1.0 for name in free}         # M r2 is reported as r2
    whys = {name: _why_not(float(theta[k]), (float(lo[k]), float(hi[k])), halves[0][k], halves[1][k],
                           scales[name], max_relative_ci) for k, name in enumerate(free)}
    coupled = {name: partner for name, partner in TOGETHER.items()
               if name in whys and not whys[name] and whys.get(partner)}
    for k, name in enumerate(free):
        value, ci = float(theta[k]), (float(lo[k]), float(hi[k]))
        scale, out = scales[name], _reported(name)
        ci_half = 0.5 * (ci[1] - ci[0])
        why, excited = whys[name], name
        if name in coupled:
            excited = coupled[name]
            why = f'identified only together with {_reported(excited)} ({whys[excited]})'
        if why:
            why += (f': the run does not excite it enough ({EXCITED_BY[excited]}, RMS {rms[excited]:.3g} '
                    f"{units[excited]}); add a transient or the controller's excitation")
            estimates[out] = Estimate(None, (ci[0] / scale, ci[1] / scale) if math.isfinite(ci_half) else None, why)
            warnings.append(f'{out}: not identified: {why}')
        else:
            estimates[out] = Estimate(value / scale, (ci[0] / scale, ci[1] / scale))
    for name, value in held.items():
        fixed[_reported(name)] = value / (M if name == 'Mr2' else 1.0)
    return IdentifyResult(estimates=estimates, fixed=fixed, samples_used=n,
                          residual_std=(float(np.std(res_c)), float(np.std(res_w))), warnings=warnings,
                          actuation_delay_s=delay_s)


def _reported(name: str) -> str:
    """Return the plant parameter a regressor is reported as: M r2 as r2, the others as themselves."""
    return 'r2' if name == 'Mr2' else name


def _why_not(value: float, ci: tuple[float, float], half1: float, half2: float, scale: float,
             max_relative_ci: float) -> str:
    """Return why a regressor's estimate is no identification ('' if it is): singular, unphysical, wide, unsteady."""
    ci_half = 0.5 * (ci[1] - ci[0])
    if not all(math.isfinite(v) for v in (value, *ci)):
        return 'the regression is singular for it'
    if value <= 0.0:
        return f'estimate {value / scale:.4g} is not physical (must be > 0)'
    if ci_half > max_relative_ci * abs(value):
        return f'ci95 +-{100 * ci_half / abs(value):.0f} % of the estimate'
    if abs(half1 - half2) > max_relative_ci * abs(value):
        return (f'the two halves of the run disagree ({half1 / scale:.4g} and {half2 / scale:.4g}, estimate '
                f'{value / scale:.4g})')
    return ''


def _weighted_fit(A_c, A_w, y_c, y_w):
    """Both equations by least squares, each weighted by 1/its residual std (iterated); (theta, w_c, w_w, cost)."""
    w_c = 1.0 / max(float(np.std(y_c)), 1e-9)
    w_w = w_c
    for _ in range(3):
        theta = np.linalg.lstsq(np.vstack([A_c * w_c, A_w * w_w]), np.r_[y_c * w_c, y_w * w_w], rcond=None)[0]
        sd_c = max(float(np.std(y_c - A_c @ theta)), 1e-12)
        sd_w = max(float(np.std(y_w - A_w @ theta)), 1e-12)
        w_c, w_w = 1.0 / sd_c, 1.0 / sd_w
    return theta, w_c, w_w, math.log(sd_c) + math.log(sd_w)


# -- command line ----------------------------------------------------------------------------------------
def _parse_known(items) -> dict[str, float]:
    known = {}
    for item in items or []:
        name, sep, text = item.partition('=')
        if not sep:
            raise IdentifyError(f'--known {item}: expected NAME=VALUE')
        try:
            value = float(text)
        except ValueError:
            raise IdentifyError(f'--known {item}: {text!r} is not a number') from None
        if not math.isfinite(value):
            raise IdentifyError(f'--known {item}: not a finite number')
        known[name.strip()] = value
    return known


def format_result(res: IdentifyResult) -> str:
    lines = [f'{"parameter":<10} {"value":>12} {"ci95":>27}   (samples {res.samples_used}, residual std '
             f'{res.residual_std[0]:.3g} N cart, {res.residual_std[1]:.3g} N m wedge)']
    for name, est in res.estimates.items():
        ci = f'[{est.ci95[0]:.5g}, {est.ci95[1]:.5g}]' if est.ci95 else '-'
        value = f'{est.value:.5g}' if est.value is not None else 'not identified'
        lines.append(f'{name:<10} {value:>12} {ci:>27}')
    lines.append('held: ' + ', '.join(f'{k}={v:g}' for k, v in res.fixed.items())
                 + f'; force acts {res.actuation_delay_s * 1e3:.2f} ms after it is recorded')
    return '\n'.join(lines)


#: what ``--out`` needs identified (or held with ``--known``): the model's inertia, masses, friction and
#: instability; the pivot friction mu, often too small to identify, may keep the loaded config's value
REQUIRED = ('m', 'B', 'I', 'r2')


def _unit(name: str) -> str:
    """Return the unit of ``model_params.<name>`` as the controller's schema has it."""
    return CONTROLLER_SPECS[MODEL_PARAM_PREFIX + name].unit


def identified_model(res: IdentifyResult) -> Plant:
    """Return the seesaw of an identification: its values, the held ones, the nominal ones for the rest."""
    values = {name: float(est.value) for name, est in res.estimates.items() if est.value is not None}
    return make_plant('seesaw_lagrange', **{**values, **{k: float(v) for k, v in res.fixed.items()}})


def params_file_text(res: IdentifyResult, source: str, node_name: str = 'dsmfnnc_controller') -> str:
    """
    Return the controller parameter file of an identification: ``model_params.<field>`` and the actuation delay.

    Loaded after the shipped config (``--params-file config/controller.yaml --params-file FILE``) it gives the
    controller the rig's own model, the surfaces designed on it and the quiet model filter (with its health check);
    the 95 % intervals stand beside the values as ``model_params_ci95.<field>`` (dsmfnnc-tune ``--from-identified``
    reads them; the controller does not declare them).  An estimate without a value is a comment (the config loaded
    before keeps its value); ``main`` refuses to write a file without one of ``REQUIRED``.
    """
    lines = [f'# dsmfnnc-identify {source}: the seesaw identified from an excited run (value, 95 % interval)',
             '# load after the shipped config: ros2 run dsmfnnc_ros controller --ros-args '
             '--params-file config/controller.yaml --params-file THIS_FILE',
             f'# residual std {res.residual_std[0]:.3g} N (cart), {res.residual_std[1]:.3g} N m (wedge); '
             f'{res.samples_used} samples',
             f'{node_name}:', '  ros__parameters:', "    model_plant: 'seesaw_lagrange'"]
    own = own_model_values(identified_model(res))
    comments = {
        'surface_design': 'the surfaces placed on this model for sliding_poles_per_s',
        'sliding_poles_per_s': "1/s: the LQR's slowest closed-loop poles on this model (lqr_sliding_poles)",
        'equivalent_control': "the law adds this model's equivalent control; model-free on "
                              'fallback_sliding_poles_per_s while the health check says the model does not fit',
        'state_estimator': "the law steps on the model filter's estimate, quiet at rest on this model; its health "
                           'check hands it the measured state when the rig drifts off it (docs/estimators.md)',
        'estimator_accel_psd': '(m/s^2)^2 s, (rad/s^2)^2 s: the filter trusts the model',
        'estimator_force_psd_n2s': "N^2 s: and the force it applies (the model is the rig's own)"}
    lines.append('    # a rig on its own model (own_model_values in dsmfnnc_ros/control/model.py)')
    for name, value in own.items():
        note = f'  # {comments[name]}' if name in comments else ''
        lines.append(f'    {name}: {yaml_value(name, value)}{note}')
    for name, est in res.estimates.items():
        if est.value is None:
            lines.append(f'    # model_params.{name}: not identified ({est.reason}): the loaded config keeps its value')
            continue
        lines.append(f'    model_params.{name}: {float(est.value)!r}  # {_unit(name)}, identified, 95 %: '
                     f'[{est.ci95[0]:.6g}, {est.ci95[1]:.6g}]')
    for name, value in res.fixed.items():
        lines.append(f'    model_params.{name}: {float(value)!r}  # {_unit(name)}, held (--known or the '
                     'nominal geometry)')
    lines.append(f'    estimator_actuation_delay_s: {float(res.actuation_delay_s)!r}  # s, the force acts this long '
                 'after it is recorded')
    for name, est in res.estimates.items():
        if est.value is not None:
            lines.append(f'    model_params_ci95.{name}: [{float(est.ci95[0])!r}, {float(est.ci95[1])!r}]')
    return '\n'.join(lines) + '\n'


def read_identified(path: str) -> tuple[dict[str, dict], dict[str, float]]:
    """
    Read the file ``--out`` writes: ({name: {'value', 'ci95'}} of the identified parameters, {name: value} held).

    A ``model_params.<field>`` with a ``model_params_ci95.<field>`` beside it was identified; one without was held.
    Raises ParamsFileError (a ValueError) for a file that is not a controller parameter file.
    """
    values = read_params_file(path, 'dsmfnnc_controller')
    identified, held = {}, {}
    for name, value in model_overrides(values).items():
        ci = values.get(CI95_PREFIX + name)
        if ci is None:
            held[name] = value
        else:
            identified[name] = {'value': value, 'ci95': ci}
    return identified, held


def main(argv=None) -> int:
    import sys

    ap = OneLineParser(prog='dsmfnnc-identify',
                       description="Identify the seesaw's physical parameters (I, B, mu, m, r2) from a recorded "
                       'closed-loop run: a dsmfnnc-record bag or a trajectory CSV.')
    ap.add_argument('record', help='bag directory, .mcap file, or trajectory .csv (sim_plant or dsmfnnc-experiment)')
    ap.add_argument('--out', help='write a controller parameter file (model_params.<field>, their 95 %% intervals); '
                    f'refused (exit 3) unless {", ".join(REQUIRED)} are identified or --known')
    ap.add_argument('--known', action='append', metavar='NAME=VALUE',
                    help='hold a parameter at a value (m, B, I, mu, r2; geometry r1, g, M), e.g. --known m=0.46')
    ap.add_argument('--cutoff-hz', type=float, default=3.0, help='zero-phase low-pass before differentiating (Hz)')
    ap.add_argument('--delay-s', type=float, default=None,
                    help='recorded force -> its action, s (default: the best fit in 0-10 ms)')
    ap.add_argument('--block-s', type=float, default=0.5, help='bootstrap block length (s)')
    ap.add_argument('--bootstrap', type=int, default=400, help='bootstrap resamples')
    ap.add_argument('--max-relative-ci', type=float, default=0.2,
                    help='a parameter whose ci95 half-width exceeds this fraction of its value is not identified')
    a = ap.parse_args(argv)
    try:
        rec = read_record(a.record, progress=lambda f, done, total: print(
            f'reading {Path(f).name}: {100 * done / max(total, 1):.0f} %', file=sys.stderr, flush=True))
        res = identify(rec, _parse_known(a.known), cutoff_hz=a.cutoff_hz, block_s=a.block_s,
                       bootstrap=max(50, a.bootstrap), max_relative_ci=a.max_relative_ci, delay_s=a.delay_s)
    except IdentifyError as exc:
        print(f'dsmfnnc-identify: {exc}', file=sys.stderr)
        return 1
    print(f'{rec.source}: {rec.plant}')
    print(format_result(res))
    for w in res.warnings:
        print(f'WARNING {w}', file=sys.stderr)
    if not any(e.value is not None for e in res.estimates.values()):
        print('dsmfnnc-identify: no parameter could be identified from this record', file=sys.stderr)
        return 3
    if a.out:
        missing = [name for name, est in res.estimates.items() if est.value is None and name in REQUIRED]
        if missing:
            print(f'dsmfnnc-identify: --out {a.out} not written: {", ".join(missing)} not identified ('
                  + '; '.join(res.estimates[n].reason for n in missing) + '); excite the rig longer or harder, or '
                  f'hold {"it" if len(missing) == 1 else "them"} with --known NAME=VALUE', file=sys.stderr)
            return 3
        try:
            validate({f'model_params.{k}': e.value for k, e in res.estimates.items() if e.value is not None})
        except ValueError as exc:
            print(f'dsmfnnc-identify: --out {a.out} not written: {exc} (not a physical value: the run or the '
                  '--known values are off)', file=sys.stderr)
            return 3
        try:
            with open(a.out, 'w') as fh:
                fh.write(params_file_text(res, rec.source))
        except OSError as exc:
            print(f'dsmfnnc-identify: --out {a.out}: {exc.strerror or exc}', file=sys.stderr)
            return 1
        print(f'written: {a.out} (load it after the shipped config: --params-file config/controller.yaml '
              f'--params-file {a.out})')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
