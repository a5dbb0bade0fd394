"""
``rig_emulator``: the seesaw rig's CAN side in software (not a ROS node).

A plant of the core (``seesaw_lagrange`` by default) integrated in real time with RK4
(``physics_rate_hz``), an encoder model (positions quantised to counts, one ``EncoderState`` per
``encoder_rate_hz`` tick, timestamped with the rig's clock at the sample instant), a drive model that
applies the ``DriveCommand`` force only while enabled and trips its watchdog, and ``DriveStatus`` at
``status_rate_hz``.  Runs on any python-can interface (serial over a pty, virtual, socketcan, ...).

Drive model (the rules of a real drive's watchdog, docs/can.md):
  state 0 disabled -> 1 enabled   on a DriveCommand with enable = 1 whose counter differs from the
                                  previous command's, the previous one having come within watchdog_s
  state 1 enabled -> 2 fault      when no command with a changed counter came for watchdog_s:
                                  fault_code 1 (command_timeout) if no command came at all,
                                  fault_code 2 (counter_frozen) if commands came with the same counter
  any state -> 0 disabled         on a DriveCommand with enable = 0 (also clears a latched fault)
The force is 0 unless the state is 1.

Events (drive state changes, start, stop) are printed to stdout as JSON lines with ``t_mono``
(CLOCK_MONOTONIC, comparable across processes); ``log_csv`` records the true state.  A drive event
also carries, on the drive's clock, ``since_last_command_s`` / ``since_last_fresh_s`` /
``since_last_enable_s`` (ages of the last command frame, of the last one with a changed counter, of
the last one with enable = 1) and ``tick_late_s`` (how late the tick that saw the change ran).

Parameters: ``--name value`` options, or ROS style ``--ros-args -p name:=value --params-file FILE``
(section ``rig_emulator: ros__parameters:`` or ``/**: ros__parameters:``).  See
``dsmfnnc_ros.params.rig_emulator.EMULATOR_PARAMS``.
"""
from __future__ import annotations

import json
import math
import signal
import sys
import threading
import time
from typing import Any, Sequence

import numpy as np
import yaml

from .frames import (counter_next, DRIVE_DISABLED, DRIVE_ENABLED, DRIVE_FAULT, DriveCommand, FAULT_COMMAND_TIMEOUT,
                     FAULT_COUNTER_FROZEN, FAULT_NONE, FrameMap, FrameMapError, Rejected)
from .link import CanLink
from .timing import FixedRate
from ..models import make_plant
from ..params import ParamError, ParamSpec, parse_text_value
from ..params.can_common import check_consistency, parse_mapping
from ..params.rig_emulator import EMULATOR_PARAMS
from ..params.sim_plant import plant_overrides, PLANT_PARAM_PREFIX, plant_param_specs

NAME = 'rig_emulator'


