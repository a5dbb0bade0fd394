"""
The parameter schema form every node and tool shares: ``ParamSpec`` and its checks.

A ``ParamSpec`` is one parameter: name, type, default, unit, range or choices, description, and when a
new value takes effect (``apply``):

- ``live``: at the next step of the running node;
- ``reset``: at the next reset (the controller's ``~/reset_adaptation``, the simulator's ``~/reset``);
- ``reconfigure``: at the next lifecycle configure of a lifecycle node (deactivate, cleanup, configure,
  activate);
- ``restart``: at the next start of the process.  A ROS node declares such a parameter ``read_only``
  (rclpy then refuses every change with its own reason).

``kind`` adds a check of what a string means: ``topic`` (a ROS 2 topic name), ``topic_or_empty``
(a topic name, or empty for "off") and ``joint`` (a joint name: not blank, no whitespace).

ROS-free: the nodes turn specs into descriptors (``dsmfnnc_ros.node_common``).
"""
from __future__ import annotations

from dataclasses import dataclass
import math
import re
from typing import Any, Iterable, Mapping

TYPES = ('double', 'int', 'bool', 'string', 'double_array')
APPLY = ('live', 'reset', 'reconfigure', 'restart')
KINDS = ('', 'topic', 'topic_or_empty', 'joint', 'cpu_list')


class ParamError(ValueError):
    """A parameter value was refused; ``name`` is the parameter, the message says why."""

    def __init__(self, name: str, reason: str):
        super().__init__(f'parameter {name}: {reason}')
        self.name = name
        self.reason = reason


@dataclass(frozen=True)
class ParamSpec:
    name: str
    type: str  # noqa: A003  'double' | 'int' | 'bool' | 'string' | 'double_array'
    default: Any
    description: str
    unit: str = ''
    min: float | None = None  # noqa: A003  inclusive unless min_exclusive
    max: float | None = None  # noqa: A003  inclusive
    min_exclusive: bool = False
    choices: tuple | None = None
    length: int | None = None    # for double_array
    apply: str = 'live'          # one of APPLY
    group: str = ''
    kind: str = ''               # one of KINDS (strings only)

    def __post_init__(self):
        """Check the spec; a schema error is a programming error: raised at import, naming the parameter."""
        def bad(why):
            raise ValueError(f'schema of parameter {self.name!r}: {why}')
        if self.type not in TYPES:
            bad(f'type {self.type!r} is not one of {TYPES}')
        if self.apply not in APPLY:
            bad(f'apply {self.apply!r} is not one of {APPLY}')
        if self.kind not in KINDS:
            bad(f'kind {self.kind!r} is not one of {KINDS}')
        if self.kind and self.type != 'string':
            bad('kind is for string parameters')
        if self.length is not None and self.type != 'double_array':
            bad('length is for double_array parameters')
        if self.choices is not None and self.type not in ('string', 'int'):
            bad('choices are for string and int parameters')
        if self.min is not None and self.max is not None and self.min > self.max:
            bad(f'min {self.min} > max {self.max}')
        if (self.min is not None or self.max is not None) and self.type in ('bool', 'string'):
            bad('a range is for numeric parameters')
        try:
            self.validate(self.default)
        except ParamError as exc:
            bad(f'default {self.default!r} is invalid: {exc.reason}')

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
            if self.kind == 'cpu_list' and not isinstance(value, (str, bool)):
                value = cpu_list_from_numbers(self.name, value)     # -p cpu_affinity:=1, [0, 1] in YAML
            if not isinstance(value, str):
                raise ParamError(self.name, f'expected a string, got {value!r}')
            if self.choices is not None and value not in self.choices:
                raise ParamError(self.name, f'{value!r} is not one of {list(self.choices)}')
            problem = None
            if self.kind == 'topic' or (self.kind == 'topic_or_empty' and value != ''):
                problem = topic_name_problem(value)
            elif self.kind == 'joint':
                problem = joint_name_problem(value)
            elif self.kind == 'cpu_list':
                try:
                    parse_cpu_list(value)
                except ValueError as exc:
                    raise ParamError(self.name, f'{value!r} is not a CPU list: {exc}') from None
            if problem:
                raise ParamError(self.name, f'{value!r} is not a valid {"joint" if self.kind == "joint" else "topic"} '
                                 f'name: {problem}')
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
        else:  # pragma: no cover - __post_init__ refuses other types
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
    """Make a 'double' ParamSpec (the common case of every schema)."""
    return ParamSpec(name, 'double', default, description, unit, **kw)


def string_spec(name, default, description, **kw) -> ParamSpec:
    """Make a 'string' ParamSpec."""
    return ParamSpec(name, 'string', default, description, **kw)


