"""
Shared plumbing of the ROS nodes (controller, sim_plant, can_bridge).

Parameter descriptors from a ``ParamSpec`` schema, loop timing statistics for ``/diagnostics`` and a ``main`` runner
that publishes a last safe message on SIGINT/SIGTERM before ROS shuts down.

The pure helpers (``LoopStats``, ``descriptor_text``) need no ROS graph; rclpy is imported where a
function needs it, so they are unit-tested without it.  No control arithmetic lives here.
"""
from __future__ import annotations

import math
import signal
import sys
import time
import traceback
from typing import Any, Callable, Iterable, Mapping

from .dds import apply_transport_defaults
from .params import ParamError, ParamSpec
from .params.schema import parse_cpu_list


# -- QoS ----------------------------------------------------------------------------------------------
def latched_qos():
    """
    Return the QoS: reliable, transient local, depth 1.

    A state topic whose last value a late subscriber still gets (the bridge's ~/drive_enabled and the controller's
    subscription to it use the same).
    """
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


# -- subscriptions taken at the loop's tick ------------------------------------------------------------
def drained_group():
    """
    Return a callback group whose subscriptions the executor never waits on nor runs.

    Their messages are taken by the node itself with ``take_waiting`` (at its loop tick or on a drain timer): a
    1 kHz topic in the executor's wait set costs one executor wake, and a few hundred microseconds of rclpy, per
    message.
    """
    from rclpy.callback_groups import CallbackGroup

    class DrainedGroup(CallbackGroup):
        def can_execute(self, entity) -> bool:
            return False

        def beginning_execution(self, entity) -> bool:
            return False

        def ending_execution(self, entity) -> None:
            pass

    return DrainedGroup()


def arrival_on(steady_now_ns: int, wall_minus_steady_ns: int, received_ns: int) -> int:
    """
    Carry a middleware receive time (system clock, 0 = none) onto the steady clock.

    ``wall_minus_steady_ns``: the system clock minus the steady clock, both read at one instant (``clock_offset_ns``);
    ``steady_now_ns``: the steady clock read after the message was taken.  A message with no receive time, or one
    from the future, counts as arrived then.  (Pairing the offset with a tick time read earlier made a message that
    arrived while its tick was being taken look up to that delay "from the future": rejected_future_stamp.)
    """
    return min(received_ns - wall_minus_steady_ns, steady_now_ns) if received_ns else steady_now_ns


def clock_offset_ns() -> int:
    """Return the system clock minus the steady clock (ns), read back to back (the median of three pairs)."""
    pairs = sorted(time.time_ns() - time.monotonic_ns() for _ in range(3))
    return pairs[1]


def take_waiting_timed(sub, raw: bool = False):
    """
    Yield ``(message, received_ns, source_ns)`` for every message waiting in ``sub``'s history, oldest first.

    ``received_ns``: the middleware's receive time, ``source_ns``: the publisher's send time (DDS source timestamp,
    the publisher's system clock); both ns since the epoch, 0 where the rmw gives none.
    """
    handle, msg_type = sub.handle, sub.msg_type
    while True:
        with handle:
            taken = handle.take_message(msg_type, raw)
        if taken is None:
            return
        info = taken[1] if isinstance(taken[1], dict) else {}
        yield taken[0], info.get('received_timestamp', 0), info.get('source_timestamp', 0)


def take_waiting(sub, raw: bool = False):
    """
    Yield ``(message, received_ns)`` for every message waiting in ``sub``'s history, oldest first.

    ``received_ns``: the middleware's receive time (system clock, ns since the epoch), 0 where the rmw gives none.
    """
    for msg, received_ns, _source_ns in take_waiting_timed(sub, raw):
        yield msg, received_ns


# -- parameters ---------------------------------------------------------------------------------------
def descriptor_text(spec: ParamSpec) -> str:
    """Return the human description of a parameter: text, unit, range and when a change applies."""
    parts = [spec.description]
    if spec.unit:
        parts.append(f'[{spec.unit}]')
    rng = spec.range_text()
    if rng:
        parts.append(f'range {rng}')
    parts.append(f'(applies: {spec.apply})')
    return ' '.join(parts)


