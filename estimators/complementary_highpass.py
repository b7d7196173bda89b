"""The band of the base's translation an IMU can give: NED acceleration in, displacement out.

Per axis the displacement estimate is p̂ = H(s) p, computed from the acceleration a = s² p
(NED, gravity removed) as p̂ = F(s) a with F = H / s² and::

    H(s) = k · s/(s + ω_c) · (s/(s + ω_b))² · ω_u/(s + ω_u)

- ``crossover_hz`` f_c: a first-order crossover. Its complement 1 − s/(s + ω_c) =
  ω_c/(s + ω_c) never exceeds 1 in magnitude: below f_c the plate is left where the
  drone puts it (no compensation), never pushed further.
- ``dc_block_hz`` f_b ≪ f_c: two more zeros at DC, so a constant accelerometer bias or tilt
  error gives neither an offset nor a ramp (H has a triple zero: F(0) = 0). No stable
  filter with a double zero at DC keeps |1 − H| ≤ 1 everywhere (near s = 0 in the right
  half-plane 1 − H ≈ 1 − c s², which exceeds 1 in modulus for arg s > 45°, and by the
  maximum principle so does its boundary value); the excess is set by f_b / f_c and is
  measured on the discrete filter by ``complement_peak`` (≈ 1 % at f_b / f_c = 1/160).
  What it trades: a step δa of the acceleration error (a tilt change, a new bias) puts
  ≈ k δa / (e ω_c ω_b) into p̂ at t ≈ 1/ω_b, decaying over a few 1/ω_b.
- ``rolloff_hz`` f_u: a first-order roll-off above the motion (its complement
  s/(s + ω_u) is also bounded by 1): the accelerometer's white noise, integrated, is
  larger than the drone's motion above ~5 Hz.
- ``gain`` k ∈ [0, 1] per axis: how much of the band to compensate. |1 − k H| is
  between 1 − k and 1 where H is real and near 1; k < 1 where the estimate's own error
  is comparable with the motion (the horizontal axes, whose acceleration carries the
  attitude's tilt error times g).
- ``set_scale(w)``: a further factor w ∈ [0, 1] per axis on the outputs, set at run time
  (``estimators.imu_translation``: the Wiener gain of the estimate's noise against the
  motion); H above is at w = 1, and w H keeps every bound of k H.
  ``unit_displacement_ned_m`` is the estimate at k w = 1 (the same state), and
  ``noise_variance(density)`` the variance the accelerometer's white noise puts into it.

Per axis the filter is the 4-state system F(s) = k ω_u s / D(s), D the product of the
denominators, in controllable canonical form (filterpy's names: state ``x``, 4 × 3, one
column per NED axis; ``matrices(dt_s)`` the transition F and input B of an interval),
discretised exactly for an input held over the interval (zero-order hold from
expm([[A, B], [0, 0]] dt)), the input over an interval being the mean of the samples at its
ends (a trapezoid: held at the older sample instead, the half-sample lag turns H's phase past
−90° near the Nyquist and |1 − H| rises to 1 + f_u/f_Nyquist there).
On the first sample (and after a gap) the state is set to the steady state of that input:
a constant input then gives p̂ = 0 from the start, with no transient.
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from estimators.common import EstimatorConfigError, UpdateStatus
from kinematics.transforms import Vec3

__all__ = ["AccelNed", "ComplementaryHighpass", "denominator"]

F64 = NDArray[np.float64]
_N = 4


@dataclass(frozen=True, slots=True)
class AccelNed:
    """The base's acceleration (NED, m/s², gravity removed) at ``t_s`` (local clock)."""

    t_s: float
    accel_ned_m_s2: Vec3


def denominator(crossover_hz: float, dc_block_hz: float, rolloff_hz: float) -> F64:
    """Coefficients (highest power first, monic) of D(s) = (s + ω_c)(s + ω_b)²(s + ω_u)."""
    wc, wb, wu = (2.0 * math.pi * f for f in (crossover_hz, dc_block_hz, rolloff_hz))
    return np.asarray(np.poly([-wc, -wb, -wb, -wu]).real, dtype=np.float64)


