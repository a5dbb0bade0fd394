"""
The emulated drive, the bridge's command gate and the emulator's parameters (pure).

The emulated drive's state machine and watchdog, the bridge's command gate, and the emulator's
parameter parsing (pure: explicit times, no bus).
"""
import math

from dsmfnnc_ros.can.bridge_core import CommandGate
from dsmfnnc_ros.can.frames import (
    DRIVE_DISABLED, DRIVE_ENABLED, DRIVE_FAULT, FAULT_COMMAND_TIMEOUT, FAULT_COUNTER_FROZEN,
    FAULT_NONE,
)
from dsmfnnc_ros.can.rig_emulator import DriveModel, load_params, main
from dsmfnnc_ros.params import ParamError
import pytest

pytestmark = [pytest.mark.timeout(30), pytest.mark.offline]   # offline: see conftest.py


def enabled_drive(t_end=0.1, period=0.002):
    d = DriveModel(0.05, 10.0)
    t, c = 0.0, 0
    while t <= t_end:
        d.on_command(t, 2.0, True, c)
        d.update(t)
        t += period
        c = (c + 1) % 256
    return d, t, c


def test_enables_only_on_a_fresh_changing_counter():
    d = DriveModel(0.05, 10.0)
    d.on_command(0.0, 3.0, True, 7)
    assert d.update(0.0) == DRIVE_DISABLED and d.force_n == 0.0        # one frame is not a stream
    d.on_command(0.002, 3.0, True, 7)
    assert d.update(0.002) == DRIVE_DISABLED                           # same counter: not fresh
    d.on_command(0.004, 3.0, True, 8)
    assert d.update(0.004) == DRIVE_ENABLED and d.force_n == 3.0
    d2 = DriveModel(0.05, 10.0)
    d2.on_command(0.0, 3.0, True, 1)
    d2.on_command(0.2, 3.0, True, 2)                                   # previous one too old
    assert d2.update(0.2) == DRIVE_DISABLED


def test_no_command_for_50_ms_disables():
    d, t, _ = enabled_drive()
    last = t - 0.002
    assert d.update(last + 0.049) == DRIVE_ENABLED and d.force_n == 2.0
    assert d.update(last + 0.051) == DRIVE_FAULT
    assert d.fault_code == FAULT_COMMAND_TIMEOUT and d.force_n == 0.0
    assert d.last_trip['since_last_command_s'] == pytest.approx(0.051)


def test_frozen_counter_disables_although_frames_keep_coming():
    d, t, c = enabled_drive()
    frozen = (c - 1) % 256
    for k in range(40):                                  # 80 ms of frames repeating the last counter
        d.on_command(t + 0.002 * k, 9.0, True, frozen)
        d.update(t + 0.002 * k)
    assert d.state == DRIVE_FAULT and d.fault_code == FAULT_COUNTER_FROZEN
    assert d.force_n == 0.0 and d.frozen_frames == 40
    assert d.last_trip['since_last_fresh_s'] <= 0.05 + 0.002 + 1e-9


def test_counter_wrap_is_not_frozen():
    d = DriveModel(0.05, 10.0)
    for k, c in enumerate([253, 254, 255, 0, 1, 2]):
        d.on_command(k * 0.002, 1.0, True, c)
        d.update(k * 0.002)
    assert d.state == DRIVE_ENABLED and d.frozen_frames == 0


def test_fault_latches_until_enable_zero():
    d, t, c = enabled_drive()
    d.update(t + 0.1)
    assert d.state == DRIVE_FAULT
    for k in range(5):                                    # a fresh stream with enable = 1 does not clear it
        d.on_command(t + 0.1 + 0.002 * k, 2.0, True, c + k)
        assert d.update(t + 0.1 + 0.002 * k) == DRIVE_FAULT and d.force_n == 0.0
    d.on_command(t + 0.12, 2.0, False, c + 10)
    assert d.update(t + 0.12) == DRIVE_DISABLED and d.fault_code == FAULT_NONE
    d.on_command(t + 0.122, 2.0, True, c + 11)
    assert d.update(t + 0.122) == DRIVE_ENABLED and d.force_n == 2.0