#: rcl_interfaces ParameterType of each schema type
ROS_PARAMETER_TYPE = {'bool': 1, 'int': 2, 'double': 3, 'string': 4, 'double_array': 8}


def make_descriptor(spec: ParamSpec):
    """
    Return the rcl_interfaces ParameterDescriptor for a spec.

    Description with unit and range, a FloatingPointRange / IntegerRange where both bounds exist, ``read_only`` for a
    ``restart`` parameter, and dynamic typing so that an int in YAML for a double parameter reaches the schema (which
    coerces it, and refuses bools/strings with its own reason).
    """
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    d = ParameterDescriptor(name=spec.name, description=descriptor_text(spec), read_only=spec.apply == 'restart',
                            dynamic_typing=True, type=ROS_PARAMETER_TYPE[spec.type])
    rng = spec.range_text()
    if rng:
        d.additional_constraints = rng
    if spec.min is not None and spec.max is not None and spec.choices is None:
        if spec.type == 'double':
            d.floating_point_range = [FloatingPointRange(from_value=float(spec.min), to_value=float(spec.max),
                                                         step=0.0)]
        elif spec.type == 'int':
            d.integer_range = [IntegerRange(from_value=int(spec.min), to_value=int(spec.max), step=1)]
    return d


def declare_from_schema(node, specs: Iterable[ParamSpec]) -> tuple[dict, list]:
    """
    Declare every spec on ``node`` and validate the values it got (defaults or params file).

    Returns (validated values by name, list of 'name: reason' errors).  Call before registering the
    on-set callback, so that a bad value from the params file is reported with the schema's reason
    instead of an exception from rclpy.
    """
    from rclpy.exceptions import InvalidParameterValueException

    values: dict[str, Any] = {}
    errors: list[str] = []
    for spec in specs:
        default = list(spec.default) if isinstance(spec.default, list) else spec.default
        try:
            p = node.declare_parameter(spec.name, default, make_descriptor(spec))
            raw = p.value
        except InvalidParameterValueException as exc:   # e.g. outside the descriptor's range
            errors.append(f'{spec.name}: {exc}')
            continue
        try:
            values[spec.name] = spec.validate(_plain(raw))
        except ParamError as exc:
            errors.append(f'{spec.name}: {exc.reason}')
    return values, errors


def _plain(value: Any) -> Any:
    """
    Convert an rclpy parameter value to plain Python values.

    rclpy returns arrays as array.array / numpy; the schema wants plain Python values.
    """
    if value is None:
        return None
    if isinstance(value, (str, bool, int, float)):
        return value
    try:
        return list(value)
    except TypeError:
        return value


def restore_declared_types(node, params, specs: Mapping[str, ParamSpec]) -> None:
    """
    Put the declared type back into the stored descriptors of ``params``.

    With ``dynamic_typing`` rclpy writes the type of a requested value into the stored descriptor before
    the on-set callbacks run, so a refused ``SetParameters`` of another type would leave
    ``describe_parameters`` reporting that type.  Called at the start of every on-set callback.
    """
    for p in params:
        spec = specs.get(p.name)
        if spec is not None and node.has_parameter(p.name):
            node.describe_parameter(p.name).type = ROS_PARAMETER_TYPE[spec.type]


def validate_changes(node, params, specs: Mapping[str, ParamSpec]) -> tuple[dict | None, str]:
    """
    Run the first step of an on-set callback.

    Restore the declared descriptor types, then validate a list of rclpy ``Parameter`` against the schema.  Returns
    (values, '') or (None, reason).  Parameters not in ``specs`` (use_sim_time, ...) are passed over (returned values
    omit them).
    """
    restore_declared_types(node, params, specs)
    out = {}
    for p in params:
        spec = specs.get(p.name)
        if spec is None:
            continue
        try:
            out[p.name] = spec.validate(_plain(p.value))
        except ParamError as exc:
            return None, f'{p.name}: {exc.reason}'
    return out, ''


