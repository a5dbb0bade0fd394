"""
Protocol layer: DBC encoding/decoding, scaling, counters and frame rejection.

Protocol layer: the shipped DBC encodes/decodes exactly, counts <-> SI scaling, counters wrap,
bad frames are rejected with a reason, a wrong frame/signal name is refused at build time.
"""
import math
import struct

import can
from dsmfnnc_ros.can.frames import (
    counter_delta, counter_next, default_dbc_path, DriveCommand, DriveStatus, EncoderSample,
    FrameMap, FrameMapError, Rejected,
)
from dsmfnnc_ros.params.can_common import WEDGE_COUNTS_PER_RAD
import pytest

pytestmark = [pytest.mark.timeout(30), pytest.mark.offline]   # offline: see conftest.py


@pytest.fixture(scope='module')
def fm():
    return FrameMap()


def test_shipped_dbc_matches_interface_frame_map(fm):
    assert default_dbc_path().endswith('config/seesaw_rig.dbc')
    assert (fm.encoder.frame_id, fm.status.frame_id, fm.command.frame_id) == (0x101, 0x181, 0x201)
    assert (fm.encoder.length, fm.status.length, fm.command.length) == (8, 5, 6)
    assert fm.cart_counts_per_m == 20000.0
    assert fm.wedge_counts_per_rad == pytest.approx(4096 * 4 / (2 * math.pi))


def test_encoder_bytes_little_endian_signed_and_scaled(fm):
    msg = fm.encode_encoder(-0.25, math.radians(-10.0))
    cart, wedge = struct.unpack('<ii', msg.data)
    assert cart == -5000                                        # -0.25 m * 20000
    assert wedge == round(math.radians(-10.0) * WEDGE_COUNTS_PER_RAD) == -455
    d = fm.decode(msg)
    assert isinstance(d, EncoderSample)
    assert (d.cart_counts, d.wedge_counts) == (-5000, -455)
    assert d.cart_m == -0.25
    assert d.wedge_rad == pytest.approx(-455 / WEDGE_COUNTS_PER_RAD, abs=1e-15)
    # quantisation is half a count at most
    assert abs(d.wedge_rad - math.radians(-10.0)) <= 0.5 / WEDGE_COUNTS_PER_RAD


def test_decode_raw_bytes_exactly(fm):
    data = struct.pack('<ii', 123456, -16384)
    d = fm.decode(can.Message(arbitration_id=0x101, is_extended_id=False, data=data, timestamp=12.5))
    assert (d.cart_counts, d.wedge_counts, d.timestamp) == (123456, -16384, 12.5)
    status = fm.decode(can.Message(arbitration_id=0x181, is_extended_id=False,
                                   data=bytes([2, 1]) + struct.pack('<h', -1500) + bytes([255])))
    assert isinstance(status, DriveStatus)
    assert (status.state, status.fault_code, status.counter) == (2, 1, 255)
    assert status.current_a == pytest.approx(-1.5)


def test_command_round_trip_negative_and_counter(fm):
    msg = fm.encode_command(-3.2, True, 255)
    assert msg.arbitration_id == 0x201 and msg.dlc == 6
    assert msg.data == struct.pack('<iBB', -3200, 1, 255)
    d = fm.decode(msg)
    assert isinstance(d, DriveCommand)
    assert (d.force_n, d.enable, d.counter) == (pytest.approx(-3.2), True, 255)
    assert fm.encode_command(0.0, False, 256).data == struct.pack('<iBB', 0, 0, 0)   # counter wraps
    with pytest.raises(ValueError, match='finite'):
        fm.encode_command(float('nan'), True, 1)


def test_command_force_clipped_to_dbc_range(fm):
    assert struct.unpack('<i', fm.encode_command(1e9, True, 1).data[:4])[0] == 100000


def test_status_round_trip(fm):
    d = fm.decode(fm.encode_status(1, 0, 2.0, 300))
    assert (d.state, d.fault_code, d.current_a, d.counter) == (1, 0, 2.0, 300 % 256)


