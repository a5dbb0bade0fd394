"""
The bridge node in this process on python-can's virtual bus: frames <-> topics exactly.

The test plays the rig on the other end of the virtual bus: it sends EncoderState / DriveStatus and
garbage, and reads the DriveCommand frames the bridge sends.
"""
import math
import os
import struct
import threading
import time

import can
from conftest import diag_values, latest_diag, wait_until
import numpy as np
import pytest

pytestmark = pytest.mark.timeout(60)


class RigSide:
    def __init__(self, channel):
        self.bus = can.Bus(interface='virtual', channel=channel, preserve_timestamps=True)
        self.commands = []             # (arrival monotonic, force_mN, enable, counter)
        self.other = []
        self._stop = False
        self.thread = threading.Thread(target=self._rx, daemon=True)
        self.thread.start()

    def _rx(self):
        while not self._stop:
            m = self.bus.recv(0.05)
            if m is None:
                continue
            if m.arbitration_id == 0x201 and len(m.data) == 6:
                self.commands.append((time.monotonic(),) + struct.unpack('<iBB', bytes(m.data)))
            else:
                self.other.append(m)

    def send(self, arb_id, data, ts=0.0):
        self.bus.send(can.Message(arbitration_id=arb_id, is_extended_id=False, data=data, timestamp=ts))

    def close(self):
        self._stop = True
        self.thread.join(2)
        self.bus.shutdown()


@pytest.fixture
def bridge(rclpy_context, request):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from dsmfnnc_ros.can.bridge_node import CanBridgeNode
    channel = f'bridge_test_{os.getpid()}_{time.monotonic_ns()}'
    rig = RigSide(channel)
    extra = getattr(request, 'param', {})            # indirect parametrisation: more parameter overrides
    node = CanBridgeNode(context=rclpy_context, parameter_overrides=[
        Parameter('interface', value='virtual'), Parameter('channel', value=channel),
        Parameter('rx_silence_reopen_s', value=0.0), Parameter('diagnostics_period_s', value=0.2),
        Parameter('command_timeout_s', value=0.05)] + [Parameter(k, value=v) for k, v in extra.items()])
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    stop = []
    th = threading.Thread(target=lambda: [ex.spin_once(timeout_sec=0.02) for _ in iter(lambda: bool(stop), True)],
                          daemon=True)
    th.start()
    assert node.link.wait_up(3.0)
    yield node, rig
    stop.append(1)
    th.join(3)
    if not node._stop.is_set():
        node.on_exit(None)
    ex.remove_node(node)
    node.destroy_node()
    rig.close()


