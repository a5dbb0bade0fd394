"""
dsmfnnc-report: metrics and plots of recorded runs.

A bag written from an offline run (the messages the nodes would have sent: joint states stamped at their sample,
one command per tick, the signals) must give the offline run's own metrics; bad input gives one line and exit 1.
"""
from __future__ import annotations

import json

from dsmfnnc_ros.control import build_controller
from dsmfnnc_ros.control.base import SIGNAL_NAMES
from dsmfnnc_ros.experiments.simulate import SimConfig, simulate
from dsmfnnc_ros.models import make_plant
from dsmfnnc_ros.record.bag import BagWriter
from dsmfnnc_ros.record.report import main as report_main, RecordedRun
import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

pytestmark = pytest.mark.offline   # judges nothing by the wall clock (conftest.py)

T0_NS = 1_700_000_000_000_000_000       # a wall-clock-like start


def offline_run(**plant_overrides):
    plant = make_plant('seesaw_lagrange', **plant_overrides)
    return simulate(plant, build_controller({}), plant.x0_paper(), SimConfig(t_final_s=6.0))


def write_bag(path, run, kill_after: int | None = None, command_received_ns: int = 800_000,
              send_times: bool = True) -> None:
    """
    Write the run as the nodes publish it; with ``kill_after`` stop there without closing (a SIGKILL).

    A state is sent 0.1 ms after its sample and received 0.3 ms after it; its command is sent 0.6 ms after it and
    received ``command_received_ns`` after it.  ``send_times`` False: a bag of log times only (an older recorder).
    """
    w = BagWriter(path)
    w.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
    w.add_topic('/effort_controller/commands', 'std_msgs/msg/Float64MultiArray')
    w.add_topic('/dsmfnnc_controller/signals', 'std_msgs/msg/Float64MultiArray')
    dims = [MultiArrayDimension(label=n, size=1, stride=1) for n in SIGNAL_NAMES]
    for k, t in enumerate(run.t):
        t_ns = T0_NS + int(round(t * 1e9))
        js = JointState(name=['wedge_joint', 'cart_joint'], position=[run.x[k, 2], run.x[k, 0]],
                        velocity=[run.x[k, 3], run.x[k, 1]])
        js.header.stamp.sec, js.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
        w.write('/joint_states', t_ns + 300_000, serialize_message(js), t_ns + 100_000 if send_times else None)
        w.write('/effort_controller/commands', t_ns + command_received_ns,       # and the command computed from it
                serialize_message(Float64MultiArray(data=[run.u[k]])), t_ns + 600_000 if send_times else None)
        if k % 5 == 0:
            msg = Float64MultiArray(data=[float(v) for v in run.signals[k]])
            msg.layout.dim = dims
            w.write('/dsmfnnc_controller/signals', t_ns + command_received_ns, serialize_message(msg),
                    t_ns + 600_000 if send_times else None)
        if kill_after is not None and k == kill_after:
            w.flush()
            return
    w.close()


def test_a_recorded_run_gives_the_metrics_of_the_run(tmp_path):
    run = offline_run()
    write_bag(tmp_path / 'nominal', run)
    assert report_main([str(tmp_path / 'nominal'), '--out', str(tmp_path / 'out')]) == 0
    m = json.loads((tmp_path / 'out' / 'nominal' / 'metrics.json').read_text())
    ref = run.metrics
    assert m['settling_time_s'] == pytest.approx(ref['settling_time_s'], abs=1e-9)
    for key in ('max_abs_force_n', 'tv_force', 'force_std_at_rest_n', 'max_abs_force_at_rest_n', 'max_abs_cart_m',
                'max_abs_angle_rad'):
        assert m[key] == pytest.approx(ref[key], rel=1e-12, abs=1e-12), key
    assert m['stable'] and m['command_rate_hz'] == pytest.approx(500.0, rel=1e-6)
    assert (tmp_path / 'out' / 'nominal' / 'run.png').stat().st_size > 10_000
    assert '| nominal |' in (tmp_path / 'out' / 'report.md').read_text()


