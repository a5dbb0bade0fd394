"""One schema of every controller parameter: name, type, default, unit, range, description.

Read by the controller node (declare with descriptors + validate), by ``dsmfnnc-experiment``
(``--gain NAME=VALUE``) and by the README table (``python -m dsmfnnc_ros.params`` prints it).
Other nodes keep their own schema in the same form (``ParamSpec``), next to their code.

``apply`` says when a new value takes effect in a running controller:
``live`` at the next control step, ``reset`` at the next adaptation reset (service or reconfigure),
``reconfigure`` at the next lifecycle configure (deactivate, cleanup, configure, activate).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

LAWS = ('dsmfnnc', 'dsmc', 'dfsmc', 'smc', 'lqr')
PLANT_NAMES = ('seesaw_lagrange', 'seesaw_paper', 'cart_pole', 'ball_beam', 'tora')


class ParamError(ValueError):
    """A parameter value was refused; ``name`` is the parameter, the message says why."""

    def __init__(self, name: str, reason: str):
        super().__init__(f'parameter {name}: {reason}')
        self.name = name
        self.reason = reason


@dataclass(frozen=True)
class ParamSpec:
    name: str
    type: str                    # 'double' | 'int' | 'bool' | 'string' | 'double_array'
    default: Any
    description: str
    unit: str = ''
    min: float | None = None     # inclusive unless min_exclusive
    max: float | None = None     # inclusive
    min_exclusive: bool = False
    choices: tuple | None = None
    length: int | None = None    # for double_array
    apply: str = 'live'          # 'live' | 'reset' | 'reconfigure'
    group: str = ''

    def range_text(self) -> str:
        if self.choices is not None:
            return ' | '.join(str(c) for c in self.choices)
        if self.min is None and self.max is None:
            return ''
        lo = '' if self.min is None else ('(' if self.min_exclusive else '[') + f'{self.min:g}'
        hi = '' if self.max is None else f'{self.max:g}]'
        if self.min is not None and self.max is None:
            return ('> ' if self.min_exclusive else '>= ') + f'{self.min:g}'
        if self.min is None:
            return f'<= {self.max:g}'
        return f'{lo}, {hi}'

    def validate(self, value: Any) -> Any:
        """Return the value coerced to this type, or raise ParamError with the reason."""
        t = self.type
        if t == 'bool':
            if not isinstance(value, bool):
                raise ParamError(self.name, f'expected a bool, got {value!r}')
            return value
        if t == 'string':
            if not isinstance(value, str):
                raise ParamError(self.name, f'expected a string, got {value!r}')
            if self.choices is not None and value not in self.choices:
                raise ParamError(self.name, f'{value!r} is not one of {list(self.choices)}')
            return value
        if t == 'double_array':
            try:
                seq = [float(_number(self.name, v)) for v in value]
            except TypeError:
                raise ParamError(self.name, f'expected a list of numbers, got {value!r}') from None
            if self.length is not None and len(seq) != self.length:
                raise ParamError(self.name, f'expected {self.length} numbers, got {len(seq)}')
            for v in seq:
                self._check_range(v)
            return seq
        v = _number(self.name, value)
        if t == 'int':
            if isinstance(v, float):
                if not v.is_integer():
                    raise ParamError(self.name, f'expected an integer, got {value!r}')
                v = int(v)
        elif t == 'double':
            v = float(v)
        else:  # pragma: no cover - schema error
            raise ParamError(self.name, f'unknown schema type {t}')
        if self.choices is not None and v not in self.choices:
            raise ParamError(self.name, f'{v!r} is not one of {list(self.choices)}')
        self._check_range(v)
        return v

    def _check_range(self, v: float) -> None:
        if self.min is not None and (v <= self.min if self.min_exclusive else v < self.min):
            raise ParamError(self.name, f'{v!r} is out of range {self.range_text()}')
        if self.max is not None and v > self.max:
            raise ParamError(self.name, f'{v!r} is out of range {self.range_text()}')


def _number(name: str, value: Any):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParamError(name, f'expected a number, got {value!r}')
    if isinstance(value, float) and not math.isfinite(value):
        raise ParamError(name, f'must be finite, got {value!r}')
    return value


def double_spec(name, default, description, unit='', **kw) -> ParamSpec:
    """A 'double' ParamSpec (the common case of every schema)."""
    return ParamSpec(name, 'double', default, description, unit, **kw)


_d = double_spec


CONTROLLER_PARAMS: tuple[ParamSpec, ...] = (
    # -- loop, wiring, safety -------------------------------------------------------------------------
    ParamSpec('law', 'string', 'dsmfnnc', 'control law', choices=LAWS, apply='reconfigure', group='loop'),
    ParamSpec('model_plant', 'string', 'seesaw_lagrange',
              'plant whose state layout the controller reads and whose nominal model the model-based '
              'baselines (dsmc, smc, lqr) use', choices=PLANT_NAMES, apply='reconfigure', group='loop'),
    _d('rate_hz', 500.0, 'control loop rate', 'Hz', min=1.0, max=2000.0, group='loop'),
    _d('force_limit_n', 10.0, 'saturation of the published force', 'N', min=0.0, min_exclusive=True,
       max=1000.0, group='loop'),
    _d('state_timeout_s', 0.05, 'joint state older than this -> 0 N and ERROR; 0 disables', 's',
       min=0.0, max=10.0, group='safety'),
    ParamSpec('state_abs_limits', 'double_array', [10.0, 100.0, 10.0, 1000.0],
              'a joint state with |state[i]| above limit i (plant state order; seesaw: m, m/s, rad, rad/s) is '
              'rejected as implausible (an encoder glitch, a wrapped counter, a unit mix-up): counted as '
              'rejected_implausible and never stepped, so it cannot saturate the force; no fresh state -> 0 N '
              'after state_timeout_s.  0 disables an entry', 'plant units', length=4, min=0.0, max=1e12,
              group='safety'),
    ParamSpec('cart_joint', 'string', 'cart_joint', 'joint name of the cart (prismatic, m)', group='wiring'),
    ParamSpec('wedge_joint', 'string', 'wedge_joint', 'joint name of the wedge (revolute, rad)', group='wiring'),
    ParamSpec('command_topic', 'string', '/effort_controller/commands',
              'Float64MultiArray force command topic, data = [cart_force_N]', apply='reconfigure', group='wiring'),
    ParamSpec('actuator_enabled_topic', 'string', '/seesaw_can_bridge/drive_enabled',
              'std_msgs/Bool: whether the drive applies the force (the CAN bridge publishes it, reliable + '
              'transient local).  While it says false the law keeps computing and publishing but learns '
              'nothing (Controller.adaptation_hold).  No publisher or no message yet: assumed true (the '
              'simulated plant has no drive).  Empty: not subscribed', apply='reconfigure', group='wiring'),
    # -- decoupled sliding surfaces (eqs. 2, 3, 12) -----------------------------------------------------
    ParamSpec('main_pair', 'int', 1, 'which state pair forms the main surface s1: 0 -> (x1, x2), '
              '1 -> (x3, x4) of the plant state vector (seesaw: 0 cart, 1 wedge)', choices=(0, 1),
              apply='live', group='surface'),
    _d('c1', 3.51, 'slope of the main surface s1 = c1 (x_main - z) + x_main_dot (eq. 2)', '1/s', min=0.0,
       min_exclusive=True, max=1000.0, group='surface'),
    _d('c2', 8.44, 'slope of the sub surface s2 = c2 x_sub + x_sub_dot (eq. 3)', '1/s', min=0.0,
       min_exclusive=True, max=1000.0, group='surface'),
    _d('phi_z', 3.13, 'boundary layer of s2 in z = z_sign sat(s2/phi_z) z_max (Phi_z, eq. 12)', 'unit of s2',
       min=0.0, min_exclusive=True, max=1e4, group='surface'),
    _d('z_max', 0.619, 'bound of the intermediate target |z| <= z_max (Z_upper, eq. 11)',
       'unit of the main position', min=0.0, min_exclusive=True, max=100.0, group='surface'),
    ParamSpec('z_sign', 'int', -1, 'sign sigma of z (eq. 12 with sigma = +1); plant and pairing dependent',
              choices=(-1, 1), group='surface'),
    ParamSpec('b1_sign', 'int', 1, 'sign of d(s1_dot)/du for the chosen surfaces (sgn b1)', choices=(-1, 1),
              group='surface'),
    _d('phi1', 0.0926, 'boundary layer of s1 in the hitting control sat(s1/phi1) (Phi_1)', 'unit of s1',
       min=0.0, min_exclusive=True, max=1e4, group='surface'),
    _d('s1_dot_filter_tau_s', 0.01, 'time constant of the first-order filter on the s1 difference '
       '(0: raw backward difference)', 's', min=0.0, max=1.0, group='surface'),
    _d('reach_rate_per_s', 2.0, 'reaching rate r of the equivalent control (eq. 9, dsmc and smc)', '1/s',
       min=0.0, max=1000.0, group='surface'),
    # -- DSMFNNC adaptation (eqs. 21, 28-30) ------------------------------------------------------------
    _d('eta_theta_per_s', 65.3, 'learning rate of the FNN weights, Theta_dot = -eta b1_sign s1 W (eq. 28)',
       '1/s', min=0.0, max=1e5, group='dsmfnnc'),
    _d('eta_k_per_s', 1.64, 'learning rate of the bound estimate, K_hat_dot = eta |s1| (eq. 30)', '1/s',
       min=0.0, max=1e5, group='dsmfnnc'),
    _d('theta_leak_per_s', 0.0, 'leakage of the FNN weights toward their initial value (0 or the warm start), '
       'Theta_dot = -eta sgn(b1) s1 W - leak (Theta - Theta(0)): bounds the drift on measurement noise over '
       'long runs (off by default: the projection bounds Theta, and the shipped tuning is without it)',
       '1/s', min=0.0, max=100.0, group='dsmfnnc'),
    _d('k_hat_leak_per_s', 0.01, 'leakage of the bound estimate toward k_hat_init_n, K_hat_dot = eta |s1| - '
       'leak (K_hat - k_hat_init_n): without it sensor noise outside the dead zone makes K_hat creep up for ever',
       '1/s', min=0.0, max=100.0, group='dsmfnnc'),
    _d('k_hat_init_n', 6.25, 'initial bound estimate K_hat(0)', 'N', min=0.0, max=1000.0, apply='reset',
       group='dsmfnnc'),
    _d('k_hat_max_n', 20.0, 'projection bound 0 <= K_hat <= k_hat_max_n', 'N', min=0.0, min_exclusive=True,
       max=1000.0, group='dsmfnnc'),
    _d('theta_max_n', 50.0, 'projection bound on the FNN weights ||Theta||_2 <= theta_max_n', 'N', min=0.0,
       min_exclusive=True, max=1e4, group='dsmfnnc'),
    _d('dead_zone', 0.05, 'adaptation frozen while |s1| <= dead_zone * phi1', '-', min=0.0, max=1.0,
       group='dsmfnnc'),
    ParamSpec('adapt_when_saturated', 'bool', False, 'keep adapting while the force saturates '
              '(false = anti-windup: freeze)', group='dsmfnnc'),
    ParamSpec('weights_file', 'string', '', 'FNN weights file (.npz) for a warm start: loaded at configure '
              'if it exists, written by the save service; empty = cold start Theta(0) = 0',
              apply='reconfigure', group='dsmfnnc'),
    # -- FNN structure (eqs. 14-18) ---------------------------------------------------------------------
    ParamSpec('fnn_terms_s1', 'int', 5, 'Gaussian terms on input s1', min=2, max=15, apply='reconfigure',
              group='fnn'),
    ParamSpec('fnn_terms_s1_dot', 'int', 5, 'Gaussian terms on input s1_dot', min=2, max=15,
              apply='reconfigure', group='fnn'),
    _d('fnn_s1_range', 2.1, 'centres on s1 evenly spaced over [-range, range]', 'unit of s1', min=0.0,
       min_exclusive=True, max=1e4, apply='reconfigure', group='fnn'),
    _d('fnn_s1_dot_range', 9.2, 'centres on s1_dot evenly spaced over [-range, range]', 'unit of s1 per s',
       min=0.0, min_exclusive=True, max=1e5, apply='reconfigure', group='fnn'),
    _d('fnn_width_scale', 1.0, 'Gaussian width sigma = scale * centre spacing (eq. 15)', '-', min=0.0,
       min_exclusive=True, max=100.0, apply='reconfigure', group='fnn'),
    # -- baselines ----------------------------------------------------------------------------------------
    _d('dsmc_gain_n', 5.0, 'DSMC hitting gain P (eq. 7)', 'N', min=0.0, max=1000.0, group='dsmc'),
    _d('dfsmc_gain_n', 10.0, 'DFSMC output scale (rule-table singleton at +-1)', 'N', min=0.0,
       min_exclusive=True, max=1000.0, group='dfsmc'),
    _d('dfsmc_phi', 1.0, 'DFSMC normalisation of s1 for the rule table', 'unit of s1', min=0.0,
       min_exclusive=True, max=1e4, group='dfsmc'),
    _d('smc_gain_n', 5.0, 'boundary-layer SMC switching gain', 'N', min=0.0, max=1000.0, group='smc'),
    _d('smc_phi', 0.2, 'boundary-layer SMC layer width', 'unit of s', min=0.0, min_exclusive=True, max=1e4,
       group='smc'),
    ParamSpec('lqr_q', 'double_array', [100.0, 1.0, 100.0, 1.0], 'LQR state weights diag(Q), plant state order',
              min=0.0, length=4, apply='reconfigure', group='lqr'),
    _d('lqr_r', 0.1, 'LQR input weight R', '1/N^2', min=0.0, min_exclusive=True, max=1e6,
       apply='reconfigure', group='lqr'),
)

CONTROLLER_SPECS: dict[str, ParamSpec] = {p.name: p for p in CONTROLLER_PARAMS}

#: parameters that belong to the control law (the rest is node wiring / loop)
GAIN_GROUPS = ('surface', 'dsmfnnc', 'fnn', 'dsmc', 'dfsmc', 'smc', 'lqr')


def defaults(specs: Iterable[ParamSpec] = CONTROLLER_PARAMS) -> dict[str, Any]:
    return {p.name: (list(p.default) if isinstance(p.default, list) else p.default) for p in specs}


def validate(values: Mapping[str, Any], specs: Mapping[str, ParamSpec] = CONTROLLER_SPECS) -> dict[str, Any]:
    """Validate every entry; unknown names are refused.  Returns a new dict of coerced values."""
    out = {}
    for name, value in values.items():
        spec = specs.get(name)
        if spec is None:
            raise ParamError(name, 'unknown parameter')
        out[name] = spec.validate(value)
    return out


def parse_text_value(spec: ParamSpec, text: str) -> Any:
    """Parse a command-line string (``--gain NAME=VALUE``) into the spec's type, then validate."""
    t = spec.type
    try:
        if t == 'double':
            value: Any = float(text)
        elif t == 'int':
            value = int(text)
        elif t == 'bool':
            low = text.strip().lower()
            if low not in ('true', 'false', '1', '0'):
                raise ValueError
            value = low in ('true', '1')
        elif t == 'double_array':
            value = [float(v) for v in text.strip('[]').split(',')]
        else:
            value = text
    except ValueError:
        raise ParamError(spec.name, f'cannot parse {text!r} as {t}') from None
    return spec.validate(value)


def markdown_table(specs: Iterable[ParamSpec] = CONTROLLER_PARAMS) -> str:
    rows = ['| param | type | default | unit | range | applies | description |',
            '|---|---|---|---|---|---|---|']
    for p in specs:
        default = p.default if p.default != '' else "''"
        cells = [f'`{p.name}`', p.type, f'`{default}`', p.unit, p.range_text(), p.apply, p.description]
        rows.append('| ' + ' | '.join(c.replace('|', '\\|') for c in cells) + ' |')
    return '\n'.join(rows)


if __name__ == '__main__':  # pragma: no cover
    print(markdown_table())