def _continuous(d: F64, k: float, wu: float) -> tuple[F64, F64, F64]:
    """(A, b, c) of F(s) = k ω_u s / D(s), controllable canonical form: x₁' = x₂, x₂' = x₃,
    x₃' = x₄, x₄' = −d₀x₁ − d₁x₂ − d₂x₃ − d₃x₄ + a, output k ω_u x₂."""
    a = np.zeros((_N, _N))
    for i in range(_N - 1):
        a[i, i + 1] = 1.0
    a[_N - 1, :] = -d[::-1][:_N]  # d₀ … d₃ from the monic polynomial (d[0] = 1)
    b = np.zeros(_N)
    b[_N - 1] = 1.0
    c = np.zeros(_N)
    c[1] = k * wu
    return a, b, c


def _zoh(a: F64, b: F64, dt_s: float) -> tuple[F64, F64]:
    from scipy.linalg import expm

    m = np.zeros((_N + 1, _N + 1))
    m[:_N, :_N] = a
    m[:_N, _N] = b
    e = expm(m * dt_s)
    return np.asarray(e[:_N, :_N], dtype=np.float64), np.asarray(e[:_N, _N], dtype=np.float64)


def _three(v: float | Sequence[float]) -> list[float]:
    return [float(v)] * 3 if isinstance(v, int | float) else list(v)


def _check(name: str, v: float, lo: float, hi: float) -> float:
    if not (math.isfinite(v) and lo < v < hi):
        raise EstimatorConfigError(f"{name} must be in ({lo:g}, {hi:g}) Hz, got {v!r}")
    return float(v)