# -- names --------------------------------------------------------------------------------------------
_TOKEN = re.compile(r'[A-Za-z_][A-Za-z0-9_]*|\{[A-Za-z_][A-Za-z0-9_]*\}')


def topic_name_problem(name: str) -> str | None:
    """
    Why ``name`` is not a valid ROS 2 topic name (relative, absolute or private ``~/``), or None.

    The rules of rcl's topic name validation: tokens of letters, digits and underscores (or a ``{sub}``
    substitution) separated by single slashes, no token starting with a digit, no trailing slash, a
    ``~`` only as the first character and followed by a slash.
    """
    if not name:
        return 'empty'
    if any(c.isspace() for c in name):
        return 'contains whitespace'
    body = name
    if body.startswith('~'):
        body = body[1:]
        if body == '':
            return None
        if not body.startswith('/'):
            return "'~' must be followed by '/'"
    if body.startswith('/'):
        body = body[1:]
    if body == '':
        return 'no name after the leading slash'
    if body.endswith('/'):
        return 'ends with a slash'
    for tok in body.split('/'):
        if tok == '':
            return 'contains an empty token (//)'
        if not _TOKEN.fullmatch(tok):
            if tok[0].isdigit():
                return f'token {tok!r} starts with a digit'
            return f'token {tok!r} has characters other than letters, digits and _'
    return None


#: the largest CPU number a CPU list may name (Linux's default NR_CPUS for x86_64 distributions)
MAX_CPU = 8191


def cpu_list_from_numbers(name: str, value: Any) -> str:
    """Return a CPU list given as numbers (an int, a list of ints: YAML's ``1``, ``[0, 1]``) as text, ``'0,1'``."""
    items = value if isinstance(value, (list, tuple)) else [value]
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in items):
        raise ParamError(name, f"expected a CPU list ('1', '2-3', or CPU numbers), got {value!r}")
    return ','.join(str(v) for v in items)


def parse_cpu_list(text: str) -> frozenset[int]:
    """
    Return the CPUs of a list as taskset -c and systemd's CPUAffinity= write it: ``1``, ``0,2``, ``2-3``, ``0-1,4``.

    '' gives the empty set (no pinning).  Raises ValueError with the reason (not a number, a range backwards, a CPU
    beyond ``MAX_CPU``).
    """
    cpus: set[int] = set()
    for part in (p.strip() for p in text.split(',')) if text.strip() else ():
        lo_text, dash, hi_text = part.partition('-')
        if not lo_text.strip().isdigit() or (dash and not hi_text.strip().isdigit()):
            raise ValueError(f'{part!r} is not a CPU number or a range LO-HI of them')
        lo = int(lo_text)
        hi = int(hi_text) if dash else lo
        if hi < lo:
            raise ValueError(f'range {part!r} is backwards')
        if hi > MAX_CPU:
            raise ValueError(f'CPU {hi} is beyond {MAX_CPU}')
        cpus.update(range(lo, hi + 1))
    return frozenset(cpus)


def joint_name_problem(name: str) -> str | None:
    """Why ``name`` cannot be a joint name in a JointState (empty, blank, whitespace), or None."""
    if not name.strip():
        return 'empty or blank'
    if any(c.isspace() for c in name) or not name.isprintable():
        return 'contains whitespace or control characters'
    return None


def defaults(specs: Iterable[ParamSpec]) -> dict[str, Any]:
    return {p.name: (list(p.default) if isinstance(p.default, list) else p.default) for p in specs}


def validate(values: Mapping[str, Any], specs: Mapping[str, ParamSpec]) -> dict[str, Any]:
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


def markdown_table(specs: Iterable[ParamSpec]) -> str:
    rows = ['| param | type | default | unit | range | applies | description |',
            '|---|---|---|---|---|---|---|']
    for p in specs:
        default = p.default if p.default != '' else "''"
        cells = [f'`{p.name}`', p.type, f'`{default}`', p.unit, p.range_text(), p.apply, p.description]
        rows.append('| ' + ' | '.join(c.replace('|', '\\|') for c in cells) + ' |')
    return '\n'.join(rows)


def fields_with_prefix(values: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    """Return {field: value} of the ``<prefix><field>`` entries of ``values`` (plant_params., model_params.)."""
    n = len(prefix)
    return {k[n:]: v for k, v in values.items() if k.startswith(prefix)}


def specs_by_name(specs: Iterable[ParamSpec]) -> dict[str, ParamSpec]:
    """{name: spec}; refuses a schema that defines a name twice."""
    out: dict[str, ParamSpec] = {}
    for s in specs:
        if s.name in out:
            raise ValueError(f'schema defines parameter {s.name!r} twice')
        out[s.name] = s
    return out
