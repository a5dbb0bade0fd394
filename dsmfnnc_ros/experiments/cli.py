r"""
``dsmfnnc-experiment``: closed-loop simulations with the same plant and control code as the nodes.

    dsmfnnc-experiment --plant seesaw_lagrange --controller dsmfnnc \
        [--x0 X,XDOT,THETA,THETADOT] [--t-final S] [--param NAME=VALUE ...] \
        [--gain NAME=VALUE ...] [--disturbance SPEC] [--out DIR]
    dsmfnnc-experiment --reproduce DIR      # the paper's comparison + the robustness grid

``--param`` overrides a parameter of the simulated plant (the truth); controllers keep their gains
and model-based laws keep the nominal model.  ``--gain`` overrides a controller parameter by its ROS
name.  ``--t-final`` defaults to the plant's duration in the reproduction (``presets.T_FINAL_S``:
seesaws 6 s, cart_pole and ball_beam 10 s, tora 40 s); a run that has not settled by then says so.
Values may be negative as written (``--x0 -0.2,0,0.12,0``).  Exit status 0 when the run completed
(stable or not); 2 with a one-line reason for bad input.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys

from dsmfnnc_ros.models import make_plant, PLANTS
from dsmfnnc_ros.models.disturbance import parse_disturbance
from dsmfnnc_ros.models.sensor import RIG_ACTUATION_DELAY_S, RIG_MEASUREMENT_LATENCY_S, RigSensor, SensorModel
import numpy as np

from .presets import preset, T_FINAL_S
from .simulate import SetupError, SimConfig, simulate
from ..control import build_controller, make_model, SIGNAL_NAMES
from ..params import CONTROLLER_SPECS, LAWS, ParamError, parse_text_value
from ..params.files import controller_values_from_files, ParamsFileError


class UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message):      # one line, no usage dump
        raise UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog='dsmfnnc-experiment', description=__doc__.strip().splitlines()[0])
    ap.add_argument('--plant', default='seesaw_lagrange', help=f'one of {", ".join(PLANTS)}')
    ap.add_argument('--controller', default='dsmfnnc', help=f'one of {", ".join(LAWS)}')
    ap.add_argument('--x0', help="initial state in the plant's order, SI, comma separated "
                    "(default: the paper's initial state)")
    ap.add_argument('--t-final', type=float, default=None,
                    help='simulated time, s (default: per plant, as in the reproduction: '
                    + ', '.join(f'{p} {t:g}' for p, t in T_FINAL_S.items()) + ')')
    ap.add_argument('--param', action='append', default=[], metavar='NAME=VALUE',
                    help='plant parameter of the simulated truth, e.g. I=0.1')
    ap.add_argument('--params-file', action='append', default=[], metavar='FILE.yaml',
                    help="the controller's parameter files, as the node loads them (e.g. config/controller.yaml and "
                    "the file dsmfnnc-identify writes): the law's and the loop's values, later files and --gain "
                    'winning; the node-only ones are ignored, and the law is --controller')
    ap.add_argument('--gain', action='append', default=[], metavar='NAME=VALUE',
                    help='controller parameter by its ROS name, e.g. c1=4')
    ap.add_argument('--disturbance', default='none', help='disturbance spec, e.g. sin:0.5,3 (see docs)')
    ap.add_argument('--rate', type=float, default=None, help='control rate, Hz (default: rate_hz)')
    ap.add_argument('--substeps', type=int, default=4, help='RK4 physics steps per control step')
    ap.add_argument('--sensor', choices=('exact', 'rig', 'can'), default='exact',
                    help="'rig': the seesaw rig's encoders as integer counts at 1 kHz and the CAN bridge's "
                    "velocity filter (RigSensor); 'can': the same with the CAN path's latency (frames reach the "
                    'controller 0.3 ms after their sample, commands the drive 2 ms after their tick: an encoder '
                    "step reaches the drive's command 2.3-3.3 ms later, as measured over the pty link); "
                    "'exact': the true state (default)")
    ap.add_argument('--noise', default=None, metavar='S1,S2,S3,S4', help='sensor noise std per state')
    ap.add_argument('--quantum', default=None, metavar='Q1,Q2,Q3,Q4', help='sensor quantum per state')
    ap.add_argument('--delay', action='store_true', help='one-sample measurement delay')
    ap.add_argument('--excitation-at', type=float, default=None, metavar='S',
                    help='start the identification excitation (--gain excitation_amplitude_n=..., excitation_band_hz, '
                    'excitation_duration_s, excitation_signal) at this simulated time, s; for dsmfnnc-identify')
    ap.add_argument('--weights-in', help='DSMFNNC warm start: weights file to load (.npz)')
    ap.add_argument('--weights-out', help='DSMFNNC: write the learned weights here at the end')
    ap.add_argument('--out', help='directory for metrics.json, trajectory.csv and plot.png')
    ap.add_argument('--reproduce', metavar='DIR', help='run the paper comparison and the robustness grid, '
                    'write figures and results.md into DIR')
    return ap


def _looks_negative(token: str) -> bool:
    """'-0.2,0,0.12,0', '-1', '-1e-3', '-inf': a value, not an option."""
    if not token.startswith('-'):
        return False
    try:
        float(token.split(',')[0])
    except ValueError:
        return False
    return True


def join_negative_values(parser: argparse.ArgumentParser, argv: list[str]) -> list[str]:
    """
    Rewrite ``--opt -VALUE`` as ``--opt=-VALUE`` for every option that takes a value.

    argparse reads a token starting with '-' as an option unless it matches its own negative-number
    pattern (which a comma list such as -0.2,0,0.12,0 does not), and then fails with "expected one
    argument".  Only tokens that read as numbers are joined, so ``--x0 --plant tora`` still reports the
    missing value; unique prefixes (``--t-fin -1``) count as argparse allows them; nothing after ``--``.
    """
    takes_value = [opt for action in parser._actions if action.nargs is None
                   for opt in action.option_strings if opt.startswith('--')]
    out, i = [], 0
    while i < len(argv):
        tok = argv[i]
        if tok == '--':
            out.extend(argv[i:])
            break
        if tok.startswith('--') and '=' not in tok and i + 1 < len(argv) and _looks_negative(argv[i + 1]):
            matches = [opt for opt in takes_value if opt == tok] or \
                      [opt for opt in takes_value if opt.startswith(tok)]
            if len(matches) == 1:
                out.append(f'{tok}={argv[i + 1]}')
                i += 2
                continue
        out.append(tok)
        i += 1
    return out


def parse_args(argv=None) -> argparse.Namespace:
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    return parser.parse_args(join_negative_values(parser, argv))


def _floats(text: str, n: int, what: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(',')]
    except ValueError:
        raise UsageError(f'{what}: expected {n} comma-separated numbers, got {text!r}') from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise UsageError(f'{what}: expected {n} finite comma-separated numbers, got {text!r}')
    return vals


def _pairs(items: list[str], what: str) -> list[tuple[str, str]]:
    out = []
    for item in items:
        name, sep, value = item.partition('=')
        if not sep or not name:
            raise UsageError(f'{what} {item!r}: expected NAME=VALUE')
        out.append((name.strip(), value.strip()))
    return out


def configure(args):
    """Turn parsed arguments into (plant, controller, x0, SimConfig); raise UsageError on bad input."""
    if args.plant not in PLANTS:
        raise UsageError(f'--plant {args.plant!r}: choose one of {", ".join(PLANTS)}')
    if args.controller not in LAWS:
        raise UsageError(f'--controller {args.controller!r}: choose one of {", ".join(LAWS)}')
    overrides = {}
    for name, value in _pairs(args.param, '--param'):
        try:
            overrides[name] = float(value)
        except ValueError:
            raise UsageError(f'--param {name}: {value!r} is not a number') from None
    try:
        plant = make_plant(args.plant, **overrides)
    except ValueError as exc:
        raise UsageError(f'--param: {exc}') from None
    nominal = make_plant(args.plant)
    values = preset(args.plant, args.controller, nominal.force_limit_n)
    try:
        values.update(controller_values_from_files(args.params_file))
    except ParamsFileError as exc:
        raise UsageError(f'--params-file {exc}') from None
    for name, value in _pairs(args.gain, '--gain'):
        spec = CONTROLLER_SPECS.get(name)
        if spec is None:
            raise UsageError(f'--gain {name}: unknown controller parameter')
        try:
            values[name] = parse_text_value(spec, value)
        except ParamError as exc:
            raise UsageError(f'--gain {exc}') from None
    values['law'] = args.controller
    try:
        controller = build_controller(values, model=make_model(values))
    except ValueError as exc:
        raise UsageError(f'--gain: {exc}') from None
    x0 = np.array(_floats(args.x0, 4, '--x0')) if args.x0 else plant.x0_paper()
    try:
        parse_disturbance(args.disturbance)
    except ValueError as exc:
        raise UsageError(f'--disturbance: {exc}') from None
    sensor = None
    can = args.sensor == 'can'
    if args.sensor in ('rig', 'can'):
        if args.noise or args.quantum:
            raise UsageError(f'--sensor {args.sensor} has its own quantisation and no noise: drop --noise/--quantum')
        try:
            sensor = RigSensor.for_plant(plant, latency_s=RIG_MEASUREMENT_LATENCY_S if can else 0.0)
        except ValueError as exc:
            raise UsageError(f'--sensor {args.sensor}: {exc}') from None
    elif args.noise or args.quantum:
        noise = _floats(args.noise, 4, '--noise') if args.noise else [0.0] * 4
        quantum = _floats(args.quantum, 4, '--quantum') if args.quantum else [0.0] * 4
        try:
            sensor = SensorModel(quantum, noise)
        except ValueError as exc:
            raise UsageError(f'--noise/--quantum: {exc}') from None
    rate = args.rate if args.rate is not None else values['rate_hz']
    t_final = args.t_final if args.t_final is not None else T_FINAL_S[args.plant]
    cfg = SimConfig(t_final_s=t_final, control_rate_hz=rate, physics_substeps=args.substeps,
                    disturbance=args.disturbance, sensor=sensor, delay_samples=1 if args.delay else 0,
                    actuation_delay_s=RIG_ACTUATION_DELAY_S if can else 0.0, excitation_at_s=args.excitation_at)
    try:
        cfg.check()
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.weights_in:
        if not hasattr(controller, 'load_weights'):
            raise UsageError('--weights-in needs --controller dsmfnnc')
        try:
            controller.load_weights(args.weights_in)
        except ValueError as exc:
            raise UsageError(f'--weights-in: {exc}') from None
    return plant, controller, x0, cfg


def write_outputs(out_dir: str, plant, result, title: str) -> None:
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, 'metrics.json'), 'w') as fh:
        json.dump(result.metrics, fh, indent=2)
    header = ['t'] + list(plant.state_names) + ['u', 'd'] + list(SIGNAL_NAMES)
    data = np.column_stack([result.t, result.x, result.u, result.d, result.signals])
    np.savetxt(os.path.join(out_dir, 'trajectory.csv'), data, delimiter=',', header=','.join(header),
               comments='', fmt='%.6g')
    from .plots import plot_run
    plot_run(os.path.join(out_dir, 'plot.png'), plant, result, title)


def run_single(args) -> tuple[dict, float]:
    """Run one experiment; return (metrics, simulated time in s)."""
    plant, controller, x0, cfg = configure(args)
    try:
        result = simulate(plant, controller, x0, cfg)
    except SetupError as exc:             # a combination only the run can refuse (e.g. the excitation's)
        raise UsageError(str(exc)) from None
    if args.weights_out:
        controller.save_weights(args.weights_out)
    if args.out:
        write_outputs(args.out, plant, result, f'{args.controller} on {args.plant}')
    return result.metrics, cfg.t_final_s


def summary_line(m: dict, t_final_s: float | None = None) -> str:
    """
    One line of key=value pairs.

    A violated limit or a divergence is listed under violations=; a run that violated nothing but ended with a state
    outside its settling band says 'not settled within T s' and names those states (the simulated time may have been too
    short; a longer --t-final tells).
    """
    ts = m['settling_time_s']
    line = (f"stable={m['stable']} settling_time_s={'none' if ts is None else f'{ts:.3f}'} "
            f"max_abs_force_n={m['max_abs_force_n']:.3f} tv_force={m['tv_force']:.2f} itae={m['itae']:.4f}")
    if m['limit_violations']:
        line += f" violations={m['limit_violations']}"
    elif ts is None and t_final_s is not None:
        outside = [name for name, st in m.get('states', {}).items() if st['settling_time_s'] is None]
        line += (f' -- not settled within {t_final_s:g} s'
                 + (f" ({', '.join(outside)} outside their settling bands at the end; no limit violated)"
                    if outside else ' (no limit violated)'))
    return line


def main(argv=None) -> int:
    try:
        args = parse_args(argv)
        if args.reproduce:
            from .reproduce import reproduce
            reproduce(args.reproduce)
            return 0
        metrics, t_final_s = run_single(args)
    except UsageError as exc:
        print(f'dsmfnnc-experiment: error: {exc}', file=sys.stderr)
        return 2
    except OSError as exc:
        print(f'dsmfnnc-experiment: error: {exc}', file=sys.stderr)
        return 2
    print(summary_line(metrics, t_final_s))
    return 0


if __name__ == '__main__':
    sys.exit(main())
