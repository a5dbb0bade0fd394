"""
Test harness: a private ROS network, the real executables as subprocesses, and an rclpy probe.

Network rule: every process that starts rclpy runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a
private ROS_DOMAIN_ID (random per test session unless DSMFNNC_TEST_DOMAIN_ID is given; another one per pytest-xdist
worker).  Both are set here, before anything imports rclpy, and passed on to every subprocess.

Tests marked ``offline`` (a module's ``pytestmark``, or a test's own mark) judge nothing by the wall clock: pure code,
offline simulations, linters, the lockstep runs (sim time only; their waits on the wall clock made long).
``scripts/run_tests.sh`` runs them first, two at a time (pytest-xdist), then the others one at a time with nothing
beside them: a real-time test beside any other (even at SCHED_IDLE) saw its HIL loop go stale.
"""
from __future__ import annotations

import os
import random

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
_DOMAIN_BASE = int(os.environ.get('DSMFNNC_TEST_DOMAIN_ID') or random.SystemRandom().randint(1, 100))
os.environ['DSMFNNC_TEST_DOMAIN_ID'] = str(_DOMAIN_BASE)     # pytest-xdist's workers inherit the session's base
# under pytest-xdist (the offline tests two at a time, scripts/run_tests.sh) each worker has a domain of its own
_WORKER = os.environ.get('PYTEST_XDIST_WORKER', '')          # 'gw0', 'gw1', ...
_WORKER_NO = int(_WORKER[2:]) + 1 if _WORKER[:2] == 'gw' and _WORKER[2:].isdigit() else 0
os.environ['ROS_DOMAIN_ID'] = str((_DOMAIN_BASE - 1 + 37 * _WORKER_NO) % 100 + 1)
os.environ.pop('ROS_STATIC_PEERS', None)
# The transport defaults our nodes apply to themselves (dsmfnnc_ros.dds), also for this process's
# probes and every process started from here.
from dsmfnnc_ros.dds import apply_transport_defaults  # noqa: E402

apply_transport_defaults()

from pathlib import Path  # noqa: E402, I100
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402

from dsmfnnc_ros.proc import stop_processes  # noqa: E402
import pytest  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / 'config'
# The lockstep runs are marked offline: lockstep steps on sim time alone, and they run two at a time beside other
# tests.  So their two waits on the wall clock are long: the sim holds only after 5 s without a command (shipped: 1 s)
# and the controller's tick waits up to 2 s for the state of its time (the README's 0.5 s)
LOCKSTEP_SIM = {'lockstep': True, 'lockstep_timeout_s': 5.0}     # sim_plant's; the rest as shipped
SIM_TIME_CONTROLLER = {'use_sim_time': True, 'lockstep_state_wait_s': 2.0}


def pytest_configure(config):
    config.addinivalue_line('markers', 'offline: judges nothing by the wall clock (pure code, offline simulations, '
                                       'linters); scripts/run_tests.sh runs these first, two at a time')


def _package_root() -> Path | None:
    """Directory holding the dsmfnnc_ros package the tests import (installed copy or the repo)."""
    try:
        import dsmfnnc_ros
    except ImportError:
        return None
    return Path(dsmfnnc_ros.__file__).resolve().parents[1]


def node_env(**extra: str) -> dict[str, str]:
    env = dict(os.environ)
    root = _package_root()
    if root is not None:
        env['PYTHONPATH'] = os.pathsep.join([str(root)] + ([env['PYTHONPATH']] if env.get('PYTHONPATH') else []))
    env['PYTHONUNBUFFERED'] = '1'
    env['RCUTILS_LOGGING_BUFFERED_STREAM'] = '0'
    env.update(extra)
    return env


#: executable name -> module, as in setup.py's console_scripts (``python -m`` works in any venv)
MODULES = {'controller': 'dsmfnnc_ros.controller_node', 'sim_plant': 'sim_plant_node.node',
           'dsmfnnc-record': 'dsmfnnc_ros.record.recorder_node', 'can_bridge': 'dsmfnnc_ros.can.bridge_node',
           'rig_emulator': 'dsmfnnc_ros.can.rig_emulator', 'dsmfnnc-commission': 'dsmfnnc_ros.commission.cli',
           'dsmfnnc-live': 'dsmfnnc_ros.live.node'}


