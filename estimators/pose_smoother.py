"""Fixed-lag smoothing of the pose at one past instant, from the pose samples on both sides
of it and the IMU between them (pure function, no I/O).

For the capture of a hold point (``companion.control.capture``): the drone's pose at the instant a
hold begins is wanted once, to the tenth of a millimetre at the plate, and it may be computed
half a second later from everything measured around it. A causal filter's estimate at that
instant carries its measurement noise in 50–100 ms lumps; a polynomial fit over
the pose samples alone cannot be made long, since the drone's motion is no polynomial over
a second. The IMU carries the motion instead, so a long window of samples averages down:

1. Body rotation relative to ``t_s`` from the gyro, D(τ) with D(0) = identity (τ = t − t_s;
   the rate between two samples is their mean, held over the interval): q(τ) = q(0) ⊗ D(τ).
2. Attitude: each attitude sample q_i carried back to t_s, q_i ⊗ D(τ_i)⁻¹, estimates q(0);
   their rotation vectors about one of them are fitted by a line in τ, whose value at τ = 0
   is taken (a gyro bias b turns the carried samples by b·τ: the line's slope).
   The IMU's stamps may lag the pose samples' (the simulated autopilot's HIGHRES_IMU carries
   data 10 ms older than its stamp): a gyro c late carries sample i off by ≈ c·(ω(τ_i) −
   ω(0)), so c is fitted with the line (one more regressor), the stamps corrected and the
   samples carried again — uncorrected, 10 ms at 0.024 rad/s put 0.07 mm into the plate.
3. Position: the IMU's specific force rotated into NED with q(0) ⊗ D(τ), gravity added back,
   integrated twice (trapezoid) gives s(τ); p_i − s(τ_i) = p(0) − s(0) + v·τ + ½·b_a·τ² for
   the position samples, fitted by a quadratic in τ (b_a: the accelerometer's bias in NED).

Frames: NED positions, q_ned_from_frd (w, x, y, z), IMU specific force and rates in FRD.
Over eight demo seeds (the mocap at 100 Hz, 0.3 mm and 0.05° white; the IMU at 200 Hz) a
±0.5 s window put the held point's pose part 0.07/0.08/0.05 mm RMS (x/y/z) from the truth,
against 0.23/0.21/0.08 for the quadratic through ±0.1 s of the pose filter's estimates.
"""

from __future__ import annotations

import math
from collections.abc import Generator

import numpy as np
from numpy.typing import NDArray

from estimators.common import GRAVITY_M_S2, integrate_quat
from kinematics.transforms import Quat, Vec3, rotation_matrices

__all__ = [
    "smoothed_pose_at",
    "smoothing_steps",
    "fit_at_zero",
    "Smoothed",
    "SMOOTH_HALF_WINDOW_S",
    "VERTICAL_HALF_WINDOW_S",
    "MAX_IMU_GAP_S",
    "MIN_EACH_SIDE",
]

SMOOTH_HALF_WINDOW_S = 0.5  # samples this far on each side of the instant
# the vertical position's fit, this far: the IMU's vertical acceleration carries an error
# that is not white (the simulated autopilot's: its 0.5 s velocity drift 2–3 × what its white
# noise gives), so the double-integrated vertical wanders over ±0.5 s more than the
# mocap's noise averages down. Over eight lockstep holds (docs/estimators.md, "Mocap") the
# held point's vertical pose part was 0.10 mm RMS (0.17 worst) at ±0.5 s, 0.07 (0.11) at
# ±0.3 s; the horizontal, attitude-limited, is best at ±0.4–0.5 s (0.04/0.07 at 0.5,
# 0.07/0.08 at 0.3)
VERTICAL_HALF_WINDOW_S = 0.3
MAX_IMU_GAP_S = 0.05  # an IMU silent longer than this inside the window: no smoothing
MIN_EACH_SIDE = 5  # pose samples needed on each side of the instant (attitude and position)
MAX_IMU_LAG_S = 0.05  # the IMU stamps' lag behind the pose's that is fitted, at most
OUTLIER_M = 0.005  # a position sample this far off the fit through all is left out
OUTLIER_RAD = 0.01  # an attitude sample this far off (0.57°, 2.6 mm at a 0.26 m lever arm)


Smoothed = tuple[Vec3, Quat]


