"""
One loop offline and on the wire gives the same forces and counters.

One loop offline and on the wire: the same recorded measurement sequence - with a stale gap, a NaN
and an implausible sample - fed to the ControlLoop inside simulate() and to the controller node over
ROS (sim time, the test owning /clock) gives the same forces and the same counters.

And the package's structure: dsmfnnc_ros never imports sim_plant_node, and no import sits inside a
function to dodge a cycle.
"""
from __future__ import annotations

import ast
import math
from pathlib import Path
import time

from conftest import CONFIG, diag_values, wait_until
from diagnostic_msgs.msg import DiagnosticArray
from dsmfnnc_ros.control import build_controller
from dsmfnnc_ros.experiments.simulate import SimConfig, simulate
from dsmfnnc_ros.models import make_plant
from dsmfnnc_ros.models.sensor import ReplaySensor, SensorModel
import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

NODE = 'dsmfnnc_controller'
CMD = '/effort_controller/commands'
RATE_HZ = 500.0
PERIOD_NS = 2_000_000
T0_NS = 1_000_000_000_000          # sim time of tick 0 (1000 s: a multiple of the period)
COUNTER_KEYS = ('rejected_nonfinite', 'rejected_implausible', 'rejected_old_stamp', 'rejected_future_stamp',
                'stale_events', 'core_errors', 'nonfinite_outputs', 'steps')


def recorded_sequence(n=120):
    """
    Build the measurements of a settling seesaw, then damage them.

    Measurements of a settling seesaw (a simulated run with the rig's encoder quanta), then damaged:
    sample 0 missing (nothing before the first tick), a NaN at 30, an implausible 1e300 at 31,
    samples 50-79 missing (a 60 ms gap: stale with state_timeout_s = 0.05).
    """
    plant = make_plant('seesaw_lagrange')
    run = simulate(plant, build_controller({}), plant.x0_paper(),
                   SimConfig(t_final_s=(n - 1) / RATE_HZ, sensor=SensorModel((5e-5, 0, 3.835e-4, 0))))
    samples = [list(map(float, x)) for x in run.x]
    samples[0] = None
    samples[30] = [math.nan, 0.0, 0.1, 0.0]
    samples[31] = [1e300, 0.0, 0.1, 0.0]
    for k in range(50, 80):
        samples[k] = None
    return samples


def offline_forces(samples):
    plant = make_plant('seesaw_lagrange')
    res = simulate(plant, build_controller({}), plant.x0_paper(),
                   SimConfig(t_final_s=(len(samples) - 1) / RATE_HZ, control_rate_hz=RATE_HZ,
                             sensor=ReplaySensor(samples), delay_samples=1))
    return res.u, res.loop_counters


def _clock_msg(t_ns):
    from rosgraph_msgs.msg import Clock
    m = Clock()
    m.clock.sec, m.clock.nanosec = divmod(t_ns, 1_000_000_000)
    return m


def _js(x, t_ns):
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
    m.name = ['cart_joint', 'wedge_joint']
    m.position, m.velocity = [x[0], x[2]], [x[1], x[3]]
    return m


