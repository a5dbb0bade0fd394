"""``dsmfnnc-experiment``: closed-loop simulations with the same plant and control code as the nodes.

    dsmfnnc-experiment --plant seesaw_lagrange --controller dsmfnnc \\
        [--x0 X,XDOT,THETA,THETADOT] [--t-final S] [--param NAME=VALUE ...] \\
        [--gain NAME=VALUE ...] [--disturbance SPEC] [--out DIR]
    dsmfnnc-experiment --reproduce DIR      # the paper's comparison + the robustness grid

``--param`` overrides a parameter of the simulated plant (the truth); controllers keep their gains
and model-based laws keep the nominal model.  ``--gain`` overrides a controller parameter by its ROS
name.  Exit status 0 when the run completed (stable or not); 2 with a one-line reason for bad input.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys

import numpy as np

from sim_plant_node.disturbance import parse_disturbance
from sim_plant_node.plants import PLANTS, make_plant
from sim_plant_node.sensor import SensorModel

from ..control import SIGNAL_NAMES, build_controller
from ..params import CONTROLLER_SPECS, LAWS, ParamError, parse_text_value
from .presets import preset
from .simulate import SimConfig, simulate


class UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message):      # one line, no usage dump
        raise UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog='dsmfnnc-experiment', description=__doc__.splitlines()[0])
    ap.add_argument('--plant', default='seesaw_lagrange', help=f'one of {", ".join(PLANTS)}')
    ap.add_argument('--controller', default='dsmfnnc', help=f'one of {", ".join(LAWS)}')
    ap.add_argument('--x0', help="initial state in the plant's order, SI, comma separated "
                    '(default: the paper\'s initial state)')
    ap.add_argument('--t-final', type=float, default=5.0, help='simulated time, s (default 5)')
    ap.add_argument('--param', action='append', default=[], metavar='NAME=VALUE',
                    help='plant parameter of the simulated truth, e.g. I=0.1')
    ap.add_argument('--gain', action='append', default=[], metavar='NAME=VALUE',
                    help='controller parameter by its ROS name, e.g. c1=4')
    ap.add_argument('--disturbance', default='none', help='disturbance spec, e.g. sin:0.5,3 (see docs)')
    ap.add_argument('--rate', type=float, default=None, help='control rate, Hz (default: rate_hz)')
    ap.add_argument('--substeps', type=int, default=4, help='RK4 physics steps per control step')
    ap.add_argument('--noise', default=None, metavar='S1,S2,S3,S4', help='sensor noise std per state')
    ap.add_argument('--quantum', default=None, metavar='Q1,Q2,Q3,Q4', help='sensor quantum per state')
    ap.add_argument('--delay', action='store_true', help='one-sample measurement delay')
    ap.add_argument('--weights-in', help='DSMFNNC warm start: weights file to load (.npz)')
    ap.add_argument('--weights-out', help='DSMFNNC: write the learned weights here at the end')
    ap.add_argument('--out', help='directory for metrics.json, trajectory.csv and plot.png')
    ap.add_argument('--reproduce', metavar='DIR', help='run the paper comparison and the robustness grid, '
                    'write figures and results.md into DIR')
    return ap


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
        controller = build_controller(values, model=nominal)
    except ValueError as exc:
        raise UsageError(f'--gain: {exc}') from None
    x0 = np.array(_floats(args.x0, 4, '--x0')) if args.x0 else plant.x0_paper()
    try:
        parse_disturbance(args.disturbance)
    except ValueError as exc:
        raise UsageError(f'--disturbance: {exc}') from None
    sensor = None
    if args.noise or args.quantum:
        noise = _floats(args.noise, 4, '--noise') if args.noise else [0.0] * 4
        quantum = _floats(args.quantum, 4, '--quantum') if args.quantum else [0.0] * 4
        try:
            sensor = SensorModel(quantum, noise)
        except ValueError as exc:
            raise UsageError(f'--noise/--quantum: {exc}') from None
    rate = args.rate if args.rate is not None else values['rate_hz']
    cfg = SimConfig(t_final_s=args.t_final, control_rate_hz=rate, physics_substeps=args.substeps,
                    disturbance=args.disturbance, sensor=sensor, delay_samples=1 if args.delay else 0)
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


def run_single(args) -> dict:
    plant, controller, x0, cfg = configure(args)
    result = simulate(plant, controller, x0, cfg)
    if args.weights_out:
        controller.save_weights(args.weights_out)
    if args.out:
        write_outputs(args.out, plant, result, f'{args.controller} on {args.plant}')
    return result.metrics


def summary_line(m: dict) -> str:
    ts = m['settling_time_s']
    return (f"stable={m['stable']} settling_time_s={'none' if ts is None else f'{ts:.3f}'} "
            f"max_abs_force_n={m['max_abs_force_n']:.3f} tv_force={m['tv_force']:.2f} itae={m['itae']:.4f}"
            + (f" violations={m['limit_violations']}" if m['limit_violations'] else ''))


def main(argv=None) -> int:
    try:
        args = build_parser().parse_args(argv)
        if args.reproduce:
            from .reproduce import reproduce
            reproduce(args.reproduce)
            return 0
        metrics = run_single(args)
    except UsageError as exc:
        print(f'dsmfnnc-experiment: error: {exc}', file=sys.stderr)
        return 2
    except OSError as exc:
        print(f'dsmfnnc-experiment: error: {exc}', file=sys.stderr)
        return 2
    print(summary_line(metrics))
    return 0


if __name__ == '__main__':
    sys.exit(main())
