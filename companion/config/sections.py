"""The configuration's sections: what each holds, its units and its defaults (the thesis
robot on the simulated world)."""

from __future__ import annotations

from dataclasses import dataclass, field

from kinematics.geometry import THESIS_GEOMETRY, Geometry
from kinematics.transforms import (
    BASE_POSITION_FRD_DEFAULT_M,
    Q_FRD_FROM_BASE_DEFAULT,
    Quat,
    Vec3,
)

from .checks import ConfigError

__all__ = [
    "POSE_SOURCES",
    "CONTROLLERS",
    "STOP_POLICIES",
    "START_MODES",
    "DEFAULT_RATES_HZ",
    "MOCAP_DEFAULT_RATES_HZ",
    "MountConfig",
    "ServoConfig",
    "AutopilotConfig",
    "PoseConfig",
    "ImuConfig",
    "MavlinkConfig",
    "ControlConfig",
    "SafetyConfig",
    "LogConfig",
    "Config",
]

POSE_SOURCES = ("autopilot", "mocap", "imu")
CONTROLLERS = ("ours", "thesis", "off")
STOP_POLICIES = ("torque_off", "hold")
START_MODES = ("disabled", "stowed", "hold_body", "hold_world", "track")

# Message rates the controller asks the autopilot for (MAV_CMD_SET_MESSAGE_INTERVAL).
DEFAULT_RATES_HZ: dict[str, float] = {
    "ATTITUDE_QUATERNION": 100.0,
    "LOCAL_POSITION_NED": 50.0,
    "ODOMETRY": 100.0,
    "HIGHRES_IMU": 200.0,  # one IMU stream only: two would feed every sample twice
    "EXTENDED_SYS_STATE": 2.0,
}
# The mocap source's pose comes from the relay; of the autopilot it uses the IMU (the pose
# filter's prediction) and the landed state: its pose streams are not asked for by default
# (at 250 datagrams/s they would cost the loop a decode and a wake-up each, for nothing).
MOCAP_DEFAULT_RATES_HZ: dict[str, float] = {
    k: v for k, v in DEFAULT_RATES_HZ.items() if k in ("HIGHRES_IMU", "EXTENDED_SYS_STATE")
}


@dataclass(frozen=True, slots=True)
class MountConfig:
    """Where the arm's base sits on the drone: base origin in body FRD (m), base→FRD rotation."""

    base_position_frd_m: Vec3 = BASE_POSITION_FRD_DEFAULT_M
    q_frd_from_base: Quat = Q_FRD_FROM_BASE_DEFAULT


@dataclass(frozen=True, slots=True)
class ServoConfig:
    """The Dynamixel chain: port (path or URL), ids in leg order 1..3, calibration and gains.

    ``zero_offset_ticks``/``direction`` map the thesis joint angle to servo ticks:
    ticks = zero_offset_ticks + direction · θ · 4096 / 2π (drivers.dynamixel.arm).
    Gains are in the e-manual's control-table units (Position P/I/D Gain, Feedforward
    1st/2nd Gain, Profile Velocity), one per servo in id order (a single number in the file
    sets all three; ``delta-companion servos tune --write-config`` writes three).
    """

    port: str = "/dev/ttyUSB0"
    baud: int = 4_000_000
    ids: tuple[int, int, int] = (1, 2, 3)
    model_numbers: tuple[int, ...] = (1030, 1020)
    zero_offset_ticks: Vec3 = (2048.0, 2048.0, 2048.0)
    direction: tuple[int, int, int] = (1, 1, 1)
    position_p_gain: tuple[int, int, int] = (850, 850, 850)
    position_i_gain: tuple[int, int, int] = (0, 0, 0)
    position_d_gain: tuple[int, int, int] = (0, 0, 0)
    feedforward_1st_gain: tuple[int, int, int] = (0, 0, 0)  # acts only with a profile
    feedforward_2nd_gain: tuple[int, int, int] = (0, 0, 0)
    profile_velocity: tuple[int, int, int] = (0, 0, 0)  # 0 = no profile (a step each tick)
    profile_acceleration: int = 0
    joint_min_rad: float = -0.6
    joint_max_rad: float = 1.55
    timeout_s: float = 0.004  # slack beyond the wire time; a lost reply costs < 1 tick
    watchdog_s: float = 0.1
    stop_policy: str = "torque_off"
    fault_policy: str = "hold"
    # the servo model used by the feed-forward (XM430-W210 datasheet at 12 V; inertia and
    # friction are estimates, the same as the simulator's)
    stall_torque_nm: float = 3.0
    no_load_speed_rpm: float = 77.0
    rotor_inertia_kg_m2: float = 5.6e-3
    friction_nm: float = 0.02
    # each servo's torque per ampere of Present Current (N·m/A, id order), as
    # ``delta-companion servos calibrate-force`` measures it; None: the datasheet's stall
    # point (stall_torque_nm / 2.3 A) for all three
    torque_constant_nm_a: Vec3 | None = None


