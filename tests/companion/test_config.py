import subprocess
import sys

import pytest

from companion.config import Config, ConfigError, config_to_dict, load_config, parse_config


def test_empty_config_is_the_defaults():
    cfg = parse_config({})
    assert cfg == Config()
    assert cfg.mount.q_frd_from_base == (0.0, 1.0, 0.0, 0.0)
    assert cfg.control.rate_hz == 200.0


def test_round_trip_through_toml(tmp_path):
    import tomli_w

    data = {
        "servos": {"port": "/dev/pts/7", "ids": [4, 5, 6], "direction": [1, -1, 1]},
        "control": {"rate_hz": 500, "goal_world_ned_m": [1.0, 2.0, -1.5]},
        "pose": {"source": "mocap"},
        "autopilot": {"rates_hz": {"ODOMETRY": 150}},
    }
    p = tmp_path / "c.toml"
    p.write_bytes(tomli_w.dumps(data).encode())
    cfg = load_config(p)
    assert cfg.servos.ids == (4, 5, 6)
    assert cfg.servos.direction == (1, -1, 1)
    assert cfg.control.goal_world_ned_m == (1.0, 2.0, -1.5)
    assert cfg.autopilot.rates["ODOMETRY"] == 150.0
    again = parse_config(config_to_dict(cfg), source_path=str(p))
    assert again == cfg


def test_every_problem_is_reported_with_field_and_range():
    bad = {
        "servos": {"baud": 12, "ids": [1, 1, 2], "joint_min_rad": 2.0, "joint_max_rad": 1.0},
        "control": {"rate_hz": 5000, "controller": "pid", "bogus": 1},
        "mount": {"q_frd_from_base": [2, 0, 0, 0]},
        "pose": {"source": "gps"},
        "mavlink": {"signing_key_hex": "abcd", "component_id": 0},
        "geometry": {"L_m": 0.3, "l_m": 0.2, "R_m": 0.08, "r_m": 0.03},
        "nonsense": {},
    }
    with pytest.raises(ConfigError) as ei:
        parse_config(bad)
    probs = ei.value.problems
    text = "\n".join(probs)
    for needle in (
        "servos.baud",
        "[9600, 4500000]",
        "servos.ids",
        "servos.joint_min_rad",
        "control.rate_hz",
        "[10, 1000]",
        "control.controller",
        "ours, thesis, off",
        "control.bogus",
        "mount.q_frd_from_base",
        "pose.source",
        "mavlink.signing_key_hex",
        "mavlink.component_id",
        "geometry l_m",
        "nonsense",
    ):
        assert needle in text, needle
    assert len(probs) >= 12


def test_type_errors_do_not_crash():
    with pytest.raises(ConfigError) as ei:
        parse_config({"servos": "x", "control": {"rate_hz": "fast", "feedforward": 1}})
    assert len(ei.value.problems) == 3


def test_nan_and_bool_rejected():
    with pytest.raises(ConfigError) as ei:
        parse_config({"control": {"lead_s": float("nan"), "max_speed_m_s": True}})
    assert len(ei.value.problems) == 2


def test_signing_key_file(tmp_path):
    key = bytes(range(32))
    f = tmp_path / "k"
    f.write_text(key.hex())
    cfg = parse_config({"mavlink": {"signing_key_file": str(f)}})
    assert cfg.signing_key() == key
    assert parse_config({}).signing_key() is None


