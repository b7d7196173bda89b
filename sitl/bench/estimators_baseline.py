"""filterpy twins of the estimators' fast algebra (benchmark baseline and test oracle).

Not for use in the service: ``estimators`` carries only its fast paths, and the runtime never
imports filterpy. These run the same filters on filterpy's textbook implementations, passed
in through the estimators' injection points, so the fast code is checked against them in the
tests (tests/estimators) and timed beside them by ``delta-companion bench estimators``:

* ``FilterpyPvCore``: ``PoseFilter(core=FilterpyPvCore())``, the position/velocity filter of
  ``estimators._pv_core`` on filterpy's 6-state ``KalmanFilter``;
* ``FilterpyEkfAlgebra``: ``AttitudeEkf(algebra=FilterpyEkfAlgebra())``, the covariance
  prediction and the 3-D gain on filterpy's ``ExtendedKalmanFilter``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from estimators.pose_filter import Snapshot

__all__ = ["FilterpyEkfAlgebra", "FilterpyPvCore"]

F64 = NDArray[np.float64]
_N = 9  # AttitudeEkf's error state


class FilterpyEkfAlgebra:
    """``AttitudeEkf``'s ``EkfAlgebra`` on filterpy's ``ExtendedKalmanFilter`` (9 states).

    The filter object is scratch: P (and F, Q, H) are set before each step, so its own state
    between steps does not matter.
    """

    def __init__(self) -> None:
        from filterpy.kalman import ExtendedKalmanFilter

        self.kf = ExtendedKalmanFilter(dim_x=_N, dim_z=3)
        self.kf.x = np.zeros((_N, 1))
        self._eye3 = np.eye(3)

    def predict_covariance(self, P: F64, F: F64, q_diag: F64) -> F64:
        kf = self.kf
        kf.P = P.copy()
        kf.F = F.copy()
        kf.Q = np.diag(q_diag)
        kf.predict()  # x = Fx ; P = FPF' + Q
        return np.array(kf.P, dtype=np.float64)

    def gain(self, P: F64, col: int, H3: F64, var: float, s_inv: F64) -> F64:
        H = np.zeros((3, _N))
        H[:, col : col + 3] = H3
        kf = self.kf
        kf.x = np.zeros((_N, 1))
        kf.P = P.copy()
        # filterpy's EKF.update with h(x) = H x about x = 0; its K = P H' S⁻¹ (own S⁻¹) does
        # not depend on z
        kf.update(np.zeros((3, 1)), HJacobian=lambda _x: H, Hx=lambda x: H @ x, R=var * self._eye3)
        return np.array(kf.K, dtype=np.float64)


class FilterpyPvCore:
    """``estimators._pv_core``'s filter on filterpy's 6-state ``KalmanFilter`` (a ``PvCore``)."""

    def __init__(self) -> None:
        from filterpy.kalman import KalmanFilter

        self.kf = KalmanFilter(dim_x=6, dim_z=3, dim_u=3)

    def init(self, p: Sequence[float], v: Sequence[float], var_p: float, var_v: float) -> None:
        self.kf.x = np.array([*p, *v], dtype=np.float64).reshape(6, 1)
        self.kf.P = np.diag([var_p] * 3 + [var_v] * 3)

    def snapshot(self) -> Snapshot:
        return (
            tuple(float(c) for c in np.asarray(self.kf.x).ravel()),
            tuple(float(c) for c in np.asarray(self.kf.P).ravel()),
        )

    def restore(self, s: Snapshot) -> None:
        self.kf.x = np.array(s[0], dtype=np.float64).reshape(6, 1)
        self.kf.P = np.array(s[1], dtype=np.float64).reshape(6, 6)

    def propagate(self, dt: float, a: Sequence[float], acc_var: float) -> None:
        from filterpy.common import Q_discrete_white_noise

        eye = np.eye(3)
        F = np.block([[eye, eye * dt], [np.zeros((3, 3)), eye]])
        B = np.vstack([eye * (0.5 * dt * dt), eye * dt])
        q1 = Q_discrete_white_noise(dim=2, dt=dt, var=acc_var)
        Q = np.kron(q1, eye)  # per-axis blocks in (p, v) order
        u = np.array(a, dtype=np.float64).reshape(3, 1)
        self.kf.predict(u=u, B=B, F=F, Q=Q)  # x = Fx + Bu ; P = FPF' + Q

    def _s(self, H: F64, R: F64) -> tuple[F64, F64]:
        P = np.asarray(self.kf.P)
        return H @ P @ H.T + R, H

    def pos_mahalanobis(self, z: Sequence[float], r: Sequence[float]) -> float:
        H = np.hstack([np.eye(3), np.zeros((3, 3))])
        S, _ = self._s(H, np.diag(list(r)))
        y = np.array(z, dtype=np.float64) - (H @ np.asarray(self.kf.x)).ravel()
        return float(y @ np.linalg.solve(S, y))

    def update_pos(self, z: Sequence[float], r: Sequence[float]) -> None:
        H = np.hstack([np.eye(3), np.zeros((3, 3))])
        self.kf.update(np.array(z, dtype=np.float64).reshape(3, 1), R=np.diag(list(r)), H=H)

    def posvel_mahalanobis(
        self, z: Sequence[float], zv: Sequence[float], r: Sequence[float], rv: Sequence[float]
    ) -> float:
        H = np.eye(6)
        S, _ = self._s(H, np.diag([*r, *rv]))
        y = np.array([*z, *zv], dtype=np.float64) - np.asarray(self.kf.x).ravel()
        return float(y @ np.linalg.solve(S, y))

    def update_posvel(
        self, z: Sequence[float], zv: Sequence[float], r: Sequence[float], rv: Sequence[float]
    ) -> None:
        zz = np.array([*z, *zv], dtype=np.float64).reshape(6, 1)
        self.kf.update(zz, R=np.diag([*r, *rv]), H=np.eye(6))

    def mean(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        x = np.asarray(self.kf.x).ravel()
        return (float(x[0]), float(x[1]), float(x[2])), (float(x[3]), float(x[4]), float(x[5]))

    def var_diag(self) -> tuple[float, ...]:
        d = np.diag(np.asarray(self.kf.P))
        return tuple(float(c) for c in d)

    def finite(self) -> bool:
        return bool(np.all(np.isfinite(self.kf.x)) and np.all(np.isfinite(self.kf.P)))
