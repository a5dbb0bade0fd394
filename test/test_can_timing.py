"""Filtered differentiator and the frame-clock -> host-clock map (pure)."""
import math
import random

from dsmfnnc_ros.can.timing import ClockMap, FilteredDifferentiator
import pytest

pytestmark = pytest.mark.timeout(30)


def test_ramp_tracked_without_lag_on_jittery_timestamps():
    f = FilteredDifferentiator(40.0)
    rng = random.Random(1)
    t, v = 0.0, None
    for _ in range(500):
        t += 0.001 * rng.uniform(0.5, 1.5)
        v = f.update(t, 0.3 * t)
    assert v == pytest.approx(0.3, rel=1e-6)


def test_quantisation_noise_is_filtered():
    """Cart encoder (20000 counts/m) at 1 kHz: raw differences jump by 0.05 m/s per count."""
    q = 1 / 20000
    f = FilteredDifferentiator(40.0)
    errs = []
    for k in range(3000):
        t = k * 0.001
        x = 0.05 * math.sin(2 * math.pi * 0.5 * t)
        v = f.update(t, round(x / q) * q)
        if k > 500:
            errs.append(v - 0.05 * 2 * math.pi * 0.5 * math.cos(2 * math.pi * 0.5 * t))
    rms = math.sqrt(sum(e * e for e in errs) / len(errs))
    assert rms < 0.005             # 10x below one count per sample
    assert max(abs(e) for e in errs) < 0.02


def test_delay_in_control_band_is_about_two_over_omega():
    """
    Check the velocity estimate in the loop's band: delay and amplitude.

    At 0.5-5 Hz (the loop's band) the estimate is the true velocity delayed by ~2/(2 pi bw) = 8 ms
    at 40 Hz, with the amplitude kept within 2 %.
    """
    f = FilteredDifferentiator(40.0)
    for hz in (0.5, 2.0, 5.0):
        f.reset()
        w = 2 * math.pi * hz
        vs = [f.update(k * 0.001, math.sin(w * k * 0.001)) for k in range(4000)]

        def sq(tau):
            return sum((vs[k] - w * math.cos(w * (k * 0.001 - tau))) ** 2 for k in range(2000, 4000))
        tau = min((i * 0.0005 for i in range(40)), key=sq)
        assert 0.005 <= tau <= 0.009
        assert max(vs[2000:]) / w == pytest.approx(1.0, abs=0.02)


def test_repeated_timestamp_ignored_and_gap_restarts():
    f = FilteredDifferentiator(40.0, reset_gap_s=0.1)
    for k in range(100):
        f.update(k * 0.001, k * 0.001)
    v = f.v
    assert f.update(0.099, 123.0) == v and f.ignored == 1        # same timestamp: ignored
    assert f.update(0.05, 0.0) == v and f.ignored == 2           # older: ignored
    assert f.update(1.0, 5.0) == 0.0 and f.restarts == 1         # 0.9 s gap: restart, no spike
    assert f.update(1.001, 5.0) == pytest.approx(0.0)


def test_bad_construction():
    with pytest.raises(ValueError, match='bandwidth_hz'):
        FilteredDifferentiator(0.0)
    with pytest.raises(ValueError, match='reset_gap_s'):
        FilteredDifferentiator(10.0, float('nan'))


def test_clock_map_uses_fastest_frame():
    """Device clock starts at 0; arrival = host time with 1..5 ms random latency."""
    cm = ClockMap()
    rng = random.Random(2)
    host0 = 1.7e9
    errs = []
    for k in range(2000):
        dev = k * 0.001
        arrival = host0 + dev + 0.001 + rng.uniform(0, 0.004)
        errs.append(cm.stamp(dev, arrival) - (host0 + dev))
    assert all(0.0 <= e <= 0.005 for e in errs)
    assert max(errs[200:]) < 0.0012                        # converged to the minimum latency (1 ms)
    # a delayed frame is stamped with its measurement time, not its arrival
    assert cm.stamp(2.0, host0 + 2.0 + 0.040) == pytest.approx(host0 + 2.0 + 0.001, abs=0.0005)