def test_drive_timing_ages_of_last_command_fresh_and_enable():
    d = DriveModel(0.05, 10.0)
    assert d.timing(1.0) == {'since_last_command_s': None, 'since_last_fresh_s': None, 'since_last_enable_s': None}
    d.on_command(1.0, 2.0, True, 1)
    d.on_command(1.002, 2.0, False, 2)                    # enable 0: a command, fresh, not an enable
    d.on_command(1.004, 2.0, False, 2)                    # same counter: a command, not fresh
    assert d.timing(1.010) == pytest.approx({'since_last_command_s': 0.006, 'since_last_fresh_s': 0.008,
                                             'since_last_enable_s': 0.010})


def test_enable_zero_always_honoured_and_force_saturated():
    d, t, c = enabled_drive()
    d.on_command(t, 50.0, True, c)
    assert d.force_n == 10.0
    d.on_command(t + 0.001, 50.0, False, c)              # even with a repeated counter
    assert d.state == DRIVE_DISABLED and d.force_n == 0.0
    d2, t, c = enabled_drive()
    d2.on_command(t, float('nan'), True, c)
    assert d2.force_n == 2.0                              # a NaN force is not taken


def test_command_gate_stale_and_rearm():
    g = CommandGate(timeout_s=0.05, force_limit_n=10.0)
    assert g.next_frame(0.0) == (0.0, False, 1)                       # nothing received yet
    assert g.accept([4.0], 0.01) == ''
    assert g.next_frame(0.02) == (4.0, True, 2)
    assert g.next_frame(0.0601, DRIVE_ENABLED) == (0.0, False, 3)    # 50.1 ms old: stale
    assert g.counters['stale_events'] == 1
    g.accept([-20.0], 0.07)
    assert g.next_frame(0.071, DRIVE_FAULT) == (0.0, False, 4)       # re-arm a latched drive
    assert g.next_frame(0.072, DRIVE_DISABLED) == (-10.0, True, 5)   # clamped to the limit
    assert g.counters['commands_clamped'] == 1 and g.counters['rearm_frames'] == 1


def test_command_gate_auto_rearm_off_latches_until_rearm():
    g = CommandGate(timeout_s=0.05, force_limit_n=10.0, auto_rearm=False)
    assert g.rearm() == 'no latched fault: nothing to re-arm' and g.counters['rearms'] == 0
    t = 0.0
    for _ in range(5):                                               # normal operation
        g.accept([3.0], t)
        assert g.next_frame(t + 0.001, DRIVE_ENABLED)[:2] == (3.0, True)
        t += 0.002
    g.accept([3.0], t)
    assert g.next_frame(t, DRIVE_FAULT)[:2] == (0.0, False)         # fault: enable 0 clears the drive latch
    assert g.rearm_required and g.counters['faults_seen'] == 1
    for _ in range(100):                                             # drive cleared, commands fresh:
        t += 0.002                                                   # enable stays 0 (no auto re-arm)
        g.accept([3.0], t)
        assert g.next_frame(t, DRIVE_DISABLED)[:2] == (0.0, False)
        assert g.next_frame(t, None)[:2] == (0.0, False)             # a stale DriveStatus does not help
    assert g.counters['rearm_frames'] == 0                           # these are latch frames, not re-arm frames
    assert g.rearm().startswith('re-armed') and not g.rearm_required and g.counters['rearms'] == 1
    assert g.next_frame(t, DRIVE_DISABLED)[:2] == (3.0, True)
    assert g.counters['faults_seen'] == 1
    g.next_frame(t, DRIVE_FAULT)                                     # a second fault latches again
    assert g.rearm_required and g.counters['faults_seen'] == 2
    g.accept([3.0], t + 0.5)
    g.rearm()                                                        # re-armed while the drive still says fault:
    assert g.next_frame(t + 0.5, DRIVE_FAULT)[:2] == (0.0, False)   # enable 0 until it reports cleared,
    assert not g.rearm_required                                      # the same fault does not re-latch
    assert g.next_frame(t + 0.501, DRIVE_DISABLED)[:2] == (3.0, True)