def smoothed_pose_at(
    t_s: float,
    attitude: NDArray[np.float64],
    position: NDArray[np.float64],
    imu: NDArray[np.float64],
    half_window_s: float = SMOOTH_HALF_WINDOW_S,
    vertical_half_window_s: float = VERTICAL_HALF_WINDOW_S,
) -> Smoothed | None:
    """(position NED m, q_ned_from_frd) at ``t_s`` from the samples within ``half_window_s``
    of it, one row each, time first (one clock, any order): ``attitude`` (N, 5) t, q_ned_from_frd
    (w, x, y, z); ``position`` (N, 4) t, p NED (m); ``imu`` (N, 7) t, specific force FRD
    (m/s²), rates FRD (rad/s). None if either pose stream has fewer than ``MIN_EACH_SIDE``
    finite samples on a side, or the IMU does not cover them without a gap over
    ``MAX_IMU_GAP_S``. The vertical position is fitted over ``vertical_half_window_s`` (at
    most ``half_window_s``). All at once: ``smoothing_steps`` is the same in a few slices."""
    steps = smoothing_steps(t_s, attitude, position, imu, half_window_s, vertical_half_window_s)
    while True:
        try:
            next(steps)
        except StopIteration as done:
            result: Smoothed | None = done.value
            return result


def smoothing_steps(
    t_s: float,
    attitude: NDArray[np.float64],
    position: NDArray[np.float64],
    imu: NDArray[np.float64],
    half_window_s: float = SMOOTH_HALF_WINDOW_S,
    vertical_half_window_s: float = VERTICAL_HALF_WINDOW_S,
) -> Generator[None, None, Smoothed | None]:
    """``smoothed_pose_at`` as a generator of five slices of the work (each well under a
    millisecond here), whose return value is the pose: a caller on a real-time loop takes one
    slice per tick (the whole takes 2–5 ms, one tick's slack or more)."""
    w_s = float(half_window_s)
    att = _window(attitude, t_s, w_s, 5)
    pos = _window(position, t_s, w_s, 4)
    if att is None or pos is None:
        return None
    lo = min(att[0, 0], pos[0, 0])
    hi = max(att[-1, 0], pos[-1, 0])
    ims = _window(imu, t_s, max(-lo, hi) + MAX_IMU_GAP_S, 7, need_sides=False)
    if ims is None or len(ims) < 2 or ims[0, 0] > lo or ims[-1, 0] < hi:
        return None
    tg = ims[:, 0]
    if float(np.diff(tg).max()) > MAX_IMU_GAP_S:
        return None
    f_imu = ims[:, 1:4]
    w_imu = ims[:, 4:7]
    yield
    rot = _BodyRotation(tg, w_imu)
    yield
    got = _attitude(att, rot, w_s, fit_lag=True)
    if got is None:
        return None
    q0, lag_s = got
    if lag_s != 0.0:  # the IMU's stamps corrected, the attitude carried again
        yield
        rot = rot.shifted(-lag_s)
        got = _attitude(att, rot, w_s, fit_lag=False)
        if got is None:
            return None
        q0 = got[0]
    yield
    p0 = _position(pos, rot, f_imu, q0, w_s, float(vertical_half_window_s))
    if p0 is None or not _finite(*p0, *q0):
        return None
    return p0, q0


class _BodyRotation:
    """The body's rotation from the gyro (FRD rates at times ``t`` relative to the instant):
    C_k since the first sample (a prefix product of the intervals' rotations, in log2(n)
    vectorised steps; the rate over an interval the mean of its ends), and D(τ)."""

    def __init__(self, t: NDArray[np.float64], w: NDArray[np.float64]) -> None:
        self.t = t
        self.h = np.diff(t)
        rates = np.empty_like(w)
        rates[:-1] = 0.5 * (w[:-1] + w[1:])
        rates[-1] = rates[-2]
        self.rates = rates
        cum = np.zeros((len(t), 4))
        cum[:, 0] = 1.0
        cum[1:] = _qexp(rates[:-1] * self.h[:, None])
        step = 1
        while step < len(cum):
            cum[step:] = _qmul(cum[:-step], cum[step:])
            step *= 2
        self.cum = cum / np.linalg.norm(cum, axis=1)[:, None]
        self.c0_inv = _qconj(self._body_at(np.zeros(1)))

    def shifted(self, dt_s: float) -> _BodyRotation:
        """The same rotation with every stamp moved by ``dt_s`` (the products stand)."""
        out = object.__new__(_BodyRotation)
        out.t, out.h, out.rates, out.cum = self.t + dt_s, self.h, self.rates, self.cum
        out.c0_inv = _qconj(out._body_at(np.zeros(1)))
        return out

    def _interval(self, tau: NDArray[np.float64]) -> NDArray[np.intp]:
        k: NDArray[np.intp] = np.clip(
            np.searchsorted(self.t, tau, side="right") - 1, 0, len(self.t) - 1
        )
        return k

    def _body_at(self, tau: NDArray[np.float64]) -> NDArray[np.float64]:
        k = self._interval(tau)
        return _qmul(self.cum[k], _qexp(self.rates[k] * (tau - self.t[k])[:, None]))

    def rel(self, tau: NDArray[np.float64]) -> NDArray[np.float64]:
        """D(τ) = C(0)⁻¹ ⊗ C(τ): the body at the instant → at the instant + τ."""
        return _qmul(self.c0_inv, self._body_at(tau))

    def rate(self, tau: NDArray[np.float64]) -> NDArray[np.float64]:
        """The rate (rad/s, FRD) over the interval holding each τ."""
        out: NDArray[np.float64] = self.rates[self._interval(tau)]
        return out


