"""The sim_plant executable: joint states, bad commands rejected and counted, reset, plant parameters."""
from __future__ import annotations

import math
import os
import time

from conftest import CONFIG, diag_values, latest_diag, thread_affinities, wait_until
from diagnostic_msgs.msg import DiagnosticArray
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

NODE = 'seesaw_sim'


@pytest.mark.timeout(90)
def test_sim_plant_states_commands_reset_params(launch, probe):
    states = probe.record('/joint_states', JointState, sensor=True)
    diags = probe.record('/diagnostics', DiagnosticArray)
    launch('sim_plant', params_file=CONFIG / 'sim_plant.yaml', params={'cart_joint': 'cart', 'plant_params.B': 3.0,
                                                                       'start_on_command': False})
    wait_until(lambda: len(states) > 20, 30, what='joint states')
    _t, m = states.snapshot()[-1]
    assert list(m.name) == ['cart', 'wedge_joint'] and len(m.position) == 2 and len(m.velocity) == 2
    assert m.header.stamp.sec > 0
    # with 0 N the seesaw moves away from x0 but never past its stops (+-12 deg) and track ends (+-0.4 m)
    time.sleep(1.0)
    snap = states.snapshot()
    assert abs(snap[-1][1].position[0] - 0.25) > 0.01 or abs(snap[-1][1].position[1] + math.radians(10)) > 0.01
    assert all(abs(m.position[1]) <= math.radians(12.0) + 1e-9 and abs(m.position[0]) <= 0.4 + 1e-9 for _t, m in snap)
    pub = probe.publisher('/effort_controller/commands', Float64MultiArray, matched=1)

    def report():
        st = latest_diag(diags, NODE)
        return diag_values(st) if st else None

    # best effort: the plant drops what arrives before it has matched us too, so first a valid 0 N
    # command until the plant reports one received, then the bad ones, counted from there
    def received():
        pub.publish(Float64MultiArray(data=[0.0]))
        v = report()
        return v if v and int(v['commands_received']) >= 1 else None
    base = wait_until(received, 10, interval=0.05, what='a command received by the plant')
    for data in ([1.0, 2.0], [], [float('nan')], [float('inf')]):
        pub.publish(Float64MultiArray(data=data))
        time.sleep(0.01)
    pub.publish(Float64MultiArray(data=[1.5]))

    def counted():
        v = report()
        return v if v and int(v['rejected_malformed']) == int(base['rejected_malformed']) + 2 \
            and int(v['rejected_nonfinite']) == int(base['rejected_nonfinite']) + 2 else None
    v = wait_until(counted, 5, what='rejection counters')
    assert v['plant'] == 'seesaw_lagrange'
    # parameter checks: invalid plant parameter and disturbance refused; plant is read-only
    (r,) = probe.set_params(NODE, {'plant_params.I': -1.0})
    assert not r.successful and 'I' in r.reason
    (r,) = probe.set_params(NODE, {'disturbance': 'wobble:1'})
    assert not r.successful and 'unknown kind' in r.reason
    (r,) = probe.set_params(NODE, {'plant': 'tora'})
    assert not r.successful
    (r,) = probe.set_params(NODE, {'x0': [0.1, 0.0, 0.0, 0.0]})
    assert r.successful, r.reason
    res = probe.call(Trigger, f'/{NODE}/reset')
    assert res.success, res.message
    t_reset = time.monotonic()
    time.sleep(0.05)
    first = next(m for t, m in states.snapshot() if t > t_reset + 0.01)
    assert first.position[0] == pytest.approx(0.1, abs=0.01)
    assert abs(first.position[1]) < math.radians(3.0)


@pytest.mark.timeout(60)
def test_sim_plant_holds_x0_until_first_nonzero_command(launch, probe):
    states = probe.record('/joint_states', JointState, sensor=True)
    launch('sim_plant', params_file=CONFIG / 'sim_plant.yaml')
    wait_until(lambda: len(states) > 20, 30, what='joint states')
    pub = probe.publisher('/effort_controller/commands', Float64MultiArray, matched=1)
    for _ in range(20):                       # 0 N does not release it
        pub.publish(Float64MultiArray(data=[0.0]))
        time.sleep(0.01)
    time.sleep(0.3)
    m = states.snapshot()[-1][1]
    assert list(m.position) == pytest.approx([0.25, math.radians(-10.0)]) and list(m.velocity) == [0.0, 0.0]
    t_rel = time.monotonic()
    pub.publish(Float64MultiArray(data=[2.0]))
    wait_until(lambda: any(abs(mm.position[1] + math.radians(10.0)) > 1e-4 for t, mm in states.snapshot()
                           if t > t_rel), 3, what='simulation released')