# -- logging ---------------------------------------------------------------------------------------------
class LogThrottle:
    """
    At most one log line per ``period_s`` for each key; the lines it drops are counted and said in the next one.

    rclpy's own ``throttle_duration_sec`` finds the caller's source line (``inspect``, file-system calls) before it
    throttles: ~0.2 ms a call on the development machines, most of a 500 Hz period when a burst of rejected
    messages logs five times a tick.  A dropped line costs here one clock read and a dict lookup.
    Usage: ``suffix = throttle.due('key')``; when it is not None, log the line with ``suffix`` appended.
    """

    def __init__(self, period_s: float = 1.0, clock: Callable[[], float] = time.monotonic):
        self.period_s = period_s
        self._clock = clock
        self._next: dict[str, float] = {}
        self._dropped: dict[str, int] = {}

    def due(self, key: str) -> str | None:
        """Return None when a line for ``key`` is not due, else '' or ' (N more like it since the last)'."""
        now = self._clock()
        if now < self._next.get(key, -math.inf):
            self._dropped[key] = self._dropped.get(key, 0) + 1
            return None
        self._next[key] = now + self.period_s
        n = self._dropped.pop(key, 0)
        return f' ({n} more like it since the last)' if n else ''


# -- loop timing ----------------------------------------------------------------------------------------
class GcPauses:
    """
    The cyclic garbage collector's passes in this process, timed (``gc.callbacks``): a pass stops every thread.

    ``window()`` returns ``{'gc_passes': n, 'gc_max_pause_ms': longest}`` since the last call (the controller's
    diagnostics window).  ``install()`` once per process (``run`` does); the callback costs two clock reads a pass.
    """

    _installed: 'GcPauses | None' = None

    def __init__(self):
        self._t0 = 0
        self._passes = 0
        self._max_ns = 0

    @classmethod
    def install(cls) -> 'GcPauses':
        import gc
        if cls._installed is None:
            cls._installed = cls()
            gc.callbacks.append(cls._installed._on_gc)
        return cls._installed

    def _on_gc(self, phase: str, info: dict) -> None:
        if phase == 'start':
            self._t0 = time.perf_counter_ns()
        elif self._t0:
            self._passes += 1
            self._max_ns = max(self._max_ns, time.perf_counter_ns() - self._t0)

    def window(self) -> dict:
        out = {'gc_passes': self._passes, 'gc_max_pause_ms': self._max_ns * 1e-6}
        self._passes = self._max_ns = 0
        return out