@pytest.mark.timeout(120)
def test_same_measurements_same_forces_and_counters_offline_and_over_ros(launch, probe):
    from rosgraph_msgs.msg import Clock
    samples = recorded_sequence()
    u_off, counters_off = offline_forces(samples)
    assert counters_off['rejected_nonfinite'] == 1 and counters_off['rejected_implausible'] == 1
    assert counters_off['stale_events'] == 1 and np.count_nonzero(u_off) > 60

    cmds = probe.record(CMD, Float64MultiArray)
    diags = probe.record('/diagnostics', DiagnosticArray)
    clock_pub = probe.publisher('/clock', Clock)
    state_pub = probe.publisher('/joint_states', JointState)
    proc = launch('controller', params_file=CONFIG / 'controller.yaml',
                  params={'use_sim_time': True, 'rate_hz': RATE_HZ, 'signals_every_n': 0})
    # the controller ticks on /clock; wait until its timer answers a clock step with a command
    t_ns = T0_NS - 50 * PERIOD_NS

    def step_clock():
        nonlocal t_ns
        n = len(cmds)
        clock_pub.publish(_clock_msg(t_ns))
        ok = wait_until(lambda: len(cmds) > n, 5, what=f'a command for sim time {t_ns * 1e-9:.3f} s')
        t_ns += PERIOD_NS
        return ok

    def ticking():
        clock_pub.publish(_clock_msg(t_ns))
        time.sleep(0.05)
        return len(cmds) > 0
    wait_until(ticking, 30, what='the controller ticking on /clock')
    t_ns += PERIOD_NS
    while t_ns < T0_NS:                       # warm-up ticks without states: 0 N
        step_clock()
    cmds.clear()
    # tick k at T0 + k periods; sample k (stamp t_k) is published after tick k, so tick k+1 uses it
    for k, x in enumerate(samples):
        assert t_ns == T0_NS + k * PERIOD_NS
        step_clock()
        if x is not None:
            state_pub.publish(_js(x, T0_NS + k * PERIOD_NS))
        time.sleep(0.02)                      # let the controller take the state before the next clock step
    u_ros = np.array([m.data[0] for _t, m in cmds.snapshot()])
    assert len(u_ros) == len(u_off)
    np.testing.assert_allclose(u_ros, u_off, rtol=0, atol=1e-9)
    # the counters, from the node's diagnostics (published on the steady clock, ~1 Hz)
    t_end = time.monotonic()
    v = wait_until(lambda: next((diag_values(st) for t, arr in reversed(diags.snapshot()) if t > t_end
                                 for st in arr.status if st.name.startswith(NODE)), None), 5,
                   what='diagnostics after the run')
    # (the warm-up ticks had no state: 0 N, no steps, no stale event)
    assert {k: int(v[k]) for k in COUNTER_KEYS} == {k: counters_off[k] for k in COUNTER_KEYS}
    assert proc.alive()


# -- structure -----------------------------------------------------------------------------------------
PKG = Path(__import__('dsmfnnc_ros').__file__).resolve().parent


def _imports(path: Path):
    tree = ast.parse(path.read_text())
    top, nested = [], []
    for node in ast.walk(tree):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or '']
            (top if node in tree.body else nested).append((node, names))
    return top, nested


def test_dsmfnnc_ros_never_imports_sim_plant_node():
    for path in PKG.rglob('*.py'):
        top, nested = _imports(path)
        for node, names in top + nested:
            assert not any(n.startswith('sim_plant_node') for n in names), f'{path}:{node.lineno} imports {names}'


#: our modules imported where they are used, on purpose: matplotlib only when a plot is asked for, mcap and the
#: report's reader (matplotlib) only when dsmfnnc-identify reads a bag, the batch simulator's numba kernels only
#: where the optional extra is installed (``from . import _batch_numba`` under ``try``)
LAZY = {('experiments/cli.py', 'plots'), ('experiments/cli.py', 'reproduce'), ('experiments/identify.py', 'record.bag'),
        ('experiments/identify.py', 'record.report'), ('experiments/batch.py', '')}


@pytest.mark.offline   # judges nothing by the wall clock (conftest.py)
def test_no_package_import_inside_a_function():
    """
    Check there are no function-level imports of our own modules.

    Function-level imports of our own modules are how the old cycles were dodged; rclpy and optional
    tools may still be imported where they are used.
    """
    for path in list(PKG.rglob('*.py')) + list((PKG.parent / 'sim_plant_node').rglob('*.py')):
        _top, nested = _imports(path)
        rel = path.relative_to(PKG).as_posix() if PKG in path.parents else path.name
        for node, names in nested:
            own = (isinstance(node, ast.ImportFrom) and node.level > 0) or any(
                n.startswith(('dsmfnnc_ros', 'sim_plant_node')) for n in names)
            if own and all((rel, n) in LAZY for n in names):
                continue
            assert not own, f'{path}:{node.lineno}: import of {names} inside a function'
