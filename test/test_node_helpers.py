"""
Pure helpers of the nodes (no ROS graph).

Pure helpers of the nodes (no ROS graph): loop statistics, the parameter schemas and their descriptors,
and the shipped config files against the schemas.
"""
from __future__ import annotations

import math
import os
import threading
import time

from conftest import CONFIG
from dsmfnnc_ros.models import make_plant
from dsmfnnc_ros.node_common import (arrival_on, clock_offset_ns, cpu_list_text, descriptor_text, GcPauses,
                                     LogThrottle, LoopStats, make_descriptor, ROS_PARAMETER_TYPE,
                                     set_process_cpu_affinity)
from dsmfnnc_ros.params import (
    ALL_SPECS, CONTROLLER_SPECS, NODE_PARAMS, ParamError, ParamSpec, SCHEMAS, topic_name_problem,
)
from dsmfnnc_ros.params.can_bridge import BRIDGE_SPECS
from dsmfnnc_ros.params.schema import parse_cpu_list
from dsmfnnc_ros.params.sim_plant import plant_param_specs, SIM_SPECS
import pytest
import yaml


def test_loop_stats_rate_jitter_compute():
    s = LoopStats(0.002)
    t0 = 10_000_000_000
    s.window(t0)
    for k in range(100):
        s.tick(t0 + k * 2_000_000 + (500_000 if k == 50 else 0))
        s.computed(10_000)
    w = s.window(t0 + 200_000_000)
    assert w['rate_hz'] == pytest.approx(500.0)
    assert w['period_error_p99_ms'] == pytest.approx(0.5)
    assert w['compute_mean_us'] == pytest.approx(10.0)
    empty = s.window(t0 + 400_000_000)
    assert empty['rate_hz'] == 0.0 and math.isnan(empty['period_error_p99_ms'])


def test_loop_stats_on_simulated_time_report_the_rate_of_the_ticks_clock():
    # a lockstep run at a third of real time: 500 Hz of simulated time in a 0.6 s window of the steady clock; the
    # diagnostics window (steady) would say 167 Hz and WARN 'loop rate below 90 %' (seen under load)
    s = LoopStats(0.002)
    s.rate_on_tick_clock = True
    sim0 = 5_000_000_000
    s.window(0)
    for k in range(101):
        s.tick(sim0 + k * 2_000_000)
    assert s.window(600_000_000)['rate_hz'] == pytest.approx(500.0)
    assert s.window(1_200_000_000)['rate_hz'] == 0.0      # held: no tick


def test_missed_periods_are_skipped_ticks_where_the_loop_reports_them_else_long_periods():
    t0 = 10_000_000_000
    # steps anywhere in their windows (-1/4 .. +1/2 period): 1.5-period gaps, yet no tick skipped
    steps = [t0 + k * 2_000_000 + (1_000_000 if k % 10 == 5 else -500_000 if k % 10 == 6 else 0) for k in range(100)]
    steps.append(t0 + 103 * 2_000_000)           # then 3 ticks skipped (more than a period late)
    timer, grid = LoopStats(0.002), LoopStats(0.002)
    timer.window(t0)
    grid.window(t0)
    for k, t in enumerate(steps):
        timer.tick(t)
        grid.tick(t)
        grid.stepped(3 if k == 100 else 0, triggered=k % 10 != 5)
    wt, wg = timer.window(t0 + 210_000_000), grid.window(t0 + 210_000_000)
    assert wt['long_periods'] == wg['long_periods'] == wt['missed_periods'] == 10 + 3
    assert wg['missed_periods'] == 3 and wg['deadline_steps'] == 10 and wt['deadline_steps'] == 0
    assert grid.window(t0 + 220_000_000)['missed_periods'] == 0          # counted once, in their window


def test_gc_pauses_count_the_collector_passes_of_a_window_and_the_longest():
    import gc
    pauses = GcPauses.install()
    assert GcPauses.install() is pauses                        # one per process
    pauses.window()
    junk = []
    for _ in range(20000):                                     # reference cycles: only the collector frees them
        a = []
        a.append(a)
        junk.append(a)
    del junk, a
    gc.collect()
    w = pauses.window()
    assert w['gc_passes'] >= 1 and w['gc_max_pause_ms'] > 0.0


