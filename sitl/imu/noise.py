"""IMU error model with named, datasheet-like parameters.

Per output sample (rate f_s, dt = 1/f_s), for each of the accelerometer and gyroscope::

    meas = truth + b_on + b_gm(t) + b_rw(t) + n_white + vib(t)

n_white      white noise, σ = noise_density · √f_s (so that its integral grows as
             density · √t: the angle/velocity random walk of the datasheet).
b_on         turn-on bias, drawn once per power-up (σ = turn_on_bias).
b_gm         bias instability: first-order Gauss–Markov, stationary σ = bias_instability,
             correlation time bias_tau_s.
b_rw         rate random walk: b_rw += σ_rw √dt · N(0, 1).
vib          vibration residual after the IMU's own low-pass: a sinusoid at vibration_hz
             (propeller rate, aliased by the output rate as on a real IMU) of amplitude
             vibration_accel_m_s2 / vibration_gyro_rad_s on each axis with random phases.

The device's own orientation output (``q_orientation``, q_ned_from_sensor) gets
``OrientationErrorModel``: a white body-frame error per sample (σ roll, pitch, heading;
MTi-630-like 0.2°, 0.2°, 1°) and a constant heading offset drawn once (σ heading) — the
same model ``sitl.imu.SimulatedImu`` puts on the wire.

Presets are *datasheet-like* for the Xsens MTi-3 (MEMS, consumer-grade) and MTi-630
(industrial) classes: orders of magnitude from the public datasheets, not a copy of one
revision; the turn-on biases and vibration are our assumptions for a small multirotor.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "ImuNoiseParams",
    "ImuNoiseModel",
    "MTI_3_LIKE",
    "MTI_630_LIKE",
    "NOISELESS",
    "ORIENTATION_SIGMA_MTI_630_LIKE",
    "apply_orientation_error",
    "OrientationErrorModel",
]

_DEG = math.pi / 180.0
_UG = 9.80665e-6  # one micro-g in m/s²

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class ImuNoiseParams:
    """Noise densities per √Hz, biases in the sensor's units (m/s², rad/s)."""

    gyro_noise_density_rad_s_sqrt_hz: float
    gyro_bias_instability_rad_s: float
    gyro_rate_random_walk_rad_s2_sqrt_hz: float
    gyro_turn_on_bias_rad_s: float
    accel_noise_density_m_s2_sqrt_hz: float
    accel_bias_instability_m_s2: float
    accel_random_walk_m_s3_sqrt_hz: float
    accel_turn_on_bias_m_s2: float
    bias_tau_s: float = 100.0
    vibration_hz: float = 87.0
    vibration_accel_m_s2: float = 0.0
    vibration_gyro_rad_s: float = 0.0


MTI_630_LIKE = ImuNoiseParams(
    gyro_noise_density_rad_s_sqrt_hz=0.007 * _DEG,  # 0.007 °/s/√Hz
    gyro_bias_instability_rad_s=8.0 * _DEG / 3600.0,  # 8 °/h
    gyro_rate_random_walk_rad_s2_sqrt_hz=1e-5,
    gyro_turn_on_bias_rad_s=0.2 * _DEG,  # residual after factory calibration (assumed)
    accel_noise_density_m_s2_sqrt_hz=60.0 * _UG,  # 60 µg/√Hz
    accel_bias_instability_m_s2=15.0 * _UG,  # 15 µg
    accel_random_walk_m_s3_sqrt_hz=2e-5,
    accel_turn_on_bias_m_s2=0.004,  # ≈ 0.4 mg (assumed): maps 1:1 into tilt error b/g
    vibration_accel_m_s2=0.3,
    vibration_gyro_rad_s=0.3 * _DEG,
)

MTI_3_LIKE = ImuNoiseParams(
    gyro_noise_density_rad_s_sqrt_hz=0.007 * _DEG,  # 0.007 °/s/√Hz
    gyro_bias_instability_rad_s=10.0 * _DEG / 3600.0,  # 10 °/h
    gyro_rate_random_walk_rad_s2_sqrt_hz=3e-5,
    gyro_turn_on_bias_rad_s=0.3 * _DEG,
    accel_noise_density_m_s2_sqrt_hz=120.0 * _UG,  # 120 µg/√Hz
    accel_bias_instability_m_s2=40.0 * _UG,
    accel_random_walk_m_s3_sqrt_hz=5e-5,
    accel_turn_on_bias_m_s2=0.008,
    vibration_accel_m_s2=0.5,
    vibration_gyro_rad_s=0.5 * _DEG,
)

NOISELESS = ImuNoiseParams(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, vibration_hz=87.0)