# -- drive model (pure) ---------------------------------------------------------------------------
class DriveModel:
    """The motor drive's state machine and watchdog.  Times are seconds on one monotonic clock."""

    def __init__(self, watchdog_s: float = 0.05, force_limit_n: float = 10.0, counter_modulus: int = 256):
        if not watchdog_s > 0:
            raise ValueError(f'watchdog_s must be > 0, got {watchdog_s!r}')
        self.watchdog_s = watchdog_s
        self.force_limit_n = force_limit_n
        self.counter_modulus = counter_modulus
        self.state = DRIVE_DISABLED
        self.fault_code = FAULT_NONE
        self._force = 0.0
        self.last_command_t: float | None = None
        self.last_fresh_t: float | None = None
        self.last_enable_t: float | None = None      # last command with enable = 1 (applied or not)
        self.last_counter: int | None = None
        self.commands = 0
        self.frozen_frames = 0
        self.trips = 0
        self.last_trip: dict | None = None

    def on_command(self, now: float, force_n: float, enable: bool, counter: int) -> None:
        self.commands += 1
        fresh = self.last_counter is None or counter % self.counter_modulus != self.last_counter
        prev_fresh = self.last_fresh_t
        self.last_command_t = now
        self.last_counter = counter % self.counter_modulus
        if fresh:
            self.last_fresh_t = now
        else:
            self.frozen_frames += 1
        if enable:
            self.last_enable_t = now
        if not enable:                               # disabling is always honoured
            self.state, self.fault_code, self._force = DRIVE_DISABLED, FAULT_NONE, 0.0
            return
        if not fresh or not math.isfinite(force_n):
            return
        force = max(-self.force_limit_n, min(self.force_limit_n, force_n))
        if self.state == DRIVE_ENABLED:
            self._force = force
        elif self.state == DRIVE_DISABLED and prev_fresh is not None and now - prev_fresh <= self.watchdog_s:
            self.state, self._force = DRIVE_ENABLED, force
        # DRIVE_FAULT: latched until a command with enable = 0

    def update(self, now: float) -> int:
        """Run the watchdog at time ``now``; returns the state."""
        if self.state == DRIVE_ENABLED and (self.last_fresh_t is None or now - self.last_fresh_t > self.watchdog_s):
            recent = self.last_command_t is not None and now - self.last_command_t <= self.watchdog_s
            self.fault_code = FAULT_COUNTER_FROZEN if recent else FAULT_COMMAND_TIMEOUT
            self.state, self._force = DRIVE_FAULT, 0.0
            self.trips += 1
            self.last_trip = {'t_mono': now, 'fault_code': self.fault_code,
                              'since_last_command_s': (None if self.last_command_t is None
                                                       else now - self.last_command_t),
                              'since_last_fresh_s': None if self.last_fresh_t is None else now - self.last_fresh_t}
        return self.state

    def timing(self, now: float) -> dict:
        """
        Return the ages at ``now`` on the drive's clock (None = never).

        Since any command frame, since the last one with a changed counter, since the last one with enable = 1.
        """
        def age(t):
            return None if t is None else now - t
        return {'since_last_command_s': age(self.last_command_t), 'since_last_fresh_s': age(self.last_fresh_t),
                'since_last_enable_s': age(self.last_enable_t)}

    @property
    def force_n(self) -> float:
        return self._force if self.state == DRIVE_ENABLED else 0.0


# -- parameters from the command line -----------------------------------------------------------------
def load_params(argv: Sequence[str], specs: Sequence[ParamSpec] = EMULATOR_PARAMS, node: str = NAME) -> dict:
    """
    Defaults < params files (in order) < ``-p name:=value`` / ``--name value``.  Raises ParamError.

    The plant's parameters are ``plant_params.<field>`` (YAML ``plant_params: {I: 0.1}`` or
    ``-p plant_params.I:=0.1``), checked against the chosen plant once every source is read.
    """
    by_name = {s.name: s for s in specs}
    plant_texts: dict[str, Any] = {}          # plant_params.<field> -> value (files) or text (overrides)
    values = {s.name: (list(s.default) if isinstance(s.default, list) else s.default) for s in specs}
    files: list[str] = []
    overrides: list[tuple[str, str]] = []
    args = list(argv)
    i = 0
    in_ros = False
    while i < len(args):
        a = args[i]
        if a == '--ros-args':
            in_ros = True
        elif a == '--':
            in_ros = False
        elif in_ros and a in ('-p', '--param'):
            if i + 1 >= len(args) or ':=' not in args[i + 1]:
                raise ParamError(a, 'expects name:=value')
            name, text = args[i + 1].split(':=', 1)
            overrides.append((name, text))
            i += 1
        elif in_ros and a == '--params-file':
            if i + 1 >= len(args):
                raise ParamError(a, 'expects a file')
            files.append(args[i + 1])
            i += 1
        elif in_ros and a in ('-r', '--remap', '--log-level'):
            i += 1                                   # accepted and ignored: no ROS here
        elif a.startswith('--') and not in_ros:
            key = a[2:]
            if '=' in key:
                key, text = key.split('=', 1)
            else:
                if i + 1 >= len(args):
                    raise ParamError(key, 'expects a value')
                text = args[i + 1]
                i += 1
            overrides.append((key.replace('-', '_'), text))
        else:
            raise ParamError(a, 'unexpected argument (use --name value or --ros-args -p name:=value)')
        i += 1
    for path in files:
        try:
            with open(path) as f:
                doc = yaml.safe_load(f) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise ParamError('--params-file', f'cannot read {path}: {exc}') from None
        if not isinstance(doc, dict):
            raise ParamError('--params-file', f'{path}: not a mapping')
        for section in ('/**', node, '/' + node):
            body = doc.get(section)
            if body is None:
                continue
            params = body.get('ros__parameters', {}) if isinstance(body, dict) else None
            if not isinstance(params, dict):
                raise ParamError('--params-file', f'{path}: {section} has no ros__parameters mapping')
            for name, value in _flatten(params).items():
                if name.startswith(PLANT_PARAM_PREFIX):
                    plant_texts[name] = value
                    continue
                spec = by_name.get(name)
                if spec is None:
                    raise ParamError(name, f'unknown parameter (in {path})')
                values[name] = spec.validate(value)
    for name, text in overrides:
        if name.startswith(PLANT_PARAM_PREFIX):
            plant_texts[name] = text
            continue
        spec = by_name.get(name)
        if spec is None:
            raise ParamError(name, 'unknown parameter')
        if spec.type == 'string' and len(text) >= 2 and text[0] == text[-1] and text[0] in '\'"':
            text = text[1:-1]
        values[name] = parse_text_value(spec, text)
    plant_specs = {sp.name: sp for sp in plant_param_specs(values['plant'], 'restart')}
    for name, value in plant_texts.items():
        spec = plant_specs.get(name)
        if spec is None:
            raise ParamError(name, f'not a parameter of plant {values["plant"]}; known: {sorted(plant_specs)}')
        values[name] = parse_text_value(spec, value) if isinstance(value, str) else spec.validate(value)
    check_consistency(values)
    return values


