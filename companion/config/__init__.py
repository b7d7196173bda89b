"""The companion's one configuration file (TOML): everything the service is built from.

``load_config(path)`` reads it, ``parse_config(mapping)`` validates it. Validation collects
*every* problem before failing: :class:`ConfigError` carries them in ``problems``, one
clear line each, naming the field (``servos.baud``) and the allowed range. Nothing is
opened or touched while a config is parsed (the signing key file is only read, to check
it), so an invalid file leaves the servos and the network alone.

Frames and units follow the project conventions (README "Conventions"): mount position
in the drone's body frame FRD (metres), ``q_frd_from_base`` as (w, x, y, z); joint
angles in radians in the thesis convention (θ = 0 upper link horizontal, + down).

Sections (all optional; defaults are the thesis robot on the simulated world)::

    [geometry]   L_m, l_m, R_m, r_m
    [mount]      base_position_frd_m = [x, y, z], q_frd_from_base = [w, x, y, z]
    [servos]     port, baud, ids, zero_offset_ticks, direction, position_p/i/d_gain,
                 feedforward_1st/2nd_gain, profile_velocity (each one or a list of 3),
                 profile_acceleration, joint_min_rad, joint_max_rad,
                 timeout_s, watchdog_s, stop_policy, fault_policy, model_numbers
    [autopilot]  url, baud, link_timeout_s, [autopilot.rates_hz] MESSAGE = Hz
    [pose]       source = autopilot | mocap | imu, max_age_s
    [imu]        port, baud, q_base_from_imu, position_base_m (lever arm, optional),
                 configure (set the MTi's output at start, else verify it), rate_hz
    [mavlink]    system_id, component_id, signing_key_hex, signing_key_file,
                 accept_unsigned_telemetry, allowed_system_ids, state_rate_hz
    [control]    rate_hz, lead_s, controller = ours | thesis | off, workspace_margin_m,
                 max_speed_m_s, max_accel_m_s2, stow_position_m, working_pose_m,
                 start_mode, goal_world_ned_m, feedforward, servo_lag_s, servo_lag_track_s
    [safety]     pose_stale_s, stow_after_stale_s, auto_stow_on_landed,
                 auto_stow_on_disarmed, transition_speed_m_s
    [log]        folder, tick_log, tlog, format ("jsonl" | "mcap"), max_file_mb, max_files,
                 queue_records
"""

from . import sections
from .checks import ConfigError
from .parse import config_to_dict, load_config, parse_config, replace_in, working_pose_of
from .sections import *  # noqa: F403  (the sections and their constants; sections.__all__)

__all__ = [
    *sections.__all__,
    "ConfigError",
    "config_to_dict",
    "load_config",
    "parse_config",
    "replace_in",
    "working_pose_of",
]