class NodeProcess:
    """
    One executable started as ``python -m module --ros-args ...`` with output in a temp file.

    ``exe`` names an executable of MODULES, or is the path of a Python script (``*.py``).  ``prefix`` goes before
    the command line (e.g. ``ip netns exec NS``: the process then runs in that network namespace, with the same
    pid), ``env`` adds to node_env().
    """

    def __init__(self, exe: str, params_file: Path | None = None, params: dict | None = None,
                 ros_args: list[str] | None = None, cli_args: list[str] | None = None, preexec_fn=None,
                 prefix: list[str] | None = None, env: dict[str, str] | None = None):
        self.exe = exe
        name = Path(exe).stem if exe.endswith('.py') else exe
        self._log = tempfile.NamedTemporaryFile('w+', prefix=f'{name}-', suffix='.log', delete=False)
        target = [exe] if exe.endswith('.py') else ['-m', MODULES[exe]]
        cmd = [*(prefix or []), sys.executable, *target, *(cli_args or []), '--ros-args']
        if params_file is not None:
            cmd += ['--params-file', str(params_file)]
        for k, v in (params or {}).items():
            cmd += ['-p', f'{k}:={_ros_value(v)}']
        cmd += ros_args or []
        self.cmd = cmd
        self.proc = subprocess.Popen(cmd, env=node_env(**(env or {})), cwd=tempfile.gettempdir(), stdout=self._log,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, preexec_fn=preexec_fn)
        self.started = time.monotonic()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def send(self, sig: int) -> float:
        t = time.monotonic()
        self.proc.send_signal(sig)
        return t

    def stop(self, sig: int = signal.SIGINT, timeout: float = 15.0) -> int:
        if not stop_processes([self.proc], sig, timeout)[0]:
            raise AssertionError(f'{self.exe} did not exit within {timeout} s of {signal.Signals(sig).name}\n'
                                 f'{self.output()}')
        return self.proc.returncode

    def wait(self, timeout: float) -> int:
        return self.proc.wait(timeout)

    def output(self) -> str:
        self._log.flush()
        with open(self._log.name) as f:
            return f.read()


def _ros_value(v) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, (list, tuple)):
        return '[' + ','.join(_ros_value(x) for x in v) + ']'
    if isinstance(v, str):
        return f"'{v}'" if v == '' else v
    return repr(v)


@pytest.fixture
def launch():
    """
    Start the package executables as NodeProcess fixtures.

    ``launch('controller', params_file=..., params={...})`` -> NodeProcess; all are stopped after the test
    (SIGINT, then SIGKILL) and the output of the failed ones is printed.
    """
    procs: list[NodeProcess] = []

    def start(exe, params_file=None, params=None, ros_args=None, cli_args=None, preexec_fn=None):
        p = NodeProcess(exe, params_file, params, ros_args, cli_args, preexec_fn)
        procs.append(p)
        return p

    yield start
    stop_processes([p.proc for p in procs])
    for p in procs:
        print(f'----- {p.exe} output -----\n{p.output()[-4000:]}')


# -- rclpy probe --------------------------------------------------------------------------------------
@pytest.fixture(scope='session')
def rclpy_context():
    import rclpy
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    ctx.try_shutdown()


class Recorder:
    """
    Messages of one topic with their receipt times.

    Messages of one topic as (receipt time on time.monotonic, msg); ``wall`` has the receipt times on
    the system clock (to compare with header stamps).  Recorded ``with_info``, ``dds`` has per message
    (source_timestamp, received_timestamp) in ns on the system clock, both taken inside the middleware
    (the writer's and the reader's DDS threads), so they do not include the delay of this Python
    process in running the callback.
    """

    def __init__(self):
        self.items: list[tuple[float, object]] = []
        self.wall: list[float] = []
        self.dds: list[tuple[int, int]] = []
        self.lock = threading.Lock()

    def __call__(self, msg):
        self.add(msg)

    def add(self, msg, info=None):
        with self.lock:
            self.items.append((time.monotonic(), msg))
            self.wall.append(time.time())
            if info is not None:
                self.dds.append((int(info['source_timestamp']), int(info['received_timestamp'])))

    def snapshot(self):
        with self.lock:
            return list(self.items)

    def snapshot_sent(self):
        """
        Return [(send time on time.monotonic, msg)] of a recorder made ``with_info``.

        The writer's DDS source timestamp carried over to the monotonic clock by the callback's two readings, so
        a message delivered late to this process (a reliable retransmission after a lost datagram, this process
        starved) keeps the time it was sent at.
        """
        with self.lock:
            return [(t - (w - s * 1e-9), m) for (s, _r), (t, m), w in zip(self.dds, self.items, self.wall)]

    def snapshot_dds(self):
        """[(source_ns, received_ns, msg)] of a recorder made ``with_info``."""
        with self.lock:
            return [(s, r, m) for (s, r), (_t, m) in zip(self.dds, self.items)]

    def __len__(self):
        return len(self.items)

    def clear(self):
        with self.lock:
            self.items.clear()
            self.wall.clear()
            self.dds.clear()