@pytest.mark.slow
def test_run_with_invalid_config_exits_2_and_names_fields(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('[servos]\nbaud = 7\nport = "/nonexistent/tty"\n[control]\nrate_hz = -1\n')
    r = subprocess.run(
        [sys.executable, "-m", "companion", "run", "--config", str(p)],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert r.returncode == 2
    assert "servos.baud" in r.stderr and "control.rate_hz" in r.stderr


@pytest.mark.slow
def test_run_with_unreadable_or_broken_toml_exits_2(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("[servos\n")
    for path in (p, tmp_path / "missing.toml"):
        r = subprocess.run(
            [sys.executable, "-m", "companion", "run", "--config", str(path)],
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert r.returncode == 2, r.stderr


def test_example_configs_are_valid():
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "companion" / "deploy"
    files = sorted(root.glob("*.toml"))
    assert files, "companion/deploy/*.toml examples missing"
    for f in files:
        load_config(f)


@pytest.mark.parametrize(
    ("section", "key", "lo", "hi"),
    [("mavlink", "state_rate_hz", 1, 100), ("control", "rate_hz", 10, 1000)],
)
def test_rates_shown_as_parameters_are_whole_numbers_in_range(section, key, lo, hi):
    # ARM_STATE_HZ / ARM_LOOP_HZ are integers: a config rate they would show rounded is refused
    for ok in (lo, hi, float(lo), 50):
        got = getattr(getattr(parse_config({section: {key: ok}}), section), key)
        assert got == float(ok) and isinstance(got, float)
    for bad in (lo + 0.5, 12.5, lo - 1, hi + 1, 0, -1, float("nan"), float("inf"), True, "10"):
        with pytest.raises(ConfigError) as ei:
            parse_config({section: {key: bad}})
        (p,) = ei.value.problems
        assert p.startswith(f"{section}.{key}: ") and "whole number" in p, p
        assert f"[{lo}, {hi}]" in p and repr(bad) in p, p


def test_whole_rates_round_trip_as_the_params_show_them(tmp_path):
    import tomli_w

    from companion.service import _param_values

    cfg = parse_config({"mavlink": {"state_rate_hz": 7}, "control": {"rate_hz": 250.0}})
    p = tmp_path / "c.toml"
    p.write_bytes(tomli_w.dumps(config_to_dict(cfg)).encode())
    again = load_config(p)
    assert (again.mavlink.state_rate_hz, again.control.rate_hz) == (7.0, 250.0)
    vals = _param_values(again)
    assert vals["ARM_STATE_HZ"] == again.mavlink.state_rate_hz == 7
    assert vals["ARM_LOOP_HZ"] == again.control.rate_hz == 250


def test_rates_table_replaces_the_defaults():
    """Only what [autopilot.rates_hz] names is asked for (it used to be merged into the
    defaults, so ODOMETRY was always requested and ArduPilot answered DENIED)."""
    from companion.config import DEFAULT_RATES_HZ, parse_config

    cfg = parse_config({"autopilot": {"rates_hz": {"ATTITUDE_QUATERNION": 50, "HIGHRES_IMU": 0}}})
    assert cfg.autopilot.rates == {"ATTITUDE_QUATERNION": 50.0, "HIGHRES_IMU": 0.0}
    assert parse_config({}).autopilot.rates == DEFAULT_RATES_HZ  # no table: the defaults
    # the mocap source's defaults leave out the autopilot's pose streams (the pose is the
    # relay's); a table written is still taken as written
    mocap = parse_config({"pose": {"source": "mocap"}}).autopilot.rates
    assert mocap == {"HIGHRES_IMU": 200.0, "EXTENDED_SYS_STATE": 2.0}
    mocap_t = {"pose": {"source": "mocap"}, "autopilot": {"rates_hz": {"ODOMETRY": 30}}}
    assert parse_config(mocap_t).autopilot.rates == {"ODOMETRY": 30.0}


def test_mocap_filter_settings():
    cfg = parse_config({"pose": {"source": "mocap"}})
    assert cfg.pose.mocap_imu_lag_fit is True
    assert cfg.pose.mocap_accel_sigma_m_s2 == 0.15
    assert cfg.pose.mocap_attitude_smoothing_s == 0.2
    assert cfg.pose.mocap_capture_vertical_half_window_s == 0.3
    old = parse_config(
        {
            "pose": {
                "mocap_accel_sigma_m_s2": 0.5,
                "mocap_attitude_smoothing_s": 0.04,
                "mocap_imu_lag_fit": False,
            }
        }
    )
    assert (old.pose.mocap_accel_sigma_m_s2, old.pose.mocap_attitude_smoothing_s) == (0.5, 0.04)
    assert old.pose.mocap_imu_lag_fit is False
    bad = {
        "pose": {
            "mocap_accel_sigma_m_s2": 0.0,
            "mocap_attitude_smoothing_s": 2.0,
            "mocap_imu_lag_fit": "yes",
            "mocap_capture_vertical_half_window_s": 0.05,
        }
    }
    with pytest.raises(ConfigError) as ei:
        parse_config(bad)
    text = "\n".join(ei.value.problems)
    for needle in (
        "pose.mocap_accel_sigma_m_s2",
        "[0.01, 10]",
        "pose.mocap_attitude_smoothing_s",
        "[0, 1]",
        "pose.mocap_imu_lag_fit",
        "pose.mocap_capture_vertical_half_window_s",
        "[0.1, 0.5]",
    ):
        assert needle in text, needle
