"""The IMU stamps' lag behind the pose samples' and the gyro's bias, fitted online:
:class:`ImuLagFit`.

A flight controller's IMU stream may carry data older than its stamps (a filtered output, a
sample taken before the message was stamped): the simulated autopilot's HIGHRES_IMU carries
data 10 ms older than its stamp. The pose filter carries the mocap attitude to the present
with the gyro, and a gyro ``c`` late turns the carried attitude by about ``c·Δω`` over each
carry (twice the gyro noise's share at ``c`` = 10 ms in moderate wind), so it also limits how
long a blend of the attitude samples can be.

The lag is measured from the data, not configured: the gyro, integrated by its stamps from an
attitude sample (re-anchored every ``WINDOW_S``), gives G(t) ≈ q(t − c) up to the anchor, so
each attitude sample q_i shows r_i = log(G(t_i)⁻¹ ⊗ q_i) ≈ r₀ + b·τ + c·ω(t_i) + noise
(rotation vectors in the body, small angles; b the gyro's bias, ω the gyro's rate at t_i).
Per window, r and ω of the roll and pitch axes (the yaw rate of a hover is too small to tell
anything) have a quadratic in τ taken out (the anchor, the bias and the gyro noise's random
walk); their products are summed over the windows with a forgetting factor, and c is the
least-squares slope. It is reported once its standard error (from the windows' residuals) is
under ``MAX_SE_S``, clamped to [0, ``MAX_LAG_S``]: the stamps are never moved forward (a
stamp is not taken to be *later* than the data it carries).

The same r_i drift by −b·τ: per window and axis, the slope over τ of r fitted with that
axis' ω beside it (the lag's term), averaged alike over the windows, is the gyro's bias
(FRD, rad/s; the turn-on bias a consumer MEMS gyro keeps after calibration, 0.001 rad/s
class; within ≈ 1e-4 rad/s after six windows, the gyro noise's random walk). Reported after
``MIN_BIAS_WINDOWS`` windows, clamped to ±``MAX_BIAS_RAD_S``: without it a blend of the mocap
attitude longer than a few tens of ms is pulled off by b·τ.

Frames: q_ned_from_frd (w, x, y, z); gyro rates FRD (rad/s); times on the pose's clock (s).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np

from estimators.common import integrate_quat
from kinematics.transforms import Quat, Vec3, conjugate, multiply

__all__ = ["ImuLagFit", "MAX_BIAS_RAD_S", "MAX_LAG_S", "MAX_SE_S", "WINDOW_S"]

WINDOW_S = 2.0  # the gyro is re-anchored on an attitude sample this often
FORGET = 0.9  # per window: the fit remembers ≈ 10 windows (20 s)
MAX_LAG_S = 0.05  # the lag fitted, at most
MAX_SE_S = 0.001  # the lag is reported once its standard error is under this
MAX_BIAS_RAD_S = 0.02  # the gyro bias fitted, at most (per axis)
MIN_BIAS_WINDOWS = 2  # windows before the bias is reported
_MIN_SAMPLES = 20  # attitude samples a window needs to count
_MAX_GAP_S = 0.05  # a gyro or attitude gap over this ends the window without counting it


class ImuLagFit:
    """Feed it the gyro (``gyro``) and the attitude samples (``attitude``) as they arrive;
    ``lag_s`` is the fitted lag of the gyro's data behind its stamps (s), or None until the
    fit is good enough. Cheap per sample (one quaternion product); a small least-squares
    solve once per window."""

    def __init__(self) -> None:
        self._g: deque[tuple[float, Quat, Vec3]] = deque(maxlen=64)  # t, G at t, rate from t
        self._t0 = -math.inf  # the window's anchor time
        self._rows: list[tuple[float, ...]] = []  # τ, r (FRD), ω (FRD)
        self._sxy = 0.0
        self._sxx = 0.0
        self._see = 0.0  # the residuals' sum of squares (forgotten alike)
        self._dof = 0.0
        self._w_last: Vec3 = (0.0, 0.0, 0.0)
        self._t_w = -math.inf
        self._bxy = np.zeros(3)
        self._bxx = 0.0
        self.lag_s: float | None = None
        self.gyro_bias_rad_s: Vec3 | None = None
        self.windows = 0  # windows counted

    def gyro(self, t_s: float, rate_frd_rad_s: Sequence[float]) -> None:
        w: Vec3 = (float(rate_frd_rad_s[0]), float(rate_frd_rad_s[1]), float(rate_frd_rad_s[2]))
        self._w_last, self._t_w = w, float(t_s)
        g = self._g
        if not g:
            return  # no anchor yet
        t_last, q_last, _w = g[-1]
        dt = t_s - t_last
        if not (0.0 < dt <= _MAX_GAP_S):
            if dt > _MAX_GAP_S:
                self._restart()
            return
        # each sample's rate over the interval before it, as the pose filter carries its
        # attitude (``PoseFilter._update_imu``): the lag fitted is the one that filter sees
        g.append((float(t_s), integrate_quat(q_last, w, dt), w))

    def attitude(self, t_s: float, q_ned_from_frd: Sequence[float]) -> None:
        q: Quat = (
            float(q_ned_from_frd[0]),
            float(q_ned_from_frd[1]),
            float(q_ned_from_frd[2]),
            float(q_ned_from_frd[3]),
        )
        g = self._g
        if not g or t_s - self._t0 >= WINDOW_S:
            self._close_window()
            self._g.clear()
            if abs(t_s - self._t_w) <= _MAX_GAP_S:  # the anchor, carried by the latest rate
                self._g.append((float(t_s), q, self._w_last))
                self._t0 = float(t_s)
            return
        # G at t_s: from the newest gyro entry at or before it, by the next one's rate (the
        # newest's, past it)
        k = len(g) - 1
        while k > 0 and g[k][0] > t_s:
            k -= 1
        tg, qg, wg = g[k]
        if tg > t_s or t_s - tg > _MAX_GAP_S:
            return  # no gyro around it
        if k + 1 < len(g):
            wg = g[k + 1][2]
        gq = integrate_quat(qg, wg, t_s - tg)
        d = multiply(conjugate(gq), q)
        if d[0] < 0.0:
            d = (-d[0], -d[1], -d[2], -d[3])
        self._rows.append((t_s - self._t0, 2.0 * d[1], 2.0 * d[2], 2.0 * d[3], *wg))

    def _restart(self) -> None:
        self._g.clear()
        self._rows = []
        self._t0 = -math.inf

    def _close_window(self) -> None:
        rows = self._rows
        self._rows = []
        if len(rows) < _MIN_SAMPLES:
            return
        a = np.asarray(rows)
        tau = a[:, 0]
        x = np.column_stack((np.ones_like(tau), tau, tau * tau))
        # take the quadratic in τ out of r and ω of roll and pitch (3 × 3 normal equations:
        # a window's work stays a few hundred µs, once per window)
        y = a[:, (1, 2, 4, 5)]
        res = y - x @ np.linalg.solve(x.T @ x, x.T @ y)
        rr, ww = res[:, 0:2], res[:, 2:4]
        sxy = float((rr * ww).sum())
        sxx = float((ww * ww).sum())
        f = FORGET
        self._sxy = f * self._sxy + sxy
        self._sxx = f * self._sxx + sxx
        if self._sxx <= 0.0:
            return
        c = self._sxy / self._sxx
        # the residuals about this window's fit at the running slope
        e = rr - c * ww
        self._see = f * self._see + float((e * e).sum())
        self._dof = f * self._dof + max(2 * len(rows) - 8, 1)
        self.windows += 1
        se = math.sqrt(self._see / self._dof / self._sxx)
        if self.windows >= 2 and se <= MAX_SE_S and math.isfinite(c):
            self.lag_s = min(max(c, 0.0), MAX_LAG_S)
        # the bias: per axis the slope over τ of r, fitted with the axis' ω beside it (its
        # lag term, whichever way the rate trends over the window)
        bw = np.zeros(3)
        for j in range(3):
            xj = np.column_stack((x[:, 0], tau, a[:, 4 + j]))
            bw[j] = np.linalg.solve(xj.T @ xj, xj.T @ a[:, 1 + j])[1]
        tc = tau - tau.mean()
        wgt = float(tc @ tc)
        self._bxy = f * self._bxy + wgt * bw
        self._bxx = f * self._bxx + wgt
        if self.windows >= MIN_BIAS_WINDOWS and self._bxx > 0.0:
            b = -self._bxy / self._bxx
            if np.all(np.isfinite(b)):
                m = MAX_BIAS_RAD_S
                self.gyro_bias_rad_s = (
                    float(min(max(b[0], -m), m)),
                    float(min(max(b[1], -m), m)),
                    float(min(max(b[2], -m), m)),
                )
