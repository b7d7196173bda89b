"""What distinguishes ArduPilot from PX4 on the wire (HEARTBEAT encodings, default streams).

HEARTBEAT
    ArduPilot Copter: autopilot MAV_AUTOPILOT_ARDUPILOTMEGA (3), type MAV_TYPE_HEXAROTOR (13),
    custom_mode = the Copter mode number (STABILIZE 0, ALT_HOLD 2, AUTO 3, GUIDED 4, LOITER 5,
    RTL 6, LAND 9, POSHOLD 16, BRAKE 17). PX4: autopilot MAV_AUTOPILOT_PX4 (12), same type,
    custom_mode = main_mode << 16 | sub_mode << 24 (px4_custom_mode.h: MANUAL 1, ALTCTL 2,
    POSCTL 3, AUTO 4 with sub modes READY 1, TAKEOFF 2, LOITER 3, MISSION 4, RTL 5, LAND 6;
    ACRO 5, OFFBOARD 6, STABILIZED 7). base_mode carries CUSTOM_MODE_ENABLED (1) and
    SAFETY_ARMED (128) when armed.

Default streams (Hz), per link
    ArduPilot: the SRn_ stream groups at 4 Hz (what MAVProxy requests), HEARTBEAT 1 Hz;
    REQUEST_DATA_STREAM groups RAW_SENSORS (RAW_IMU, SCALED_IMU), EXTENDED_STATUS (SYS_STATUS,
    GPS_RAW_INT, EXTENDED_SYS_STATE), POSITION (GLOBAL_POSITION_INT, LOCAL_POSITION_NED),
    EXTRA1 (ATTITUDE, SIM_STATE), EXTRA2 (VFR_HUD), EXTRA3 (HOME_POSITION... not streamed,
    SYSTEM_TIME). ATTITUDE_QUATERNION only on request (SET_MESSAGE_INTERVAL), as ArduPilot.
    PX4: the GCS link in PX4's "normal" mode and the companion link in its "onboard" mode
    (mavlink_main.cpp configure_streams: onboard ATTITUDE 100, ATTITUDE_QUATERNION 50,
    HIGHRES_IMU 50, GLOBAL_POSITION_INT 50, LOCAL_POSITION_NED 30, ODOMETRY 30, TIMESYNC 10 …).
    TIMESYNC requests (tc1 = 0): PX4 streams them at 10 Hz on an onboard link; ArduPilot sends
    one every 10 s on every link (GCS_MAVLINK::update_send).

SET_MESSAGE_INTERVAL
    ArduPilot (ArduCopter 4.6.3 SITL as measured): DENIED for ODOMETRY (no such stream) and
    for fast rates (400 Hz refused, 200 Hz accepted; here: above 250 Hz). PX4 (SIH): accepted,
    but a stream is checked only at its 250 Hz sample updates and sent once its interval has
    passed since the last (fixed-rate) send time (MavlinkStream::update): 200 Hz asked gives
    8 ms, 125 Hz (measured 123 Hz); 100 Hz alternates 12/8 ms, 100 Hz (measured 99 Hz).
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["Flavor", "ARDUPILOT", "PX4", "FLAVORS", "FlavorError"]


class FlavorError(ValueError):
    """Unknown flavour or mode."""


def _px4(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


@dataclass(frozen=True, slots=True)
class Flavor:
    """One autopilot's wire personality."""

    name: str
    autopilot: int
    mav_type: int
    modes: dict[str, int]  # our mode names → custom_mode
    boot_mode: str
    takeoff_mode: str  # mode while taking off
    after_takeoff_mode: str  # mode once the takeoff altitude is reached
    land_mode: str
    hold_modes: frozenset[str]
    takeoff_needs_mode: frozenset[str]  # modes in which NAV_TAKEOFF is accepted (empty: any)
    takeoff_alt_is_amsl: bool
    gcs_streams_hz: dict[str, float]
    companion_streams_hz: dict[str, float]
    data_stream_groups: dict[int, tuple[str, ...]] = field(default_factory=dict)
    flight_sw_version: int = 0
    imu_messages: tuple[str, ...] = ()
    # SET_MESSAGE_INTERVAL: messages refused (DENIED) and the fastest rate accepted (0: any)
    unstreamable: tuple[str, ...] = ()
    max_interval_hz: float = 0.0
    # a requested stream goes out on this grid (PX4 SIH: its 250 Hz sample updates; 0: none)
    stream_quantum_s: float = 0.0
    # ---- behaviour that differs (data, not ``name ==`` tests in the FC) ----
    home: tuple[float, float, float] = (
        0.0,
        0.0,
        0.0,
    )  # SITL's default home: lat, lon (deg), alt AMSL (m)
    refused_result: int = 4  # MAV_RESULT of a command refused in this state (4 FAILED, 2 DENIED)
    takeoff_in_air_result: int = 4  # MAV_RESULT of NAV_TAKEOFF while already flying
    rtl_mode: str = "RTL"
    loiter_mode: str = "LOITER"  # MAV_CMD_NAV_LOITER_UNLIM
    reposition_mode: str | None = None  # mode after a position target (None: unchanged)
    disarmed_mode: str | None = None  # mode once disarmed on the ground (None: unchanged)
    px4_custom_mode: bool = False  # DO_SET_MODE param2/3 are PX4's main/sub mode
    streams_sim_state: bool = False  # SIM_STATE (ArduPilot's SITL truth) is available
    geofence_healthy: bool = False  # SYS_STATUS reports the geofence bit healthy
    usb_ids: tuple[int, int] = (0, 0)  # AUTOPILOT_VERSION vendor_id, product_id
    timesync_ts1_sysid: bool = False  # a TIMESYNC request's ts1 ends in the sysid
    # the takeoff altitude parameter: name, its units per m (100: cm), range in its units
    takeoff_alt_param: tuple[str, float, float, float] = ("", 1.0, 0.0, 0.0)
    sysid_param: str = ""
    forward_params: bool = False  # MAV_n_FORWARD per link (PX4)

    def mode_name(self, custom_mode: int) -> str | None:
        for name, value in self.modes.items():
            if value == custom_mode:
                return name
        return None


