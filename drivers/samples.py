"""Timestamped samples that the drivers hand to the estimators and the controller.

Every sample is frozen and carries ``t_s``: the time it was *valid*, on the local monotonic
clock (``time.monotonic()``; CLOCK_MONOTONIC is system-wide, so the simulator's truth log and
the companion's logs share it). ``rx_t_s`` is when it arrived; ``rx_t_s - t_s`` is its age.
Quaternions are (w, x, y, z); ``q_ned_from_frd`` maps body FRD vectors into NED
(see ``kinematics.transforms``). Raw units are converted by the decoders, once.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from kinematics.transforms import Quat, Vec3

__all__ = [
    "AttitudeSample",
    "PositionSample",
    "OdometrySample",
    "ImuSample",
    "LandedState",
    "LandedStateSample",
    "HeartbeatSample",
]


@dataclass(frozen=True, slots=True)
class AttitudeSample:
    """Attitude of the body FRD in NED, with body rates (rad/s, FRD)."""

    t_s: float
    rx_t_s: float
    q_ned_from_frd: Quat
    rates_frd_rad_s: Vec3
    source: str  # "autopilot", "mocap", "imu"


@dataclass(frozen=True, slots=True)
class PositionSample:
    """Position (m) and velocity (m/s) of the body origin in NED; None where not measured."""

    t_s: float
    rx_t_s: float
    position_ned_m: Vec3
    velocity_ned_m_s: Vec3 | None
    source: str


@dataclass(frozen=True, slots=True)
class OdometrySample:
    """Full pose (ODOMETRY, ATT_POS_MOCAP, VISION_POSITION_ESTIMATE), NED / FRD."""

    t_s: float
    rx_t_s: float
    position_ned_m: Vec3
    q_ned_from_frd: Quat
    velocity_ned_m_s: Vec3 | None
    rates_frd_rad_s: Vec3 | None
    source: str


@dataclass(frozen=True, slots=True)
class ImuSample:
    """Specific force (m/s², accelerometer reading) and angular rate (rad/s) in the sensor frame.

    ``frame`` names the sensor frame: "frd" for the autopilot's IMU (MAVLink), or "imu" for an
    external IMU whose mounting rotation comes from config.
    """

    t_s: float
    rx_t_s: float
    accel_m_s2: Vec3
    gyro_rad_s: Vec3
    frame: str
    source: str
    q_orientation: Quat | None = None  # the IMU's own orientation estimate, if it sends one


class LandedState(IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass(frozen=True, slots=True)
class LandedStateSample:
    t_s: float
    rx_t_s: float
    landed_state: LandedState


@dataclass(frozen=True, slots=True)
class HeartbeatSample:
    """The autopilot's HEARTBEAT: armed flag, flavour and mode."""

    t_s: float
    rx_t_s: float
    system_id: int
    component_id: int
    autopilot: str  # "ardupilot", "px4", "other"
    armed: bool
    custom_mode: int
    base_mode: int
    system_status: int