def _attitude(
    att: NDArray[np.float64], rot: _BodyRotation, w_s: float, *, fit_lag: bool
) -> tuple[Quat, float] | None:
    """q(0) from the attitude samples carried back by D(τ) (a line through their rotation
    vectors about the nearest one), and with ``fit_lag`` the IMU stamps' lag behind the pose
    samples' (s): a gyro stamped c late carries sample i off by ≈ c·(ω(τ_i) − ω(0)), a third
    regressor shared by the three axes (0 if beyond ``MAX_IMU_LAG_S``)."""
    ta = att[:, 0]
    carried = _qmul(att[:, 1:5], _qconj(rot.rel(ta)))
    i_ref = int(np.argmin(np.abs(ta)))
    d = _qmul(_qconj(carried[i_ref : i_ref + 1]), carried)
    vecs = _qlog(d)
    keep = _inliers(ta, vecs, 1, w_s, OUTLIER_RAD)
    if int(np.count_nonzero(keep)) < 2 * MIN_EACH_SIDE:
        return None
    ta, vecs = ta[keep], vecs[keep]
    lag = 0.0
    if fit_lag:
        n = len(ta)
        tau = ta / w_s
        g = rot.rate(ta) - rot.rate(np.zeros(1))
        scale = float(np.sqrt(np.mean(g * g)))
        if scale > 0.0:
            a = np.zeros((3 * n, 7))
            for k in range(3):
                a[k * n : (k + 1) * n, k] = 1.0
                a[k * n : (k + 1) * n, 3 + k] = tau
                a[k * n : (k + 1) * n, 6] = g[:, k] / scale
            coef, *_ = np.linalg.lstsq(a, vecs.T.reshape(-1), rcond=None)
            lag = float(coef[6]) / scale
            if not (math.isfinite(lag) and abs(lag) <= MAX_IMU_LAG_S):
                lag = 0.0
    a_att = fit_at_zero(ta, vecs, 1, w_s)
    if a_att is None:
        return None
    q_ref = tuple(float(c) for c in carried[i_ref])
    return integrate_quat(q_ref, a_att, 1.0), lag


def _position(
    pos: NDArray[np.float64],
    rot: _BodyRotation,
    f_imu: NDArray[np.float64],
    q0: Quat,
    w_s: float,
    w_vertical_s: float,
) -> Vec3 | None:
    """p(0): the IMU's acceleration in NED (q(0) ⊗ D(τ) rotating the specific force, gravity
    added back) integrated twice (trapezoid), a quadratic through what is left of the samples."""
    q_imu = _qmul(_qmul(np.asarray([q0]), rot.c0_inv), rot.cum)
    acc = np.einsum("nij,nj->ni", rotation_matrices(q_imu), f_imu)
    acc[:, 2] += GRAVITY_M_S2
    tg = rot.t
    hh = rot.h[:, None]
    vel = np.zeros_like(acc)
    dis = np.zeros_like(acc)
    vel[1:] = np.cumsum(0.5 * (acc[:-1] + acc[1:]) * hh, axis=0)
    dis[1:] = np.cumsum(vel[:-1] * hh + (acc[:-1] / 3.0 + acc[1:] / 6.0) * hh * hh, axis=0)
    tp = pos[:, 0]
    s_at = np.column_stack([np.interp(tp, tg, dis[:, k]) for k in range(3)])
    s_0 = [float(np.interp(0.0, tg, dis[:, k])) for k in range(3)]
    rest = pos[:, 1:4] - s_at
    keep = _inliers(tp, rest, 2, w_s, OUTLIER_M)
    if int(np.count_nonzero(keep)) < 2 * MIN_EACH_SIDE:
        return None
    a_pos = fit_at_zero(tp[keep], rest[keep], 2, w_s)
    if a_pos is None:
        return None
    # the vertical over a shorter span (``vertical_half_window_s``), where there are enough
    # samples on each side of the instant
    w_v = min(w_s, w_vertical_s)
    near = keep & (np.abs(tp) <= w_v + 1e-9)
    if w_v < w_s and min(np.count_nonzero(near & (tp < 0)), np.count_nonzero(near & (tp > 0))) >= (
        MIN_EACH_SIDE
    ):
        a_v = fit_at_zero(tp[near], rest[near], 2, w_v)
        if a_v is not None:
            a_pos = (a_pos[0], a_pos[1], a_v[2])
    return (a_pos[0] + s_0[0], a_pos[1] + s_0[1], a_pos[2] + s_0[2])


