"""
The controller's parameters in the Foxglove app's parameter panel, through the controller's own validation.

Names are ``<node>.<parameter>`` (``/dsmfnnc_controller.force_limit_n``), as foxglove_bridge names them.  Reads
come from a cache the node keeps (the parameter set read at start, then every ``/parameter_events`` change of the
node): a client that asks again and again costs the controller nothing.  A set goes to the controller's
``set_parameters`` service, so that its descriptors' ranges and its validation callback decide; the answer is the
value the controller holds afterwards (the old one when refused), and a refusal is also a status message in the app
with the controller's reason.  At most ``SETS_PER_S`` set requests per second and client reach the controller; the
rest are answered with the current values and an error status.  ROS-free: the node passes ``read`` and ``write``;
foxglove-sdk is imported when called.
"""
from __future__ import annotations

import math
import threading
import time
from typing import Any, Callable, Mapping

#: set requests per second and client passed on to the controller (a token bucket of this depth)
SETS_PER_S = 20.0


def coerce_like(current: Any, value: Any) -> Any:
    """
    Return ``value`` in the type of ``current`` (the parameter's declared type), or raise ValueError with why not.

    The app sends a whole-valued double as an integer (4 for 4.0): an int becomes a float where the parameter is a
    double; a float with a fraction never becomes an int, and nothing becomes a bool but a bool.
    """
    if isinstance(current, bool):
        if isinstance(value, bool):
            return value
        raise ValueError(f'expects a bool, got {value!r}')
    if isinstance(current, int):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value):
            raise ValueError(f'expects an integer, got {value!r}')
        return int(value)
    if isinstance(current, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f'expects a number, got {value!r}')
        return float(value)
    if isinstance(current, str):
        if isinstance(value, str):
            return value
        raise ValueError(f'expects a string, got {value!r}')
    if isinstance(current, list):
        if not isinstance(value, list):
            raise ValueError(f'expects an array, got {value!r}')
        if current:
            return [coerce_like(current[0], v) for v in value]
        return list(value)
    raise ValueError(f'a parameter of type {type(current).__name__} cannot be set from the view')


def to_foxglove(name: str, value: Any):
    """Return a Foxglove parameter; doubles keep their type (4.0 is not sent as the integer 4)."""
    from foxglove import Parameter, ParameterType
    if isinstance(value, float):
        return Parameter(name, value=value if math.isfinite(value) else str(value), type=ParameterType.Float64
                         if math.isfinite(value) else None)
    if isinstance(value, list) and value and all(isinstance(v, float) for v in value):
        return Parameter(name, value=list(value), type=ParameterType.Float64Array)
    return Parameter(name, value=value)


class ParameterBridge:
    """
    The Foxglove server's parameter callbacks for the nodes of ``read()``.

    ``read()`` returns {node: {parameter: value}} (the cache); ``write(node, values)`` sets them on the node and
    returns {parameter: '' or the refusal's reason} (blocking, bounded by the node); ``status(text, level)`` shows
    a message in the app.
    """

    def __init__(self, read: Callable[[], Mapping[str, Mapping[str, Any]]],
                 write: Callable[[str, Mapping[str, Any]], Mapping[str, str]],
                 status: Callable[[str, Any], None], sets_per_s: float = SETS_PER_S):
        self._read, self._write, self._status = read, write, status
        self._rate = float(sets_per_s)
        self._buckets: dict[int, tuple[float, float]] = {}     # client id -> (tokens, last time)
        self._lock = threading.Lock()

    @staticmethod
    def split(full_name: str) -> tuple[str, str]:
        """Split ``/node.parameter`` (the parameter may hold dots: ``model_params.I``) at the node's end."""
        node, sep, name = full_name.partition('.')
        if not sep or not node.startswith('/') or not name:
            raise ValueError(f'{full_name!r} is not /node.parameter')
        return node, name

    def values(self, names=None) -> list:
        """Return the cached parameters named (all when ``names`` is empty or None)."""
        out = []
        for node, params in self._read().items():
            for name, value in params.items():
                full = f'{node}.{name}'
                if not names or full in names:
                    out.append(to_foxglove(full, value))
        return out

    def _allowed(self, client_id: int) -> bool:
        now = time.monotonic()
        with self._lock:
            tokens, last = self._buckets.get(client_id, (self._rate, now))
            tokens = min(self._rate, tokens + (now - last) * self._rate)
            if tokens < 1.0:
                self._buckets[client_id] = (tokens, now)
                return False
            self._buckets[client_id] = (tokens - 1.0, now)
            return True

    # -- foxglove.websocket.ServerListener ------------------------------------------------------------
    def on_get_parameters(self, client, param_names, request_id=None) -> list:
        return self.values(set(param_names))

    def on_set_parameters(self, client, parameters, request_id=None) -> list:
        from foxglove import StatusLevel
        names = {p.name for p in parameters}
        if not self._allowed(client.id):
            self._status(f'too many parameter sets: at most {self._rate:g} per second reach the controller; '
                         f'{", ".join(sorted(names))} not set', StatusLevel.Error)
            return self.values(names)
        cache = self._read()
        by_node: dict[str, dict[str, Any]] = {}
        for p in parameters:
            try:
                node, name = self.split(p.name)
                if node not in cache or name not in cache[node]:
                    raise ValueError('no such parameter')
                by_node.setdefault(node, {})[name] = coerce_like(cache[node][name], p.get_value())
            except ValueError as exc:
                self._status(f'{p.name}: not set: {exc}', StatusLevel.Warning)
        for node, values in by_node.items():
            for name, reason in self._write(node, values).items():
                if reason:
                    self._status(f'{node}.{name} = {values[name]!r} refused: {reason}', StatusLevel.Warning)
        return self.values(names)

    def on_subscribe(self, client, channel) -> None:
        pass

    def on_unsubscribe(self, client, channel) -> None:
        pass

    def on_parameters_subscribe(self, param_names) -> None:
        pass

    def on_parameters_unsubscribe(self, param_names) -> None:
        pass