# bursts 20 ms apart make frames up to ~20 ms old at arrival, more while the first publish is slow:
# the age gate (max_sample_age_s, tested in test_can_timing) is off here, this test is about the stamps
@pytest.mark.parametrize('bridge', [{'max_sample_age_s': 0.0}], indirect=True)
def test_encoder_frames_to_joint_states_with_frame_stamps(bridge, probe):
    from sensor_msgs.msg import JointState
    node, rig = bridge
    rec = probe.record('/joint_states', JointState)
    time.sleep(0.5)                                   # discovery
    dev0 = 5.0                                        # the rig's own clock (s)
    host0 = None
    # 10 bursts of 20 frames 1 ms apart on the rig clock, each burst sent at once 20 ms later:
    # the stamps and the velocity must follow the frame clock, not the arrival
    for burst in range(10):
        for k in range(20):
            i = burst * 20 + k
            t = i * 0.001
            cart = round((0.1 + 0.2 * t) * 20000)                       # 0.2 m/s ramp
            wedge = round(-0.05 * 2607.5945876176133)                  # constant
            if host0 is None:
                # the host time of the first frame, read as it is sent (read before the loop, a CI run's 115 ms
                # stall of this process in between put every stamp 0.1 s after it)
                host0 = time.time()
            rig.send(0x101, struct.pack('<ii', cart, wedge), ts=dev0 + t)
        time.sleep(0.02)
    wait_until(lambda: len(rec) >= 200, 5.0, what='200 joint states')
    msgs = [m for _, m in rec.snapshot()][-200:]
    m = msgs[-1]
    assert list(m.name) == ['cart_joint', 'wedge_joint']
    assert m.position[0] == pytest.approx(round((0.1 + 0.2 * 0.199) * 20000) / 20000, abs=1e-12)
    assert m.position[1] == pytest.approx(round(-0.05 * 2607.5945876176133) / (4096 * 4 / (2 * math.pi)), abs=1e-12)
    assert m.velocity[0] == pytest.approx(0.2, abs=0.01)
    assert m.velocity[1] == pytest.approx(0.0, abs=1e-9)
    stamps = [s.header.stamp.sec + s.header.stamp.nanosec * 1e-9 for s in msgs]
    # the clock map keeps the smallest (arrival - frame time) seen, creeping up by 1e-4 of the
    # difference per frame to follow drift.  Within a burst (arrival - frame time spreads over 19 ms
    # there) stamp - frame time therefore never rises faster than the creep (a few us per frame here), and
    # it only steps down when a frame arrives faster than any before: by this process's scheduling jitter,
    # larger while the bridge's first frames are handled (first publishes).  Stamps that followed the
    # arrival would rise by ~1 ms per frame within a burst.  How far it steps down is this machine's
    # jitter, not the design (a fresh-clone CI: 1.57 ms within the third burst), so that is bounded
    # only loosely, from the third burst on.
    offsets = [st - (dev0 + i * 0.001) for i, st in enumerate(stamps)]
    rises = [b - a for a, b in zip(offsets, offsets[1:])]
    print(f'max rise {max(rises) * 1e6:.2f} us')
    assert max(rises) < 2.0e-5, max(rises)            # creep: 1e-4 x (up to ~40 ms) per frame, + float rounding
    assert max(offsets[40:]) - min(offsets[40:]) < 0.005
    assert abs(stamps[-1] - (host0 + 0.199)) < 0.05


def test_force_command_to_drive_frames_counter_and_stale(bridge, probe):
    from std_msgs.msg import Float64MultiArray
    node, rig = bridge
    pub = probe.publisher('/effort_controller/commands', Float64MultiArray)
    time.sleep(0.5)
    t_end = time.monotonic() + 0.6
    while time.monotonic() < t_end:
        pub.publish(Float64MultiArray(data=[-3.25]))
        time.sleep(0.005)
    t_stop = time.monotonic()
    time.sleep(0.3)
    cmds = list(rig.commands)
    live = [c for c in cmds if c[0] < t_stop and c[2] == 1]
    assert len(live) > 100 and all(c[1] == -3250 for c in live)
    counters = [c[3] for c in cmds]
    assert all((b - a) % 256 == 1 for a, b in zip(counters, counters[1:]))        # +1 per frame, wraps
    # commands at ~190 Hz: a frame per command, a keep-alive when none came for 1.5 periods of command_rate_hz
    # (500 Hz), so 2..3 ms between frames (the median: a stall of the VM is no design property)
    live_gaps = np.diff([c[0] for c in live])
    assert 1.0e-3 <= float(np.median(live_gaps)) <= 3.0e-3 + 1.0e-3, np.median(live_gaps)   # commands: 5+ ms
    assert live_gaps.max() < 0.02                                                  # never near the drive's 50 ms
    first_zero = next(c for c in cmds if c[0] > t_stop and c[2] == 0)
    assert first_zero[1] == 0
    assert first_zero[0] - t_stop <= 0.05 + 0.02                                 # timeout + slack
    stale = [c for c in cmds if c[0] > first_zero[0]]
    assert all(c[2] == 0 and c[1] == 0 for c in stale)
    assert 1.8e-3 <= float(np.median(np.diff([c[0] for c in stale]))) <= 2.3e-3  # keep-alive at 500 Hz


