"""The pose source: samples routed to the estimator, and the latest raw pose kept.

:class:`PoseKeeper` takes every sample the link and the IMU deliver (tick step 1 of
``companion.control.loop``) and feeds those of the configured pose source to the estimator made by
:func:`make_estimator`; it keeps the latest pose as received (the thesis's way), the
autopilot's armed and landed state, the recent fresh estimates, and the last
``SAMPLE_HISTORY_S`` of the pose source's samples and of the IMU beside it (both for a
capture: ``companion.control.capture``, ``estimators.pose_smoother``).
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Generator, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.config import Config
from companion.control.controller import BodyPose
from drivers.samples import (
    AttitudeSample,
    HeartbeatSample,
    ImuSample,
    LandedState,
    LandedStateSample,
    OdometrySample,
    PositionSample,
)
from estimators.pose_smoother import VERTICAL_HALF_WINDOW_S, Smoothed, smoothing_steps
from kinematics import transforms as tf
from kinematics.transforms import Vec3

__all__ = ["PoseKeeper", "SampleRing", "make_estimator", "SAMPLE_HISTORY_S"]

log = logging.getLogger(__name__)

AP_ORIENTATION_MAX_AGE_S = 0.05  # the autopilot's attitude beside its IMU sample, at most
SAMPLE_HISTORY_S = 1.5  # raw samples kept for a capture's smoothing (its window and wait)


class SampleRing:
    """The newest rows of ``width`` floats (time first), at most ``capacity``; ``rows()``
    gives those of the last ``SAMPLE_HISTORY_S`` before the newest, in arrival order.
    Appending is one row copy: cheap enough for every sample on the loop's thread."""

    def __init__(self, width: int, capacity: int) -> None:
        self._buf = np.zeros((capacity, width))
        self._n = 0

    def append(self, row: tuple[float, ...]) -> None:
        self._buf[self._n % len(self._buf)] = row
        self._n += 1

    def rows(self) -> NDArray[np.float64]:
        cap = len(self._buf)
        if self._n <= cap:
            out = self._buf[: self._n].copy()
        else:
            i = self._n % cap
            out = np.concatenate((self._buf[i:], self._buf[:i]))
        if len(out):
            out = out[out[:, 0] >= out[-1, 0] - SAMPLE_HISTORY_S]
        return out

    def clear(self) -> None:
        self._n = 0


