"""
dsmfnnc-record: a rosbag2 bag (MCAP storage) of a closed-loop run, read back with independent readers.

The bag is written by rosbags; it is read back with the ``mcap`` library (records scanned in order) and decoded
by ``mcap_ros2`` from the schemas in the bag, and its ``metadata.yaml`` with rosbags' reader.
"""
from __future__ import annotations

import json
import math
import resource
import signal
import statistics
import time

from conftest import CONFIG, diag_values, wait_until
from dsmfnnc_ros.params import defaults
from dsmfnnc_ros.record.bag import BagError, BagWriter, read_messages
from dsmfnnc_ros.record.report import main as report_main
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

TEST_TOPIC = '/record_test/joint_states'


def _publish_numbered(pub, n: int, rate_hz: float, first: int = 0) -> list[float]:
    """Publish JointStates whose position carries the sequence number; return the send times (monotonic)."""
    sent = []
    for k in range(first, first + n):
        msg = JointState(name=['a', 'b'], position=[float(k), math.pi * k], velocity=[-float(k), 0.5])
        msg.header.stamp.sec, msg.header.stamp.nanosec = k, 1000 * k
        msg.header.frame_id = f'seq{k}'
        pub.publish(msg)
        sent.append(time.monotonic())
        time.sleep(1.0 / rate_hz)
    return sent


def _assert_recorded_all(msgs, topic: str, seen, t_end_ns: int | None = None, margin_ns: int = 50_000_000) -> int:
    """
    Every message of ``topic`` the test's subscriber ``seen`` (made ``with_info``) got is in the bag.

    Compared by DDS send time (the bag's publish time, the subscriber's source timestamp) from the bag's first
    message of the topic or the subscriber's first, whichever is later (+ ``margin_ns``: either may have matched
    the publisher later, discovery took seconds here on a busy VM) to the bag's last one or to
    ``t_end_ns`` (system clock) - ``margin_ns``; return how many were compared (a few hundred at least).
    """
    in_bag = [m.publish_time_ns for m in msgs if m.topic == topic]
    got = seen.snapshot_dds()
    assert in_bag and got, f'{topic}: {len(in_bag)} in the bag, {len(got)} got by the test'
    lo, hi = max(in_bag[0], got[0][0]) + margin_ns, (in_bag[-1] if t_end_ns is None else t_end_ns - margin_ns)
    expected = {s for s, _r, _m in got if lo <= s <= hi}
    missing = expected - set(in_bag)
    assert len(expected) > 200 and not missing, (
        f'{topic}: {len(missing)} of {len(expected)} messages the test got are not in the bag')
    return len(expected)


def _wait_recording(rec, topic: str, timeout: float = 20.0) -> None:
    wait_until(lambda: f'{topic} (' in rec.output(), timeout, what=f'the recorder subscribed to {topic}')