class ComplementaryHighpass:
    """p̂ = H(s) p per NED axis from the acceleration (module docstring).

    ``crossover_hz``, ``dc_block_hz`` and ``gain`` are per NED axis (a number applies to all
    three); f_b at most f_c / 4.
    ``update(AccelNed)`` advances to the sample's time with the mean of the previous and the
    new acceleration, then holds the new one; ``predict(dt_s)`` advances by dt_s with the
    held input; ``displacement_ned_m`` / ``velocity_ned_m_s`` are the outputs at the state's time.
    """

    def __init__(
        self,
        *,
        crossover_hz: float | Sequence[float] = 0.5,
        dc_block_hz: float | Sequence[float] = 0.025,
        rolloff_hz: float = 8.0,
        gain: float | Sequence[float] = 1.0,
        max_gap_s: float = 0.1,
    ) -> None:
        fc, fb, kk = (_three(v) for v in (crossover_hz, dc_block_hz, gain))
        if len(fc) != 3 or len(fb) != 3 or len(kk) != 3:
            raise EstimatorConfigError(
                "crossover_hz, dc_block_hz and gain take one value or three (N, E, D)"
            )
        self.rolloff_hz = _check("rolloff_hz", rolloff_hz, 0.0, 100.0)
        self.crossover_hz = tuple(_check("crossover_hz", f, 0.0, self.rolloff_hz) for f in fc)
        self.dc_block_hz = tuple(
            _check("dc_block_hz", b, 0.0, c / 4.0)
            for b, c in zip(fb, self.crossover_hz, strict=True)
        )
        for g in kk:
            if not (math.isfinite(g) and 0.0 <= g <= 1.0):
                raise EstimatorConfigError(f"gain must be in [0, 1], got {g!r}")
        self.gain = tuple(float(g) for g in kk)
        if not (math.isfinite(max_gap_s) and max_gap_s > 0.0):
            raise EstimatorConfigError(f"max_gap_s must be > 0, got {max_gap_s!r}")
        self.max_gap_s = float(max_gap_s)
        wu = 2.0 * math.pi * self.rolloff_hz
        self._sys = [
            _continuous(denominator(f, b, self.rolloff_hz), g, wu)
            for f, b, g in zip(self.crossover_hz, self.dc_block_hz, self.gain, strict=True)
        ]
        self._c = [float(c[1]) for _, _, c in self._sys]  # the output k ω_u x₂
        self._wu = wu
        self.scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
        self._cs = list(self._c)  # k ω_u w: the outputs' factor at the current scale
        self._cache: dict[int, list[tuple[list[float], list[float]]]] = {}
        self.reset()

    def reset(self) -> None:
        """Forget the state: the next sample starts the filter again."""
        self._x = [[0.0] * _N for _ in range(3)]  # per axis: plain floats, the 200 Hz path
        self.t_s = -math.inf
        self._u = [0.0, 0.0, 0.0]

    @property
    def x(self) -> F64:
        """The state, 4 × 3 (a copy: one column per NED axis)."""
        return np.array(self._x, dtype=np.float64).T

    @property
    def u(self) -> F64:
        """The acceleration held over the next interval (NED, m/s²)."""
        return np.array(self._u, dtype=np.float64)

    def matrices(self, dt_s: float) -> list[tuple[list[float], list[float]]]:
        """Per axis (F row-major, B) of an interval of dt_s (10 µs bins, cached)."""
        key = int(round(dt_s * 1e5))
        m = self._cache.get(key)
        if m is None:
            m = []
            for a, b, _ in self._sys:
                f, bd = _zoh(a, b, key * 1e-5)
                m.append(([float(c) for c in f.ravel()], [float(c) for c in bd]))
            if len(self._cache) < 256:
                self._cache[key] = m
        return m

    def _advance(self, dt_s: float, u: Sequence[float]) -> None:
        xs = self._x
        for i, (f, b) in enumerate(self.matrices(dt_s)):
            x0, x1, x2, x3 = xs[i]
            ui = u[i]
            xs[i] = [
                f[0] * x0 + f[1] * x1 + f[2] * x2 + f[3] * x3 + b[0] * ui,
                f[4] * x0 + f[5] * x1 + f[6] * x2 + f[7] * x3 + b[1] * ui,
                f[8] * x0 + f[9] * x1 + f[10] * x2 + f[11] * x3 + b[2] * ui,
                f[12] * x0 + f[13] * x1 + f[14] * x2 + f[15] * x3 + b[3] * ui,
            ]

    def predict(self, dt_s: float) -> None:
        """Advance by dt_s with the held acceleration."""
        if not (math.isfinite(dt_s) and dt_s > 0.0) or not math.isfinite(self.t_s):
            return
        self._advance(dt_s, self._u)
        self.t_s += dt_s

    def update(self, sample: object) -> UpdateStatus:
        """Take one acceleration sample (``AccelNed``)."""
        if not isinstance(sample, AccelNed):
            return UpdateStatus.UNSUPPORTED
        a = sample.accel_ned_m_s2
        if not (len(a) == 3 and math.isfinite(a[0] + a[1] + a[2] + sample.t_s)):
            return UpdateStatus.REJECTED_NONFINITE  # (a sum of finite floats is finite)
        dt = sample.t_s - self.t_s
        if not math.isfinite(dt) or dt > self.max_gap_s:
            self._steady(a)
            self.t_s = sample.t_s
            return UpdateStatus.INITIALISED
        if dt < 0.0:
            return UpdateStatus.REJECTED_TIME
        new = [a[0], a[1], a[2]]
        if dt > 0.0:
            # the interval's mean (a trapezoid): no half-sample lag
            u = self._u
            self._advance(dt, (0.5 * (u[0] + a[0]), 0.5 * (u[1] + a[1]), 0.5 * (u[2] + a[2])))
        self.t_s = sample.t_s
        self._u = new
        return UpdateStatus.ACCEPTED

    def _steady(self, a: Sequence[float]) -> None:
        """The state a constant input a has settled to: only the first state is not zero
        (x₄' = −d₀x₁ + a = 0 with x₂ = x₃ = x₄ = 0), and the output k ω_u x₂ is zero."""
        self._u = [float(a[0]), float(a[1]), float(a[2])]
        self._x = [
            [self._u[i] / -m[_N - 1, 0], 0.0, 0.0, 0.0] for i, (m, _, _) in enumerate(self._sys)
        ]

    def settle_to(self, a_mean: Sequence[float]) -> None:
        """Restart at the steady state of ``a_mean`` (the mean acceleration of a settling
        window) keeping the time and the held input: the window's constant part no longer
        moves p̂."""
        t, u = self.t_s, self._u
        self._steady(a_mean)
        self.t_s, self._u = t, u

    def set_scale(self, w: Sequence[float]) -> None:
        """The outputs' run-time factor per axis (each clipped to [0, 1])."""
        w0, w1, w2 = w  # plain code: this runs every 200 Hz tick
        w0 = 0.0 if not w0 > 0.0 else (1.0 if w0 > 1.0 else float(w0))  # NaN → 0
        w1 = 0.0 if not w1 > 0.0 else (1.0 if w1 > 1.0 else float(w1))
        w2 = 0.0 if not w2 > 0.0 else (1.0 if w2 > 1.0 else float(w2))
        self.scale = (w0, w1, w2)
        c = self._c
        self._cs = [c[0] * w0, c[1] * w1, c[2] * w2]

    @property
    def displacement_ned_m(self) -> Vec3:
        c = self._cs
        return (c[0] * self._x[0][1], c[1] * self._x[1][1], c[2] * self._x[2][1])

    @property
    def velocity_ned_m_s(self) -> Vec3:
        c = self._cs
        return (c[0] * self._x[0][2], c[1] * self._x[1][2], c[2] * self._x[2][2])

    @property
    def unit_displacement_ned_m(self) -> Vec3:
        """The displacement at k w = 1 (NED, m): the band of the motion the filter sees."""
        wu = self._wu
        return (wu * self._x[0][1], wu * self._x[1][1], wu * self._x[2][1])

    def noise_variance(self, density_m_s2_sqrt_hz: float, axis: int = 0) -> float:
        """The variance (m²) that white acceleration noise of one-sided density
        ``density_m_s2_sqrt_hz`` (m/s²/√Hz) puts into ``unit_displacement_ned_m``:
        σ² ∫₀^∞ |F₁(j2πf)|² df, F₁ = H/s² at k = 1 (continuous filter; log-grid trapezoid
        from f_b/1000 to 100 f_u)."""
        a, b, _ = self._sys[axis]
        c1 = np.eye(_N)[1] * self._wu
        f = np.logspace(
            math.log10(self.dc_block_hz[axis] / 1000.0), math.log10(100.0 * self.rolloff_hz), 3000
        )
        mag2 = np.empty_like(f)
        for i, fr in enumerate(f):
            g = c1 @ np.linalg.solve(2j * math.pi * fr * np.eye(_N) - a, b)
            mag2[i] = abs(g) ** 2
        integral = float(np.sum(0.5 * (mag2[1:] + mag2[:-1]) * np.diff(f)))
        return density_m_s2_sqrt_hz**2 * integral

    def response(self, f_hz: float, dt_s: float, axis: int = 0) -> complex:
        """H of the discrete filter as it runs at a sample interval dt_s, at f_hz: the
        displacement estimate over the true displacement for a sinusoid, the acceleration
        sampled every dt_s, the mean of two samples held over the interval between them
        (p̂ = c (zI − F)⁻¹ B (1 + z)/2 · (−ω²) p; exact for the filter, the sampling of the
        acceleration counted as ideal)."""
        return self.responses([f_hz], dt_s, axis)[0]

    def responses(self, f_hz: Sequence[float], dt_s: float, axis: int = 0) -> list[complex]:
        """``response`` at each of f_hz."""
        a, b0, c = self._sys[axis]
        f, b = _zoh(a, b0, dt_s)
        out = []
        for fr in f_hz:
            w = 2.0 * math.pi * fr
            z = cmath.exp(1j * w * dt_s)
            g = c @ np.linalg.solve(z * np.eye(_N) - f, b) * (1.0 + z) / 2.0
            out.append(complex(g * (-(w * w))))
        return out

    def complement_peak(self, dt_s: float, axis: int = 0, n: int = 4000) -> tuple[float, float]:
        """(max |1 − H|, its frequency Hz) over a log grid from f_b/100 to the Nyquist."""
        lo, hi = math.log10(self.dc_block_hz[axis] / 100.0), math.log10(0.5 / dt_s)
        fs = [10.0 ** (lo + (hi - lo) * j / (n - 1)) for j in range(n)]
        mags = [abs(1.0 - h) for h in self.responses(fs, dt_s, axis)]
        j = int(np.argmax(mags))
        return mags[j], fs[j]