_AP_GROUPS: dict[int, tuple[str, ...]] = {
    1: ("RAW_IMU", "SCALED_IMU"),  # MAV_DATA_STREAM_RAW_SENSORS
    2: ("SYS_STATUS", "GPS_RAW_INT", "EXTENDED_SYS_STATE"),  # EXTENDED_STATUS
    6: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),  # POSITION
    10: ("ATTITUDE", "SIM_STATE"),  # EXTRA1
    11: ("VFR_HUD",),  # EXTRA2
    12: ("SYSTEM_TIME",),  # EXTRA3
}
_AP_DEFAULT = {name: 4.0 for group in _AP_GROUPS.values() for name in group}
_AP_DEFAULT["HEARTBEAT"] = 1.0
_AP_DEFAULT["HOME_POSITION"] = 0.2
_AP_DEFAULT["TIMESYNC"] = 0.1  # GCS_MAVLINK::update_send: a TIMESYNC request every 10 s

ARDUPILOT = Flavor(
    name="ardupilot",
    autopilot=3,
    mav_type=13,
    modes={
        "STABILIZE": 0,
        "ALT_HOLD": 2,
        "AUTO": 3,
        "GUIDED": 4,
        "LOITER": 5,
        "RTL": 6,
        "LAND": 9,
        "POSHOLD": 16,
        "BRAKE": 17,
    },
    boot_mode="STABILIZE",
    takeoff_mode="GUIDED",
    after_takeoff_mode="GUIDED",
    land_mode="LAND",
    hold_modes=frozenset({"GUIDED", "LOITER", "POSHOLD", "BRAKE", "ALT_HOLD", "STABILIZE", "AUTO"}),
    takeoff_needs_mode=frozenset({"GUIDED"}),
    takeoff_alt_is_amsl=False,
    gcs_streams_hz=dict(_AP_DEFAULT),
    companion_streams_hz=dict(_AP_DEFAULT),
    data_stream_groups=_AP_GROUPS,
    flight_sw_version=(4 << 24) | (5 << 16) | (7 << 8) | 255,  # 4.5.7 official
    imu_messages=("RAW_IMU", "SCALED_IMU"),
    unstreamable=("ODOMETRY",),  # ArduCopter 4.6.3 answers DENIED for ODOMETRY
    max_interval_hz=250.0,  # the limit between the two measured rates: an assumption
    home=(-35.363261, 149.165230, 584.0),  # CMAC, ArduPilot SITL's default
    rtl_mode="RTL",
    loiter_mode="LOITER",
    streams_sim_state=True,
    # ArduPilot reports the geofence "healthy" (no breach) even with no fence present;
    # MAVProxy's fence module says "fence breach" when that bit is clear.
    geofence_healthy=True,
    usb_ids=(0x1209, 0x5740),
    timesync_ts1_sysid=True,  # its ts1 carries the sysid in the last digits
    takeoff_alt_param=("PILOT_TKOFF_ALT", 100.0, 30.0, 10000.0),
    sysid_param="SYSID_THISMAV",
)

