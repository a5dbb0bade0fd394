"""Pure helpers of the nodes (no ROS graph): joint-state parsing, loop statistics, descriptors, and the
shipped config files against the schemas."""
from __future__ import annotations

import math

import pytest
import yaml
from conftest import CONFIG

from dsmfnnc_ros.controller_node import ALL_SPECS, NODE_PARAMS
from dsmfnnc_ros.node_common import JointStateReader, LoopStats, descriptor_text, make_descriptor
from dsmfnnc_ros.params import CONTROLLER_SPECS
from sim_plant_node.node import SIM_SPECS
from dsmfnnc_ros.models import make_plant


def reader():
    return JointStateReader(make_plant('seesaw_lagrange').joints, {'cart': 'c', 'wedge': 'w'})


def test_joint_state_reader_matches_by_name_any_order():
    r = reader()
    assert r.read(['w', 'c'], [0.1, 0.2], [1.0, 2.0]) == ([0.2, 2.0, 0.1, 1.0], '')
    assert r.read(['x', 'c', 'w'], [9.0, 0.2, 0.1], [9.0, 2.0, 1.0]) == ([0.2, 2.0, 0.1, 1.0], '')


@pytest.mark.parametrize('names,pos,vel,why', [
    (['c'], [0.1], [0.1], 'missing'),
    (['c', 'w'], [0.1], [0.1, 0.2], 'malformed'),
    (['c', 'w'], [0.1, 0.2], [], 'malformed'),
    (['c', 'w'], [math.nan, 0.2], [0.0, 0.0], 'nonfinite'),
    (['c', 'w'], [0.1, 0.2], [0.0, math.inf], 'nonfinite'),
])
def test_joint_state_reader_rejects(names, pos, vel, why):
    assert reader().read(names, pos, vel) == (None, why)


def test_joint_state_reader_rejects_implausible_states_per_entry_and_zero_disables():
    r = JointStateReader(make_plant('seesaw_lagrange').joints, {'cart': 'c', 'wedge': 'w'}, [1.0, 10.0, 1.0, 0.0])
    assert r.read(['c', 'w'], [0.9, -0.9], [-9.0, 1e6])[1] == ''        # within; wedge velocity unlimited
    assert r.read(['c', 'w'], [1.0 + 1e-9, 0.0], [0.0, 0.0]) == (None, 'implausible')
    assert r.read(['c', 'w'], [0.0, -1.5], [0.0, 0.0]) == (None, 'implausible')
    assert r.read(['c', 'w'], [0.0, 0.0], [-10.5, 0.0]) == (None, 'implausible')
    assert r.read(['c', 'w'], [1e300, 0.0], [0.0, 0.0]) == (None, 'implausible')
    r.set_limits([0.0] * 4)
    assert r.read(['c', 'w'], [1e300, 0.0], [0.0, 0.0])[1] == ''
    shipped = CONTROLLER_SPECS['state_abs_limits'].default          # generous: no paper plant comes near
    for name in ('seesaw_lagrange', 'seesaw_paper', 'cart_pole', 'ball_beam', 'tora'):
        x0 = make_plant(name).x0_paper()
        assert all(abs(v) <= lim / 5 for v, lim in zip(x0, shipped)), name


def test_joint_state_reader_rename():
    r = reader()
    r.read(['c', 'w'], [0, 0], [0, 0])
    r.set_names({'cart': 'a', 'wedge': 'b'})
    assert r.read(['c', 'w'], [0, 0], [0, 0]) == (None, 'missing')
    assert r.read(['a', 'b'], [1, 2], [3, 4])[0] == [1.0, 3.0, 2.0, 4.0]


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


def test_descriptors_carry_unit_range_and_dynamic_typing():
    d = make_descriptor(CONTROLLER_SPECS['rate_hz'])
    assert d.dynamic_typing and 'Hz' in d.description and '[1, 2000]' in d.description
    assert d.floating_point_range[0].from_value == 1.0 and d.floating_point_range[0].to_value == 2000.0
    assert make_descriptor(CONTROLLER_SPECS['fnn_terms_s1']).integer_range[0].to_value == 15
    assert not make_descriptor(CONTROLLER_SPECS['z_sign']).integer_range      # choices, no range
    assert 'reconfigure' in descriptor_text(CONTROLLER_SPECS['law'])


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


def test_sim_plant_yaml_is_valid():
    values = _load('sim_plant.yaml', 'seesaw_sim')
    for k, v in values.items():
        SIM_SPECS[k].validate(v)
    assert values['x0'] == pytest.approx(list(make_plant('seesaw_lagrange').x0_paper()))