@pytest.mark.timeout(60)
def test_sim_plant_rig_sensor_publishes_integer_counts(launch, probe):
    """
    Check that sensor_model rig publishes what the rig's bridge publishes.

    Positions in whole encoder counts, velocities from the bridge's filter; a quantum or noise on top is refused.
    """
    from dsmfnnc_ros.models.sensor import CART_COUNTS_PER_M, WEDGE_COUNTS_PER_RAD
    states = probe.record('/joint_states', JointState, sensor=True)
    launch('sim_plant', params_file=CONFIG / 'sim_plant.yaml', params={'sensor_model': 'rig',
                                                                       'start_on_command': False})
    wait_until(lambda: len(states) > 200, 30, what='joint states')
    snap = states.snapshot()
    for _t, m in snap[-100:]:
        cart, wedge = m.position
        assert abs(cart * CART_COUNTS_PER_M - round(cart * CART_COUNTS_PER_M)) < 1e-6
        assert abs(wedge * WEDGE_COUNTS_PER_RAD - round(wedge * WEDGE_COUNTS_PER_RAD)) < 1e-6
        assert all(math.isfinite(v) for v in m.velocity)
    assert any(m.velocity[1] != 0.0 for _t, m in snap[-100:])        # the wedge falls: the filter sees it
    (r,) = probe.set_params(NODE, {'sensor_position_quantum': [1e-3, 0.0, 0.0, 0.0]})
    assert not r.successful and 'sensor_model rig' in r.reason, r.reason


@pytest.mark.timeout(60)
def test_sim_plant_stopped_for_longer_than_max_catchup_drops_that_time_and_says_so(launch, probe):
    """A plant process stopped (SIGSTOP) 0.6 s: one overrun, ~0.6 s - one tick dropped (``dropped_s``), logged."""
    import signal
    diags = probe.record('/diagnostics', DiagnosticArray)
    plant = launch('sim_plant', params_file=CONFIG / 'sim_plant.yaml', params={'start_on_command': False})

    def report():
        st = latest_diag(diags, NODE)
        return diag_values(st) if st else None
    v0 = wait_until(lambda: (v := report()) and float(v['sim_time_s']) > 0.5 and v, 30, what='a running plant')
    assert v0['overruns'] == '0' and v0['dropped_s'] == '0.000'
    t0 = plant.send(signal.SIGSTOP)
    time.sleep(0.6)
    plant.send(signal.SIGCONT)
    stopped_s = time.monotonic() - t0
    t_cont = time.monotonic()
    time.sleep(1.2)                               # a report made after it
    v = wait_until(lambda: next((diag_values(st) for t, arr in diags.snapshot() if t > t_cont + 1.0
                                 for st in arr.status if st.name.startswith(NODE)), None), 5, what='a later report')
    assert v['overruns'] == '1'
    # the whole lag but the one tick it ran is dropped (1 kHz: 1 ms); timer jitter either side of the stop
    assert stopped_s - 0.05 <= float(v['dropped_s']) <= stopped_s + 0.01, (stopped_s, v['dropped_s'])
    assert 'late (beyond max_catchup_s 0.1 s): that time is dropped from the simulation' in plant.output()