class LoopStats:
    """
    Per-window timing of a fixed-rate loop: achieved rate, period error p99, missed periods, compute time.

    ``tick(t_ns)`` at the start of every cycle (steady clock), ``computed(ns)`` after the work;
    ``window()`` returns the figures since the previous call and starts a new window.  ``missed_periods``: the
    ticks a loop that keeps a tick grid reports it skipped (``stepped(skipped, triggered)``, as
    ``StateTriggeredLoop`` does: more than a period late); for a loop that does not report them (a timer), from the
    periods: one k periods long (rounded, k >= 2) counts k - 1.  ``long_periods``: that count from the periods for
    every loop (a gap of 1.5 periods or more counts; a state-triggered step may come anywhere in its window, -1/4 to
    +1/2 period);
    ``deadline_steps``: steps of a state-triggered loop that no state triggered (none by the window's end).
    ``rate_hz``: cycles per second of the steady clock over the window; with ``rate_on_tick_clock`` (ticks on
    simulated time) per second of the ticks' own clock, so that a lockstep run slower than real time still
    reports the rate it steps at.
    """

    def __init__(self, nominal_period_s: float):
        self.nominal_ns = nominal_period_s * 1e9
        self._ticks: list[int] = []
        self._compute: list[int] = []
        self._last_tick: int | None = None
        self._window_start = time.monotonic_ns()
        self._reported = self._skipped = self._deadline_steps = 0
        self.rate_on_tick_clock = False

    def set_period(self, nominal_period_s: float) -> None:
        self.nominal_ns = nominal_period_s * 1e9
        self._last_tick = None

    def tick(self, t_ns: int) -> None:
        self._ticks.append(t_ns)

    def computed(self, ns: int) -> None:
        self._compute.append(ns)

    def stepped(self, skipped: int, triggered: bool) -> None:
        """Count what a loop with a tick grid reports after a step: ticks it skipped, whether a state triggered it."""
        self._reported += 1
        self._skipped += int(skipped)
        self._deadline_steps += 0 if triggered else 1

    def window(self, now_ns: int | None = None) -> dict[str, float]:
        now_ns = time.monotonic_ns() if now_ns is None else now_ns
        ticks, comp = self._ticks, self._compute
        self._ticks, self._compute = [], []
        span = (now_ns - self._window_start) * 1e-9
        self._window_start = now_ns
        prev = self._last_tick
        if ticks:
            self._last_tick = ticks[-1]
        periods = []
        for t in ticks:
            if prev is not None:
                periods.append(t - prev)
            prev = t
        errs = sorted(abs(p - self.nominal_ns) for p in periods)
        p99 = errs[min(len(errs) - 1, int(math.ceil(0.99 * len(errs))) - 1)] if errs else float('nan')
        # a cycle k periods after the previous one (k >= 2, rounded) stands for k - 1 cycles that never ran
        long_periods = sum(max(0, int(p / self.nominal_ns + 0.5) - 1) for p in periods) if self.nominal_ns > 0 else 0
        missed = self._skipped if self._reported else long_periods
        if self.rate_on_tick_clock:                 # per second of the ticks' clock (simulated time)
            tick_span_ns = sum(periods)
            rate_hz = len(periods) / (tick_span_ns * 1e-9) if tick_span_ns > 0 else 0.0
        else:
            rate_hz = len(ticks) / span if span > 0 else 0.0
        deadline_steps = self._deadline_steps
        self._reported = self._skipped = self._deadline_steps = 0
        return {
            'window_s': span,
            'cycles': float(len(ticks)),
            'missed_periods': float(missed),
            'long_periods': float(long_periods),
            'deadline_steps': float(deadline_steps),
            'rate_hz': rate_hz,
            'period_error_p99_ms': p99 * 1e-6,
            'period_max_ms': (max(periods) * 1e-6) if periods else float('nan'),
            'compute_mean_us': (sum(comp) / len(comp) * 1e-3) if comp else float('nan'),
            'compute_max_us': (max(comp) * 1e-3) if comp else float('nan'),
        }


# -- scheduling -----------------------------------------------------------------------------------------
def set_realtime_priority(priority: int) -> str:
    """
    Put the calling thread under SCHED_FIFO at ``priority`` (1..99; 0: back to normal scheduling, SCHED_OTHER).

    As ros2_control's controller manager does for its update thread.  Only this thread (the executor's): the
    middleware's threads, created before, keep theirs.  Returns '' or why it was not possible (no permission: root,
    CAP_SYS_NICE or an ``rtprio`` limit in /etc/security/limits.conf is needed).
    """
    import os
    try:
        if priority <= 0:
            if os.sched_getscheduler(0) != os.SCHED_OTHER:
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            return ''
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError) as exc:        # AttributeError: not Linux
        return f'SCHED_FIFO priority {priority} not set ({getattr(exc, "strerror", None) or exc})'
    return ''


#: kernel names of Fast DDS's receive threads (one per listening UDP port): the middleware's side of a subscription
DDS_RECEIVE_THREAD_PREFIX = 'dds.udp'


def set_thread_priority_by_name(prefix: str, priority: int) -> tuple[int, str]:
    """
    Put this process's threads whose kernel name starts with ``prefix`` under SCHED_FIFO ``priority`` (0: normal).

    For the middleware's receive threads (``DDS_RECEIVE_THREAD_PREFIX``), which deliver each message into the
    subscription a real-time loop thread waits on: left at normal scheduling they are the loop's slowest link when
    the CPUs are busy.  Returns (threads set, '' or why not).
    """
    import os
    n = 0
    try:
        tids = os.listdir('/proc/self/task')
    except OSError as exc:                          # not Linux
        return 0, f'no /proc/self/task ({exc.strerror})'
    for tid in tids:
        try:
            with open(f'/proc/self/task/{tid}/comm') as f:
                if not f.read().startswith(prefix):
                    continue
            if priority <= 0:
                os.sched_setscheduler(int(tid), os.SCHED_OTHER, os.sched_param(0))
            else:
                os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(priority))
            n += 1
        except ProcessLookupError:                  # the thread ended meanwhile
            continue
        except OSError as exc:
            return n, f'SCHED_FIFO priority {priority} not set on {prefix}* threads ({exc.strerror})'
    return n, ''