def test_counter_wrap():
    assert counter_next(255) == 0
    assert counter_delta(255, 0) == 1
    assert counter_delta(250, 4) == 10
    assert counter_delta(7, 7) == 0
    assert counter_next(15, 16) == 0


@pytest.mark.parametrize('msg,reason', [
    (can.Message(arbitration_id=0x333, is_extended_id=False, data=bytes(8)), 'unknown_id'),
    (can.Message(arbitration_id=0x101, is_extended_id=False, data=bytes(7)), 'wrong_dlc'),
    (can.Message(arbitration_id=0x101, is_extended_id=False, data=bytes(9 - 1) + b'', dlc=6), 'wrong_dlc'),
    (can.Message(arbitration_id=0x181, is_extended_id=False, data=bytes(8)), 'wrong_dlc'),
    (can.Message(arbitration_id=0x101, is_extended_id=True, data=bytes(8)), 'id_type'),
    (can.Message(arbitration_id=0x101, is_extended_id=False, is_remote_frame=True, dlc=8), 'remote_frame'),
    (can.Message(arbitration_id=0x20000004, is_error_frame=True, data=bytes(8)), 'error_frame'),
    (can.Message(arbitration_id=0x101, is_extended_id=False, data=struct.pack('<ii', 5_000_000, 0)), 'out_of_range'),
    (can.Message(arbitration_id=0x181, is_extended_id=False, data=bytes([7, 0, 0, 0, 0])), 'out_of_range'),
])
def test_bad_frames_rejected_with_reason(fm, msg, reason):
    d = fm.decode(msg)
    assert isinstance(d, Rejected) and d.reason == reason


def test_names_are_parameters(tmp_path):
    dbc = tmp_path / 'other.dbc'
    text = open(default_dbc_path()).read().replace('EncoderState', 'Enc').replace('cart_counts', 'pos_a')
    dbc.write_text(text)
    fm = FrameMap({'dbc_file': str(dbc), 'encoder_frame': 'Enc', 'encoder_cart_signal': 'pos_a'})
    assert fm.decode(fm.encode_encoder(0.1, 0.0)).cart_counts == 2000
    with pytest.raises(FrameMapError, match="encoder_frame: frame 'EncoderState' is not in the DBC"):
        FrameMap({'dbc_file': str(dbc)})
    with pytest.raises(FrameMapError, match="command_force_signal: signal 'force_N'"):
        FrameMap({'command_force_signal': 'force_N'})
    with pytest.raises(FrameMapError, match='does not exist'):
        FrameMap({'dbc_file': str(tmp_path / 'missing.dbc')})
    with pytest.raises(FrameMapError, match='three different'):
        FrameMap({'status_frame': 'EncoderState', 'status_state_signal': 'cart_counts',
                  'status_fault_signal': 'cart_counts', 'status_current_signal': 'cart_counts',
                  'status_counter_signal': 'wedge_counts'})


def test_virtual_bus_carries_frames_exactly(fm):
    """Encode on one virtual bus end, receive on the other, decode: bit-exact."""
    a = can.Bus(interface='virtual', channel='frames_test')
    b = can.Bus(interface='virtual', channel='frames_test')
    try:
        sent = [fm.encode_encoder(x, th) for x, th in ((0.25, -0.1745), (-0.39995, 0.2), (0.0, 0.0))]
        sent.append(fm.encode_command(-9.999, True, 254))
        sent.append(fm.encode_status(2, 2, -0.5, 255))
        for m in sent:
            a.send(m)
        got = [b.recv(1.0) for _ in sent]
        assert [bytes(g.data) for g in got] == [bytes(m.data) for m in sent]
        decoded = [fm.decode(g) for g in got]
        assert decoded[0].cart_counts == 5000 and decoded[1].cart_counts == -7999
        assert decoded[3].force_n == pytest.approx(-9.999) and decoded[3].counter == 254
        assert decoded[4].fault_code == 2 and decoded[4].counter == 255
    finally:
        a.shutdown()
        b.shutdown()


