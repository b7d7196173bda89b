"""The IMU's band filter: its complement's bound, its response as it runs, bias rejection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimators.common import EstimatorConfigError, UpdateStatus
from estimators.complementary_highpass import AccelNed, ComplementaryHighpass

DT_S = 0.005


@pytest.mark.parametrize(
    ("fc", "ratio", "k"), [(0.5, 40.0, 0.5), (0.5, 160.0, 1.0), (0.2, 40.0, 1.0)]
)
def test_complement_stays_within_the_bound_its_dc_zeros_set(fc: float, ratio: float, k: float):
    # |1 − H| ≤ 1 + 2 k f_b / f_c over f_b/100 … Nyquist, for the discrete filter as it runs
    hp = ComplementaryHighpass(crossover_hz=fc, dc_block_hz=fc / ratio, gain=k)
    peak, f_peak = hp.complement_peak(DT_S, n=1500)
    assert peak <= 1.0 + 2.0 * k / ratio + 1e-3
    # the price of the DC zeros is real, and paid below the crossover, not around it
    assert peak > 1.0 + 0.5 * k / ratio
    assert f_peak < fc / 4.0
    # why no setting reaches 1 + 1e-3 without giving up the DC zeros: H's phase falls from
    # 270° at DC (its triple zero) through 180° near f_b, where H is real and negative and
    # |1 − H| = 1 + |H| (docs/estimators.md, "The complement's bound")
    fb = fc / ratio
    h = np.array(hp.responses(list(np.logspace(np.log10(fb / 4), np.log10(fb * 4), 400)), DT_S))
    i = int(np.argmin(np.abs(np.angle(-h))))
    assert abs(np.angle(-h[i])) < 0.02
    assert abs(1.0 - h[i]) > 1.0 + 0.99 * abs(h[i]) > 1.0 + 0.2 * k / ratio


def test_response_is_what_the_filter_does_to_a_sinusoid() -> None:
    # a displacement A sin ωt: feed its acceleration −ω² A sin ωt, fit p̂ = a sin + b cos
    hp = ComplementaryHighpass(crossover_hz=0.5, dc_block_hz=0.5 / 40.0, gain=0.7)
    for f, dt, run_s in ((0.02, 0.02, 120.0), (0.3, DT_S, 60.0), (30.0, DT_S, 60.0)):
        w = 2.0 * math.pi * f
        hp.reset()
        t = np.arange(0.0, run_s, dt)
        out = np.zeros(len(t))
        for i, ti in enumerate(t):
            hp.update(AccelNed(float(ti), (-w * w * 0.01 * math.sin(w * ti), 0.0, 0.0)))
            out[i] = hp.displacement_ned_m[0]
        m = t > run_s - 40.0
        basis = np.stack([np.sin(w * t[m]), np.cos(w * t[m])], axis=1)
        (a, b), *_ = np.linalg.lstsq(basis, out[m], rcond=None)
        got = complex(a, b) / 0.01  # sin → 1, cos → j
        want = hp.response(f, dt)
        assert abs(got - want) < 0.01 * max(abs(want), 0.05), (f, got, want)


def test_constant_bias_no_offset_no_ramp_and_a_new_one_dies_out() -> None:
    fc, fb, k, da = 0.5, 0.5 / 40.0, 0.5, 0.05
    hp = ComplementaryHighpass(crossover_hz=fc, dc_block_hz=fb, gain=k)
    dt = 0.02
    peak, t = 0.0, 0.0
    for i in range(int(30.0 / dt)):  # a bias present from the start: nothing at all
        t = i * dt
        hp.update(AccelNed(t, (0.2, -0.1, da)))
        assert max(abs(c) for c in hp.displacement_ned_m) < 1e-9
    for _ in range(int(12.0 / (2 * math.pi * fb) / dt)):  # a new one: 12 time constants
        t += dt
        hp.update(AccelNed(t, (0.2, -0.1, 2 * da)))
        peak = max(peak, abs(hp.displacement_ned_m[2]))
    # the stated transient: k δa / (e ω_c ω_b), then gone (no offset, no ramp)
    stated = k * da / (math.e * (2 * math.pi * fc) * (2 * math.pi * fb))
    assert 0.7 * stated < peak < 1.1 * stated
    assert abs(hp.displacement_ned_m[2]) < 0.01 * peak
    assert abs(hp.velocity_ned_m_s[2]) < 1e-3 * peak


def test_bad_samples_are_refused_and_bad_settings_named() -> None:
    hp = ComplementaryHighpass()
    assert hp.update(AccelNed(0.0, (0.0, 0.0, 0.0))) == UpdateStatus.INITIALISED
    assert hp.update(AccelNed(0.005, (1.0, 0.0, 0.0))) == UpdateStatus.ACCEPTED
    before = hp.x.copy()
    assert hp.update(AccelNed(0.01, (math.nan, 0.0, 0.0))) == UpdateStatus.REJECTED_NONFINITE
    assert hp.update(AccelNed(0.001, (0.0, 0.0, 0.0))) == UpdateStatus.REJECTED_TIME
    assert hp.update((0.0, 0.0, 0.0)) == UpdateStatus.UNSUPPORTED
    assert np.array_equal(hp.x, before)
    assert hp.update(AccelNed(1.0, (0.0, 0.0, 0.0))) == UpdateStatus.INITIALISED  # a gap
    for kw, name in (
        ({"crossover_hz": 0.0}, "crossover_hz"),
        ({"dc_block_hz": 0.2}, "dc_block_hz"),
        ({"gain": 1.5}, "gain"),
        ({"gain": (1.0, 1.0)}, "gain"),
        ({"rolloff_hz": math.inf}, "rolloff_hz"),
    ):
        with pytest.raises(EstimatorConfigError, match=name):
            ComplementaryHighpass(**kw)  # type: ignore[arg-type]
