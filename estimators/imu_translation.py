"""IMU-only translation: the band of the base's motion an IMU can follow, by inertial integration.

With no position source, the NED acceleration a = R(q) f + g (q from the IMU-only
``AttitudeEkf``) goes through ``estimators.complementary_highpass.ComplementaryHighpass``:
p̂ = H(s) p with a first-order crossover (its complement never exceeds 1: below the
crossover the plate is left to the drone, never pushed further), two DC zeros far below it
(no offset, no ramp from a constant bias or tilt error), a first-order roll-off above the
motion and a gain per axis. The slow band is left alone on purpose: there the acceleration
error (the attitude's tilt error times g, the bias wander) integrated twice is larger than
the drone's motion (docs/estimators.md, ``delta-companion bench imu-hold``).

Per axis the band's output is further scaled by the Wiener gain of its noise against the
motion it sees, w = max(0, 1 − N/M): N the variance the accelerometer's white noise
(``accel_noise_m_s2_sqrt_hz``) puts into the unit-gain band estimate
(``ComplementaryHighpass.noise_variance``), M that estimate's mean square over the last
``gain_window_s`` (exponential window). Where the motion is below what the estimate's
own noise would add (a calm hover's vertical), the axis is compensated less, down to not
at all; where it is well above, w → 1 and the band is k H as configured. The position
variance reported is the estimate's error from both: (k w)² N + (1 − k w)² max(M − N, 0).

During the first ``settle_s`` the mean acceleration is measured; at its end the filter is
restarted at that mean's steady state, so the constant part of the bias and of the tilt
error at the start never moves the estimate. Estimates are healthy from then on. After a
gap longer than ``max_gap_s`` the filter restarts and settles again.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from drivers.samples import ImuSample
from estimators.attitude_ekf import AttitudeEkf
from estimators.common import (
    GRAVITY_M_S2,
    Estimate,
    EstimatorConfigError,
    UpdateCounters,
    UpdateStatus,
)
from estimators.complementary_highpass import AccelNed, ComplementaryHighpass
from kinematics.transforms import Q_IDENTITY, Vec3, normalize, rotate

__all__ = ["ImuTranslation"]

_BIG_VAR = 1e6
_GAIN_EVERY = 10  # samples between updates of the run-time gain


class ImuTranslation:
    """Fast translation of the body from the IMU alone (``position_kind="highpass"``).

    ``update(ImuSample)`` runs the attitude filter, then one step of the band filter.
    ``estimate_at(t)`` gives the band's displacement/velocity (NED, about a slowly moving
    reference) and the attitude, extrapolated to t. ``crossover_hz``, ``dc_block_hz`` and
    ``gain`` take one value or three (N, E, D); ``ComplementaryHighpass`` says what each
    does. The defaults are the companion's (``companion.control.pose_source``).
    """

    def __init__(
        self,
        *,
        crossover_hz: float | Sequence[float] = (0.5, 0.5, 1.0),
        dc_block_hz: float | Sequence[float] = (0.025, 0.025, 1.0 / 300.0),
        rolloff_hz: float = 8.0,
        gain: float | Sequence[float] = (0.25, 0.25, 0.0),
        accel_noise_m_s2_sqrt_hz: float = 0.002,
        gain_window_s: float = 20.0,
        attitude: AttitudeEkf | None = None,
        q_frd_from_sensor: Sequence[float] = Q_IDENTITY,
        max_gap_s: float = 0.1,
        settle_s: float = 10.0,
    ) -> None:
        self.band = ComplementaryHighpass(
            crossover_hz=crossover_hz,
            dc_block_hz=dc_block_hz,
            rolloff_hz=rolloff_hz,
            gain=gain,
            max_gap_s=max_gap_s,
        )
        if not (math.isfinite(settle_s) and settle_s >= 0.0):
            raise EstimatorConfigError(f"settle_s must be >= 0, got {settle_s!r}")
        if not (math.isfinite(accel_noise_m_s2_sqrt_hz) and accel_noise_m_s2_sqrt_hz >= 0.0):
            raise EstimatorConfigError(
                f"accel_noise_m_s2_sqrt_hz must be >= 0, got {accel_noise_m_s2_sqrt_hz!r}"
            )
        if not (math.isfinite(gain_window_s) and gain_window_s > 0.0):
            raise EstimatorConfigError(f"gain_window_s must be > 0, got {gain_window_s!r}")
        self._gain_window = float(gain_window_s)
        # N per axis: the accelerometer's white noise in the unit-gain band estimate (m²)
        self.noise_var_ned_m2 = tuple(
            self.band.noise_variance(accel_noise_m_s2_sqrt_hz, a) for a in range(3)
        )
        self.crossover_hz = self.band.crossover_hz
        self.dc_block_hz = self.band.dc_block_hz
        self._q_frd_from_sensor = normalize(q_frd_from_sensor)
        self.attitude = (
            attitude if attitude is not None else AttitudeEkf(q_frd_from_sensor=q_frd_from_sensor)
        )
        self._max_gap = float(max_gap_s)
        self._settle = float(settle_s)
        self.counters = UpdateCounters.new()
        self.reset()

    def reset(self) -> None:
        """Restart the band filter and its settling (not the attitude)."""
        self.band.reset()
        self._t_start = math.inf
        self._sum = [0.0, 0.0, 0.0]
        self._n = 0
        self._settled = False
        self._ms = [0.0, 0.0, 0.0]  # M per axis: the unit-gain estimate's mean square (m²)
        self._t_ms = -math.inf
        self._n_gain = 0
        self._pos_var = (0.0, 0.0, 0.0)  # the position variance reported (m², NED)
        self.band.set_scale((0.0, 0.0, 0.0))

    @property
    def stale_after_s(self) -> float:
        """The attitude filter's ``stale_after_s`` (s): estimates are stale after this much
        IMU silence."""
        return self.attitude.stale_after_s

    def set_stale_after_s(self, s: float) -> None:
        """Change the attitude filter's ``stale_after_s`` (``AttitudeEkf.set_stale_after_s``)."""
        self.attitude.set_stale_after_s(s)

    def predict(self, dt_s: float) -> None:
        """Coast the attitude and the band filter (its input held)."""
        self.attitude.predict(dt_s)
        self.band.predict(dt_s)

    def update(self, sample: object) -> UpdateStatus:
        st = self.attitude.update(sample)
        c = self.counters
        if st not in (UpdateStatus.ACCEPTED, UpdateStatus.GATED, UpdateStatus.INITIALISED):
            return c.add(st)
        assert isinstance(sample, ImuSample)
        f = sample.accel_m_s2
        if sample.frame == "imu":
            f = rotate(self._q_frd_from_sensor, f)
        ax, ay, az = rotate(self.attitude.q, f)
        a = (ax, ay, az + GRAVITY_M_S2)  # a = R f + g
        if max(abs(a[0]), abs(a[1]), abs(a[2])) > 50.0:
            a = (0.0, 0.0, 0.0)
        t = sample.t_s
        if self.band.update(AccelNed(t, a)) == UpdateStatus.INITIALISED:
            self.reset()
            self.band.update(AccelNed(t, a))
            self._t_start = t
        if not self._settled:
            self._sum = [s + v for s, v in zip(self._sum, a, strict=True)]
            self._n += 1
            if t - self._t_start >= self._settle:
                self.band.settle_to([s / self._n for s in self._sum])
                self._settled = True
                self._t_ms = t
            return c.add(st)
        self._axis_gain(t)
        return c.add(st)

    def _axis_gain(self, t_s: float) -> None:
        """M ← M + (dt/τ)(u² − M) per axis (u the unit-gain estimate), then w = 1 − N/M;
        every ``_GAIN_EVERY``-th sample (M's window is 20 s: a mean square of every tenth
        sample is the same figure, at a tenth of the cost on the 200 Hz path)."""
        self._n_gain += 1
        if self._n_gain < _GAIN_EVERY:
            return
        self._n_gain = 0
        dt = t_s - self._t_ms
        self._t_ms = t_s
        if not (dt > 0.0):
            return
        al = dt / self._gain_window if dt < self._gain_window else 1.0
        u = self.band.unit_displacement_ned_m
        ms, nv = self._ms, self.noise_var_ned_m2
        m0 = ms[0] + al * (u[0] * u[0] - ms[0])
        m1 = ms[1] + al * (u[1] * u[1] - ms[1])
        m2 = ms[2] + al * (u[2] * u[2] - ms[2])
        self._ms = [m0, m1, m2]
        w0 = 1.0 - nv[0] / m0 if m0 > nv[0] else 0.0
        w1 = 1.0 - nv[1] / m1 if m1 > nv[1] else 0.0
        w2 = 1.0 - nv[2] / m2 if m2 > nv[2] else 0.0
        self.band.set_scale((w0, w1, w2))
        # the estimate's error: its noise at the gain used, and the band's motion it leaves
        k = self.band.gain
        g0, g1, g2 = k[0] * w0, k[1] * w1, k[2] * w2
        self._pos_var = (
            g0 * g0 * nv[0] + (1.0 - g0) ** 2 * (m0 - nv[0] if m0 > nv[0] else 0.0),
            g1 * g1 * nv[1] + (1.0 - g1) ** 2 * (m1 - nv[1] if m1 > nv[1] else 0.0),
            g2 * g2 * nv[2] + (1.0 - g2) ** 2 * (m2 - nv[2] if m2 > nv[2] else 0.0),
        )

    @property
    def world_axis_gain(self) -> Vec3:
        """Per NED axis, 1 where the arm should compensate the plate's motion (tilt part and
        translation), 0 where it should leave the axis to the drone: an axis whose
        translation is not followed (gain 0). There the tilt part's share would be taken out
        alone, and in wind it is anticorrelated with the translation left (vertically: the
        plate's rise with the lean, |b| sin θ₀ Δθ, against the heave), so compensating it
        alone can leave the plate further from the point than the arm off
        (``companion.control.axis_gain``, docs/estimators.md)."""
        k = self.band.gain
        return (1.0 if k[0] > 0.0 else 0.0, 1.0 if k[1] > 0.0 else 0.0, 1.0 if k[2] > 0.0 else 0.0)

    @property
    def axis_gain(self) -> Vec3:
        """w per NED axis: the run-time factor on the band's output (module docstring)."""
        s = self.band.scale
        return (s[0], s[1], s[2])

    def estimate_at(self, t_s: float) -> Estimate:
        att = self.attitude.estimate_at(t_s)
        tb = self.band.t_s
        dt = t_s - tb if math.isfinite(tb) else 0.0
        dt = max(-self._max_gap, min(self._max_gap, dt)) if math.isfinite(dt) else 0.0
        p0, v = self.band.displacement_ned_m, self.band.velocity_ned_m_s
        p = (p0[0] + v[0] * dt, p0[1] + v[1] * dt, p0[2] + v[2] * dt)
        finite = all(math.isfinite(c) for c in (*p, *v))
        if not finite:
            self.reset()
            p = v = (0.0, 0.0, 0.0)
        pv = self._pos_var
        diag = (pv[0], pv[1], pv[2], 1e-2, 1e-2, 1e-2, *att.covariance_diag[6:9])
        return Estimate(
            t_s=att.t_s,
            position_ned_m=p,
            velocity_ned_m_s=v,
            q_ned_from_frd=att.q_ned_from_frd,
            rates_frd_rad_s=att.rates_frd_rad_s,
            covariance_diag=diag if finite else (_BIG_VAR,) * 9,
            age_s=att.age_s,
            stale=att.stale,
            healthy=att.healthy and self._settled and finite,
            position_kind="highpass",
        )