@pytest.mark.parametrize('names', [['cart_joint', 'wedge_joint'], ['a'], ['x', 'yy', 'zzz', 'wedge_jöint'], []])
def test_the_hand_serialised_joint_state_reads_back_as_the_message(names):
    from dsmfnnc_ros.cdr import JointStateCdr
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    cdr = JointStateCdr(names, frame_id='base' if len(names) == 1 else '')
    assert cdr.matches_rclpy()
    pos, vel = [math.pi * (k + 1) for k in range(len(names))], [-1e-300 * k for k in range(len(names))]
    got = deserialize_message(cdr.pack(1_766_000_123, 456_789, pos, vel), JointState)
    assert list(got.name) == names and list(got.position) == pos and list(got.velocity) == vel
    assert (got.header.stamp.sec, got.header.stamp.nanosec) == (1_766_000_123, 456_789) and not list(got.effort)
    first = cdr.pack(1, 2, pos, vel)
    cdr.pack(3, 4, [0.0] * len(names), [0.0] * len(names))
    assert deserialize_message(first, JointState).header.stamp.sec == 1          # each packed message is its own


def test_the_hand_serialised_clock_and_force_command_read_back_as_the_messages():
    from dsmfnnc_ros.cdr import clock_cdr, clock_matches_rclpy, force_command_cdr, force_command_matches_rclpy
    from rclpy.serialization import deserialize_message, serialize_message
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64MultiArray
    assert clock_matches_rclpy() and force_command_matches_rclpy()
    got = deserialize_message(clock_cdr(12 * 10**9 + 345), Clock)
    assert (got.clock.sec, got.clock.nanosec) == (12, 345)
    for u in (-10.0, 0.0, math.pi, 5e-324):
        assert deserialize_message(force_command_cdr(u), Float64MultiArray).data.tolist() == [u]
        # the same bytes as rclpy's but for its 4 bytes of padding before the data (uninitialised there)
        ours, theirs = force_command_cdr(u), serialize_message(Float64MultiArray(data=[u]))
        assert len(ours) == len(theirs) and ours[:16] == theirs[:16] and ours[20:] == theirs[20:]


def test_a_raw_force_command_is_read_in_place_and_any_other_layout_through_rclpy():
    from dsmfnnc_ros.cdr import float64_array_values, force_command_cdr
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension
    assert float64_array_values(force_command_cdr(-2.5)) == (-2.5,)
    for data in ([1.5], [], [1.0, -2.0, 3.0]):
        assert float64_array_values(serialize_message(Float64MultiArray(data=data))) == tuple(data)
    nan = float64_array_values(serialize_message(Float64MultiArray(data=[math.nan])))
    assert len(nan) == 1 and math.isnan(nan[0])                    # the gate refuses it, not the parser
    labelled = Float64MultiArray(data=[7.0])
    labelled.layout.dim = [MultiArrayDimension(label='force', size=1, stride=1)]
    assert float64_array_values(serialize_message(labelled)) == (7.0,)
    assert float64_array_values(b'\x00\x01\x00\x00garbage') == ()


def test_the_struct_decode_gives_cantools_values_and_other_layouts_fall_back_to_cantools(tmp_path):
    import random
    rng = random.Random(7)
    shipped = FrameMap()
    # a big-endian, scaled encoder (not one struct): cantools decodes it, the bridge sees the same sample
    other = tmp_path / 'scaled.dbc'
    other.write_text(open(default_dbc_path()).read().replace(
        'SG_ wedge_counts : 32|32@1- (1,0)', 'SG_ wedge_counts : 39|32@0- (2,0)'))
    scaled = FrameMap({'dbc_file': str(other)})
    assert all(s._fast is not None for s in (shipped.encoder, shipped.status, shipped.command))
    assert scaled.encoder._fast is None and scaled.status._fast is not None
    for fm in (shipped, scaled):
        for sig in (fm.encoder, fm.status, fm.command):
            for _ in range(500):
                data = bytes(rng.getrandbits(8) for _ in range(sig.length))
                fast, ref = sig.decode_values(data), sig.message.decode(data, decode_choices=False, scaling=True)
                assert fast == ref and [type(v) for v in fast.values()] == [type(ref[k]) for k in fast]
    assert scaled.decode(scaled.encode_encoder(0.0, 1000 / scaled.wedge_counts_per_rad)).wedge_counts == 1000