def test_bad_commands_and_bad_frames_counted_and_drive_fault_rearmed(bridge, probe):
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Float64MultiArray
    node, rig = bridge
    diag = probe.record('/diagnostics', DiagnosticArray)
    pub = probe.publisher('/effort_controller/commands', Float64MultiArray)
    time.sleep(0.5)
    for data in ([float('nan')], [1.0, 2.0], [], [float('inf')]):
        pub.publish(Float64MultiArray(data=data))
    rig.send(0x333, bytes(8))                        # unknown id
    rig.send(0x101, bytes(5))                        # wrong DLC
    rig.send(0x181, bytes(8))                        # wrong DLC
    rig.send(0x101, struct.pack('<ii', 10_000_000, 0))   # out of range
    rig.send(0x181, bytes([2, 1, 0, 0, 9]))          # drive: fault, command_timeout
    t_end = time.monotonic() + 0.3
    while time.monotonic() < t_end:                  # fresh commands while the drive reports a fault
        pub.publish(Float64MultiArray(data=[1.0]))
        time.sleep(0.005)
    assert {c[1] for c in rig.commands} <= {0, 1000}     # NaN / inf / wrong lengths never reached the bus
    # while the last DriveStatus (trusted for 0.25 s) says fault, fresh commands go out as enable 0
    # (clearing the latched fault); once it is no longer trusted, the command goes out as enable 1
    assert node.gate.counters['rearm_frames'] > 20
    assert rig.commands[-1][1:3] == (1000, 1)

    def counted():
        st = latest_diag(diag, 'seesaw_can_bridge: can link')
        if st is None:
            return None
        v = diag_values(st)
        ok = (v['rejected_unknown_id'] == '1' and v['rejected_wrong_dlc'] == '2' and v['rejected_out_of_range'] == '1'
              and v['rejected_nonfinite'] == '2' and v['rejected_wrong_length'] == '2')
        return v if ok else None
    v = wait_until(counted, 3.0, what='rejection counters in /diagnostics')
    assert v['link_up'] == 'True'
    drive = wait_until(lambda: latest_diag(diag, 'seesaw_can_bridge: drive'), 3.0, what='drive diagnostics')
    assert drive is not None


@pytest.mark.parametrize('bridge', [{'auto_rearm': True}, {'auto_rearm': False}], indirect=True,
                         ids=['auto_rearm', 'manual_rearm'])