class PoseKeeper:
    """Feeds samples to the estimator and keeps the latest raw pose (the thesis's way).

    ``source``: "autopilot" (ATTITUDE_QUATERNION + LOCAL_POSITION_NED or ODOMETRY from the
    autopilot), "mocap" (ODOMETRY/ATT_POS_MOCAP/VISION_POSITION_ESTIMATE from a relay), "imu"
    (IMU only: attitude filter + high-passed inertial translation)."""

    def __init__(
        self,
        source: str,
        estimator: Any,
        *,
        stale_s: float,
        imu_frame: str = "frd",
        q_frd_from_imu: Sequence[float] = (1.0, 0.0, 0.0, 0.0),
        smooth_vertical_half_window_s: float = VERTICAL_HALF_WINDOW_S,
    ) -> None:
        self.source = source
        # an external IMU's own orientation is q_ned_from_sensor: ⊗ q_imu_from_frd gives the
        # drone's attitude (the thesis's way in IMU-only mode uses it as received)
        self._q_imu_from_frd = tf.conjugate(tf.normalize(q_frd_from_imu))
        self.imu_frame = imu_frame  # which IMU stream is the pose source (one only)
        self.estimator = estimator
        self.stale_s = stale_s
        self.smooth_vertical_half_window_s = smooth_vertical_half_window_s
        self.raw_q: tuple[float, float, float, float] | None = None
        self.raw_q_t = -math.inf
        self.raw_q_rx = -math.inf
        self.raw_p: Vec3 | None = None
        self.raw_p_t = -math.inf
        self.raw_p_rx = -math.inf
        self.last_rx_s = -math.inf  # arrival of the newest pose sample (latency bench)
        self.new_pose = False
        self.armed: bool | None = None
        self.landed: bool | None = None
        self.n_samples = 0
        self._imu_has_q = False  # the IMU stream carries its own orientation
        # IMU only on the autopilot's IMU (HIGHRES_IMU carries no orientation): the autopilot's
        # attitude is that device's orientation output, as an MTi's is in its MTData2 packet
        self._ap_q: tuple[float, float, float, float] | None = None
        self._ap_q_t = -math.inf
        self.recent: deque[BodyPose] = deque(maxlen=64)  # fresh estimates, for a capture
        # the pose source's samples and the IMU beside it, for a capture's smoothing; rings
        # long enough for SAMPLE_HISTORY_S of a 250 Hz pose and a 1 kHz IMU
        self.attitude_rows = SampleRing(5, 512)  # t, q_ned_from_frd
        self.position_rows = SampleRing(4, 512)  # t, p NED
        self.imu_rows = SampleRing(7, 2048)  # t, specific force FRD, rates FRD

    def feed(self, s: Any) -> None:
        if isinstance(s, HeartbeatSample):
            self.armed = bool(s.armed)
            return
        if isinstance(s, LandedStateSample):
            if s.landed_state in (LandedState.ON_GROUND,):
                self.landed = True
            elif s.landed_state in (LandedState.IN_AIR, LandedState.TAKEOFF, LandedState.LANDING):
                self.landed = False
            return
        src = self.source
        use = False
        if isinstance(s, OdometrySample):
            want = "mocap" if src == "mocap" else "autopilot"
            if s.source == want and src != "imu":
                use = True
                self.raw_q, self.raw_q_t, self.raw_q_rx = s.q_ned_from_frd, s.t_s, s.rx_t_s
                self.raw_p, self.raw_p_t, self.raw_p_rx = s.position_ned_m, s.t_s, s.rx_t_s
                self.attitude_rows.append((s.t_s, *s.q_ned_from_frd))
                self.position_rows.append((s.t_s, *s.position_ned_m))
        elif isinstance(s, AttitudeSample):
            # only the configured source's attitude: autopilot, the attitude of the pose;
            # imu, the autopilot's attitude is that of its own IMU, the raw attitude the
            # thesis's way uses while the IMU stream carries no orientation of its own (not
            # fed to our IMU filter); mocap, never (the mocap sample carries the attitude)
            if src == "autopilot" or (src == "imu" and not self._imu_has_q):
                self.raw_q, self.raw_q_t, self.raw_q_rx = s.q_ned_from_frd, s.t_s, s.rx_t_s
            if s.source == "autopilot":
                self._ap_q, self._ap_q_t = s.q_ned_from_frd, s.t_s
            use = src == "autopilot"
            if use:
                self.attitude_rows.append((s.t_s, *s.q_ned_from_frd))
        elif isinstance(s, PositionSample):
            if src == "autopilot" and s.source == "autopilot":
                use = True
                self.raw_p, self.raw_p_t, self.raw_p_rx = s.position_ned_m, s.t_s, s.rx_t_s
                self.position_rows.append((s.t_s, *s.position_ned_m))
        elif isinstance(s, ImuSample):
            if s.frame != self.imu_frame:
                return  # a second IMU stream would feed the filter twice
            if src == "imu":
                use = True
                if s.q_orientation is not None and all(math.isfinite(c) for c in s.q_orientation):
                    self._imu_has_q = True  # from now on the IMU's own attitude only
                    q = s.q_orientation
                    if s.frame == "imu":
                        q = tf.normalize(tf.multiply(q, self._q_imu_from_frd))
                    self.raw_q, self.raw_q_t, self.raw_q_rx = q, s.t_s, s.rx_t_s
                self.raw_p, self.raw_p_t, self.raw_p_rx = (0.0, 0.0, 0.0), s.t_s, s.rx_t_s
            else:
                # autopilot and mocap: the pose filter is driven by the IMU between pose
                # samples (its gyro carries the delayed attitude to now, its accelerometer the
                # position: a mocap system measures the pose only)
                use = True
                if s.frame == "frd":
                    self.imu_rows.append((s.t_s, *s.accel_m_s2, *s.gyro_rad_s))
        if not use:
            return
        self.n_samples += 1
        if not isinstance(s, ImuSample) or src == "imu":
            self.last_rx_s = max(self.last_rx_s, s.rx_t_s)
            self.new_pose = True
        if self.estimator is not None:
            if src == "imu" and isinstance(s, ImuSample):
                s = self._with_autopilot_orientation(s)
            try:
                self.estimator.update(s)
            except Exception:  # noqa: BLE001 - a filter must never stop the loop
                log.exception("estimator update failed")

    def _with_autopilot_orientation(self, s: ImuSample) -> ImuSample:
        """The autopilot's IMU sample with the autopilot's attitude (of at most
        ``AP_ORIENTATION_MAX_AGE_S`` before it) as the device orientation: the IMU filter
        starts from it (the lean into the wind, which a multirotor's accelerometer cannot
        show) and takes its heading (yaw only; the tilt stays the IMU's own). Other samples
        as they are."""
        if s.frame != "frd" or s.q_orientation is not None or self._ap_q is None:
            return s
        if abs(s.t_s - self._ap_q_t) > AP_ORIENTATION_MAX_AGE_S:
            return s
        return ImuSample(s.t_s, s.rx_t_s, s.accel_m_s2, s.gyro_rad_s, s.frame, s.source, self._ap_q)

    def smoothing(self, t_s: float) -> Generator[None, None, Smoothed | None] | None:
        """The steps of the pose's smoothing at ``t_s`` from the pose source's samples and the
        IMU around it, as they are now (``estimators.pose_smoother.smoothing_steps``: the pose
        NED, q_ned_from_frd, or None without enough samples); None for the IMU-only source,
        which has no pose samples."""
        if self.source == "imu":
            return None
        return smoothing_steps(
            t_s, self.attitude_rows.rows(), self.position_rows.rows(), self.imu_rows.rows(),
            vertical_half_window_s=self.smooth_vertical_half_window_s,
        )  # fmt: skip

    def raw_pose(self, now_s: float) -> tuple[BodyPose | None, bool]:
        """The latest pose as received (thesis): (pose, fresh)."""
        if self.raw_q is None or self.raw_p is None:
            return None, False
        t = min(self.raw_q_t, self.raw_p_t)
        fresh = now_s - t <= self.stale_s
        return BodyPose(t, self.raw_p, self.raw_q), fresh

    def estimated_pose(self, t_s: float, now_s: float) -> tuple[BodyPose | None, bool]:
        """The filter's pose at t_s (extrapolated): (pose, fresh)."""
        if self.estimator is None:
            return self.raw_pose(now_s)
        if self.raw_p is None or (self.source != "imu" and self.raw_q is None):
            # nothing received from the pose source yet: no pose (the filter's would be the
            # origin, level), not one made up
            return None, False
        try:
            e = self.estimator.estimate_at(t_s)
        except Exception:  # noqa: BLE001
            log.exception("estimate_at failed")
            return None, False
        # one NaN or inf makes the sum so (as would values past 1e307, a broken state too)
        if not math.isfinite(
            sum(e.position_ned_m) + sum(e.q_ned_from_frd)
            + sum(e.velocity_ned_m_s) + sum(e.rates_frd_rad_s)
        ):  # fmt: skip
            return None, False
        fresh = (not e.stale) and e.healthy  # IMU only: healthy once the high-pass settled
        if self.source != "imu" and e.position_kind == "none":
            fresh = False
        pose = BodyPose(
            t_s, e.position_ned_m, e.q_ned_from_frd, e.velocity_ned_m_s, e.rates_frd_rad_s
        )
        if fresh:
            self.recent.append(pose)
        else:
            self.recent.clear()
        return pose, fresh