def test_command_gate_auto_rearm_on_enables_after_the_fault_clears():
    g = CommandGate(timeout_s=0.05, force_limit_n=10.0)              # auto_rearm defaults to True
    assert g.auto_rearm
    g.accept([2.0], 0.0)
    assert g.next_frame(0.001, DRIVE_FAULT)[:2] == (0.0, False)
    assert not g.rearm_required and g.counters['faults_seen'] == 1 and g.counters['rearm_frames'] == 1
    assert g.next_frame(0.002, DRIVE_DISABLED)[:2] == (2.0, True)


def test_command_gate_rejects_bad_ros_commands():
    g = CommandGate(0.05, 10.0)
    assert 'expected 1 value' in g.accept([], 0.0)
    assert 'expected 1 value' in g.accept([1.0, 2.0], 0.0)
    assert 'non-finite' in g.accept([math.nan], 0.0)
    assert 'non-finite' in g.accept([math.inf], 0.0)
    assert g.counters['rejected_wrong_length'] == 2 and g.counters['rejected_nonfinite'] == 2
    assert not g.fresh(0.0) and g.next_frame(0.0)[:2] == (0.0, False)


def test_counter_increments_and_wraps_every_frame():
    g = CommandGate(0.05, 10.0)
    seen = [g.next_frame(0.0)[2] for _ in range(300)]
    assert seen[:3] == [1, 2, 3] and seen[254:257] == [255, 0, 1]


def test_emulator_params_cli_and_file(tmp_path):
    f = tmp_path / 'p.yaml'
    f.write_text('rig_emulator:\n  ros__parameters:\n    watchdog_s: 0.04\n    x0: [0.1, 0, 0, 0]\n'
                 '    interface: virtual\n')
    v = load_params(['--channel', 'x', '--ros-args', '--params-file', str(f), '-p', 'encoder_rate_hz:=500',
                     '-p', "log_csv:='/tmp/a.csv'"])
    assert v['watchdog_s'] == 0.04 and v['x0'] == [0.1, 0.0, 0.0, 0.0] and v['interface'] == 'virtual'
    assert v['channel'] == 'x' and v['encoder_rate_hz'] == 500.0 and v['log_csv'] == '/tmp/a.csv'
    with pytest.raises(ParamError, match='watchdog_s'):
        load_params(['--ros-args', '-p', 'watchdog_s:=-1'])
    with pytest.raises(ParamError, match='unknown parameter'):
        load_params(['--ros-args', '-p', 'nope:=1'])
    with pytest.raises(ParamError, match='integer multiple'):
        load_params(['--ros-args', '-p', 'physics_rate_hz:=1500'])
    with pytest.raises(ParamError, match='bus_kwargs'):
        load_params(['--bus-kwargs', '[1, 2'])


def test_emulator_bad_argument_exits_2_with_one_line(capsys):
    assert main(['--ros-args', '-p', 'x0:=[1,2]']) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith('rig_emulator: parameter x0:') and '\n' not in err
    assert main(['--ros-args', '-p', 'plant_params.I:=-1', '-p', 'interface:=virtual']) == 2
    assert 'plant_params' in capsys.readouterr().err


def test_emulator_plant_params_as_in_sim_plant(tmp_path):
    """The rig's plant: ``plant`` has choices, its parameters are ``plant_params.<field>`` as sim_plant's."""
    from dsmfnnc_ros.can.rig_emulator import RigEmulator
    f = tmp_path / 'p.yaml'
    f.write_text('rig_emulator:\n  ros__parameters:\n    interface: virtual\n    plant_params:\n      I: 0.1\n')
    v = load_params(['--ros-args', '--params-file', str(f), '-p', 'plant_params.B:=3', '-p', 'channel:=emu_pp'])
    assert v['plant_params.I'] == 0.1 and v['plant_params.B'] == 3.0
    emu = RigEmulator(v)
    try:
        assert emu.plant.params.I == 0.1 and emu.plant.params.B == 3.0 and emu.plant.params.m == 0.46
    finally:
        emu.link.close()
    with pytest.raises(ParamError, match='not a parameter of plant seesaw_lagrange'):
        load_params(['--ros-args', '-p', 'plant_params.L:=1'])
    assert load_params(['--ros-args', '-p', 'plant:=cart_pole', '-p', 'plant_params.L:=1'])['plant_params.L'] == 1.0
    with pytest.raises(ParamError, match='plant'):
        load_params(['--ros-args', '-p', 'plant:=seesaw'])