def test_descriptors_carry_unit_range_and_dynamic_typing():
    d = make_descriptor(CONTROLLER_SPECS['rate_hz'])
    assert d.dynamic_typing and 'Hz' in d.description and '[1, 2000]' in d.description
    assert d.floating_point_range[0].from_value == 1.0 and d.floating_point_range[0].to_value == 2000.0
    assert make_descriptor(CONTROLLER_SPECS['fnn_terms_s1']).integer_range[0].to_value == 15
    assert not make_descriptor(CONTROLLER_SPECS['z_sign']).integer_range      # choices, no range
    assert 'reconfigure' in descriptor_text(CONTROLLER_SPECS['law'])
    assert make_descriptor(CONTROLLER_SPECS['c1']).type == ROS_PARAMETER_TYPE['double']


def test_restart_parameters_are_read_only_descriptors_everywhere():
    for name, specs in SCHEMAS.items():
        for spec in specs:
            assert make_descriptor(spec).read_only == (spec.apply == 'restart'), (name, spec.name)
    assert SIM_SPECS['plant'].apply == 'restart' and BRIDGE_SPECS['interface'].apply == 'restart'
    assert not [s.name for s in SCHEMAS['controller'] if s.apply == 'restart']   # lifecycle: reconfigure


@pytest.mark.parametrize('kw,word', [
    ({'type': 'float'}, 'type'), ({'apply': 'livee'}, 'apply'), ({'kind': 'topik'}, 'kind'),
    ({'min': 2.0, 'max': 1.0}, 'min'), ({'default': 'x'}, 'default'), ({'length': 3}, 'length'),
    ({'type': 'string', 'default': 'a b', 'kind': 'topic'}, 'default'),
    ({'type': 'bool', 'default': True, 'min': 0.0}, 'range'),
])
def test_param_spec_validates_its_own_fields(kw, word):
    fields = {'name': 'p', 'type': 'double', 'default': 1.0, 'description': 'd'}
    fields.update(kw)
    with pytest.raises(ValueError, match=word):
        ParamSpec(**fields)


@pytest.mark.parametrize('name', ['bad topic!', '/ends/with/', '1leading_digit', ' /x', '/x ', 'a//b', '', '~x',
                                  '/a/1b', 'tab\there', '/'])
def test_invalid_topic_names_refused_with_a_reason(name):
    with pytest.raises(ParamError) as exc:
        CONTROLLER_SPECS['command_topic'].validate(name)
    assert 'command_topic' in str(exc.value) and 'not a valid topic name' in exc.value.reason


@pytest.mark.parametrize('name', ['/effort_controller/commands', 'relative/topic', '~/private', '_x/y_1',
                                  '/ns/{node}/cmd'])
def test_valid_topic_names_accepted(name):
    assert CONTROLLER_SPECS['command_topic'].validate(name) == name


def test_topic_name_rules_agree_with_rcl():
    """Our ROS-free check against rcl's own validation (expanded with a node name and namespace)."""
    from rclpy.exceptions import InvalidTopicNameException
    from rclpy.expand_topic_name import expand_topic_name
    from rclpy.validate_full_topic_name import validate_full_topic_name
    from rclpy.validate_topic_name import validate_topic_name
    # ('~x' is refused by us, accepted by rcl of Jazzy, which expands it to /ns/nodex: a typo of '~/x')
    names = ['bad topic!', '/ends/with/', '1leading_digit', 'a//b', '/a/1b', '/', 'ok', '/a/b_c', '~/p',
             'x y', '/x/~', 'a-b', '/é']
    for name in names:
        try:
            validate_topic_name(name)
            validate_full_topic_name(expand_topic_name(name, 'node', '/ns'))
            rcl_ok = True
        except (InvalidTopicNameException, ValueError, RuntimeError):
            rcl_ok = False
        assert rcl_ok == (topic_name_problem(name) is None), (name, topic_name_problem(name))


def test_topic_or_empty_and_joint_names():
    assert CONTROLLER_SPECS['actuator_enabled_topic'].validate('') == ''
    with pytest.raises(ParamError):
        CONTROLLER_SPECS['actuator_enabled_topic'].validate('bad topic!')
    for bad in ('', '   ', 'cart joint', '\tcart'):
        with pytest.raises(ParamError, match='joint name'):
            CONTROLLER_SPECS['cart_joint'].validate(bad)
    assert CONTROLLER_SPECS['wedge_joint'].validate('seesaw/wedge_joint') == 'seesaw/wedge_joint'