def make_estimator(cfg: Config) -> Any:
    """The filter for the configured pose source (estimators package)."""
    if cfg.pose.source == "imu":
        from estimators.imu_translation import ImuTranslation

        # external IMU samples come in the sensor frame: FRD ← base ← IMU (mount, config)
        q_frd_from_imu = tf.multiply(cfg.mount.q_frd_from_base, cfg.imu.q_base_from_imu)
        fh, fv = cfg.pose.imu_crossover_hz, cfg.pose.imu_crossover_vertical_hz
        est = ImuTranslation(
            q_frd_from_sensor=q_frd_from_imu,
            crossover_hz=(fh, fh, fv),
            # the DC zeros: horizontal f_c/20, where the tilt error's leak (g δθ, larger than
            # the motion below 0.1 Hz) is least; vertical f_c/300, where the complement's
            # excess 2 k f_b/f_c is small (docs/estimators.md, bench imu-hold)
            dc_block_hz=(fh / 20.0, fh / 20.0, fv / 300.0),
            gain=(cfg.pose.imu_gain_horizontal,) * 2 + (cfg.pose.imu_gain_vertical,),
            accel_noise_m_s2_sqrt_hz=cfg.pose.imu_accel_noise_m_s2_sqrt_hz,
            settle_s=cfg.pose.imu_settle_s,
        )
        est.set_stale_after_s(cfg.safety.pose_stale_s)  # what ARM_POSE_TMO_S shows
        return est
    from estimators.pose_filter import PoseFilter

    # mocap: Vicon-grade samples. autopilot: its EKF's output, already fused and smooth: the
    # filter only carries it to the tick's time (a 1 cm σ let the IMU-driven prediction
    # wander 2.5–3 mm from it; tests/companion/test_pose_source_autopilot.py)
    sigma = 0.0005 if cfg.pose.source == "mocap" else 0.001
    # mocap: its quaternion's white noise (0.05°: 0.3 mm at the plate, most of ours' > 5 Hz
    # error) blended out over pose.mocap_attitude_smoothing_s, the gyro carrying the motion
    # with its lag and bias fitted (pose.mocap_imu_lag_fit, estimators.imu_lag); the
    # autopilot's attitude is an EKF's, smooth
    mocap = cfg.pose.source == "mocap"
    smoothing = cfg.pose.mocap_attitude_smoothing_s if mocap else 0.0
    # mocap: the autopilot's IMU's acceleration bias learnt from the mocap (τ ≈ 7 s): the
    # turn-on bias (0.02 m/s² class) otherwise puts 0.05–0.08 mm into the position and 2 mm/s
    # into the velocity. Not on the autopilot's estimate: an EKF output wanders on
    # its own, and would be learnt as a bias of the IMU
    bias_gain = 1.0 if cfg.pose.source == "mocap" else 0.0
    return PoseFilter(
        position_sigma_m=sigma,
        imu_accel_sigma_m_s2=cfg.pose.mocap_accel_sigma_m_s2 if mocap else 0.5,
        stale_after_s=cfg.safety.pose_stale_s,
        attitude_smoothing_s=smoothing,
        rate_fit_s=0.03,
        accel_bias_gain=bias_gain,
        imu_lag_fit=cfg.pose.mocap_imu_lag_fit and mocap,
    )