def test_differentiator_restarts_when_the_device_clock_goes_back():
    """
    Check a rig restart (clock set back) restarts the filter.

    A rig restart sets its clock back: the filter restarts instead of ignoring every sample until the
    clock passes the old value (the velocity would stay frozen meanwhile).
    """
    f = FilteredDifferentiator(40.0, reset_gap_s=0.1)
    for k in range(100):
        f.update(500.0 + k * 0.001, 0.002 * k)                   # 2 m/s at t = 500 s
    assert f.update(0.01, 0.5) == 0.0 and f.restarts == 1        # back to t = 0.01 s
    v = [f.update(0.01 + k * 0.001, 0.5 - 0.001 * k) for k in range(1, 200)]
    assert v[-1] == pytest.approx(-1.0, rel=0.02) and f.ignored == 0


def test_clock_map_restarts_on_jump():
    cm = ClockMap(jump_s=0.5)
    cm.stamp(10.0, 1000.0)
    assert cm.stamp(0.0, 1001.0) == pytest.approx(1001.0)      # device restarted its clock
    assert cm.restarts == 1


def test_encoder_pipeline_flags_a_backlog_after_a_reconnect_as_late_but_keeps_the_velocity():
    """
    Check frames that queued while the bridge was away.

    Frames that queued (in a tty or an adapter) while the bridge was away arrive in a burst: their
    age at arrival is the backlog's length, they must not be published as the current state, and the
    first frames that travel normally again are not late.
    """
    from dsmfnnc_ros.can.bridge_core import EncoderPipeline
    from dsmfnnc_ros.can.frames import EncoderSample
    p = EncoderPipeline(40.0, 0.1, max_age_s=0.03)
    v = 0.1                                           # cart at 0.1 m/s, wedge still
    host0, latency = 1000.0, 0.0015
    for k in range(200):                              # steady flow: 1 kHz, 1.5 ms transport latency
        t = k * 1e-3
        p.update(EncoderSample(0, 0, v * t, 0.0, t), host0 + t + latency)
        assert not p.is_late()
    assert p.take_age_max() < 1e-3
    # the link was down from t = 0.2 s; on reconnect at t = 0.5 s, 200 ms of frames (0.3..0.5 s) are
    # read in a burst, 0.1 ms apart: frame i is 200 - 0.9 i ms old when it arrives
    burst = [0.3 + k * 1e-3 for k in range(200)]
    late = []
    for i, t in enumerate(burst):
        _, x, xd, _, _ = p.update(EncoderSample(0, 0, v * t, 0.0, t), host0 + 0.5 + latency + i * 1e-4)
        late.append(p.is_late())
    assert all(late[:180]) and not any(late[190:])    # 38 ms and older are late, 29 ms and newer not
    # (the boundary moves by the clock map's slow creep toward the burst's larger arrival offsets)
    assert xd == pytest.approx(v, rel=0.05)           # the velocity kept tracking through the burst
    for k in range(1, 20):
        t = 0.5 + k * 1e-3
        p.update(EncoderSample(0, 0, v * t, 0.0, t), host0 + t + latency)
        assert not p.is_late()
    assert p.late == sum(late) and p.take_age_max() == pytest.approx(0.2, abs=0.005)
    off = EncoderPipeline(40.0, 0.1, max_age_s=0.0)   # 0 disables the check
    off.update(EncoderSample(0, 0, 0.0, 0.0, 0.0), 5.0)
    off.update(EncoderSample(0, 0, 0.0, 0.0, 0.001), 10.0)
    assert not off.is_late()


def test_fixed_rate_paces_drops_a_long_lag_and_stops_at_once():
    import threading
    import time

    from dsmfnnc_ros.can.timing import FixedRate
    stop = threading.Event()
    rate = FixedRate(0.005, stop)
    t0 = time.monotonic()
    for _ in range(20):
        assert rate.wait()
    assert 0.095 <= time.monotonic() - t0 < 0.3 and rate.overruns == 0
    time.sleep(0.15)                                  # the loop was not scheduled for 150 ms
    assert rate.wait() and rate.overruns == 1         # the lost time is dropped, not raced through
    t1 = time.monotonic()
    assert rate.wait() and time.monotonic() - t1 >= 0.004
    threading.Timer(0.02, stop.set).start()
    slow = FixedRate(10.0, stop)
    t2 = time.monotonic()
    assert slow.wait() is False and time.monotonic() - t2 < 1.0