def test_plant_param_specs_follow_the_plant():
    specs = {s.name: s for s in plant_param_specs('seesaw_lagrange', 'reset')}
    assert specs['plant_params.I'].default == make_plant('seesaw_lagrange').params.I
    assert all(s.apply == 'reset' for s in specs.values())
    assert 'plant_params.L' in {s.name for s in plant_param_specs('cart_pole', 'restart')}


def test_node_params_do_not_clash_with_controller_params():
    assert not {p.name for p in NODE_PARAMS} & set(CONTROLLER_SPECS)


def _load(name, node):
    return yaml.safe_load((CONFIG / name).read_text())[node]['ros__parameters']


def test_controller_yaml_is_complete_and_valid():
    values = _load('controller.yaml', 'dsmfnnc_controller')
    assert set(values) == set(ALL_SPECS)
    for k, v in values.items():
        ALL_SPECS[k].validate(v)
    assert values['rate_hz'] == 500.0 and values['state_timeout_s'] > 0


def test_controller_yaml_ships_the_schema_defaults():
    values = _load('controller.yaml', 'dsmfnnc_controller')
    stale = {k: (v, ALL_SPECS[k].default) for k, v in values.items() if v != ALL_SPECS[k].default}
    assert not stale, ('config/controller.yaml differs from the schema defaults (regenerate it with '
                       f'`python scripts/gen_controller_config.py > config/controller.yaml`): {stale}')


def test_controller_yaml_reads_back_every_value_as_written(tmp_path):
    """A double without a point in its repr (1e-09) is a string to YAML 1.1 unless written 1.0e-09."""
    from dsmfnnc_ros.params import controller_yaml
    from dsmfnnc_ros.params.files import read_params_file
    chosen = {'estimator_accel_psd': [1e-09, 2e-05], 'estimator_force_psd_n2s': 1e-3, 'dead_zone': 1e-12}
    path = tmp_path / 'c.yaml'
    path.write_text(controller_yaml(chosen))
    values = read_params_file(str(path), 'dsmfnnc_controller')
    for k, v in chosen.items():
        assert values[k] == v and type(values[k]) is type(v), (k, values[k])
    for k, v in values.items():
        ALL_SPECS[k].validate(v)


def test_sim_plant_yaml_is_valid():
    values = _load('sim_plant.yaml', 'seesaw_sim')
    for k, v in values.items():
        SIM_SPECS[k].validate(v)
    assert values['x0'] == pytest.approx(list(make_plant('seesaw_lagrange').x0_paper()))


def test_stop_request_ignores_the_same_signal_delivered_twice(monkeypatch):
    """
    Check a repeated SIGINT within 1 s does not cut the safe last message short.

    ros2 launch forwards SIGINT to a process group that already got it: the repeat within 1 s must not
    cut the safe last message short; a later signal still means leave at once.
    """
    import signal

    from dsmfnnc_ros import node_common
    t = [100.0]
    monkeypatch.setattr(node_common.time, 'monotonic', lambda: t[0])
    stop = node_common.StopRequest()
    stop(signal.SIGINT, None)
    t[0] += 0.2
    stop(signal.SIGINT, None)                      # the forwarded copy: ignored
    assert stop.signum == signal.SIGINT
    t[0] += 2.0
    with pytest.raises(SystemExit) as exc:
        stop(signal.SIGINT, None)
    assert exc.value.code == 128 + signal.SIGINT


def test_arrival_on_carries_a_receive_time_onto_the_steady_clock():
    offset = 4_000_000_000                          # the system clock 4 s ahead of the steady one
    # received 3 ms before steady 1000 ms, taken at steady 1000 ms
    assert arrival_on(1_000_000_000, offset, 4_997_000_000) == 997_000_000
    # received after the tick's clock was read (the take held up): its own time, not "the tick's", so its stamp
    # is not judged from the future
    assert arrival_on(1_020_000_000, offset, 5_015_000_000) == 1_015_000_000
    assert arrival_on(1_000_000_000, offset, 0) == 1_000_000_000                 # no receive time: when taken
    assert arrival_on(1_000_000_000, offset, 5_002_000_000) == 1_000_000_000     # from the future: when taken
    measured = clock_offset_ns()
    assert abs(measured - (time.time_ns() - time.monotonic_ns())) < 5_000_000


