"""
ROS 2 parameter files (``--params-file``) read without ROS: what a node named ``node_name`` would get.

A file holds ``NODE: {ros__parameters: {...}}`` sections; a section applies to the node when NODE is its name,
``/``-prefixed or namespaced (``/ns/name``), or the wildcard ``/**``.  Nested keys are joined with ``.`` as rcl
does (``model_params: {I: 0.2}`` is ``model_params.I``).  Sections apply in file order, files in the order given,
later values winning, as ``--params-file A --params-file B`` does.
"""
from __future__ import annotations

from typing import Any, Iterable

from .controller import CONTROLLER_SPECS, NODE_SPECS
from .schema import ParamError


class ParamsFileError(ValueError):
    """A parameter file that cannot be read, is not YAML, or holds nothing for the node; the message says which."""


def _flatten(prefix: str, tree: dict, out: dict) -> None:
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            _flatten(name + '.', value, out)
        else:
            out[name] = value


def _applies(section: str, node_name: str) -> bool:
    section = str(section)
    return section in ('/**', node_name, '/' + node_name) or section.rsplit('/', 1)[-1] == node_name


def read_params_file(path: str, node_name: str) -> dict[str, Any]:
    """Return {name: value} that the node ``node_name`` gets from the file at ``path``; raises ParamsFileError."""
    import yaml
    try:
        with open(path) as fh:
            doc = yaml.safe_load(fh)
    except OSError as exc:
        raise ParamsFileError(f'{path}: {exc.strerror or exc}') from None
    except yaml.YAMLError as exc:
        raise ParamsFileError(f'{path}: not YAML ({str(exc).splitlines()[0]})') from None
    if not isinstance(doc, dict):
        raise ParamsFileError(f'{path}: expected NODE: {{ros__parameters: ...}} sections (a ROS 2 parameter file)')
    values: dict[str, Any] = {}
    found = False
    for section, body in doc.items():
        if not _applies(section, node_name):
            continue
        params = body.get('ros__parameters') if isinstance(body, dict) else None
        if not isinstance(params, dict):
            raise ParamsFileError(f'{path}: section {section}: expected {{ros__parameters: {{name: value}}}}')
        _flatten('', params, values)
        found = True
    if not found:
        raise ParamsFileError(f'{path}: no section for the node {node_name} (nor /**): sections '
                              f'{", ".join(map(str, doc)) or "none"}')
    return values


#: names a controller parameter file may hold that the law and the loop do not read: the 95 % intervals
#: ``dsmfnnc-identify --out`` keeps beside the values (``dsmfnnc-tune --from-identified`` reads them)
CI95_PREFIX = 'model_params_ci95.'


def controller_values_from_files(paths: Iterable[str], node_name: str = 'dsmfnnc_controller') -> dict[str, Any]:
    """
    Return the law and loop values (``CONTROLLER_PARAMS``) that controller parameter files give, validated.

    The node's own parameters (``NODE_PARAMS``) and the identified intervals are skipped; any other name is refused
    (ParamsFileError naming it), as is a value the schema refuses.
    """
    out: dict[str, Any] = {}
    for path in paths:
        for name, value in read_params_file(path, node_name).items():
            if name in NODE_SPECS or name.startswith(CI95_PREFIX):
                continue
            spec = CONTROLLER_SPECS.get(name)
            if spec is None:
                raise ParamsFileError(f'{path}: {name}: not a parameter of the controller')
            try:
                out[name] = spec.validate(value)
            except ParamError as exc:
                raise ParamsFileError(f'{path}: {exc}') from None
    return out