PX4 = Flavor(
    name="px4",
    autopilot=12,
    mav_type=13,
    modes={
        "MANUAL": _px4(1),
        "ALTCTL": _px4(2),
        "POSCTL": _px4(3),
        "AUTO.READY": _px4(4, 1),
        "AUTO.TAKEOFF": _px4(4, 2),
        "AUTO.LOITER": _px4(4, 3),
        "AUTO.MISSION": _px4(4, 4),
        "AUTO.RTL": _px4(4, 5),
        "AUTO.LAND": _px4(4, 6),
        "ACRO": _px4(5),
        "OFFBOARD": _px4(6),
        "STABILIZED": _px4(7),
    },
    boot_mode="POSCTL",
    takeoff_mode="AUTO.TAKEOFF",
    after_takeoff_mode="AUTO.LOITER",
    land_mode="AUTO.LAND",
    hold_modes=frozenset(
        {"POSCTL", "ALTCTL", "AUTO.LOITER", "OFFBOARD", "MANUAL", "STABILIZED", "AUTO.MISSION"}
    ),
    takeoff_needs_mode=frozenset(),
    takeoff_alt_is_amsl=True,
    gcs_streams_hz={
        "HEARTBEAT": 1.0,
        "ATTITUDE": 15.0,
        "EXTENDED_SYS_STATE": 1.0,
        "GLOBAL_POSITION_INT": 5.0,
        "GPS_RAW_INT": 1.0,
        "HOME_POSITION": 0.5,
        "LOCAL_POSITION_NED": 1.0,
        "SYS_STATUS": 1.0,
        "VFR_HUD": 4.0,
    },
    companion_streams_hz={
        "HEARTBEAT": 1.0,
        "TIMESYNC": 10.0,  # onboard mode: TIMESYNC requests at 10 Hz
        "ATTITUDE": 100.0,
        "ATTITUDE_QUATERNION": 50.0,
        "EXTENDED_SYS_STATE": 5.0,
        "GLOBAL_POSITION_INT": 50.0,
        "GPS_RAW_INT": 5.0,
        "HIGHRES_IMU": 50.0,
        "HOME_POSITION": 0.5,
        "LOCAL_POSITION_NED": 30.0,
        "ODOMETRY": 30.0,
        "SYS_STATUS": 5.0,
        "VFR_HUD": 10.0,
    },
    flight_sw_version=(1 << 24) | (15 << 16) | (0 << 8) | 255,  # v1.15.0 official
    imu_messages=("HIGHRES_IMU",),
    stream_quantum_s=0.004,  # SIH publishes at 250 Hz: 200 Hz asked arrives at ~123 Hz
    home=(47.397742, 8.545594, 488.0),  # Zurich, PX4 SITL's default
    refused_result=2,  # DENIED
    takeoff_in_air_result=0,  # ACCEPTED
    rtl_mode="AUTO.RTL",
    loiter_mode="AUTO.LOITER",
    reposition_mode="AUTO.LOITER",  # unless in OFFBOARD
    disarmed_mode="AUTO.LOITER",  # PX4 leaves Land for Hold once disarmed on the ground
    px4_custom_mode=True,
    usb_ids=(0x26AC, 0x0011),
    takeoff_alt_param=("MIS_TAKEOFF_ALT", 1.0, 0.3, 100.0),
    sysid_param="MAV_SYS_ID",
    forward_params=True,
)

FLAVORS: dict[str, Flavor] = {"ardupilot": ARDUPILOT, "px4": PX4}
