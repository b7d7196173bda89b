"""Reading and validating the TOML: one function per section, :func:`parse_config` over
all of them, :func:`load_config` from a file, :func:`config_to_dict` / :func:`replace_in` back."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from kinematics.geometry import THESIS_GEOMETRY, Geometry, GeometryError, read_toml
from kinematics.transforms import Vec3

from .checks import Checker, ConfigError
from .sections import (
    CONTROLLERS,
    MOCAP_DEFAULT_RATES_HZ,
    POSE_SOURCES,
    START_MODES,
    STOP_POLICIES,
    AutopilotConfig,
    Config,
    ControlConfig,
    ImuConfig,
    LogConfig,
    MavlinkConfig,
    MountConfig,
    PoseConfig,
    SafetyConfig,
    ServoConfig,
)


def working_pose_of(control: ControlConfig, geometry: Geometry) -> Vec3:
    """The working pose (base frame, m): ``control.working_pose_m``, else the workspace
    centre (the deepest point of the z axis for this geometry)."""
    if control.working_pose_m is not None:
        return control.working_pose_m
    from kinematics.workspace import deepest_axis_point

    return deepest_axis_point(geometry)


def _unreachable(geometry: Geometry, p: Sequence[float], margin_m: float, servos: Any) -> str:
    """Why the arm cannot hold p (base frame), or '' when it can: workspace margin, IK with
    the plate below its knees, joint limits."""
    from companion import kin

    try:
        m = kin.workspace_margin_m(geometry, p)
        if m < margin_m:
            return f"workspace margin {1000.0 * m:.1f} mm, needs {1000.0 * margin_m:.1f} mm"
        th = kin.ik_least_travel(geometry, p)
    except kin.KinematicsError as exc:
        return str(exc)
    lo, hi = servos.joint_min_rad, servos.joint_max_rad
    if not all(lo <= a <= hi for a in th):
        angles = ", ".join(f"{a:.3f}" for a in th)
        return f"joint angles ({angles}) rad outside servos.joint_min_rad..joint_max_rad"
    return ""


_TOP = {
    "geometry",
    "mount",
    "servos",
    "autopilot",
    "pose",
    "imu",
    "mavlink",
    "control",
    "safety",
    "log",
}


def _geometry(c: Checker, data: dict[str, Any]) -> Geometry:
    """[geometry]: the thesis robot unless given."""
    geometry = THESIS_GEOMETRY
    if "geometry" in data:
        try:
            geometry = Geometry.from_mapping({"geometry": data["geometry"]}, where="geometry")
        except GeometryError as exc:
            c.add(str(exc))
    return geometry


def _mount(c: Checker, data: dict[str, Any]) -> MountConfig:
    """The [mount] table, validated (problems added to ``c``)."""
    d_m = MountConfig()
    t = c.table(data, "mount")
    c.unknown(t, "mount", {"base_position_frd_m", "q_frd_from_base"})
    return MountConfig(
        base_position_frd_m=c.vector(  # type: ignore[arg-type]
            t, "mount", "base_position_frd_m", d_m.base_position_frd_m, 3, -2.0, 2.0
        ),
        q_frd_from_base=c.quaternion(t, "mount", "q_frd_from_base", d_m.q_frd_from_base),
    )


def _servos(c: Checker, data: dict[str, Any]) -> ServoConfig:
    """The [servos] table, validated (problems added to ``c``)."""
    d_s = ServoConfig()
    t = c.table(data, "servos")
    s_keys = {f.name for f in dataclasses.fields(ServoConfig)}
    c.unknown(t, "servos", s_keys)
    ids = d_s.ids
    if "ids" in t:
        v = t["ids"]
        if (
            not isinstance(v, list)
            or len(v) != 3
            or any(isinstance(i, bool) or not isinstance(i, int) or not 0 <= i <= 252 for i in v)
            or len(set(v)) != 3
        ):
            c.add(f"servos.ids: must be 3 distinct integers in [0, 252], got {v!r}")
        else:
            ids = (int(v[0]), int(v[1]), int(v[2]))
    direction = d_s.direction
    if "direction" in t:
        v = t["direction"]
        if not isinstance(v, list) or len(v) != 3 or any(x not in (1, -1) for x in v):
            c.add(f"servos.direction: must be 3 values each 1 or -1, got {v!r}")
        else:
            direction = (int(v[0]), int(v[1]), int(v[2]))
    models = d_s.model_numbers
    if "model_numbers" in t:
        v = t["model_numbers"]
        if (
            not isinstance(v, list)
            or not v
            or any(isinstance(x, bool) or not isinstance(x, int) for x in v)
        ):
            c.add(f"servos.model_numbers: must be a non-empty list of integers, got {v!r}")
        else:
            models = tuple(int(x) for x in v)
    jmin = c.number(t, "servos", "joint_min_rad", d_s.joint_min_rad, -math.pi, math.pi)
    jmax = c.number(t, "servos", "joint_max_rad", d_s.joint_max_rad, -math.pi, math.pi)
    if jmin >= jmax:
        c.add(f"servos.joint_min_rad: must be < servos.joint_max_rad, got {jmin} >= {jmax}")
    return ServoConfig(
        port=c.string(t, "servos", "port", d_s.port, nonempty=True),
        baud=c.integer(t, "servos", "baud", d_s.baud, 9600, 4_500_000),
        ids=ids,
        model_numbers=models,
        zero_offset_ticks=c.vector(  # type: ignore[arg-type]
            t, "servos", "zero_offset_ticks", d_s.zero_offset_ticks, 3, 0.0, 4095.0
        ),
        direction=direction,
        position_p_gain=c.per_servo(t, "servos", "position_p_gain", d_s.position_p_gain, 16383),
        position_i_gain=c.per_servo(t, "servos", "position_i_gain", d_s.position_i_gain, 16383),
        position_d_gain=c.per_servo(t, "servos", "position_d_gain", d_s.position_d_gain, 16383),
        feedforward_1st_gain=c.per_servo(
            t, "servos", "feedforward_1st_gain", d_s.feedforward_1st_gain, 16383
        ),
        feedforward_2nd_gain=c.per_servo(
            t, "servos", "feedforward_2nd_gain", d_s.feedforward_2nd_gain, 16383
        ),
        profile_velocity=c.per_servo(t, "servos", "profile_velocity", d_s.profile_velocity, 32767),
        profile_acceleration=c.integer(
            t, "servos", "profile_acceleration", d_s.profile_acceleration, 0, 32767
        ),
        joint_min_rad=jmin,
        joint_max_rad=jmax,
        timeout_s=c.number(t, "servos", "timeout_s", d_s.timeout_s, 0.0005, 1.0),
        watchdog_s=c.number(t, "servos", "watchdog_s", d_s.watchdog_s, 0.0, 2.5),
        stop_policy=c.string(t, "servos", "stop_policy", d_s.stop_policy, STOP_POLICIES),
        fault_policy=c.string(t, "servos", "fault_policy", d_s.fault_policy, STOP_POLICIES),
        stall_torque_nm=c.number(t, "servos", "stall_torque_nm", d_s.stall_torque_nm, 0.1, 50.0),
        no_load_speed_rpm=c.number(
            t, "servos", "no_load_speed_rpm", d_s.no_load_speed_rpm, 1.0, 1000.0
        ),
        rotor_inertia_kg_m2=c.number(
            t, "servos", "rotor_inertia_kg_m2", d_s.rotor_inertia_kg_m2, 0.0, 1.0
        ),
        friction_nm=c.number(t, "servos", "friction_nm", d_s.friction_nm, 0.0, 5.0),
        torque_constant_nm_a=(
            c.vector(t, "servos", "torque_constant_nm_a", (1.0,) * 3, 3, 0.3, 5.0)  # type: ignore[arg-type]
            if "torque_constant_nm_a" in t
            else None
        ),
    )


def _autopilot(c: Checker, data: dict[str, Any]) -> AutopilotConfig:
    """The [autopilot] table, validated (problems added to ``c``)."""
    d_a = AutopilotConfig()
    t = c.table(data, "autopilot")
    c.unknown(t, "autopilot", {"url", "baud", "link_timeout_s", "rates_hz"})
    rates = dict(d_a.rates_hz)
    if "rates_hz" in t:
        # the table as written replaces the defaults: only what is configured is asked for
        # (merged, ODOMETRY was always asked, and ArduPilot answers it DENIED)
        rates = {}
        rt = t["rates_hz"]
        if not isinstance(rt, dict):
            c.add("autopilot.rates_hz: must be a table MESSAGE_NAME = Hz")
        else:
            from drivers.mavlink.link import RATE_MESSAGES

            for name, hz in rt.items():
                if name not in RATE_MESSAGES:
                    c.add(
                        f"autopilot.rates_hz.{name}: unknown message (allowed: "
                        f"{', '.join(sorted(RATE_MESSAGES))})"
                    )
                elif (
                    isinstance(hz, bool)
                    or not isinstance(hz, int | float)
                    or not 0.0 <= float(hz) <= 1000.0
                ):
                    c.add(f"autopilot.rates_hz.{name}: must be Hz in [0, 1000], got {hz!r}")
                else:
                    rates[name] = float(hz)
    return AutopilotConfig(
        url=c.string(t, "autopilot", "url", d_a.url, nonempty=True),
        baud=c.integer(t, "autopilot", "baud", d_a.baud, 9600, 12_000_000),
        link_timeout_s=c.number(t, "autopilot", "link_timeout_s", d_a.link_timeout_s, 0.1, 60.0),
        rates_hz=tuple(rates.items()),
    )


def _pose(c: Checker, data: dict[str, Any]) -> PoseConfig:
    """The [pose] table, validated (problems added to ``c``)."""
    d_p = PoseConfig()
    t = c.table(data, "pose")
    c.unknown(
        t,
        "pose",
        {
            "source",
            "max_age_s",
            "imu_crossover_hz",
            "imu_crossover_vertical_hz",
            "imu_gain_horizontal",
            "imu_gain_vertical",
            "imu_accel_noise_m_s2_sqrt_hz",
            "imu_settle_s",
            "mocap_accel_sigma_m_s2",
            "mocap_attitude_smoothing_s",
            "mocap_imu_lag_fit",
            "mocap_capture_vertical_half_window_s",
        },
    )
    return PoseConfig(
        source=c.string(t, "pose", "source", d_p.source, POSE_SOURCES),
        max_age_s=c.number(t, "pose", "max_age_s", d_p.max_age_s, 0.001, 5.0),
        imu_crossover_hz=c.number(t, "pose", "imu_crossover_hz", d_p.imu_crossover_hz, 0.05, 5.0),
        imu_crossover_vertical_hz=c.number(
            t, "pose", "imu_crossover_vertical_hz", d_p.imu_crossover_vertical_hz, 0.05, 5.0
        ),
        imu_gain_horizontal=c.number(
            t, "pose", "imu_gain_horizontal", d_p.imu_gain_horizontal, 0.0, 1.0
        ),
        imu_gain_vertical=c.number(t, "pose", "imu_gain_vertical", d_p.imu_gain_vertical, 0.0, 1.0),
        imu_accel_noise_m_s2_sqrt_hz=c.number(
            t, "pose", "imu_accel_noise_m_s2_sqrt_hz", d_p.imu_accel_noise_m_s2_sqrt_hz, 0.0, 1.0
        ),
        imu_settle_s=c.number(t, "pose", "imu_settle_s", d_p.imu_settle_s, 0.0, 120.0),
        mocap_accel_sigma_m_s2=c.number(
            t, "pose", "mocap_accel_sigma_m_s2", d_p.mocap_accel_sigma_m_s2, 0.01, 10.0
        ),
        mocap_attitude_smoothing_s=c.number(
            t, "pose", "mocap_attitude_smoothing_s", d_p.mocap_attitude_smoothing_s, 0.0, 1.0
        ),
        mocap_imu_lag_fit=c.boolean(t, "pose", "mocap_imu_lag_fit", d_p.mocap_imu_lag_fit),
        mocap_capture_vertical_half_window_s=c.number(
            t,
            "pose",
            "mocap_capture_vertical_half_window_s",
            d_p.mocap_capture_vertical_half_window_s,
            0.1,
            0.5,
        ),  # fmt: skip
    )


def _imu(c: Checker, data: dict[str, Any]) -> ImuConfig:
    """The [imu] table, validated (problems added to ``c``)."""
    d_i = ImuConfig()
    t = c.table(data, "imu")
    c.unknown(
        t, "imu", {"port", "baud", "q_base_from_imu", "position_base_m", "configure", "rate_hz"}
    )
    imu_pos = None
    if "position_base_m" in t:
        imu_pos = c.vector(t, "imu", "position_base_m", (0.0, 0.0, 0.0), 3, -2.0, 2.0)
    return ImuConfig(
        port=c.string(t, "imu", "port", d_i.port),
        baud=c.integer(t, "imu", "baud", d_i.baud, 9600, 4_000_000),
        q_base_from_imu=c.quaternion(t, "imu", "q_base_from_imu", d_i.q_base_from_imu),
        position_base_m=(imu_pos[0], imu_pos[1], imu_pos[2]) if imu_pos else None,
        configure=c.boolean(t, "imu", "configure", d_i.configure),
        rate_hz=c.integer(t, "imu", "rate_hz", d_i.rate_hz, 1, 2000),
    )


def _mavlink(c: Checker, data: dict[str, Any]) -> MavlinkConfig:
    """The [mavlink] table, validated (problems added to ``c``)."""
    d_v = MavlinkConfig()
    t = c.table(data, "mavlink")
    c.unknown(t, "mavlink", {f.name for f in dataclasses.fields(MavlinkConfig)})
    key_hex = c.string(t, "mavlink", "signing_key_hex", d_v.signing_key_hex)
    if key_hex:
        try:
            if len(bytes.fromhex(key_hex)) != 32:
                raise ValueError
        except ValueError:
            c.add("mavlink.signing_key_hex: must be 64 hexadecimal digits (a 32-byte key)")
            key_hex = ""
    key_file = c.string(t, "mavlink", "signing_key_file", d_v.signing_key_file)
    if key_hex and key_file:
        c.add("mavlink.signing_key_hex, mavlink.signing_key_file: set at most one of them")
    elif key_file:
        from drivers.mavlink.connection import read_key_file

        try:
            read_key_file(key_file)
        except ValueError as e:
            c.add(f"mavlink.signing_key_file: {e}")
    allowed: tuple[int, ...] = ()
    if "allowed_system_ids" in t:
        v = t["allowed_system_ids"]
        if not isinstance(v, list) or any(
            isinstance(x, bool) or not isinstance(x, int) or not 1 <= x <= 255 for x in v
        ):
            c.add(f"mavlink.allowed_system_ids: must be a list of integers in [1, 255], got {v!r}")
        else:
            allowed = tuple(int(x) for x in v)
    return MavlinkConfig(
        system_id=c.integer(t, "mavlink", "system_id", d_v.system_id, 1, 255),
        component_id=c.integer(t, "mavlink", "component_id", d_v.component_id, 1, 255),
        signing_key_hex=key_hex,
        signing_key_file=key_file,
        accept_unsigned_telemetry=c.boolean(
            t, "mavlink", "accept_unsigned_telemetry", d_v.accept_unsigned_telemetry
        ),
        allowed_system_ids=allowed,
        state_rate_hz=c.whole(t, "mavlink", "state_rate_hz", d_v.state_rate_hz, 1, 100),
    )


def _control(c: Checker, data: dict[str, Any]) -> ControlConfig:
    """The [control] table, validated (problems added to ``c``)."""
    d_c = ControlConfig()
    t = c.table(data, "control")
    c.unknown(t, "control", {f.name for f in dataclasses.fields(ControlConfig)})
    goal_world: Vec3 | None = None
    if "goal_world_ned_m" in t:
        goal_world = c.vector(  # type: ignore[assignment]
            t, "control", "goal_world_ned_m", (0.0, 0.0, 0.0), 3, -1e4, 1e4
        )
    stow = c.vector(t, "control", "stow_position_m", d_c.stow_position_m, 3, -0.6, 0.0)
    working: Vec3 | None = None
    if "working_pose_m" in t:
        working = c.vector(  # type: ignore[assignment]
            t, "control", "working_pose_m", (0.0, 0.0, -0.24), 3, -0.6, 0.6
        )
    return ControlConfig(
        rate_hz=c.whole(t, "control", "rate_hz", d_c.rate_hz, 10, 1000),
        lead_s=c.number(t, "control", "lead_s", d_c.lead_s, -1.0, 0.2),
        controller=c.string(t, "control", "controller", d_c.controller, CONTROLLERS),
        workspace_margin_m=c.number(
            t, "control", "workspace_margin_m", d_c.workspace_margin_m, 0.0, 0.05
        ),
        max_speed_m_s=c.number(
            t, "control", "max_speed_m_s", d_c.max_speed_m_s, 0.0, 10.0, lo_open=True
        ),
        max_accel_m_s2=c.number(
            t, "control", "max_accel_m_s2", d_c.max_accel_m_s2, 0.0, 500.0, lo_open=True
        ),
        stow_position_m=stow,  # type: ignore[arg-type]
        working_pose_m=working,
        start_mode=c.string(t, "control", "start_mode", d_c.start_mode, START_MODES),
        goal_world_ned_m=goal_world,
        feedforward=c.boolean(t, "control", "feedforward", d_c.feedforward),
        servo_lag_s=c.number(t, "control", "servo_lag_s", d_c.servo_lag_s, -1.0, 0.2),
        servo_lag_track_s=c.number(
            t, "control", "servo_lag_track_s", d_c.servo_lag_track_s, -1.0, 0.2
        ),
        servo_accel_ff_s2=c.number(
            t, "control", "servo_accel_ff_s2", d_c.servo_accel_ff_s2, -1.0, 0.01
        ),
        load_feedforward=c.boolean(t, "control", "load_feedforward", d_c.load_feedforward),
    )


def _safety(c: Checker, data: dict[str, Any]) -> SafetyConfig:
    """The [safety] table, validated (problems added to ``c``)."""
    d_f = SafetyConfig()
    t = c.table(data, "safety")
    c.unknown(t, "safety", {f.name for f in dataclasses.fields(SafetyConfig)})
    return SafetyConfig(
        pose_stale_s=c.number(t, "safety", "pose_stale_s", d_f.pose_stale_s, 0.02, 10.0),
        stow_after_stale_s=c.number(
            t, "safety", "stow_after_stale_s", d_f.stow_after_stale_s, 0.0, 600.0
        ),
        auto_stow_on_landed=c.boolean(t, "safety", "auto_stow_on_landed", d_f.auto_stow_on_landed),
        auto_stow_on_disarmed=c.boolean(
            t, "safety", "auto_stow_on_disarmed", d_f.auto_stow_on_disarmed
        ),
        transition_speed_m_s=c.number(
            t, "safety", "transition_speed_m_s", d_f.transition_speed_m_s, 0.0, 2.0, lo_open=True
        ),
    )


def _log(c: Checker, data: dict[str, Any]) -> LogConfig:
    """The [log] table, validated (problems added to ``c``)."""
    d_l = LogConfig()
    t = c.table(data, "log")
    c.unknown(
        t,
        "log",
        {"folder", "tick_log", "tlog", "format", "max_file_mb", "max_files", "queue_records"},
    )
    return LogConfig(
        folder=c.string(t, "log", "folder", d_l.folder, nonempty=True),
        tick_log=c.boolean(t, "log", "tick_log", d_l.tick_log),
        tlog=c.boolean(t, "log", "tlog", d_l.tlog),
        format=c.string(t, "log", "format", d_l.format, ("jsonl", "mcap")),
        max_file_mb=c.number(t, "log", "max_file_mb", d_l.max_file_mb, 0.01, 100_000.0),
        max_files=c.integer(t, "log", "max_files", d_l.max_files, 1, 1000),
        queue_records=c.integer(t, "log", "queue_records", d_l.queue_records, 16, 1_000_000),
    )


def parse_config(
    data: dict[str, Any], *, source: str = "config", source_path: str | None = None
) -> Config:
    """Validate a TOML mapping; raises ConfigError listing every problem found."""
    c = Checker()
    if not isinstance(data, dict):
        raise ConfigError(["the configuration must be a TOML table"], source)
    for k in sorted(set(data) - _TOP):
        c.add(f"{k}: unknown section (allowed: {', '.join(sorted(_TOP))})")

    geometry = _geometry(c, data)
    mount = _mount(c, data)
    servos = _servos(c, data)
    autopilot = _autopilot(c, data)
    pose = _pose(c, data)
    imu = _imu(c, data)
    at = data.get("autopilot")
    if pose.source == "mocap" and not (isinstance(at, dict) and "rates_hz" in at):
        # no table written: the defaults of the mocap source (no autopilot pose streams)
        autopilot = dataclasses.replace(autopilot, rates_hz=tuple(MOCAP_DEFAULT_RATES_HZ.items()))
    mavlink = _mavlink(c, data)
    control = _control(c, data)
    safety = _safety(c, data)
    log = _log(c, data)

    if not c.problems:
        # the poses the service moves to by itself must be reachable with this geometry
        for key, p in (
            ("stow_position_m", control.stow_position_m),
            ("working_pose_m", working_pose_of(control, geometry)),
        ):
            why = _unreachable(geometry, p, control.workspace_margin_m, servos)
            if why:
                c.add(f"control.{key}: {list(p)} m is not reachable with this geometry ({why})")
    if c.problems:
        raise ConfigError(c.problems, source)
    return Config(
        geometry=geometry,
        mount=mount,
        servos=servos,
        autopilot=autopilot,
        pose=pose,
        imu=imu,
        mavlink=mavlink,
        control=control,
        safety=safety,
        log=log,
        source_path=source_path,
    )


def load_config(path: str | Path) -> Config:
    """Read and validate a TOML config; ConfigError (one line per problem) when invalid."""
    src = str(Path(path))
    data = read_toml(src, "the file", lambda where, why: ConfigError([why], where))
    return parse_config(data, source=src, source_path=src)


def config_to_dict(cfg: Config) -> dict[str, Any]:
    """The TOML mapping of a Config (round-trips through parse_config)."""
    out: dict[str, Any] = {"geometry": cfg.geometry.to_dict()}
    for name in ("mount", "servos", "autopilot", "pose", "imu", "mavlink", "control", "safety"):
        sec = getattr(cfg, name)
        d: dict[str, Any] = {}
        for f in dataclasses.fields(sec):
            v = getattr(sec, f.name)
            if v is None:
                continue
            if f.name == "rates_hz":
                d[f.name] = dict(v)
            elif isinstance(v, tuple):
                d[f.name] = list(v)
            else:
                d[f.name] = v
        out[name] = d
    out["log"] = {f.name: getattr(cfg.log, f.name) for f in dataclasses.fields(LogConfig)}
    return out


def replace_in(cfg: Config, section: str, **changes: Any) -> Config:
    """A copy of cfg with fields of one section replaced, re-validated as a whole."""
    data = config_to_dict(cfg)
    for k, v in changes.items():
        data[section][k] = list(v) if isinstance(v, tuple) else v
    return parse_config(data, source=cfg.source_path or "config", source_path=cfg.source_path)