def test_log_throttle_one_line_per_period_per_key_and_the_dropped_ones_counted():
    now = [100.0]
    th = LogThrottle(1.0, clock=lambda: now[0])
    assert th.due('a') == ''                          # the first one is due
    assert [th.due('a') for _ in range(5)] == [None] * 5
    assert th.due('b') == ''                          # keys are independent
    now[0] += 0.999
    assert th.due('a') is None
    now[0] += 0.001
    assert th.due('a') == ' (6 more like it since the last)'
    assert th.due('a') is None
    now[0] += 5.0
    assert th.due('a') == ' (1 more like it since the last)' and th.due('b') == ''
    now[0] += 1.0
    assert th.due('a') == ''                          # nothing dropped since: no count


@pytest.mark.offline
def test_cpu_affinity_lists_parse_as_taskset_writes_them_and_bad_ones_are_refused_with_the_reason():
    """``cpu_affinity`` (controller, bridge, sim_plant): taskset -c's syntax, CPU numbers from YAML, '' = leave it."""
    assert parse_cpu_list('') == frozenset() and parse_cpu_list('1') == {1}
    assert parse_cpu_list('0-2, 5') == {0, 1, 2, 5}
    assert cpu_list_text({0, 1, 2, 5, 7, 8}) == '0-2,5,7-8' and cpu_list_text(parse_cpu_list('3,1')) == '1,3'
    for specs in (ALL_SPECS, BRIDGE_SPECS, SIM_SPECS):
        spec = specs['cpu_affinity']
        assert spec.default == ''
        assert spec.validate(1) == '1' and spec.validate([0, 1]) == '0,1'     # -p cpu_affinity:=1, YAML [0, 1]
        for bad, why in (('a', 'is not a CPU number'), ('3-1', 'backwards'), ('-1', 'is not a CPU number'),
                         ('99999', 'beyond'), (1.5, 'expected a CPU list'), (True, 'expected a string')):
            with pytest.raises(ParamError, match=f'cpu_affinity.*{why}'):
                spec.validate(bad)
    # the opt-in file of a core for can_controller: valid for both nodes, one CPU for the process
    isolated = yaml.safe_load((CONFIG / 'can_controller_isolated.yaml').read_text())
    for node, specs in (('dsmfnnc_controller', ALL_SPECS), ('seesaw_can_bridge', BRIDGE_SPECS)):
        for k, v in isolated[node]['ros__parameters'].items():
            specs[k].validate(v)
    assert parse_cpu_list(isolated['dsmfnnc_controller']['ros__parameters']['cpu_affinity']) == {1}


@pytest.mark.offline
def test_cpu_affinity_pins_every_thread_of_the_process_and_a_cpu_the_machine_lacks_is_refused():
    """All threads (those started before too), the later ones by inheritance; a missing CPU: the reason, unchanged."""
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip('needs two CPUs to pin to one of them')
    before = os.sched_getaffinity(0)
    cpu = max(before)
    started, go = threading.Event(), threading.Event()
    seen = {}

    def older_thread():
        started.set()
        go.wait(5)
        seen['affinity'] = os.sched_getaffinity(0)
    t = threading.Thread(target=older_thread)
    t.start()
    started.wait(5)
    try:
        n, refused = set_process_cpu_affinity(str(cpu))
        assert refused == '' and n >= 2
        go.set()
        t.join(5)
        assert seen['affinity'] == {cpu}
        later = threading.Thread(target=lambda: seen.update(later=os.sched_getaffinity(0)))
        later.start()
        later.join(5)
        assert seen['later'] == {cpu} and os.sched_getaffinity(0) == {cpu}
        n, refused = set_process_cpu_affinity(str(os.cpu_count()))
        assert n == 0 and refused == f'CPU {os.cpu_count()} not on this machine (CPUs 0-{os.cpu_count() - 1})'
        assert os.sched_getaffinity(0) == {cpu}
        assert set_process_cpu_affinity('') == (0, '') and os.sched_getaffinity(0) == {cpu}
    finally:
        go.set()
        for tid in os.listdir('/proc/self/task'):
            os.sched_setaffinity(int(tid), before)