def test_fault_rearm_policy_auto_or_by_the_rearm_service(bridge, probe):
    """
    Check auto_rearm true and false after a latched fault.

    auto_rearm true: after a latched fault the drive gets enable 0 until it reports the fault
    cleared, then enable 1 by itself.  false: enable stays 0 until ~/rearm (std_srvs/Trigger).
    """
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from std_msgs.msg import Float64MultiArray
    from std_srvs.srv import Trigger
    node, rig = bridge
    auto = node.gate.auto_rearm
    diag = probe.record('/diagnostics', DiagnosticArray)
    pub = probe.publisher('/effort_controller/commands', Float64MultiArray)
    stop = threading.Event()
    status = {'state': 1, 'fault': 0}

    def feed():                                      # fresh commands at 200 Hz, DriveStatus at 100 Hz
        k = 0
        while not stop.is_set():
            pub.publish(Float64MultiArray(data=[1.5]))
            if k % 2 == 0:
                rig.send(0x181, bytes([status['state'], status['fault'], 0, 0, (k // 2) % 256]))
            k += 1
            time.sleep(0.005)
    th = threading.Thread(target=feed, daemon=True)
    th.start()
    try:
        time.sleep(0.5)

        def since(t):
            return [c for c in list(rig.commands) if c[0] > t]
        assert since(time.monotonic() - 0.05)[-1][1:3] == (1500, 1)
        assert probe.call(Trigger, '/seesaw_can_bridge/rearm').success is False     # nothing latched
        status.update(state=2, fault=1)              # the drive's watchdog tripped
        t_fault = time.monotonic()
        time.sleep(0.1)
        assert since(t_fault + 0.03) and all(c[1:3] == (0, 0) for c in since(t_fault + 0.03))
        status.update(state=0, fault=0)              # enable 0 cleared the drive's latch
        t_clear = time.monotonic()
        time.sleep(0.4)
        after = since(t_clear + 0.03)
        if auto:
            assert after and all(c[1:3] == (1500, 1) for c in after)
            assert not node.gate.rearm_required
            return
        assert after and all(c[1:3] == (0, 0) for c in after)         # commands fresh, drive clear: still 0
        st = wait_until(lambda: (lambda s: s if s is not None and s.level == DiagnosticStatus.ERROR else None)(
            latest_diag(diag, 'seesaw_can_bridge: drive')), 2.0, what='drive diagnostics ERROR while latched')
        assert '~/rearm' in st.message
        assert diag_values(latest_diag(diag, 'seesaw_can_bridge: can link'))['rearm_required'] == 'True'
        res = probe.call(Trigger, '/seesaw_can_bridge/rearm')
        t_rearm = time.monotonic()
        assert res.success is True and res.message.startswith('re-armed')
        time.sleep(0.2)
        resumed = since(t_rearm + 0.02)
        assert resumed and all(c[1:3] == (1500, 1) for c in resumed)
        assert node.gate.counters['rearms'] == 1 and node.gate.counters['faults_seen'] == 1
    finally:
        stop.set()
        th.join(2)


def test_shutdown_sends_zero_disable_before_closing(bridge, probe):
    from std_msgs.msg import Float64MultiArray
    node, rig = bridge
    pub = probe.publisher('/effort_controller/commands', Float64MultiArray)
    time.sleep(0.5)
    for _ in range(40):
        pub.publish(Float64MultiArray(data=[2.0]))
        time.sleep(0.005)
    assert rig.commands and rig.commands[-1][1:3] == (2000, 1)
    n = len(rig.commands)
    node.on_exit(None)
    time.sleep(0.1)
    tail = rig.commands[n:]
    assert tail and tail[-1][1:3] == (0, 0)
    assert sum(1 for c in tail if c[1:3] == (0, 0)) >= 3


def test_drive_enabled_topic_follows_fresh_drive_status(bridge, probe):
    """
    Check ~/drive_enabled follows the fresh DriveStatus frames.

    ~/drive_enabled (std_msgs/Bool, latched): true only while fresh DriveStatus frames say enabled;
    a fault, or status frames that stop (STATUS_STALE_S), make it false.  The controller holds its
    adaptation while it is false (actuator_enabled_topic).
    """
    from std_msgs.msg import Bool

    from dsmfnnc_ros.can.bridge_node import STATUS_STALE_S
    node, rig = bridge
    rec = probe.record('/seesaw_can_bridge/drive_enabled', Bool)
    time.sleep(0.5)                                   # discovery

    def status_for(state, fault, seconds, k0):
        t_end = time.monotonic() + seconds
        k = k0
        while time.monotonic() < t_end:
            rig.send(0x181, bytes([state, fault, 0, 0, k % 256]))
            k += 1
            time.sleep(0.01)
        return k

    def values():
        return [m.data for _, m in rec.snapshot()]

    k = status_for(1, 0, 0.3, 0)                      # enabled
    wait_until(lambda: values() and values()[-1] is True, 2.0, what='drive_enabled true')
    k = status_for(2, 1, 0.3, k)                      # watchdog fault
    wait_until(lambda: values()[-1] is False, 2.0, what='drive_enabled false on a fault')
    status_for(1, 0, 0.3, k)
    wait_until(lambda: values()[-1] is True, 2.0, what='drive_enabled true again')
    t_stop = time.monotonic()                         # status frames stop: the drive's state is unknown
    wait_until(lambda: values()[-1] is False, 2.0, what='drive_enabled false once the status is stale')
    assert time.monotonic() - t_stop <= STATUS_STALE_S + 0.2
    v = values()
    assert all(a != b for a, b in zip(v, v[1:])), f'published on changes only: {v}'


def test_clock_and_velocity_restarts_reach_diagnostics(bridge, probe):
    """
    Check the clock and velocity-filter restart counters reach /diagnostics.

    Review: ClockMap.restarts and the velocity filter's restarts / ignored counters never reached
    /diagnostics, so an operator could not see a rig (clock) restart.  Now they are KeyValues of
    'seesaw_can_bridge: can link': encoder_clock_restarts, velocity_restarts, velocity_samples_ignored.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    node, rig = bridge
    diag = probe.record('/diagnostics', DiagnosticArray)
    keys = ('encoder_clock_restarts', 'velocity_restarts', 'velocity_samples_ignored')
    first = wait_until(lambda: latest_diag(diag, 'seesaw_can_bridge: can link'), 3.0, what='link diagnostics')
    assert {k: diag_values(first)[k] for k in keys} == dict.fromkeys(keys, '0')

    def enc(ts, k):
        rig.send(0x101, struct.pack('<ii', 2000 + k, -130), ts=ts)

    for k in range(10):                               # steady: 1 kHz on the rig's clock (s)
        enc(5.0 + k * 0.001, k)
    enc(5.009, 10)                                    # repeated timestamp: ignored
    enc(5.004, 11)                                    # older timestamp: ignored
    time.sleep(0.3)                                   # the rig goes quiet for 0.3 s (> velocity_reset_gap_s
    enc(5.309, 12)                                    # 0.1 s): the velocity filter restarts; rig and host
    enc(5.310, 13)                                    # clocks advanced alike: the clock map keeps going
    enc(7.0, 14)                                      # the rig's clock jumps 1.69 s with no host time
    enc(7.001, 15)                                    # passing (> jump_s 0.5 s): clock map + filter restart
    wait_until(lambda: node.counters['encoder_frames'] == 16, 3.0, what='16 encoder frames at the bridge')
    expected = {'encoder_clock_restarts': '1', 'velocity_restarts': '2', 'velocity_samples_ignored': '2'}

    def counted():
        st = latest_diag(diag, 'seesaw_can_bridge: can link')
        v = diag_values(st) if st is not None else {}
        return v if {k: v.get(k) for k in keys} == expected else None
    wait_until(counted, 3.0, what=f'{expected} in /diagnostics')
    assert node.encoder.clock.restarts == 1
    assert node.encoder.cart.restarts == node.encoder.wedge.restarts == 2
    assert node.encoder.cart.ignored == node.encoder.wedge.ignored == 2


def test_commands_sent_on_the_callers_thread_keep_the_two_frames_a_period_bound(rclpy_context):
    """
    can_controller's path: ``send_command_now`` sends the command's frame on the calling thread (the controller's).

    A command within half a period of the last command frame goes to the command thread's queue and out after the
    gap; a burst of them never puts more than two command frames a period on the bus; the keep-alive goes on
    between commands, and without commands the frames turn to force 0 / enable 0 after command_timeout_s.
    """
    from rclpy.parameter import Parameter

    from dsmfnnc_ros.can.bridge_node import CanBridgeNode
    from dsmfnnc_ros.inprocess import InProcessQueue
    channel = f'bridge_now_{os.getpid()}_{time.monotonic_ns()}'
    rig = RigSide(channel)
    node = CanBridgeNode(context=rclpy_context, command_feed=InProcessQueue(), parameter_overrides=[
        Parameter('interface', value='virtual'), Parameter('channel', value=channel),
        Parameter('rx_silence_reopen_s', value=0.0), Parameter('command_timeout_s', value=0.05)])
    try:
        assert node.link.wait_up(3.0)
        period = 1.0 / node._values['command_rate_hz']
        time.sleep(0.1)
        sent0 = node.counters['command_frames_sent']
        t_first = time.monotonic()
        node.send_command_now(-2.0)             # sent here, before the call returns
        assert node.counters['command_frames_sent'] == sent0 + 1
        node.send_command_now(-1.0)             # within half a period: the command thread sends it after the gap
        wait_until(lambda: any(c[1] == -1000 for c in rig.commands), 2.0, what='the queued command sent')
        frames = [c for c in rig.commands if c[0] >= t_first - 0.01 and c[1] != 0]     # (not the keep-alive 0 N)
        assert [c[1] for c in frames[:2]] == [-2000, -1000] and frames[0][2] == 1, frames[:3]
        # a burst from the caller's thread: at most two command frames a period (and the keep-alive between)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.2:
            node.send_command_now(3.5)
        t1 = time.monotonic()
        time.sleep(0.02)
        burst = [c for c in rig.commands if t0 <= c[0] <= t1 + 0.002 and c[1] == 3500]
        print(f'{len(burst)} frames in a {t1 - t0:.3f} s burst of commands (period {period * 1e3:.1f} ms)')
        assert 0.2 / period <= len(burst) <= 2 * (t1 - t0) / period + 2, len(burst)
        # no command any more: the keep-alive turns to force 0 / enable 0 within the timeout and a period
        time.sleep(0.15)
        late = [c for c in rig.commands if c[0] > t1 + 0.05 + period + 0.02]
        assert late and all(c[1] == 0 and c[2] == 0 for c in late), late[:3]
        gaps = np.diff([c[0] for c in late])
        assert float(np.median(gaps)) == pytest.approx(period, rel=0.3), float(np.median(gaps))
    finally:
        node.on_exit(None)
        node.destroy_node()
        rig.close()