def test_commands_are_related_to_states_by_their_send_times_when_deliveries_cross(tmp_path):
    """Each command reaches the recorder after the next state (2.5 ms > one 2 ms period): the send times decide."""
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader
    run = offline_run()
    write_bag(tmp_path / 'crossed', run, command_received_ns=2_500_000)
    write_bag(tmp_path / 'log_only', run, command_received_ns=2_500_000, send_times=False)
    assert report_main([str(tmp_path / 'crossed'), str(tmp_path / 'log_only'), '--out', str(tmp_path / 'out')]) == 0
    m = json.loads((tmp_path / 'out' / 'crossed' / 'metrics.json').read_text())
    for key in ('settling_time_s', 'tv_force', 'force_std_at_rest_n', 'max_abs_force_n', 'max_abs_cart_m'):
        assert m[key] == pytest.approx(run.metrics[key], rel=1e-12, abs=1e-12), key
    np.testing.assert_array_equal(RecordedRun(tmp_path / 'crossed').u, run.u)       # each state's own force
    assert not np.array_equal(RecordedRun(tmp_path / 'log_only').u, run.u)           # by log times: the one before
    # both times as MCAP keeps them, for an independent reader; metadata.yaml counts them as rosbags' reader does
    with open(tmp_path / 'crossed' / 'crossed.mcap', 'rb') as fh:
        cmds = [(msg.log_time, msg.publish_time) for _s, ch, msg in make_reader(fh).iter_messages()
                if ch.topic == '/effort_controller/commands']
    t_ns = T0_NS + np.round(run.t * 1e9).astype(np.int64)
    assert cmds == [(int(t) + 2_500_000, int(t) + 600_000) for t in t_ns]
    with Reader(tmp_path / 'crossed') as reader:
        assert {c.topic: c.msgcount for c in reader.connections}['/effort_controller/commands'] == len(run.t)
        assert reader.start_time == int(t_ns[0]) + 300_000


def test_several_bags_are_compared_and_a_killed_recording_is_reported(tmp_path):
    write_bag(tmp_path / 'nominal', offline_run())
    write_bag(tmp_path / 'light', offline_run(I=0.08))
    write_bag(tmp_path / 'killed', offline_run(), kill_after=1500)       # 3 s, no metadata.yaml, no summary
    assert not (tmp_path / 'killed' / 'metadata.yaml').exists()
    bags = [str(tmp_path / n) for n in ('nominal', 'light', 'killed')]
    assert report_main([*bags, '--out', str(tmp_path / 'out')]) == 0
    text = (tmp_path / 'out' / 'report.md').read_text()
    assert all(f'| {n} |' in text for n in ('nominal', 'light', 'killed'))
    assert (tmp_path / 'out' / 'comparison.png').stat().st_size > 10_000
    killed = json.loads((tmp_path / 'out' / 'killed' / 'metrics.json').read_text())
    assert killed['duration_s'] == pytest.approx(3.0, abs=0.01) and killed['joint_states'] == 1501
    assert killed['recording_end'] == 'unclosed'           # flushed chunks, no summary
    nominal = json.loads((tmp_path / 'out' / 'nominal' / 'metrics.json').read_text())
    assert nominal['recording_end'] == 'closed'
    light = json.loads((tmp_path / 'out' / 'light' / 'metrics.json').read_text())
    assert light['settling_time_s'] > json.loads((tmp_path / 'out' / 'nominal' / 'metrics.json').read_text())[
        'settling_time_s']                     # the light wedge is the harder case (docs/seesaw_analysis.md)


def test_bad_bags_and_outputs_get_one_line_and_exit_1(tmp_path, capsys):
    junk = tmp_path / 'junk'
    junk.mkdir()
    (junk / 'junk.mcap').write_bytes(b'\x89MCAP0\r\n' + b'garbage' * 100)
    empty = tmp_path / 'empty'
    BagWriter(empty).close()
    afile = tmp_path / 'afile'
    afile.write_text('x')
    write_bag(tmp_path / 'ok', offline_run())
    cases = [([str(junk)], 'not a readable MCAP file'), ([str(tmp_path / 'missing')], 'no MCAP file'),
             ([str(empty)], 'no /joint_states'), ([str(tmp_path / 'ok'), '--out', str(afile / 'x')], 'cannot create')]
    for argv, reason in cases:
        if '--out' not in argv:
            argv = [*argv, '--out', str(tmp_path / 'out')]
        assert report_main(argv) == 1, argv
        err = [line for line in capsys.readouterr().err.splitlines() if line.startswith('dsmfnnc-report:')]
        assert len(err) == 1 and reason in err[0], (argv, err)