def pin_threads(cpus, pid: int | str = 'self') -> int:
    """
    Pin every thread of process ``pid`` (this one by default) to ``cpus``; returns the threads pinned.

    Repeats for threads that a thread not yet pinned started meanwhile (later ones inherit the pin from the thread
    that starts them); a thread that ended meanwhile is skipped.  Raises OSError (no /proc, the kernel's refusal).
    """
    import os
    done: set[str] = set()
    tids = os.listdir(f'/proc/{pid}/task')
    for _pass in range(5):
        for tid in tids:
            try:
                os.sched_setaffinity(int(tid), cpus)
            except ProcessLookupError:              # a thread that ended meanwhile
                pass
            done.add(tid)
        tids = [t for t in os.listdir(f'/proc/{pid}/task') if t not in done]
        if not tids:
            break
    return len(done)


def set_process_cpu_affinity(cpu_list: str) -> tuple[int, str]:
    """
    Pin every thread of this process to the CPUs of ``cpu_list`` (``cpu_affinity``: ``1``, ``2-3``; '' leaves it).

    As ros2_control's ``cpu_affinity``: the loop's process on a core of its own, the rest of the machine (its other
    processes, a rig stand-in) kept off it by the operator (``taskset``, systemd's ``CPUAffinity=``, ``isolcpus``).
    All threads, the middleware's too (``pin_threads``).  Returns (threads pinned, '' or why not: a CPU this machine
    does not have, no /proc, the kernel's refusal).
    """
    import os
    cpus = parse_cpu_list(cpu_list)
    if not cpus:
        return 0, ''
    have = os.cpu_count() or 1
    missing = sorted(c for c in cpus if c >= have)
    if missing:
        return 0, f'CPU {", ".join(map(str, missing))} not on this machine (CPUs 0-{have - 1})'
    try:
        return pin_threads(cpus), ''
    except (AttributeError, OSError) as exc:        # AttributeError, no /proc: not Linux
        return 0, f'CPU affinity {cpu_list} not set ({getattr(exc, "strerror", None) or exc})'


def cpu_list_text(cpus) -> str:
    """Return CPUs as taskset -c writes them (``{0, 1, 2, 5}`` -> ``0-2,5``)."""
    ranges: list[list[int]] = []
    for c in sorted(cpus):
        if ranges and c == ranges[-1][1] + 1:
            ranges[-1][1] = c
        else:
            ranges.append([c, c])
    return ','.join(f'{lo}-{hi}' if hi > lo else str(lo) for lo, hi in ranges)


