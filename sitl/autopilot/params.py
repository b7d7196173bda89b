"""The simulated FC's parameters: the SIM_* table (ONE row a parameter) and the flavour's own.

SIM_* rows name the setting they drive (``sitl.vehicle.wind.WindSettings`` or
``sitl.vehicle.estimate.EstimateSettings`` field, with the factor from the setting's unit to
the parameter's: latencies are ms on the wire, s in the settings) or the FC itself (mocap
rate and message choice, read where used). The flavour adds its takeoff altitude parameter
(PX4 MIS_TAKEOFF_ALT in m, ArduPilot PILOT_TKOFF_ALT in cm), PX4's MAV_n_FORWARD per link
and the system id parameter (read-only: its range is the one value). The order of the table
is the PARAM_VALUE index.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from sitl.autopilot.flavors import Flavor
from sitl.vehicle.wind import WindSettings

__all__ = ["Param", "SimParam", "SIM_PARAMS", "make_params", "apply_param", "acceptable"]


@dataclass(slots=True)
class Param:
    value: float
    lo: float
    hi: float


@dataclass(frozen=True, slots=True)
class SimParam:
    """One SIM_* parameter: range; ``group`` "wind", "estimate" (the settings it sets, field
    ``field`` × ``per_unit`` = the parameter's value) or "fc" (read by the FC itself)."""

    name: str
    lo: float
    hi: float
    group: str
    field: str = ""
    per_unit: float = 1.0
    integer: bool = False


SIM_PARAMS: tuple[SimParam, ...] = (
    SimParam("SIM_WIND_SPD", 0.0, 30.0, "wind", "speed_m_s"),
    SimParam("SIM_WIND_DIR", -360.0, 360.0, "wind", "direction_deg"),
    SimParam("SIM_WIND_TURB", 0.0, 10.0, "wind", "turbulence_m_s"),
    SimParam("SIM_WIND_GUST", 0.0, 20.0, "wind", "gust_m_s"),
    SimParam("SIM_WIND_GRATE", 0.0, 5.0, "wind", "gust_rate_hz"),
    SimParam("SIM_WIND_GDUR", 0.1, 30.0, "wind", "gust_duration_s"),
    SimParam("SIM_EST_POS_NSE", 0.0, 1.0, "estimate", "pos_noise_m"),
    SimParam("SIM_EST_POS_BIAS", 0.0, 5.0, "estimate", "pos_bias_m"),
    SimParam("SIM_EST_VEL_NSE", 0.0, 1.0, "estimate", "vel_noise_m_s"),
    SimParam("SIM_EST_ATT_NSE", 0.0, 5.0, "estimate", "att_noise_deg"),
    SimParam("SIM_EST_ATT_BIAS", 0.0, 10.0, "estimate", "att_bias_deg"),
    SimParam("SIM_EST_YAW_BIAS", 0.0, 20.0, "estimate", "yaw_bias_deg"),
    SimParam("SIM_EST_GYR_NSE", 0.0, 1.0, "estimate", "gyro_noise_rad_s"),
    SimParam("SIM_EST_ACC_NSE", 0.0, 5.0, "estimate", "accel_noise_m_s2"),
    SimParam("SIM_EST_POS_LAT", 0.0, 500.0, "estimate", "pos_latency_s", 1e3),
    SimParam("SIM_EST_ATT_LAT", 0.0, 500.0, "estimate", "att_latency_s", 1e3),
    SimParam("SIM_MOC_HZ", 0.0, 250.0, "fc"),
    SimParam("SIM_MOC_MSG", 0.0, 2.0, "fc", integer=True),  # 0 ODOMETRY, 1 ATT_POS_MOCAP, 2 both
    SimParam("SIM_MOC_POS_NSE", 0.0, 0.1, "estimate", "mocap_pos_noise_m"),
    SimParam("SIM_MOC_ATT_NSE", 0.0, 5.0, "estimate", "mocap_att_noise_deg"),
    SimParam("SIM_MOC_LAT", 0.0, 500.0, "estimate", "mocap_latency_s", 1e3),
    # faults: the companion link 0 up / 1 silent both ways / 2 its pose messages withheld
    SimParam("SIM_LINK_CUT", 0.0, 2.0, "fc", integer=True),
    SimParam("SIM_SRV_ALARM", 0.0, 253.0, "fc", integer=True),  # a servo id: overload alarm
    SimParam("SIM_PUSH_N", -50.0, 50.0, "fc"),  # a steady push on the drone, north (N)
    # 1: no EKF origin yet (real ArduPilot for tens of seconds after boot): LOCAL_POSITION_NED
    # and GLOBAL_POSITION_INT requests accepted, nothing sent until it is set back to 0
    SimParam("SIM_NO_ORIGIN", 0.0, 1.0, "fc", integer=True),
)
_BY_NAME = {p.name: p for p in SIM_PARAMS}


def make_params(
    sim: Any, flavor: Flavor, *, n_links: int, sysid: int, mocap_hz: float, mocap_msg: int
) -> dict[str, Param]:
    """Every parameter with its start value (the simulation's settings, the FC's options)."""
    settings = {"wind": sim.wind.settings, "estimate": sim.estimator.settings}
    fc = {"SIM_MOC_HZ": float(mocap_hz), "SIM_MOC_MSG": float(mocap_msg), "SIM_LINK_CUT": 0.0,
          "SIM_SRV_ALARM": 0.0, "SIM_PUSH_N": 0.0, "SIM_NO_ORIGIN": 0.0}  # fmt: skip
    p: dict[str, Param] = {}
    for r in SIM_PARAMS:
        if r.group == "fc":
            v = fc[r.name]
        elif r.per_unit == 1.0:
            v = getattr(settings[r.group], r.field)
        else:
            v = getattr(settings[r.group], r.field) * r.per_unit
        p[r.name] = Param(v, r.lo, r.hi)
    name, per_m, lo, hi = flavor.takeoff_alt_param
    p[name] = Param(sim.takeoff_alt_m * per_m if per_m != 1.0 else sim.takeoff_alt_m, lo, hi)
    if flavor.forward_params:
        # MAVLink instance n = link n (0 GCS, 1 companion): PX4 forwards a message only
        # from an instance with forwarding on to another with forwarding on
        for i in range(n_links):
            p[f"MAV_{i}_FORWARD"] = Param(1.0, 0.0, 1.0)
    p[flavor.sysid_param] = Param(float(sysid), float(sysid), float(sysid))
    return p


def acceptable(params: dict[str, Param], name: str, value: float) -> bool:
    """Known, finite, in range (and an integer where the row says so)."""
    param = params.get(name)
    if param is None or not math.isfinite(value) or not param.lo <= value <= param.hi:
        return False
    row = _BY_NAME.get(name)
    return not (row is not None and row.integer and value != round(value))


def apply_param(sim: Any, flavor: Flavor, params: dict[str, Param], name: str) -> None:
    """Push the parameter ``name`` into the simulation (its whole group at once); raises
    WindError/ValueError for a value the simulation refuses."""
    row = _BY_NAME.get(name)
    p = {k: v.value for k, v in params.items()}
    if row is not None and row.group == "wind":
        kw = {r.field: _setting(r, p) for r in SIM_PARAMS if r.group == "wind"}
        sim.set_wind(WindSettings(**kw))
    elif row is not None and row.group == "estimate":
        kw = {r.field: _setting(r, p) for r in SIM_PARAMS if r.group == "estimate"}
        sim.set_estimate_settings(replace(sim.estimator.settings, **kw))
    elif name == flavor.takeoff_alt_param[0]:
        per_m = flavor.takeoff_alt_param[1]
        sim.takeoff_alt_m = p[name] / per_m if per_m != 1.0 else p[name]


def _setting(r: SimParam, p: dict[str, float]) -> float:
    return p[r.name] / r.per_unit if r.per_unit != 1.0 else p[r.name]