@dataclass(frozen=True, slots=True)
class AutopilotConfig:
    """The link to the flight controller: pymavlink URL (or serial device + baud)."""

    url: str = "udpin:127.0.0.1:14540"  # loopback: behind a router on this computer
    baud: int = 921_600
    link_timeout_s: float = 2.0
    rates_hz: tuple[tuple[str, float], ...] = tuple(DEFAULT_RATES_HZ.items())

    @property
    def rates(self) -> dict[str, float]:
        return dict(self.rates_hz)


@dataclass(frozen=True, slots=True)
class PoseConfig:
    """Which pose the controller compensates: autopilot estimate, mocap relay, or IMU only."""

    source: str = "autopilot"
    max_age_s: float = 0.25
    # IMU only (estimators.complementary_highpass): the first-order crossover of the inertial
    # translation (horizontal, vertical), and how much of the band above it each compensates;
    # vertical none by default, and then the vertical is left to the drone altogether, tilt
    # part included (bench imu-hold: any vertical gain, or the tilt part alone, puts some
    # seeds above off); the accelerometer's white-noise density sets each axis' run-time
    # Wiener gain (estimators.imu_translation: less where the motion is below its noise)
    imu_crossover_hz: float = 0.5
    imu_crossover_vertical_hz: float = 1.0
    imu_gain_horizontal: float = 0.25
    imu_gain_vertical: float = 0.0
    imu_accel_noise_m_s2_sqrt_hz: float = 0.002
    imu_settle_s: float = 10.0  # IMU only: no compensation before the filter has settled
    # mocap only (estimators.pose_filter, companion.control.pose_source.make_estimator): the
    # acceleration noise the IMU-driven position model assumes (the accelerometer's white
    # noise, 0.03 m/s² a sample for a consumer MEMS part at 200 Hz, plus the motion between
    # its samples and its bias until learnt: below 0.1 the position wanders), the τ of the
    # blend of each mocap attitude into the gyro-carried one, and whether the gyro's lag
    # behind the mocap stamps and its bias are fitted online and taken off
    # (estimators.imu_lag; without it a τ over 0.05 s is pulled off by both). The former
    # defaults were 0.5 m/s², 0.04 s, no fit: over eight lockstep holds (docs/estimators.md,
    # "Mocap") the pose estimate's part of the plate error fell from 0.21/0.21/0.17 to
    # 0.14/0.15/0.13 mm RMS (x/y/z)
    mocap_accel_sigma_m_s2: float = 0.15
    mocap_attitude_smoothing_s: float = 0.2
    mocap_imu_lag_fit: bool = True
    # a hold point's smoothing (estimators.pose_smoother; the mocap source only): the
    # vertical position fitted over ± this (the horizontal and the attitude over ±0.5 s);
    # the former 0.5 s left the held point's vertical 0.10 mm RMS off over eight lockstep
    # holds, 0.3 s 0.07 (docs/estimators.md, "Mocap")
    mocap_capture_vertical_half_window_s: float = 0.3


@dataclass(frozen=True, slots=True)
class ImuConfig:
    """An external serial IMU (Xsens MTi); port empty = use the autopilot's IMU over MAVLink
    (HIGHRES_IMU / SCALED_IMU, body FRD). Mounting rotation IMU→base."""

    port: str = ""
    baud: int = 921_600
    q_base_from_imu: Quat = (1.0, 0.0, 0.0, 0.0)
    # lever arm: the IMU's position from the base origin (base coordinates, m). None: no
    # correction (the accelerometer is taken to read the drone body origin's specific force,
    # as the simulated world's IMU does). Set it on hardware: the service then gives the
    # filter the specific force at the FRD origin (f − ω̇ × r − ω × (ω × r)).
    position_base_m: Vec3 | None = None
    # at start the service sets the MTi's output (drivers.imu.mti) at rate_hz; false: it
    # only verifies it and refuses to start if it differs (a device set up by other tools)
    configure: bool = True
    rate_hz: int = 200


