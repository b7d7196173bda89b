"""TimesyncEstimator: offset from round trips, minimum-RTT filtering, resets."""

from __future__ import annotations

import random

import pytest

from drivers.mavlink.timesync import TimesyncEstimator

OFFSET_NS = 7_000_000_123  # remote − local


def _exchange(est, t0, up_ns, down_ns):
    """A round trip with one-way delays up/down; the remote stamps at arrival."""
    tc1 = t0 + up_ns + OFFSET_NS
    return est.add_exchange(t0, tc1, t0 + up_ns + down_ns)


def test_symmetric_delay_gives_exact_offset():
    est = TimesyncEstimator()
    assert est.estimate is None and est.remote_to_local_ns(5) is None
    assert _exchange(est, 1_000_000, 200_000, 200_000)
    e = est.estimate
    assert e.offset_ns == pytest.approx(OFFSET_NS)
    assert e.uncertainty_ns == pytest.approx(200_000)
    assert est.remote_to_local_ns(OFFSET_NS + 5_000) == pytest.approx(5_000)


def test_queueing_jitter_is_filtered_by_round_trip():
    """One clean exchange among queued ones (up to 20 ms on either leg) decides the offset."""
    rng = random.Random(1)
    est = TimesyncEstimator(window=32)
    t0 = 0
    for _ in range(40):
        t0 += 100_000_000
        # base 100 µs each way, plus queueing of up to 20 ms on either leg
        _exchange(est, t0, 100_000 + rng.randrange(20_000_000), 100_000 + rng.randrange(20_000_000))
    _exchange(est, t0 + 100_000_000, 100_000, 100_000)  # one clean exchange
    e = est.estimate
    assert abs(est.remote_to_local_ns(OFFSET_NS + t0) - t0) < 20_000
    assert e.rtt_ns == 200_000 and abs(e.offset_at_ns(t0) - OFFSET_NS) <= e.uncertainty_ns


def test_error_stays_within_reported_uncertainty():
    rng = random.Random(2)
    for _ in range(50):
        est = TimesyncEstimator(window=8)
        for k in range(8):
            _exchange(est, k * 10**8, rng.randrange(10**7), rng.randrange(10**7))
        e = est.estimate
        assert abs(e.offset_ns - OFFSET_NS) <= e.uncertainty_ns + 1


def test_rejects_negative_and_too_long_round_trips():
    est = TimesyncEstimator(max_rtt_ns=10_000_000)
    assert not est.add_exchange(100, OFFSET_NS, 50)  # ends before it started
    assert not _exchange(est, 0, 6_000_000, 6_000_000)
    assert not est.add_exchange(0, 0, 10)  # tc1 = 0 is a request, not an answer
    assert est.estimate is None


def test_remote_reboot_resets_window():
    est = TimesyncEstimator(window=16)
    for k in range(5):
        _exchange(est, k * 10**8, 50_000, 50_000)
    t0 = 10**9
    # the remote rebooted: its clock now reads ~0 — a jump of seconds
    est.add_exchange(t0, 1_000_000, t0 + 2_000_000)
    e = est.estimate
    assert e.n_samples == 1
    assert e.offset_ns == pytest.approx(1_000_000 - (t0 + 1_000_000))


def test_window_must_be_positive():
    with pytest.raises(ValueError):
        TimesyncEstimator(window=0)


def _drifting(est, t0, rate, up_ns, down_ns, offset_ns=OFFSET_NS):
    """A round trip to a remote clock running at ``rate`` × ours; stamps on arrival."""
    t_rx = t0 + up_ns
    tc1 = int(offset_ns + t_rx * rate)
    return est.add_exchange(t0, tc1, t_rx + down_ns)


@pytest.mark.parametrize("rate", [1 - 200e-6, 1 + 200e-6, 0.99, 1.01])
def test_rate_error_is_estimated_and_outliers_ignored(rate):
    """Offset AND skew: a remote clock off by ±200 ppm or 1 % (PX4 lockstep at 0.99 ×),
    loopback-like round trips (100–300 µs) with one in four delayed by up to 30 ms. The
    mapped time of a stamp taken 1 s after the last exchange is within 50 µs of the truth;
    the old minimum-RTT filter is off by several ms at 200 ppm."""
    rng = random.Random(int(rate * 1e6))
    est = TimesyncEstimator()
    t0 = 10**15  # a monotonic clock days after boot
    for k in range(60):
        t0 += 1_000_000_000 if k >= 5 else 100_000_000
        slow = rng.random() < 0.25
        up = 50_000 + rng.randrange(100_000) + (rng.randrange(30_000_000) if slow else 0)
        _drifting(est, t0, rate, up, 50_000 + rng.randrange(100_000))
    t_true = t0 + 1_000_000_000
    remote = OFFSET_NS + t_true * rate
    assert abs(est.remote_to_local_ns(remote) - t_true) < 50_000
    assert est.estimate.skew == pytest.approx(rate - 1, abs=2e-6)
    # the mapping's inverse agrees with offset_at_ns
    e = est.estimate
    assert abs(e.offset_at_ns(t_true) - (remote - t_true)) < 50_000 * rate


def test_slope_rests_on_the_whole_window_not_an_early_burst():
    """The first exchanges (10 Hz, while the loop is quiet) have the shortest round trips of
    all but span 0.4 s; the later ones (a loaded machine: 3–5 ms) span 20 s. The slope from
    the early burst alone would be ~100 ppm off; taken per quarter of the window it is not."""
    rng = random.Random(7)
    est = TimesyncEstimator()
    rate = 1.005
    t0 = 10**12
    for k in range(5):  # ±50 µs of asymmetry in the burst
        t0 += 100_000_000
        _drifting(est, t0, rate, 50_000 + (50_000 if k == 4 else 0), 50_000)
    for _ in range(40):
        t0 += 500_000_000
        rtt = 3_000_000 + rng.randrange(2_000_000)
        up = rng.randrange(rtt // 3, 2 * rtt // 3)
        _drifting(est, t0, rate, up, rtt - up)
    t_true = t0 + 1_000_000_000
    assert abs(est.remote_to_local_ns(OFFSET_NS + t_true * rate) - t_true) < 500_000


@pytest.mark.slow
def test_bench_timesync_bad_duration_is_one_line_exit_2():
    import subprocess
    import sys

    p = subprocess.run(
        [sys.executable, "-m", "companion", "bench", "timesync", "--duration", "0"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "--duration" in p.stderr