def process_cpus_text() -> str:
    """Return the CPUs this thread may run on (what diagnostics report as ``cpu_affinity``), or '?' if unknown."""
    import os
    try:
        return cpu_list_text(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return '?'


#: the CPUs of the process before a node's cpu_affinity first pinned it, and the node that pinned it last
_cpus_as_started: frozenset | None = None
_pinned_by: str | None = None


def pin_process(logger, cpu_list: str, owner: str) -> bool:
    """
    Apply node ``owner``'s ``cpu_affinity`` to its whole process (``set_process_cpu_affinity``) and log what happened.

    '' leaves the process as it is, except where ``owner`` itself pinned it before (a reconfigure): then it goes back
    on the CPUs it was started on.  Another node's '' in the same process (can_controller's two) leaves a pin alone.
    Refused: one WARN with the reason, the process stays on its CPUs.  Returns whether it pinned.
    """
    import os
    global _cpus_as_started, _pinned_by
    if not cpu_list.strip():
        if _pinned_by == owner and _cpus_as_started is not None:
            started = cpu_list_text(_cpus_as_started)
            refused = set_process_cpu_affinity(started)[1]
            _pinned_by = None
            logger.info(f"cpu_affinity '': the process back on CPU {process_cpus_text()}, as started"
                        + (f' (not all of it: {refused})' if refused else ''))
        return False
    if _cpus_as_started is None:
        try:
            _cpus_as_started = frozenset(os.sched_getaffinity(0))
        except (AttributeError, OSError):       # not Linux: set_process_cpu_affinity says why below
            pass
    n, refused = set_process_cpu_affinity(cpu_list)
    if refused:
        logger.warning(f'cpu_affinity: {refused}; the process stays on CPU {process_cpus_text()}')
        return False
    _pinned_by = owner
    logger.info(f'cpu_affinity: the process ({n} threads) pinned to CPU {process_cpus_text()}')
    return True


def set_loop_path_priority(priority: int) -> str:
    """
    Put the calling thread and the middleware's receive threads under SCHED_FIFO ``priority`` (0: back to normal).

    What a thread of the loop path takes (the controller's loop, the bridge's command thread): the receive threads
    deliver the messages it waits on.  Returns '' or why not (then neither is changed further).
    """
    refused = set_realtime_priority(priority)
    if not refused:
        refused = set_thread_priority_by_name(DDS_RECEIVE_THREAD_PREFIX, priority)[1]
    return refused


#: how long a thread holding the GIL keeps it once a loop thread waits for it, s (CPython's default: 5 ms, 2.5
#: periods at 500 Hz: the executor thread's Python could hold a woken loop thread that long)
LOOP_GIL_SWITCH_INTERVAL_S = 0.0005


def shorten_gil_switch_interval() -> None:
    """Make the process hand the GIL to a waiting thread after ``LOOP_GIL_SWITCH_INTERVAL_S`` (a loop's process)."""
    import sys
    if sys.getswitchinterval() > LOOP_GIL_SWITCH_INTERVAL_S:
        sys.setswitchinterval(LOOP_GIL_SWITCH_INTERVAL_S)


def name_this_thread(name: str) -> None:
    """Give the calling thread a kernel name (``top -H``, ``ps -L``, /proc/PID/task/TID/comm; 15 bytes), best effort."""
    try:
        import ctypes
        pr_set_name = 15
        ctypes.CDLL(None).prctl(pr_set_name, name.encode()[:15], 0, 0, 0)
    except (OSError, AttributeError):       # not Linux
        pass


# -- process main -------------------------------------------------------------------------------------
class StopRequest:
    """
    Set by SIGINT/SIGTERM; the spin loop checks it between callbacks.

    A second signal within ``repeat_window_s`` of the first is the same request delivered twice (``ros2
    launch`` forwards SIGINT to a process group that got it already) and is ignored, so the safe last
    message still goes out; a later one means "leave at once".
    """

    repeat_window_s = 1.0

    def __init__(self):
        self.signum: int | None = None
        self._t = 0.0

    def __call__(self, signum, _frame):
        now = time.monotonic()
        if self.signum is None:
            self.signum, self._t = signum, now
        elif now - self._t > self.repeat_window_s:
            raise SystemExit(128 + signum)


#: longest a SIGINT/SIGTERM waits to be seen by ``run``'s spin, s
STOP_POLL_S = 0.05


def run(make_node: Callable[[], Any], args: list[str] | None = None) -> int:
    """
    Create the node and spin it until SIGINT/SIGTERM.

    Create the node and spin a SingleThreadedExecutor until SIGINT/SIGTERM, then call the node's
    ``on_exit()`` (which publishes its safe last message and returns after it left the process),
    destroy the node and shut ROS down.  Returns the process exit code: 0 after a signal, 2 when the
    node refused to start (StartupError), 1 after an unexpected exception from a callback, which is
    logged with its traceback and still gets the safe last message (``on_exit(None)``: the executor is
    not spun again, so the failing callback cannot run a second time on the way out).  A node that sets
    ``done`` ends the spin itself (then ``on_exit``); its ``exit_code`` attribute, if any, is the exit code.
    ``make_node`` may return a list of nodes (one process, one executor): each gets ``on_exit`` in that order,
    the exit code is the highest.  A node's ``start_io()``, if it has one, is called once every node is built and
    the executor has turned once: threads that must run on time (the CAN bridge's) start with nothing holding the
    GIL beside them (a bridge started in its constructor stalled its command stream 21 ms at start).
    """
    import rclpy
    from rclpy.clock import Clock, ClockType
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    args = sys.argv if args is None else args
    # Read by Fast DDS when rclpy.init creates the participant: keep topics off the shared-memory
    # transport, whose port lock froze a node for 1 s after a SIGKILLed peer (dsmfnnc_ros/dds.py).
    apply_transport_defaults()
    # Our own handlers: rclpy's would shut the context down before we could publish 0 N.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopRequest()
    previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    nodes: list = []
    executor = None
    code = 0
    try:
        made = make_node()
        nodes = list(made) if isinstance(made, (list, tuple)) else [made]
        GcPauses.install()                      # the collector's pauses, timed (the controller's diagnostics)
        executor = SingleThreadedExecutor()
        for node in nodes:
            executor.add_node(node)
        # A wait with a timeout makes rclpy build a timer object per wait; a steady timer on the node wakes the
        # spin instead, so that a signal (handled in Python between callbacks) is seen within STOP_POLL_S.
        poll = nodes[0].create_timer(STOP_POLL_S, lambda: None, clock=Clock(clock_type=ClockType.STEADY_TIME))
        starts = [start for node in nodes if (start := getattr(node, 'start_io', None)) is not None]
        if starts:
            executor.spin_once(timeout_sec=0.0)     # the executor's first turn builds its wait set: not beside the I/O
            for start in starts:
                start()
        while stop.signum is None and rclpy.ok() and not any(getattr(n, 'done', False) for n in nodes):
            executor.spin_once(timeout_sec=None)
        nodes[0].destroy_timer(poll)
        for node in nodes:
            if stop.signum is not None:
                node.get_logger().info(f'signal {signal.Signals(stop.signum).name}: stopping')
            node.on_exit(executor)
        code = max(int(getattr(n, 'exit_code', 0)) for n in nodes)
    except StartupError as exc:
        print(f'[ERROR] {exc}', file=sys.stderr, flush=True)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        for node in nodes:
            _safe_exit(node)
    except Exception as exc:  # noqa: BLE001 - any other failure still leaves the safe last message
        code = 1
        text = f'unexpected {type(exc).__name__}: {exc}; sending the safe last message and exiting\n' \
               f'{traceback.format_exc()}'
        if nodes:
            try:
                nodes[0].get_logger().fatal(text)
            except Exception:  # noqa: BLE001 - the logger must not stop the safe exit
                print(f'[FATAL] {text}', file=sys.stderr, flush=True)
        else:
            print(f'[FATAL] {text}', file=sys.stderr, flush=True)
        for node in nodes:
            _safe_exit(node)
    finally:
        for node in nodes:
            try:
                node.destroy_node()
            except Exception:  # noqa: BLE001 - best effort on the way out
                pass
        if executor is not None:
            # before the context goes: an executor collected after rclpy.shutdown() printed "Exception ignored in
            # Executor.__del__ ... InvalidHandle" on its way out (its SIGINT guard condition already destroyed)
            try:
                executor.shutdown(timeout_sec=1.0)
            except Exception:  # noqa: BLE001 - best effort on the way out
                pass
        if rclpy.ok():
            rclpy.shutdown()
        for s, handler in previous.items():
            signal.signal(s, handler)
    return code


def _safe_exit(node) -> None:
    """``node.on_exit(None)``, never raising (the process is leaving anyway)."""
    if node is None:
        return
    try:
        node.on_exit(None)
    except Exception as exc:  # noqa: BLE001 - best effort on the way out
        print(f'[ERROR] on_exit failed: {exc!r}', file=sys.stderr, flush=True)


class StartupError(RuntimeError):
    """A node refused to start (e.g. invalid parameters); the message says why."""