class Probe:
    """A test-side rclpy node spun in a background thread."""

    def __init__(self, ctx):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        self.node = Node(f'test_probe_{os.getpid()}_{random.randint(0, 1 << 30)}', context=ctx)
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self._stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        while not self._stop:
            self.executor.spin_once(timeout_sec=0.02)

    def close(self):
        self._stop = True
        self.thread.join(5)
        self.executor.remove_node(self.node)
        self.node.destroy_node()

    # topics
    def record(self, topic: str, msg_type, sensor: bool = False, with_info: bool = False) -> Recorder:
        from rclpy.qos import QoSProfile, qos_profile_sensor_data
        rec = Recorder()
        qos = qos_profile_sensor_data if sensor else QoSProfile(depth=1000)
        # a two-argument callback makes rclpy hand over the MessageInfo (DDS timestamps)
        cb = (lambda msg, info: rec.add(msg, info)) if with_info else rec
        self.node.create_subscription(msg_type, topic, cb, qos)
        return rec

    def publisher(self, topic: str, msg_type, matched: int = 0, timeout: float = 10.0):
        """
        Make a publisher, optionally waiting for matched subscriptions.

        A publisher; with ``matched`` > 0, wait until that many subscriptions are matched, so that
        nothing published right after is lost to discovery.
        """
        pub = self.node.create_publisher(msg_type, topic, 10)
        if matched:
            wait_until(lambda: pub.get_subscription_count() >= matched, timeout,
                       what=f'{matched} subscription(s) on {topic}')
        return pub

    # services
    def call(self, srv_type, name: str, request=None, timeout: float = 10.0):
        client = self.node.create_client(srv_type, name)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise AssertionError(f'service {name} not available within {timeout} s')
            fut = client.call_async(request if request is not None else srv_type.Request())
            done = threading.Event()
            fut.add_done_callback(lambda _f: done.set())
            if not done.wait(timeout):
                raise AssertionError(f'service {name} did not answer within {timeout} s')
            return fut.result()
        finally:
            self.node.destroy_client(client)

    def set_params(self, node: str, values: dict):
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        req = SetParameters.Request()
        req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        return self.call(SetParameters, f'/{node}/set_parameters', req).results

    def get_params(self, node: str, names: list[str]) -> list:
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python
        req = GetParameters.Request(names=names)
        return [parameter_value_to_python(v) for v in self.call(GetParameters, f'/{node}/get_parameters', req).values]

    def change_state(self, node: str, transition_id: int) -> bool:
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState
        req = ChangeState.Request(transition=Transition(id=transition_id))
        return self.call(ChangeState, f'/{node}/change_state', req).success

    def get_state(self, node: str) -> str:
        from lifecycle_msgs.srv import GetState
        return self.call(GetState, f'/{node}/get_state').current_state.label


@pytest.fixture
def probe(rclpy_context):
    p = Probe(rclpy_context)
    yield p
    p.close()


def wait_until(pred, timeout: float, interval: float = 0.02, what: str = 'condition'):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(interval)
    raise AssertionError(f'timed out after {timeout} s waiting for {what}')


def thread_affinities(pid: int) -> dict[int, set[int]]:
    """Return {thread id: its CPUs} of process ``pid`` (the threads still there when asked: cpu_affinity's tests)."""
    out = {}
    for t in os.listdir(f'/proc/{pid}/task'):
        try:
            out[int(t)] = os.sched_getaffinity(int(t))
        except ProcessLookupError:
            pass
    return out


def diag_values(status) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def latest_diag(rec: Recorder, name_prefix: str):
    """Return the latest DiagnosticStatus whose name starts with ``name_prefix`` (or None)."""
    for _t, arr in reversed(rec.snapshot()):
        for st in arr.status:
            if st.name.startswith(name_prefix):
                return st
    return None


def own_config_values(plant) -> dict:
    """Return a rig's own configuration with ``plant`` as its model, as identify --out has it (2 ms drive delay)."""
    from dsmfnnc_ros.control.model import own_model_values
    return {**{f'model_params.{k}': getattr(plant.params, k) for k in ('m', 'M', 'r1', 'r2', 'I', 'B', 'mu')},
            **own_model_values(plant), 'estimator_actuation_delay_s': 0.002}


def identified_file(tmp_path: Path, I: float = 0.12, B: float = 6.5) -> Path:  # noqa: E741
    """Write the file ``dsmfnnc-identify --out`` writes for a rig with I and B off the nominal (I +-1 %, B +-3 %)."""
    from dsmfnnc_ros.experiments.identify import Estimate, IdentifyResult, params_file_text
    res = IdentifyResult(estimates={'m': Estimate(0.47, (0.465, 0.475)), 'B': Estimate(B, (0.97 * B, 1.03 * B)),
                                    'I': Estimate(I, (0.99 * I, 1.01 * I)), 'mu': Estimate(0.03, (0.02, 0.04)),
                                    'r2': Estimate(0.09, (0.088, 0.092))},
                         fixed={'r1': 0.121, 'g': 9.81, 'M': 1.41}, actuation_delay_s=0.002)
    path = tmp_path / 'identified.yaml'
    path.write_text(params_file_text(res, 'a test rig'))
    return path