def _qmul(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Row-wise Hamilton products a ⊗ b of (N, 4) quaternions (w, x, y, z)."""
    aw, ax, ay, az = a.T
    bw, bx, by, bz = b.T
    out = np.empty((max(len(a), len(b)), 4))
    out[:, 0] = aw * bw - ax * bx - ay * by - az * bz
    out[:, 1] = aw * bx + ax * bw + ay * bz - az * by
    out[:, 2] = aw * by - ax * bz + ay * bw + az * bx
    out[:, 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def _qconj(q: NDArray[np.float64]) -> NDArray[np.float64]:
    out: NDArray[np.float64] = q * np.array([1.0, -1.0, -1.0, -1.0])
    return out


def _qlog(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Row-wise rotation vectors (rad) of (N, 4) unit quaternions, the short way round."""
    q = q * np.where(q[:, 0:1] < 0.0, -1.0, 1.0)
    n = np.linalg.norm(q[:, 1:4], axis=1)
    th = 2.0 * np.arctan2(n, q[:, 0])
    s = np.where(n > 1e-12, th / np.where(n > 1e-12, n, 1.0), 2.0)
    out: NDArray[np.float64] = q[:, 1:4] * s[:, None]
    return out


def _qexp(r: NDArray[np.float64]) -> NDArray[np.float64]:
    """Row-wise exp of (N, 3) rotation vectors (rad): unit quaternions."""
    th = np.linalg.norm(r, axis=1)
    small = th < 1e-6
    s = np.where(small, 0.5 - th * th / 48.0, np.sin(0.5 * th) / np.where(small, 1.0, th))
    return np.column_stack([np.cos(0.5 * th), r * s[:, None]])


def _window(
    rows: NDArray[np.float64], t_s: float, half_s: float, width: int, need_sides: bool = True
) -> NDArray[np.float64] | None:
    """The finite rows within ``half_s`` of ``t_s``, in time order, one per time (the first),
    time made relative to t_s; None if malformed, or (``need_sides``) fewer than
    ``MIN_EACH_SIDE`` on a side."""
    a = np.asarray(rows, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != width or len(a) == 0:
        return None
    a = a[np.isfinite(a).all(axis=1)]
    a = a[np.abs(a[:, 0] - t_s) <= half_s]
    a = a[np.argsort(a[:, 0], kind="stable")]
    if len(a) > 1:  # a sample received twice counts once
        a = a[np.concatenate(([True], np.diff(a[:, 0]) > 0.0))]
    a[:, 0] -= t_s
    if need_sides:
        before = int(np.count_nonzero(a[:, 0] < 0.0))
        if before < MIN_EACH_SIDE or len(a) - before < MIN_EACH_SIDE:
            return None
    return a


def _finite(*v: float) -> bool:
    return all(math.isfinite(x) for x in v)


def _polyfit(
    taus: NDArray[np.float64], ys: NDArray[np.float64], degree: int, scale_s: float
) -> NDArray[np.float64]:
    """Coefficients of the least-squares polynomial of ``degree`` in τ/scale_s through the
    3-vectors ``ys`` (scaled: a well-conditioned fit)."""
    tau = taus / scale_s
    a = np.column_stack([tau**k for k in range(degree + 1)])
    coef, *_ = np.linalg.lstsq(a, ys, rcond=None)
    return np.asarray(coef, dtype=np.float64)


def _inliers(
    taus: NDArray[np.float64],
    ys: NDArray[np.float64],
    degree: int,
    scale_s: float,
    limit: float,
) -> NDArray[np.bool_]:
    """The samples within ``limit`` (norm) of the polynomial through all of them: a glitch in
    the pose stream (a swapped marker, a spoofed sample) does not pull the fit."""
    tau = taus / scale_s
    coef = _polyfit(taus, ys, degree, scale_s)
    fit = np.column_stack([tau**k for k in range(degree + 1)]) @ coef
    keep: NDArray[np.bool_] = np.linalg.norm(ys - fit, axis=1) <= limit
    return keep


def fit_at_zero(
    taus: NDArray[np.float64], ys: NDArray[np.float64], degree: int, scale_s: float
) -> Vec3 | None:
    """The least-squares polynomial of ``degree`` in τ through the 3-vectors ``ys``, at τ = 0
    (τ scaled by ``scale_s``); None if not finite. Also the capture's fit through the
    estimates (``companion.control.capture.refine_world_point``)."""
    c = _polyfit(taus, ys, degree, scale_s)[0]
    if not _finite(float(c[0]), float(c[1]), float(c[2])):
        return None
    return (float(c[0]), float(c[1]), float(c[2]))
