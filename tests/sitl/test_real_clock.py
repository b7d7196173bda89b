"""sitl.real.clock: the FC clock on the host's from TIMESYNC round trips (the real-SITL
harness scores against truth stamped on the FC's clock)."""

from __future__ import annotations

import numpy as np
import pytest

from sitl.real.clock import ClockFitError, fit_clock


def _exchanges(rate_fc_per_host: float, n: int, seed: int) -> tuple[np.ndarray, ...]:
    """Requests every 0.2 s; the FC reads its clock after a one-way delay of 0.2–1 ms, the
    answer comes back after another; one in five round trips is delayed 5–40 ms (a busy
    lockstep step), on either leg."""
    rng = np.random.default_rng(seed)
    send = 100.0 + 0.2 * np.arange(n)
    up = rng.uniform(0.2e-3, 1e-3, n)
    down = rng.uniform(0.2e-3, 1e-3, n)
    slow = rng.random(n) < 0.2
    extra = rng.uniform(5e-3, 40e-3, n)
    leg = rng.random(n) < 0.5
    up = up + np.where(slow & leg, extra, 0.0)
    down = down + np.where(slow & ~leg, extra, 0.0)
    t_read = send + up
    fc = 7.0 + rate_fc_per_host * (t_read - 100.0)
    return send, t_read + down, fc, t_read


@pytest.mark.parametrize("rate", [0.99, 1.0 - 150e-6, 1.0 + 200e-6])
def test_fit_follows_the_clock_rate_within_a_millisecond(rate: float) -> None:
    send, recv, fc, t_read = _exchanges(rate, 1500, seed=3)  # 5 minutes
    m = fit_clock(send, recv, fc)
    assert abs(m.rate - 1.0 / rate) < 20e-6
    err = m.to_host(fc) - t_read
    assert np.abs(err).max() < 1e-3
    # an offset-only map (the quickest round trip) is off by up to 3 s at 1 % after 5 min
    i = int(np.argmin(recv - send))
    offset_only = fc + (0.5 * (send[i] + recv[i]) - fc[i])
    assert np.abs(offset_only - t_read).max() > 10 * np.abs(err).max()


def test_fit_needs_eight_answers() -> None:
    send, recv, fc, _ = _exchanges(1.0, 7, seed=1)
    with pytest.raises(ClockFitError, match="at least 8"):
        fit_clock(send, recv, fc)


def test_knots_follow_a_lockstep_rate_change_that_a_line_cannot() -> None:
    """A lockstep FC clock whose pace drops from 0.99 to 0.975 of the host's a minute into
    the run (its simulator loaded), and late answers while it boots: the piecewise map
    stays within a millisecond but near the knee."""
    send, recv, _, t_read = _exchanges(0.99, 600, seed=5)
    k = 160.0
    fc = 7.0 + np.where(t_read < k, 0.99 * (t_read - 100.0), 0.99 * 60.0 + 0.975 * (t_read - k))
    recv[:10] += 0.5  # boot: answers held back
    line = fit_clock(send, recv, fc)
    m = fit_clock(send, recv, fc, knot_s=2.0)
    err_line = np.abs(line.to_host(fc[10:]) - t_read[10:])
    err = np.abs(m.to_host(fc[10:]) - t_read[10:])
    assert err_line.max() > 0.1
    assert np.median(err) < 0.5e-3
    assert err.max() < 10e-3
    assert m.knot_dev_max_ms > 100.0
    np.testing.assert_allclose(m.to_fc(m.to_host(fc)), fc, atol=1e-6)