def test_a_closed_loop_run_is_recorded_and_reads_back_with_other_readers(launch, probe, tmp_path):
    from rosbags.rosbag2 import Reader
    bag = tmp_path / 'run1'
    launch('controller', params_file=CONFIG / 'controller.yaml')
    launch('sim_plant', params_file=CONFIG / 'sim_plant.yaml')
    pub = probe.publisher(TEST_TOPIC, JointState)
    seen = {topic: probe.record(topic, cls, with_info=True)
            for topic, cls in (('/joint_states', JointState), ('/effort_controller/commands', Float64MultiArray))}
    rec = launch('dsmfnnc-record', cli_args=['--out', str(bag), '--topic', TEST_TOPIC, '--topic', '/joint_states',
                                             '--topic', '/effort_controller/commands', '--topic', '/parameter_events',
                                             '--topic', '/dsmfnnc_controller/signals'])
    for topic in (TEST_TOPIC, '/joint_states', '/effort_controller/commands', '/parameter_events'):
        _wait_recording(rec, topic)
    wait_until(lambda: 'parameters recorded on /dsmfnnc_record/parameters' in rec.output(), 20.0,
               what='the controller parameter snapshot')
    wait_until(lambda: pub.get_subscription_count() >= 1, 10.0, what='the recorder subscribed to the test topic')
    wait_until(lambda: all(len(r) for r in seen.values()), 20.0, what='the closed loop seen here')
    _publish_numbered(pub, 200, 200.0)
    assert probe.set_params('dsmfnnc_controller', {'phi1': 0.15})[0].successful
    time.sleep(1.0)
    assert rec.stop(signal.SIGINT) == 0, rec.output()

    msgs = list(read_messages(bag, decode=True))
    test_msgs = [m.message for m in msgs if m.topic == TEST_TOPIC]
    assert [int(m.position[0]) for m in test_msgs] == list(range(200))        # every one, in order
    for k, m in enumerate(test_msgs):                                           # and intact, field by field
        assert list(m.name) == ['a', 'b'] and list(m.velocity) == [-float(k), 0.5]
        assert m.position[1] == math.pi * k and m.header.frame_id == f'seq{k}'
        assert (m.header.stamp.sec, m.header.stamp.nanosec) == (k, 1000 * k)
    assert {m.msgtype for m in msgs if m.topic == TEST_TOPIC} == {'sensor_msgs/msg/JointState'}
    # each with its send time (DDS source time) before its receive time, the send times in the order sent
    sent_ns = [m.publish_time_ns for m in msgs if m.topic == TEST_TOPIC]
    lag_ns = [m.log_time_ns - m.publish_time_ns for m in msgs if m.topic == TEST_TOPIC]
    assert all(b > a for a, b in zip(sent_ns, sent_ns[1:])) and 0 < min(lag_ns) and max(lag_ns) < 1e9
    # the closed loop itself: every joint state and command this test's own subscriber got, sent while the
    # recorder was subscribed, is in the bag (by DDS send time), whatever rate this machine gave the nodes
    t_js = [m.log_time_ns for m in msgs if m.topic == '/joint_states']
    t_cmd = [m.log_time_ns for m in msgs if m.topic == '/effort_controller/commands']
    span_s = (t_cmd[-1] - t_cmd[0]) * 1e-9
    assert span_s > 1.0 and (len(t_cmd) - 1) / span_s < 1.1 * 500
    for topic in seen:
        _assert_recorded_all(msgs, topic, seen[topic])
    forces = [m.message.data[0] for m in msgs if m.topic == '/effort_controller/commands']
    assert all(math.isfinite(f) and abs(f) <= 10.0 for f in forces)
    # the parameter set at start, and the change made while recording
    start = [m.message for m in msgs if m.topic == '/dsmfnnc_record/parameters']
    assert len(start) == 1 and start[0].node == '/dsmfnnc_controller'
    values = {p.name: p.value for p in start[0].new_parameters}
    assert values['c1'].double_value == pytest.approx(defaults()['c1']) and values['law'].string_value == 'dsmfnnc'
    changes = [p for m in msgs if m.topic == '/parameter_events' and m.message.node == '/dsmfnnc_controller'
               for p in m.message.changed_parameters]
    assert [(p.name, p.value.double_value) for p in changes] == [('phi1', 0.15)]

    # metadata.yaml (rosbags' reader): counts agree with the MCAP file, QoS and types as offered
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        types = {c.topic: c.msgtype for c in reader.connections}
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    assert counts[TEST_TOPIC] == 200 and counts['/joint_states'] == len(t_js)
    # and dsmfnnc-report reads a real-time bag of sim_plant
    assert report_main([str(bag), '--out', str(tmp_path / 'report')]) == 0
    m = json.loads((tmp_path / 'report' / 'run1' / 'metrics.json').read_text())
    # the report's states: from the one the first command was computed from (the newest one sent before it)
    js_sent = sorted(b.publish_time_ns for b in msgs if b.topic == '/joint_states')
    cmd0 = min(b.publish_time_ns for b in msgs if b.topic == '/effort_controller/commands')
    assert m['joint_states'] == sum(1 for t in js_sent if t >= max(t for t in js_sent if t < cmd0))
    assert m['parameters_recorded']
    assert types['/effort_controller/commands'] == 'std_msgs/msg/Float64MultiArray'
    # both nodes publish reliable and volatile (history and depth are not told to remote endpoints by DDS)
    for topic in ('/joint_states', '/effort_controller/commands'):
        assert qos[topic] and all(q.reliability.name == 'RELIABLE' and q.durability.name == 'VOLATILE'
                                  for q in qos[topic]), qos


def test_a_killed_recorder_loses_at_most_its_last_chunk(launch, probe, tmp_path):
    bag = tmp_path / 'killed'
    pub = probe.publisher(TEST_TOPIC, JointState)
    rec = launch('dsmfnnc-record', cli_args=['--out', str(bag), '--topic', TEST_TOPIC, '--chunk-period', '0.5'])
    _wait_recording(rec, TEST_TOPIC)
    wait_until(lambda: pub.get_subscription_count() >= 1, 10.0, what='the recorder subscribed')
    sent = _publish_numbered(pub, 600, 200.0)           # 3 s
    t_kill = rec.send(signal.SIGKILL)
    rec.wait(10.0)
    assert not (bag / 'metadata.yaml').exists()          # it had no chance to close
    got = [int(m.message.position[0]) for m in read_messages(bag, decode=True)]
    assert got == list(range(len(got)))                  # what was written is complete and in order
    lost_s = t_kill - sent[len(got) - 1] if got else math.inf
    assert lost_s <= 1.0, f'{len(got)} of {len(sent)} messages survived: the last {lost_s:.2f} s were lost'


@pytest.mark.offline   # judges nothing by the wall clock (conftest.py)
def test_bad_output_paths_are_refused_with_one_line(launch, tmp_path):
    existing = tmp_path / 'exists'
    existing.mkdir()
    afile = tmp_path / 'afile'
    afile.write_text('x')
    for out, reason in ((existing, 'exists already'), (afile / 'bag', 'cannot create the bag')):
        rec = launch('dsmfnnc-record', cli_args=['--out', str(out)])
        assert rec.wait(20.0) == 2
        errors = [line for line in rec.output().splitlines() if 'ERROR' in line]
        assert len(errors) == 1 and reason in errors[0], rec.output()
    rec = launch('dsmfnnc-record', cli_args=['--out', str(tmp_path / 'b'), '--duration', '-1'])
    assert rec.wait(20.0) == 2 and '--duration must be > 0' in rec.output()