def test_sim_plant_realtime_priority_ticks_the_plant_under_sched_fifo_or_says_why_not(launch, probe):
    """``realtime_priority`` > 0 in real time: the ticking thread (sim-tick) under SCHED_FIFO; shipped 0: normal."""
    from test_controller_node import _can_use_fifo
    diags = probe.record('/diagnostics', DiagnosticArray)
    proc = launch('sim_plant', params_file=CONFIG / 'sim_plant.yaml', params={'realtime_priority': 30})
    st = wait_until(lambda: latest_diag(diags, NODE), 15, what='sim_plant diagnostics')
    pid = proc.proc.pid
    if _can_use_fifo():
        assert diag_values(st)['scheduling'] == 'SCHED_FIFO 30'
        tasks = {int(t): open(f'/proc/{pid}/task/{t}/comm').read().strip() for t in os.listdir(f'/proc/{pid}/task')}
        ticker = [t for t, name in tasks.items() if name == 'sim-tick']
        assert len(ticker) == 1, tasks
        assert os.sched_getscheduler(ticker[0]) == os.SCHED_FIFO and os.sched_getparam(ticker[0]).sched_priority == 30
        others = [t for t in tasks if t != ticker[0]]
        assert others and all(os.sched_getscheduler(t) == os.SCHED_OTHER for t in others)
    else:
        assert diag_values(st)['scheduling'] == 'normal'
        assert 'realtime_priority: SCHED_FIFO priority 30 not set' in proc.output()
    assert float(diag_values(st)['tick_rate_hz']) > 500.0          # ticking (a busy VM takes some of its 1 kHz)


@pytest.mark.timeout(60)
def test_sim_plant_stamps_each_state_with_its_sample_time(launch, probe):
    """
    A joint state's stamp is the time of its sample, on the plant's 1 kHz grid, not the later moment it went out.

    The tick thread wakes late by a varying amount (and catches up late ticks): a model filter given those
    publish times as sample times was ten times louder at rest over ROS than offline (issue 19).
    """
    import signal
    states = probe.record('/joint_states', JointState, sensor=True, with_info=True)
    plant = launch('sim_plant', params_file=CONFIG / 'sim_plant.yaml', params={'start_on_command': False})
    wait_until(lambda: len(states) > 200, 30, what='joint states')
    for _ in range(3):                     # late ticks, caught up: their states are stamped at their sample times
        plant.send(signal.SIGSTOP)
        time.sleep(0.03)
        plant.send(signal.SIGCONT)
        time.sleep(0.2)
    snap = states.snapshot_dds()[-800:]
    stamps = [m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for _s, _r, m in snap]
    phase = sorted(s % 1_000_000 for s in stamps)[len(stamps) // 2]
    off_grid = [abs((s - phase + 500_000) % 1_000_000 - 500_000) * 1e-3 for s in stamps]
    # the states after a stop (a tick caught up late): on the grid too
    after_gaps = [off for off, a, b in zip(off_grid[1:], stamps, stamps[1:]) if b - a > 5_000_000]
    off_grid_us = sorted(off_grid)
    late_us = sorted((r - s) * 1e-3 for (_src, r, _m), s in zip(snap, stamps))
    print(f'{len(stamps)} states: off the 1 ms grid p50 {off_grid_us[len(stamps) // 2]:.1f} us, '
          f'p95 {off_grid_us[int(0.95 * len(stamps))]:.1f} us; received after the stamp p50 '
          f'{late_us[len(stamps) // 2]:.0f} us, min {late_us[0]:.0f} us')
    assert off_grid_us[int(0.95 * len(stamps))] <= 30.0
    assert len(after_gaps) >= 2 and max(after_gaps) <= 100.0, after_gaps
    assert late_us[0] > 0.0                 # never stamped in the future
    assert all(b > a for a, b in zip(stamps, stamps[1:]))


@pytest.mark.offline   # judges nothing by the wall clock (conftest.py)
@pytest.mark.timeout(60)
def test_cpu_affinity_pins_every_thread_of_the_plant_and_diagnostics_say_where(launch, probe):
    """``cpu_affinity`` (shipped ''): the plant's process on those CPUs, its ticker and the middleware's threads too."""
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip('needs two CPUs to pin to one of them')
    cpu = max(os.sched_getaffinity(0))
    diags = probe.record('/diagnostics', DiagnosticArray)
    plant = launch('sim_plant', params_file=CONFIG / 'sim_plant.yaml', params={'cpu_affinity': str(cpu)})
    st = wait_until(lambda: (s := latest_diag(diags, 'seesaw_sim')) is not None
                    and diag_values(s).get('cpu_affinity') == str(cpu) and s, 20, what=f'diagnostics: CPU {cpu}')
    assert st is not None
    assert f'pinned to CPU {cpu}' in plant.output(), plant.output()
    cpus = thread_affinities(plant.proc.pid)
    assert len(cpus) > 3 and all(c == {cpu} for c in cpus.values()), cpus