@dataclass(frozen=True, slots=True)
class MavlinkConfig:
    """The arm as a MAVLink component: ids, signing, who may command it, state rate."""

    system_id: int = 1
    component_id: int = 25  # MAV_COMP_ID_USER1 (see companion.mavlink.component)
    signing_key_hex: str = ""
    signing_key_file: str = ""
    # with a key: also take unsigned telemetry and heartbeats (an autopilot that does not
    # sign); commands and parameter writes must be signed whatever this says
    accept_unsigned_telemetry: bool = False
    allowed_system_ids: tuple[int, ...] = ()
    state_rate_hz: float = 10.0  # a whole number in [1, 100] (ARM_STATE_HZ shows it)


@dataclass(frozen=True, slots=True)
class ControlConfig:
    """The control loop: rate, lead time, which controller, limits, stow pose, start mode.

    ``controller``: "ours" (filtered, predicted at now+lead, feed-forward), "thesis" (IK on
    the latest pose as received, no filter, no lead), "off" (no compensation: the base-frame
    goal is held). ``lead_s`` < 0 means "measure it" (pose age + loop + servo lag).
    """

    rate_hz: float = 200.0  # a whole number in [10, 1000] (ARM_LOOP_HZ shows it)
    lead_s: float = -1.0
    controller: str = "ours"
    workspace_margin_m: float = 0.005
    max_speed_m_s: float = 1.5
    max_accel_m_s2: float = 20.0
    stow_position_m: Vec3 = (0.0, 0.0, -0.085)
    # where a hold-world entered from STOWED moves first (base frame); None: the workspace
    # centre, the deepest point of the z axis (kinematics.workspace.deepest_axis_point)
    working_pose_m: Vec3 | None = None
    start_mode: str = "stowed"
    goal_world_ned_m: Vec3 | None = None
    feedforward: bool = True
    servo_lag_s: float = -1.0  # τ₁ (s); < 0: from the servo model (back-EMF / stiffness)
    # τ₁ while following a trajectory (TRACK, s); < 0: servo_lag_s. A fast path saturates the
    # servos' PWM and lags more than a hold's small motions (``servos tune`` chooses it)
    servo_lag_track_s: float = -1.0
    servo_accel_ff_s2: float = -1.0  # τ₂ (s²); < 0: from the servo model (rotor inertia / K)
    load_feedforward: bool = True  # gravity + arm dynamics through the servo stiffness


@dataclass(frozen=True, slots=True)
class SafetyConfig:
    """Timeouts and automatic behaviour."""

    pose_stale_s: float = 0.2
    stow_after_stale_s: float = 3.0
    auto_stow_on_landed: bool = True
    auto_stow_on_disarmed: bool = True
    transition_speed_m_s: float = 0.15


@dataclass(frozen=True, slots=True)
class LogConfig:
    """Where logs go: the per-tick JSONL and the MAVLink .tlog. Each is written off the
    loop's thread (``queue_records`` waiting at most, more are dropped) and rotated at
    ``max_file_mb``, the newest ``max_files`` files of each kept (the tick log grows about
    24 MB/min at 500 Hz)."""

    folder: str = "logs"
    tick_log: bool = True
    tlog: bool = True
    format: str = "jsonl"  # the tick log's format: "jsonl" or "mcap" (companion.logs.mcap_writer)
    max_file_mb: float = 64.0
    max_files: int = 5
    queue_records: int = 4096


@dataclass(frozen=True, slots=True)
class Config:
    """Everything the service is built from (companion.service is the composition root)."""

    geometry: Geometry = THESIS_GEOMETRY
    mount: MountConfig = field(default_factory=MountConfig)
    servos: ServoConfig = field(default_factory=ServoConfig)
    autopilot: AutopilotConfig = field(default_factory=AutopilotConfig)
    pose: PoseConfig = field(default_factory=PoseConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    mavlink: MavlinkConfig = field(default_factory=MavlinkConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    log: LogConfig = field(default_factory=LogConfig)
    source_path: str | None = None

    def signing_key(self) -> bytes | None:
        """The 32-byte MAVLink signing key, or None when signing is off."""
        m = self.mavlink
        if m.signing_key_hex:
            return bytes.fromhex(m.signing_key_hex)
        if m.signing_key_file:
            from drivers.mavlink.connection import read_key_file

            try:
                return read_key_file(m.signing_key_file)
            except ValueError as e:
                raise ConfigError([f"mavlink.signing_key_file: {e}"]) from e
        return None