class ImuNoiseModel:
    """Stateful error generator: ``apply(t_s, f, w)`` → (f_meas, w_meas), one sample at a time,
    or ``apply_batch`` on arrays sampled at a constant rate."""

    def __init__(self, params: ImuNoiseParams, *, rate_hz: float, seed: int = 0) -> None:
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        self.params = params
        self.rate_hz = float(rate_hz)
        self._rng = np.random.default_rng(seed)
        rng = self._rng
        p = params
        self.gyro_turn_on_rad_s: F64 = rng.normal(0.0, 1.0, 3) * p.gyro_turn_on_bias_rad_s
        self.accel_turn_on_m_s2: F64 = rng.normal(0.0, 1.0, 3) * p.accel_turn_on_bias_m_s2
        self._gm_g: F64 = rng.normal(0.0, 1.0, 3) * p.gyro_bias_instability_rad_s
        self._gm_a: F64 = rng.normal(0.0, 1.0, 3) * p.accel_bias_instability_m_s2
        self._rw_g: F64 = np.zeros(3)
        self._rw_a: F64 = np.zeros(3)
        self._vib_phase: F64 = rng.uniform(0.0, 2 * math.pi, 6)

    def gyro_bias_rad_s(self) -> F64:
        """The current total gyro bias (truth, for tests)."""
        return np.asarray(self.gyro_turn_on_rad_s + self._gm_g + self._rw_g, dtype=np.float64)

    def accel_bias_m_s2(self) -> F64:
        return np.asarray(self.accel_turn_on_m_s2 + self._gm_a + self._rw_a, dtype=np.float64)

    def apply(self, t_s: float, f_m_s2: F64, w_rad_s: F64) -> tuple[F64, F64]:
        """One noisy sample; call at the model's rate (the biases step by 1/rate_hz).

        One draw of 18 normals (the same stream as six draws of 3) and plain-float sums in
        the order of the array expressions of tests/sitl/_reference.py: identical results."""
        p = self.params
        dt = 1.0 / self.rate_hz
        a = math.exp(-dt / p.bias_tau_s)
        k = math.sqrt(1.0 - a * a)
        z = self._rng.standard_normal(18).tolist()
        sq = math.sqrt(dt)
        sf = math.sqrt(self.rate_hz)
        kg, ka = k * p.gyro_bias_instability_rad_s, k * p.accel_bias_instability_m_s2
        rg, ra = p.gyro_rate_random_walk_rad_s2_sqrt_hz * sq, p.accel_random_walk_m_s3_sqrt_hz * sq
        gm_g = [a * x + kg * n for x, n in zip(self._gm_g.tolist(), z[0:3], strict=True)]
        gm_a = [a * x + ka * n for x, n in zip(self._gm_a.tolist(), z[3:6], strict=True)]
        rw_g = [x + rg * n for x, n in zip(self._rw_g.tolist(), z[6:9], strict=True)]
        rw_a = [x + ra * n for x, n in zip(self._rw_a.tolist(), z[9:12], strict=True)]
        self._gm_g, self._gm_a = np.array(gm_g), np.array(gm_a)
        self._rw_g, self._rw_a = np.array(rw_g), np.array(rw_a)
        vib = np.sin(2 * math.pi * p.vibration_hz * t_s + self._vib_phase).tolist()
        na, ng = p.accel_noise_density_m_s2_sqrt_hz * sf, p.gyro_noise_density_rad_s_sqrt_hz * sf
        va, vg = p.vibration_accel_m_s2, p.vibration_gyro_rad_s
        ta, tg = self.accel_turn_on_m_s2.tolist(), self.gyro_turn_on_rad_s.tolist()
        fi = np.asarray(f_m_s2, dtype=np.float64).tolist()
        wi = np.asarray(w_rad_s, dtype=np.float64).tolist()
        f = np.array(
            [fi[i] + (ta[i] + gm_a[i] + rw_a[i]) + na * z[12 + i] + va * vib[i] for i in range(3)]
        )
        w = np.array(
            [wi[i] + (tg[i] + gm_g[i] + rw_g[i]) + ng * z[15 + i] + vg * vib[3 + i]
             for i in range(3)]
        )  # fmt: skip
        return f, w

    def apply_batch(self, t_s: F64, f_m_s2: F64, w_rad_s: F64) -> tuple[F64, F64, F64]:
        """Noisy (N,3) arrays and the true gyro bias (N,3), sample by sample."""
        n = len(t_s)
        fo = np.empty((n, 3))
        wo = np.empty((n, 3))
        bo = np.empty((n, 3))
        for i in range(n):
            fo[i], wo[i] = self.apply(float(t_s[i]), f_m_s2[i], w_rad_s[i])
            bo[i] = self.gyro_bias_rad_s()
        return fo, wo, bo


ORIENTATION_SIGMA_MTI_630_LIKE = (0.0035, 0.0035, 0.017)  # roll, pitch, heading σ (rad)


def apply_orientation_error(
    q_ref: Sequence[float], e_body_rad: Sequence[float], heading_offset_rad: float
) -> tuple[float, float, float, float]:
    """q_ref ⊗ exp(e_body) rotated about NED down by heading_offset (q_ned_from_sensor)."""
    from kinematics.transforms import from_axis_angle, multiply, normalize

    q = normalize(q_ref)
    ang = math.sqrt(sum(float(c) * float(c) for c in e_body_rad))
    if ang > 0.0:
        q = multiply(q, from_axis_angle(tuple(float(c) for c in e_body_rad), ang))
    if heading_offset_rad != 0.0:
        q = multiply(from_axis_angle((0.0, 0.0, 1.0), heading_offset_rad), q)
    w, x, y, z = normalize(q)
    return (w, x, y, z)


class OrientationErrorModel:
    """The device's orientation output error (see the module docstring), one rng stream."""

    def __init__(
        self,
        sigma_rad: Sequence[float] = ORIENTATION_SIGMA_MTI_630_LIKE,
        *,
        rng: np.random.Generator | None = None,
        seed: int = 0,
    ) -> None:
        self.sigma_rad = tuple(float(c) for c in sigma_rad)
        self._rng = rng if rng is not None else np.random.default_rng(seed)
        self.heading_offset_rad = float(self._rng.normal(0.0, self.sigma_rad[2]))

    def apply(self, q_ref: Sequence[float]) -> tuple[float, float, float, float]:
        e = self._rng.normal(0.0, 1.0, 3) * np.array(self.sigma_rad)
        return apply_orientation_error(q_ref, e.tolist(), self.heading_offset_rad)