def _small_disk():
    """Child process: files may not grow beyond 64 kB (RLIMIT_FSIZE; a full disk to the writer: EFBIG)."""
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (64 * 1024, 64 * 1024))


def test_a_full_disk_stops_the_recorder_with_a_reason_and_nonzero_exit(launch, probe, tmp_path):
    bag = tmp_path / 'full'
    pub = probe.publisher(TEST_TOPIC, JointState)
    rec = launch('dsmfnnc-record', cli_args=['--out', str(bag), '--topic', TEST_TOPIC, '--chunk-period', '0.2'],
                 preexec_fn=_small_disk)
    _wait_recording(rec, TEST_TOPIC)
    wait_until(lambda: pub.get_subscription_count() >= 1, 10.0, what='the recorder subscribed')
    _publish_numbered(pub, 1000, 500.0)
    assert rec.wait(20.0) == 1, rec.output()
    errors = [line for line in rec.output().splitlines() if 'ERROR' in line]
    assert errors and 'File too large' in errors[0] and 'Traceback' not in rec.output(), rec.output()
    got = [int(m.message.position[0]) for m in read_messages(bag, decode=True)]
    assert got and got == list(range(len(got)))            # what fitted is readable


@pytest.mark.offline   # judges nothing by the wall clock (conftest.py)
def test_unknown_types_and_corrupt_bags_are_refused(tmp_path):
    w = BagWriter(tmp_path / 'b')
    with pytest.raises(BagError, match='foo_msgs/msg/Bar is not a ROS 2 Jazzy type'):
        w.add_topic('/x', 'foo_msgs/msg/Bar')
    w.close()
    junk = tmp_path / 'junk'
    junk.mkdir()
    (junk / 'junk.mcap').write_bytes(b'not an mcap file at all' * 10)
    with pytest.raises(BagError, match='not a readable MCAP file'):
        list(read_messages(junk))
    with pytest.raises(BagError, match='no MCAP file'):
        list(read_messages(tmp_path / 'b' / 'nothing-here'))


def test_a_stalled_recorder_does_not_slow_the_control_loop(launch, probe, tmp_path):
    """
    The recorder only subscribes: stopped (SIGSTOP) for 4 s, the loop keeps its rate and never goes stale.

    Before the stall the bag holds every command the test's own subscriber got; after it, the recorder records
    again (what the writers' histories dropped while it was stopped is lost, as it must be for a stopped reader).
    """
    from diagnostic_msgs.msg import DiagnosticArray
    diags = probe.record('/diagnostics', DiagnosticArray)
    seen = probe.record('/effort_controller/commands', Float64MultiArray, with_info=True)
    ctl = launch('controller', params_file=CONFIG / 'controller.yaml')
    sim = launch('sim_plant', params_file=CONFIG / 'sim_plant.yaml')
    rec = launch('dsmfnnc-record', cli_args=['--out', str(tmp_path / 'stalled')])
    wait_until(lambda: 'active: control loop running' in ctl.output() and 'released' in sim.output()
               and '/effort_controller/commands (' in rec.output() and len(seen) > 0, 30,
               what='the loop closed, recorded, and its commands seen here')
    time.sleep(2.5)
    rec.send(signal.SIGSTOP)
    t_stop, t_stop_ns = time.monotonic(), time.time_ns()
    time.sleep(4.0)
    rec.send(signal.SIGCONT)
    t_cont, t_cont_ns = time.monotonic(), time.time_ns()
    windows = [diag_values(st) for t, arr in diags.snapshot() if t_stop + 1.0 < t < t_cont
               for st in arr.status if st.name.startswith('dsmfnnc_controller')]
    before = [float(diag_values(st)['rate_hz_achieved']) for t, arr in diags.snapshot() if t_stop - 2.5 < t <= t_stop
              for st in arr.status if st.name.startswith('dsmfnnc_controller')]
    assert len(windows) >= 2 and before
    # against the loop's own rate just before the stall (a throttled VM gave 400-425 Hz in both; a writer blocked
    # by the stopped reader would stall the loop, and go stale)
    floor = 0.9 * min(500.0, statistics.median(before))
    assert all(float(w['rate_hz_achieved']) > floor for w in windows), (before, windows)
    assert all(w['stale_events'] == '0' and w['stale_events_in_window'] == '0' for w in windows), windows
    time.sleep(1.0)                                           # the recorder catches up
    assert rec.stop(signal.SIGINT) == 0, rec.output()
    msgs = list(read_messages(tmp_path / 'stalled', topics=['/effort_controller/commands']))
    _assert_recorded_all(msgs, '/effort_controller/commands', seen, t_end_ns=t_stop_ns)
    assert sum(1 for m in msgs if m.publish_time_ns > t_cont_ns) > 100, 'nothing recorded after the stall'
