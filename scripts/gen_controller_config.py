"""
Write config/controller.yaml from the parameter schema (the shipped defaults).

    python scripts/gen_controller_config.py > config/controller.yaml
"""
from pathlib import Path
import sys

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dsmfnnc_ros.params import CONTROLLER_PARAMS, NODE_PARAMS  # noqa: E402


def fmt(spec):
    v = spec.default
    if spec.type == 'string':
        return f"'{v}'"
    if spec.type == 'bool':
        return 'true' if v else 'false'
    if spec.type == 'double':
        return repr(float(v))
    if spec.type == 'double_array':
        return '[' + ', '.join(repr(float(x)) for x in v) + ']'
    return str(v)


def main():
    out = ['# dsmfnnc_controller: the shipped defaults (generated from dsmfnnc_ros/params/controller.py by',
           '# scripts/gen_controller_config.py; see docs/ros_nodes.md for units and ranges).',
           'dsmfnnc_controller:', '  ros__parameters:']
    group = None
    for spec in CONTROLLER_PARAMS + NODE_PARAMS:
        if spec.group != group:
            group = spec.group
            out.append(f'    # -- {group}')
        unit = f'  # {spec.unit}' if spec.unit and spec.unit != '-' else ''
        out.append(f'    {spec.name}: {fmt(spec)}{unit}')
    print('\n'.join(out))


if __name__ == '__main__':
    main()