def _flatten(params: dict, prefix: str = '') -> dict:
    """Nested YAML mappings as dotted names, the way rclpy reads a params file."""
    out = {}
    for key, value in params.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f'{prefix}{key}.'))
        else:
            out[f'{prefix}{key}'] = value
    return out


# -- the emulator ---------------------------------------------------------------------------------
def _emit(event: str, **fields: Any) -> None:
    fields = {'event': event, 't_mono': time.monotonic(), **fields}
    print(json.dumps(fields), flush=True)


class RigEmulator:
    def __init__(self, values: dict, bus_factory=None):
        self.v = values
        self.frames = FrameMap(values)
        try:
            self.plant = make_plant(values['plant'], **plant_overrides(values))
        except ValueError as exc:
            raise ParamError('plant_params', str(exc)) from None
        self.x = np.array(values['x0'], dtype=float)
        self.drive = DriveModel(values['watchdog_s'], min(values['drive_force_limit_n'], self.plant.force_limit_n),
                                self.frames.command_counter_modulus)
        self.lock = threading.Lock()
        self.rejected: dict[str, int] = {}
        self.stop = threading.Event()
        self.link = CanLink.from_params(values, parse_mapping('bus_kwargs', values['bus_kwargs']), self._on_frame,
                                        bus_factory=bus_factory, log=lambda level, text: _emit('link', text=text))
        self.status_counter = 0
        self.late_ticks = 0
        self.command_gap_max = 0.0

    def _on_frame(self, msg, arrival) -> None:
        d = self.frames.decode(msg)
        if isinstance(d, Rejected):
            self.rejected[d.reason] = self.rejected.get(d.reason, 0) + 1
            return
        if not isinstance(d, DriveCommand):
            self.rejected['unexpected_frame'] = self.rejected.get('unexpected_frame', 0) + 1
            return
        with self.lock:
            now = time.monotonic()
            if self.drive.last_command_t is not None:
                self.command_gap_max = max(self.command_gap_max, now - self.drive.last_command_t)
            self.drive.on_command(now, d.force_n, d.enable, d.counter)

    def run(self) -> int:
        v = self.v
        tick = 1.0 / v['encoder_rate_hz']
        sub = int(round(v['physics_rate_hz'] / v['encoder_rate_hz']))
        h = tick / sub
        status_every = max(1, int(round(v['encoder_rate_hz'] / v['status_rate_hz'])))
        log_every = v['log_every']
        csv = open(v['log_csv'], 'w', buffering=1 << 16) if v['log_csv'] else None
        if csv:
            csv.write('t_mono_s,x,x_dot,theta,theta_dot,force_n,drive_state\n')
        self.link.start()
        origin = time.monotonic()
        rate = FixedRate(tick, self.stop, start=origin)
        last_flush = origin
        k = 0
        end = origin + v['duration_s'] if v['duration_s'] > 0 else math.inf
        last_state = self.drive.state
        held = bool(v['hold_until_enabled'])
        last_late_emit = 0.0
        _emit('start', x0=list(map(float, self.x)), channel=v['channel'], interface=v['interface'])
        while rate.wait():                           # overloaded by > 0.1 s: the lost time is dropped
            t_next = rate.deadline
            now = time.monotonic()
            if now >= end:
                break
            if now - t_next > 0.2 * v['watchdog_s']:
                # this process was not scheduled for a while: let the receive thread deliver the commands
                # that arrived meanwhile before the watchdog judges them (a real drive does not stall)
                self.late_ticks += 1
                if now - last_late_emit > 0.1:
                    _emit('late', by_s=now - t_next)      # this machine did not give the rig its CPU in time
                    last_late_emit = now
                time.sleep(0.001)
                now = time.monotonic()
            with self.lock:
                state = self.drive.update(now)
                force = self.drive.force_n
                if state != last_state:
                    info = {'state': state, 'fault_code': self.drive.fault_code, **self.drive.timing(now),
                            'tick_late_s': now - t_next}      # how late this 1 ms tick judged
                    if state == DRIVE_FAULT and self.drive.last_trip:
                        info.update(self.drive.last_trip)
                    _emit('drive', **info)
                    last_state = state
            if held and state == DRIVE_ENABLED:
                held = False
                _emit('released', x=list(map(float, self.x)))
            k += 1
            # the encoder samples the state at this tick, then the force acts over the period to the next one
            stamp = (t_next - origin) + 1e-4               # rig clock at the sample; 1e-4 survives ms truncation
            self.link.send(self.frames.encode_encoder(self.x[0], self.x[2], timestamp=stamp))
            if k % status_every == 0:
                with self.lock:
                    st, fc = self.drive.state, self.drive.fault_code
                self.link.send(self.frames.encode_status(st, fc, force / v['force_constant_n_per_a'],
                                                         self.status_counter, timestamp=stamp))
                self.status_counter = counter_next(self.status_counter, self.frames.status_counter_modulus)
            if csv and k % log_every == 0:            # the state sampled at this tick, the force from it on
                x = self.x
                csv.write(f'{now:.6f},{x[0]:.6f},{x[1]:.6f},{x[2]:.7f},{x[3]:.6f},{force:.4f},{last_state}\n')
                if now - last_flush > 0.05:
                    csv.flush()
                    last_flush = now
            if not held:
                for _ in range(sub):
                    self.x = self.plant.rk4_step(self.x, force, 0.0, h)
        self.link.close()
        if csv:
            csv.close()
        _emit('stop', ticks=k, overruns=rate.overruns, late_ticks=self.late_ticks,
              command_gap_max_s=self.command_gap_max, rejected=self.rejected, link=self.link.snapshot(),
              drive={'commands': self.drive.commands, 'frozen_frames': self.drive.frozen_frames,
                     'trips': self.drive.trips})
        return 0


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if any(a in ('-h', '--help') for a in argv):
        print(__doc__.lstrip('\n'))
        print('parameters:')
        for s in EMULATOR_PARAMS:
            print(f'  --{s.name} ({s.type}, default {s.default!r}{", " + s.unit if s.unit else ""}): {s.description}')
        return 0
    try:
        values = load_params(argv)
        emu = RigEmulator(values)
    except (ParamError, FrameMapError) as exc:
        print(f'{NAME}: {exc}', file=sys.stderr)
        return 2
    signal.signal(signal.SIGINT, lambda *a: emu.stop.set())
    signal.signal(signal.SIGTERM, lambda *a: emu.stop.set())
    return emu.run()


if __name__ == '__main__':  # pragma: no cover
    sys.exit(main())
