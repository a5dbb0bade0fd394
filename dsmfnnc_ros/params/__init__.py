"""
Every parameter schema of the package, one module per node kind, in one form (``schema.ParamSpec``).

- ``controller``: the law, the control loop and the controller node (``dsmfnnc_controller``);
- ``sim_plant``: the simulated plant node (``seesaw_sim``) and the plant parameters ``plant_params.<field>``;
- ``can_bridge`` and ``rig_emulator``: the two ends of the CAN link, sharing ``can_common``.

``python -m dsmfnnc_ros.params NAME`` prints a schema's markdown table (README.md, docs/can.md).
"""
from __future__ import annotations

import math
from typing import Any, Iterable, Mapping

from . import schema
from .can_bridge import BRIDGE_PARAMS
from .controller import (ALL_SPECS, CONTROLLER_PARAMS, CONTROLLER_SPECS, LAWS, model_overrides, MODEL_PARAM_PREFIX,
                         MODEL_PARAMS, NODE_PARAMS, NODE_SPECS, NOT_SWITCHED_LIVE, PLANT_NAMES, SEESAW_PLANTS)
from .rig_emulator import EMULATOR_PARAMS
from .schema import (APPLY, double_spec, joint_name_problem, KINDS, markdown_table, ParamError, ParamSpec,
                     parse_text_value, specs_by_name, string_spec, topic_name_problem, TYPES)
from .sim_plant import SIM_PARAMS

#: every schema by node kind, in the order of the docs' tables
SCHEMAS: dict[str, tuple[ParamSpec, ...]] = {'controller': CONTROLLER_PARAMS + NODE_PARAMS, 'sim_plant': SIM_PARAMS,
                                             'can_bridge': BRIDGE_PARAMS, 'rig_emulator': EMULATOR_PARAMS}


def defaults(specs: Iterable[ParamSpec] = CONTROLLER_PARAMS) -> dict[str, Any]:
    """{name: default} of a schema (default: the controller's law and loop parameters)."""
    return schema.defaults(specs)


def _yaml_float(v: Any) -> str:
    """Return a float as YAML 1.1 reads back as a float (PyYAML takes ``1e-09``, without a point, for a string)."""
    v = float(v)
    if not math.isfinite(v):
        return '.nan' if math.isnan(v) else ('.inf' if v > 0 else '-.inf')
    text = repr(v)
    mantissa, e, exponent = text.partition('e')
    if e and '.' not in mantissa:
        text = f'{mantissa}.0e{exponent}'
    return text


def _yaml_value(spec: ParamSpec, v: Any) -> str:
    if spec.type == 'string':
        return "'" + str(v).replace("'", "''") + "'"
    if spec.type == 'bool':
        return 'true' if v else 'false'
    if spec.type == 'double':
        return _yaml_float(v)
    if spec.type == 'double_array':
        return '[' + ', '.join(_yaml_float(x) for x in v) + ']'
    return str(v)


def parse_gains(items: Iterable[str]) -> dict[str, Any]:
    """
    Return {name: value} of ``NAME=VALUE`` items (a ``--gain`` list), each parsed and validated as its parameter.

    Raises ParamError naming the item that is not ``NAME=VALUE`` of a controller parameter, or whose value is refused.
    """
    values = {}
    for item in items:
        name, sep, text = item.partition('=')
        spec = CONTROLLER_SPECS.get(name.strip())
        if not sep or spec is None:
            raise ParamError(name, f'{item!r}: expected NAME=VALUE with NAME a controller parameter')
        values[spec.name] = parse_text_value(spec, text)
    return values


def yaml_value(name: str, v: Any) -> str:
    """Return parameter ``name``'s value ``v`` as YAML text that reads back with its type (e.g. ``1.0e-05``)."""
    return _yaml_value(ALL_SPECS[name], v)


def controller_yaml(values: Mapping[str, Any] | None = None, header: Iterable[str] = (),
                    node_name: str = 'dsmfnnc_controller') -> str:
    """
    Return a controller parameter file (``--params-file``): every parameter, grouped, with its unit.

    ``values`` overrides the shipped defaults (validated against the schema; unknown names are refused);
    ``header`` lines become ``#`` comments at the top.  ``config/controller.yaml`` is this with no overrides.
    """
    specs = CONTROLLER_PARAMS + NODE_PARAMS
    chosen = {s.name: s.default for s in specs}
    chosen.update(validate(dict(values or {}), {s.name: s for s in specs}))
    out = [f'# {line}' if line else '#' for line in header]
    out += [f'{node_name}:', '  ros__parameters:']
    group = None
    for spec in specs:
        if spec.group != group:
            group = spec.group
            out.append(f'    # -- {group}')
        unit = f'  # {spec.unit}' if spec.unit and spec.unit != '-' else ''
        out.append(f'    {spec.name}: {_yaml_value(spec, chosen[spec.name])}{unit}')
    return '\n'.join(out) + '\n'


def validate(values: Mapping[str, Any], specs: Mapping[str, ParamSpec] = CONTROLLER_SPECS) -> dict[str, Any]:
    """Validate every entry against a schema (default: the controller's); unknown names are refused."""
    return schema.validate(values, specs)


__all__ = ['ALL_SPECS', 'APPLY', 'CONTROLLER_PARAMS', 'CONTROLLER_SPECS', 'controller_yaml', 'KINDS', 'LAWS',
           'MODEL_PARAM_PREFIX', 'MODEL_PARAMS', 'model_overrides', 'NODE_PARAMS', 'NODE_SPECS', 'NOT_SWITCHED_LIVE',
           'PLANT_NAMES',
           'SCHEMAS', 'SEESAW_PLANTS', 'TYPES', 'ParamError', 'ParamSpec', 'defaults',
           'double_spec', 'joint_name_problem', 'markdown_table', 'parse_gains', 'parse_text_value', 'specs_by_name',
           'string_spec', 'topic_name_problem', 'validate', 'yaml_value']
