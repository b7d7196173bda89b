"""Pose filter: position/velocity in NED from delayed pose samples, driven by IMU acceleration.

Translation: the Kalman filter of ``estimators._pv_core`` (x = (p, v) NED; its fast core
``FastPvCore`` unless another ``PvCore`` is passed as ``core``). Between
measurements it is driven by the IMU's specific force rotated into NED with the current
attitude and gravity added back::

    a_ned = R(q_ned_from_frd) f_frd + (0, 0, g)

(held over each IMU interval, zero-order hold forward). Without an IMU (none yet, or silent
for ``imu_timeout_s``) it is a constant-velocity model with a larger acceleration noise.

Delayed measurements: PositionSample / OdometrySample are applied at *their* t_s. The filter
keeps a short time-ordered history (``history_s``) of checkpoints — each IMU input and each
measurement with the state after it. A sample older than the newest checkpoint rewinds to the
checkpoint before it, applies it there and re-applies everything after it (inputs and later
measurements) in order. Out-of-order samples are thus handled exactly; a sample equal in
time and source to one already applied is a DUPLICATE; one older than the history is
REJECTED_TIME. Position innovations are gated by their Mahalanobis distance
(d² = y' S⁻¹ y > ``gate``: REJECTED_OUTLIER); after ``max_consecutive_outliers`` rejections
in a row the filter re-initialises on the measurement (a real jump, e.g. an EKF reset).

Attitude: the autopilot's quaternion (AttitudeSample / OdometrySample, delayed) is the
anchor; it is propagated to the present with the gyro samples received after it
(q ← q ⊗ exp(ω dt)), or, without a gyro, with the sample's own body rates.

All inputs are checked (finite, unit quaternion within 10 %, time): a bad sample changes
nothing and comes back as a non-ACCEPTED ``UpdateStatus``.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass

from drivers.samples import AttitudeSample, ImuSample, OdometrySample, PositionSample
from estimators._pv_core import FastPvCore, PvCore, Snapshot
from estimators.common import (
    GRAVITY_M_S2,
    Estimate,
    EstimatorConfigError,
    UpdateCounters,
    UpdateStatus,
    checked_quat,
    finite_vec,
    integrate_quat,
    positive_setting,
)
from estimators.imu_lag import ImuLagFit
from kinematics.transforms import Q_IDENTITY, Quat, Vec3, conjugate, multiply, normalize, rotate

__all__ = ["PoseFilter", "PvCore", "Snapshot"]  # the core interface ``core=`` takes

_BIG_VAR = 1e6
_RATE_EXTRAP_S = 0.05  # the gyro's trend carries the rate this far at most


def _minus(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _fit_rate(hist: Sequence[tuple[float, Vec3]], t: float, window_s: float) -> tuple[Vec3, Vec3]:
    """(ω at t, ω̇): the least-squares line through the gyro samples of the last
    ``window_s`` (rad/s, rad/s², FRD); the newest sample and no trend with fewer than 3."""
    pts: list[tuple[float, Vec3]] = []
    lim = t - window_s - 1e-9
    # newest first: only the window's few samples are visited; the means on the way
    mt = m0 = m1 = m2 = 0.0
    for tg, w in reversed(hist):
        if tg < lim:
            break
        x = tg - t
        pts.append((x, w))
        mt += x
        m0 += w[0]
        m1 += w[1]
        m2 += w[2]
    n = len(pts)
    if n < 3:
        return hist[-1][1], (0.0, 0.0, 0.0)
    mt /= n
    m0 /= n
    m1 /= n
    m2 /= n
    sxx = s0 = s1 = s2 = 0.0
    for x, w in pts:
        d = x - mt
        sxx += d * d
        s0 += d * (w[0] - m0)
        s1 += d * (w[1] - m1)
        s2 += d * (w[2] - m2)
    if sxx <= 0.0:
        return hist[-1][1], (0.0, 0.0, 0.0)
    b0, b1, b2 = s0 / sxx, s1 / sxx, s2 / sxx
    # the line at t (x = 0)
    return (m0 - b0 * mt, m1 - b1 * mt, m2 - b2 * mt), (b0, b1, b2)


def _after(hist: Sequence[tuple[float, Vec3]], t: float) -> int:
    """The index of the first gyro sample later than t (``bisect_right`` on the times, which
    increase), found from the newest end: t is recent, few samples come after it."""
    k = len(hist)
    while k and hist[k - 1][0] > t:
        k -= 1
    return k


@dataclass(slots=True)
class _Checkpoint:
    t_s: float
    kind: str  # "imu", "pos", "posvel", "coast"
    accel_ned: Vec3  # input held from t_s on (for "imu"; carried over otherwise)
    imu_valid: bool
    z: tuple[float, ...]  # measurement (pos, or pos+vel)
    source: str
    state: Snapshot
    accel_bias_ned: Vec3 = (0.0, 0.0, 0.0)  # the IMU's estimated bias after this checkpoint


class PoseFilter:
    """Position/velocity NED + attitude from delayed pose samples and IMU.

    Settings (keyword only):
    position_sigma_m / velocity_sigma_m_s   measurement σ of pose samples.
    imu_accel_sigma_m_s2   acceleration noise of the IMU-driven model (noise + vibration).
    cv_accel_sigma_m_s2    acceleration noise of the constant-velocity model (no IMU).
    q_frd_from_imu         mounting of a frame "imu" IMU relative to FRD.
    history_s              how far back delayed samples are applied.
    gate                   Mahalanobis d² gate on position (3 dof) / position+velocity (6).
    stale_after_s          pose age beyond which estimates are ``stale``.
    imu_timeout_s          IMU silence after which the constant-velocity model is used.
    max_extrapolate_s      estimate_at extrapolates at most this far from the state.
    attitude_smoothing_s   τ (s, 0 = off) of a blend of each new attitude sample into the
                           last one carried forward by the rates (the sample's own, or the
                           gyro's): white attitude noise averages out, the motion does not
                           lag (``_smoothed_anchor``). Only for samples that come with rates
                           or after gyro samples; a gap over 0.1 s takes the sample as is.
    accel_bias_gain        g (1/s², 0 = off): the IMU's acceleration bias (NED) estimated by
                           integral action on the position innovations, b ← b − g·y at each
                           accepted pose sample, and taken out of the input (a − b). A constant
                           bias otherwise biases the estimate: 0.05 m/s² put 0.07 mm into the
                           position and 2.4 mm/s into the velocity of the mocap filter (σ 0.5
                           mm, 100 Hz); there g = 1 converges with τ ≈ 7 s (the bias is held
                           in NED: a hover's slow yaw turns a body-frame bias slowly).
    imu_lag_fit            fit the gyro's lag behind the attitude samples and its bias online
                           (``estimators.imu_lag.ImuLagFit``), and take them off the IMU's
                           stamps and rates once fitted: a gyro whose data is older than its
                           stamps otherwise turns every carried attitude by ≈ lag × the rate's
                           change over the carry (the simulated autopilot's HIGHRES_IMU:
                           10 ms), and its bias pulls a long ``attitude_smoothing_s`` off by
                           bias × τ. Off: the stamps and rates as they come.
    core                   the position/velocity Kalman core (``estimators._pv_core.PvCore``),
                           a fresh one per filter; None: ``FastPvCore()``. The tests and
                           ``bench estimators`` pass filterpy's (the reference it is checked
                           against, ``sitl.bench.estimators_baseline.FilterpyPvCore``).
    """

    def __init__(
        self,
        *,
        position_sigma_m: float = 0.003,
        velocity_sigma_m_s: float = 0.05,
        imu_accel_sigma_m_s2: float = 0.5,
        cv_accel_sigma_m_s2: float = 3.0,
        q_frd_from_imu: Sequence[float] = Q_IDENTITY,
        history_s: float = 0.25,
        gate: float = 36.0,
        max_consecutive_outliers: int = 5,
        stale_after_s: float = 0.25,
        imu_timeout_s: float = 0.05,
        max_extrapolate_s: float = 0.5,
        attitude_smoothing_s: float = 0.0,
        rate_fit_s: float = 0.0,
        accel_bias_gain: float = 0.0,
        imu_lag_fit: bool = False,
        core: PvCore | None = None,
    ) -> None:
        self._rp = positive_setting("position_sigma_m", position_sigma_m) ** 2
        self._rv = positive_setting("velocity_sigma_m_s", velocity_sigma_m_s) ** 2
        self._imu_var = positive_setting("imu_accel_sigma_m_s2", imu_accel_sigma_m_s2) ** 2
        self._cv_var = positive_setting("cv_accel_sigma_m_s2", cv_accel_sigma_m_s2) ** 2
        self._q_frd_from_imu = normalize(q_frd_from_imu)
        self._history_s = positive_setting("history_s", history_s)
        self._gate = positive_setting("gate", gate)
        if max_consecutive_outliers < 1:
            raise EstimatorConfigError("max_consecutive_outliers must be >= 1")
        self._max_out = int(max_consecutive_outliers)
        self._stale_after = positive_setting("stale_after_s", stale_after_s)
        self._imu_timeout = positive_setting("imu_timeout_s", imu_timeout_s)
        self._max_extrap = positive_setting("max_extrapolate_s", max_extrapolate_s)
        if not (math.isfinite(attitude_smoothing_s) and 0.0 <= attitude_smoothing_s <= 1.0):
            raise EstimatorConfigError(
                f"attitude_smoothing_s must be in [0, 1] s, got {attitude_smoothing_s!r}"
            )
        self._q_tau = float(attitude_smoothing_s)
        if not (math.isfinite(rate_fit_s) and 0.0 <= rate_fit_s <= 0.2):
            raise EstimatorConfigError(f"rate_fit_s must be in [0, 0.2] s, got {rate_fit_s!r}")
        self._rate_fit = float(rate_fit_s)
        if not (math.isfinite(accel_bias_gain) and 0.0 <= accel_bias_gain <= 10.0):
            raise EstimatorConfigError(
                f"accel_bias_gain must be in [0, 10] 1/s², got {accel_bias_gain!r}"
            )
        self._bias_gain = float(accel_bias_gain)
        self.lag_fit: ImuLagFit | None = ImuLagFit() if imu_lag_fit else None
        self._t_imu_raw = -math.inf  # the newest IMU sample's own stamp
        self._rate_dot: Vec3 = (0.0, 0.0, 0.0)  # ω̇ (rad/s², FRD) of the fit; 0 without one
        self.counters = UpdateCounters.new()
        self._core: PvCore = FastPvCore() if core is None else core
        self._hist: list[_Checkpoint] = []
        self._times: list[float] = []
        self._outliers = 0
        self.initialised = False
        self._t_meas = -math.inf
        self._t_imu = -math.inf
        self._accel_ned: Vec3 = (0.0, 0.0, 0.0)
        # attitude
        self._q_anchor_t = -math.inf
        self._q_anchor: Quat = Q_IDENTITY
        self._q_anchor_rates: Vec3 = (0.0, 0.0, 0.0)
        self._q_now: Quat = Q_IDENTITY
        self._q_now_t = -math.inf
        self._rate: Vec3 = (0.0, 0.0, 0.0)
        self._gyro_hist: list[tuple[float, Vec3]] = []
        self.has_attitude = False

    # --- settings changed at run time ------------------------------------------------------
    @property
    def stale_after_s(self) -> float:
        """Pose age beyond which estimates are ``stale`` (s)."""
        return self._stale_after

    def set_stale_after_s(self, s: float) -> None:
        """Change ``stale_after_s`` (finite, > 0); the next ``estimate_at`` uses it. The state
        is kept. Raises EstimatorConfigError (and keeps the old value) for a bad one."""
        self._stale_after = positive_setting("stale_after_s", s)

    # --- the interface ---------------------------------------------------------------------
    def predict(self, dt_s: float) -> None:
        """Coast the newest state forward by dt_s (covariance grows)."""
        if not self.initialised or not (math.isfinite(dt_s) and dt_s > 0.0):
            return
        last = self._hist[-1]
        self._insert(
            _Checkpoint(
                last.t_s + dt_s, "coast", last.accel_ned, last.imu_valid, (), "", last.state
            )
        )

    def update(self, sample: object) -> UpdateStatus:
        c = self.counters
        if isinstance(sample, ImuSample):
            return c.add(self._update_imu(sample))
        if isinstance(sample, OdometrySample):
            self._update_attitude(sample.t_s, sample.q_ned_from_frd, sample.rates_frd_rad_s)
            return c.add(
                self._update_position(
                    sample.t_s, sample.position_ned_m, sample.velocity_ned_m_s, sample.source
                )
            )
        if isinstance(sample, PositionSample):
            return c.add(
                self._update_position(
                    sample.t_s, sample.position_ned_m, sample.velocity_ned_m_s, sample.source
                )
            )
        if isinstance(sample, AttitudeSample):
            return c.add(
                self._update_attitude(sample.t_s, sample.q_ned_from_frd, sample.rates_frd_rad_s)
            )
        return c.add(UpdateStatus.UNSUPPORTED)

    def estimate_at(self, t_s: float) -> Estimate:
        """State extrapolated from the newest checkpoint to t_s (p + v dt + a dt²/2)."""
        if not self.initialised or not math.isfinite(t_s):
            q = self._q_now
            return Estimate(
                t_s=float(t_s) if math.isfinite(t_s) else 0.0,
                position_ned_m=(0.0, 0.0, 0.0),
                velocity_ned_m_s=(0.0, 0.0, 0.0),
                q_ned_from_frd=q,
                rates_frd_rad_s=self._rate,
                covariance_diag=(_BIG_VAR,) * 9,
                age_s=1e9,
                stale=True,
                healthy=False,
                position_kind="absolute",
            )
        last = self._hist[-1]
        dt = max(-self._max_extrap, min(self._max_extrap, t_s - last.t_s))
        use_imu = last.imu_valid and (t_s - self._t_imu) <= self._imu_timeout
        a = _minus(last.accel_ned, last.accel_bias_ned) if use_imu else (0.0, 0.0, 0.0)
        core = self._core
        if dt > 0.0:
            saved = core.snapshot()
            core.restore(last.state)
            core.propagate(dt, a, self._imu_var if use_imu else self._cv_var)
            p, v = core.mean()
            var = core.var_diag()
            core.restore(saved)
        else:
            # a query into the past (within a few ms): extrapolate the mean backwards
            core.restore(last.state)
            p0, v0 = core.mean()
            var = core.var_diag()
            h = 0.5 * dt * dt
            p = (
                p0[0] + v0[0] * dt + a[0] * h,
                p0[1] + v0[1] * dt + a[1] * h,
                p0[2] + v0[2] * dt + a[2] * h,
            )
            v = (v0[0] + a[0] * dt, v0[1] + a[1] * dt, v0[2] + a[2] * dt)
        q = self._q_now
        dq = t_s - self._q_now_t
        rate = self._rate
        if self.has_attitude and math.isfinite(dq) and dq != 0.0:
            dq = max(-self._max_extrap, min(self._max_extrap, dq))
            wd = self._rate_dot
            if wd != (0.0, 0.0, 0.0):
                # the gyro's trend carries the rate to t_s (the samples arrive late)
                h = max(-_RATE_EXTRAP_S, min(_RATE_EXTRAP_S, dq))
                mid = tuple(rate[k] + 0.5 * wd[k] * h for k in range(3))
                rate = (rate[0] + wd[0] * h, rate[1] + wd[1] * h, rate[2] + wd[2] * h)
                q = integrate_quat(q, mid, dq)
            else:
                q = integrate_quat(q, rate, dq)
        age = t_s - self._t_meas
        stale = age > self._stale_after
        att_var = 1e-4 if self.has_attitude else _BIG_VAR
        diag = (*var, att_var, att_var, att_var)
        # one NaN or inf makes the sum so (as would values past 1e307, a broken state too)
        finite = math.isfinite(sum(p) + sum(v) + sum(var))
        if not finite:
            p, v, diag = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (_BIG_VAR,) * 9
        healthy = finite and not stale and max(var[0:3]) < 0.05**2
        return Estimate(
            t_s=float(t_s),
            position_ned_m=p,
            velocity_ned_m_s=v,
            q_ned_from_frd=q,
            rates_frd_rad_s=rate,
            covariance_diag=diag,
            age_s=float(age),
            stale=stale,
            healthy=healthy,
            position_kind="absolute",
        )

    # --- attitude --------------------------------------------------------------------------
    def _update_attitude(
        self, t: float, q_in: Sequence[float], rates: Sequence[float] | None
    ) -> UpdateStatus:
        if not (isinstance(t, int | float) and math.isfinite(t)):
            return UpdateStatus.REJECTED_NONFINITE
        q = checked_quat(q_in)
        if q is None:
            if q_in is not None and len(q_in) == 4 and all(math.isfinite(c) for c in q_in):
                return UpdateStatus.REJECTED_QUATERNION
            return UpdateStatus.REJECTED_NONFINITE
        if t < self._q_anchor_t:
            return UpdateStatus.REJECTED_TIME
        if t == self._q_anchor_t:
            return UpdateStatus.DUPLICATE
        if self.lag_fit is not None:
            self.lag_fit.attitude(float(t), q)
        rr: Vec3 = (0.0, 0.0, 0.0)
        if rates is not None and finite_vec(rates):
            rr = (float(rates[0]), float(rates[1]), float(rates[2]))
        if self._q_tau > 0.0 and self.has_attitude and (rates is not None or self._gyro_hist):
            q = self._smoothed_anchor(q, float(t), rr)
        self._q_anchor_t = float(t)
        self._q_anchor = q
        self._q_anchor_rates = rr
        self.has_attitude = True
        # propagate the anchor to the present with the gyro samples after it
        qn = q
        tn = float(t)
        gh = self._gyro_hist
        k = _after(gh, tn)
        for tg, w in gh[k:]:
            qn = integrate_quat(qn, w, tg - tn)
            tn = tg
        if not (gh and t - gh[-1][0] <= self._imu_timeout):
            # no gyro (or a silent one): the sample's own rates; with a gyro its rate stands,
            # also when the gyro's samples arrive later than the pose's (mocap: 5 ms, the
            # autopilot's IMU: 10 ms) — a pose without rates must not zero it
            self._rate = rr
            self._rate_dot = (0.0, 0.0, 0.0)
        self._q_now = qn
        self._q_now_t = tn
        return UpdateStatus.ACCEPTED

    def _smoothed_anchor(self, q_meas: Quat, t: float, rates: Vec3) -> Quat:
        """The new anchor with ``attitude_smoothing_s``: the last anchor carried to t by the
        rates (the mean of its own and the new sample's, or the gyro's since), then moved
        toward the measurement by α = 1 − exp(−dt/τ) of the rotation between them. The
        rates carry the motion, so the blend removes the measurement's white noise (a
        mocap quaternion's 0.05°, 0.3 mm at the plate) without lagging the motion."""
        dt = t - self._q_anchor_t
        if not (0.0 < dt <= 0.1):
            return q_meas  # a gap: take the measurement as it is
        gh = self._gyro_hist
        qp = self._q_anchor
        tp = self._q_anchor_t
        k = _after(gh, tp)
        if k < len(gh):
            for tg, w in gh[k:]:
                if tg > t:
                    break
                qp = integrate_quat(qp, w, tg - tp)
                tp = tg
            qp = integrate_quat(qp, gh[-1][1], t - tp)
        else:
            r0, r1 = self._q_anchor_rates, rates
            w_mean = (0.5 * (r0[0] + r1[0]), 0.5 * (r0[1] + r1[1]), 0.5 * (r0[2] + r1[2]))
            qp = integrate_quat(qp, w_mean, dt)
        # rotation from the prediction to the measurement, in the body: qp⁻¹ ⊗ q_meas
        d = multiply(conjugate(qp), q_meas)
        if d[0] < 0.0:
            d = (-d[0], -d[1], -d[2], -d[3])
        a = 1.0 - math.exp(-dt / self._q_tau)
        # a fraction a of the small rotation d (rotation vector 2·vec(d) for small angles)
        return normalize(integrate_quat(qp, (2.0 * d[1], 2.0 * d[2], 2.0 * d[3]), a))

    # --- IMU -------------------------------------------------------------------------------
    def _update_imu(self, s: ImuSample) -> UpdateStatus:
        t = s.t_s
        if not (isinstance(t, int | float) and math.isfinite(t)):
            return UpdateStatus.REJECTED_NONFINITE
        if not (finite_vec(s.accel_m_s2) and finite_vec(s.gyro_rad_s)):
            return UpdateStatus.REJECTED_NONFINITE
        if s.frame == "frd":
            f, w = s.accel_m_s2, s.gyro_rad_s
        elif s.frame == "imu":
            f = rotate(self._q_frd_from_imu, s.accel_m_s2)
            w = rotate(self._q_frd_from_imu, s.gyro_rad_s)
        else:
            return UpdateStatus.UNSUPPORTED
        if t <= self._t_imu_raw:
            return UpdateStatus.DUPLICATE if t == self._t_imu_raw else UpdateStatus.REJECTED_TIME
        self._t_imu_raw = float(t)
        fit = self.lag_fit
        if fit is not None:
            fit.gyro(float(t), w)  # the raw rate: the fit measures its bias
            if fit.lag_s is not None:
                # the data's own time; a lag fitted longer since cannot put it before the last
                t = max(t - fit.lag_s, self._t_imu + 1e-6)
            b = fit.gyro_bias_rad_s
            if b is not None:
                w = (w[0] - b[0], w[1] - b[1], w[2] - b[2])
        # attitude to the IMU's time with the gyro (a gyro sample older than the attitude
        # it would carry — the pose arrived first — leaves it where it is)
        if self.has_attitude:
            dt_q = t - self._q_now_t
            if 0.0 < dt_q <= self._max_extrap:
                self._q_now = integrate_quat(self._q_now, w, dt_q)
                self._q_now_t = float(t)
            elif dt_q > self._max_extrap:
                self._q_now_t = float(t)
        raw: Vec3 = (float(w[0]), float(w[1]), float(w[2]))
        gh = self._gyro_hist
        gh.append((float(t), raw))
        while gh and gh[0][0] < t - self._history_s:
            gh.pop(0)
        self._rate = raw
        if self._rate_fit > 0.0:
            self._rate, self._rate_dot = _fit_rate(gh, float(t), self._rate_fit)
        self._t_imu = float(t)
        if not self.has_attitude:
            return UpdateStatus.GATED  # no attitude yet: cannot rotate the specific force
        fx, fy, fz = rotate(self._q_now, f)
        a: Vec3 = (fx, fy, fz + GRAVITY_M_S2)
        if max(abs(a[0]), abs(a[1]), abs(a[2])) > 100.0:
            return UpdateStatus.REJECTED_OUTLIER
        self._accel_ned = a
        if not self.initialised:
            return UpdateStatus.ACCEPTED
        if t < self._hist[0].t_s:
            return UpdateStatus.REJECTED_TIME
        self._insert(_Checkpoint(float(t), "imu", a, True, (), s.source, self._hist[-1].state))
        return UpdateStatus.ACCEPTED

    # --- position --------------------------------------------------------------------------
    def _update_position(
        self, t: float, p: Sequence[float], v: Sequence[float] | None, source: str
    ) -> UpdateStatus:
        if not (isinstance(t, int | float) and math.isfinite(t)) or not finite_vec(p):
            return UpdateStatus.REJECTED_NONFINITE
        has_v = v is not None
        if has_v and not finite_vec(v):
            has_v = False  # a NaN velocity (unmeasured) does not spoil the position
        z: tuple[float, ...] = (float(p[0]), float(p[1]), float(p[2]))
        if has_v and v is not None:
            z = (*z, float(v[0]), float(v[1]), float(v[2]))
        if not self.initialised:
            self._initialise(float(t), z, source)
            return UpdateStatus.INITIALISED
        if t < self._hist[0].t_s:
            return UpdateStatus.REJECTED_TIME
        k = bisect.bisect_left(self._times, t)
        while k < len(self._hist) and self._hist[k].t_s == t:
            cp = self._hist[k]
            if cp.kind in ("pos", "posvel") and cp.source == source:
                return UpdateStatus.DUPLICATE
            k += 1
        kind = "posvel" if len(z) == 6 else "pos"
        base = self._hist[-1]
        ok = self._insert(_Checkpoint(float(t), kind, base.accel_ned, False, z, source, base.state))
        if ok:
            self._outliers = 0
            self._t_meas = max(self._t_meas, float(t))
            return UpdateStatus.ACCEPTED
        self._outliers += 1
        if self._outliers >= self._max_out:
            self._initialise(float(t), z, source)
            return UpdateStatus.INITIALISED
        return UpdateStatus.REJECTED_OUTLIER

    def _initialise(self, t: float, z: tuple[float, ...], source: str) -> None:
        core = self._core
        v = z[3:6] if len(z) == 6 else (0.0, 0.0, 0.0)
        core.init(z[0:3], v, self._rp, self._rv if len(z) == 6 else 1.0)
        imu_ok = (t - self._t_imu) <= self._imu_timeout
        bias = self._hist[-1].accel_bias_ned if self._hist else (0.0, 0.0, 0.0)  # the IMU's
        cp = _Checkpoint(t, "init", self._accel_ned, imu_ok, z, source, core.snapshot(), bias)
        self._hist = [cp]
        self._times = [t]
        self.initialised = True
        self._outliers = 0
        self._t_meas = t

    # --- history ---------------------------------------------------------------------------
    def _apply(self, prev: _Checkpoint, cp: _Checkpoint) -> bool:
        """Propagate the core from prev to cp and apply cp's measurement; True if accepted."""
        core = self._core
        dt = cp.t_s - prev.t_s
        bias = prev.accel_bias_ned
        if dt > 0.0:
            use_imu = prev.imu_valid and dt <= self._imu_timeout
            a = _minus(prev.accel_ned, bias) if use_imu else (0.0, 0.0, 0.0)
            core.propagate(dt, a, self._imu_var if use_imu else self._cv_var)
        accepted = True
        if cp.kind in ("pos", "posvel"):
            r = (self._rp, self._rp, self._rp)
            p_prior = core.mean()[0] if self._bias_gain > 0.0 else None
            if cp.kind == "pos":
                d2 = core.pos_mahalanobis(cp.z, r)
                accepted = math.isfinite(d2) and d2 <= self._gate
                if accepted:
                    core.update_pos(cp.z, r)
            else:
                rv = (self._rv, self._rv, self._rv)
                d2 = core.posvel_mahalanobis(cp.z[0:3], cp.z[3:6], r, rv)
                accepted = math.isfinite(d2) and d2 <= self._gate * 2.0
                if accepted:
                    core.update_posvel(cp.z[0:3], cp.z[3:6], r, rv)
            if accepted and p_prior is not None and prev.imu_valid:
                g = self._bias_gain  # integral action on the innovation z − p⁻
                bias = (
                    bias[0] - g * (cp.z[0] - p_prior[0]),
                    bias[1] - g * (cp.z[1] - p_prior[1]),
                    bias[2] - g * (cp.z[2] - p_prior[2]),
                )
        cp.accel_bias_ned = bias
        if cp.kind != "imu":
            # measurements and coasts carry the input held before them
            cp.accel_ned = prev.accel_ned
            cp.imu_valid = prev.imu_valid and dt <= self._imu_timeout
        cp.state = core.snapshot()
        return accepted

    def _insert(self, cp: _Checkpoint) -> bool:
        """Insert a checkpoint in time order, re-applying what follows; False if rejected."""
        hist = self._hist
        times = self._times
        k = bisect.bisect_right(times, cp.t_s)
        core = self._core
        prev = hist[k - 1]
        core.restore(prev.state)
        accepted = self._apply(prev, cp)
        if not accepted and cp.kind in ("pos", "posvel"):
            return False
        hist.insert(k, cp)
        times.insert(k, cp.t_s)
        for j in range(k + 1, len(hist)):
            self._apply(hist[j - 1], hist[j])
        if not core.finite():
            # numerical failure: restart from the last measurement rather than emit NaN
            del hist[k]
            del times[k]
            self.initialised = False
            return False
        # trim the history window (keep at least the newest checkpoint)
        horizon = hist[-1].t_s - self._history_s
        n_old = bisect.bisect_left(times, horizon) - 1
        if n_old > 0:
            del hist[:n_old]
            del times[:n_old]
        return True
