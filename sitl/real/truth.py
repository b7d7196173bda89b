"""Ground truth of a real SITL, on the flight controller's clock.

- ArduPilot: the dataflash log's SIM2 (PN, PE, PD, m, NED from the SITL origin, 400 Hz) and
  SIM (the true attitude: Q1..Q4 when logged, else Roll/Pitch/Yaw in degrees), read with
  pymavlink's DFReader; TimeUS is the FC's microsecond clock, the one TIMESYNC answers with.
- PX4 SIH: the ULog's vehicle_local_position_groundtruth (x, y, z NED) and
  vehicle_attitude_groundtruth (q, w x y z), read with pyulog; timestamps are the FC's (the
  lockstep clock).
``VehicleTruth.at(t_fc_s)`` interpolates position linearly and the quaternion component-wise
(sign-continuous, normalised: the samples are ≤ 40 ms apart while hovering).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["VehicleTruth", "TruthError", "read_ardupilot_truth", "read_px4_truth", "read_truth"]


class TruthError(RuntimeError):
    pass


@dataclass(frozen=True, slots=True)
class VehicleTruth:
    """True vehicle state: position NED (m) at ``t_pos_s``, q_ned_from_frd (w, x, y, z) at
    ``t_att_s`` (FC clock, s)."""

    t_pos_s: np.ndarray
    pos_ned_m: np.ndarray
    t_att_s: np.ndarray
    q_ned_from_frd: np.ndarray
    source: str

    def span(self) -> tuple[float, float]:
        return (
            max(float(self.t_pos_s[0]), float(self.t_att_s[0])),
            min(float(self.t_pos_s[-1]), float(self.t_att_s[-1])),
        )

    def at(self, t_fc_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t_fc_s, dtype=float)
        p = np.column_stack([np.interp(t, self.t_pos_s, self.pos_ned_m[:, i]) for i in range(3)])
        q = np.column_stack(
            [np.interp(t, self.t_att_s, self.q_ned_from_frd[:, i]) for i in range(4)]
        )
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        return p, q


def _continuous(q: np.ndarray) -> np.ndarray:
    """Flip signs so that consecutive quaternions are on the same hemisphere."""
    q = np.array(q, dtype=float)
    for i in range(1, len(q)):
        if float(np.dot(q[i], q[i - 1])) < 0.0:
            q[i] = -q[i]
    return q


def _euler_zyx_deg_to_q(roll: float, pitch: float, yaw: float) -> tuple[float, ...]:
    r, p, y = (math.radians(v) / 2.0 for v in (roll, pitch, yaw))
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def _sorted_unique(t: np.ndarray, *cols: np.ndarray) -> tuple[np.ndarray, ...]:
    order = np.argsort(t, kind="stable")
    t = t[order]
    keep = np.concatenate([[True], np.diff(t) > 0])
    return (t[keep], *(c[order][keep] for c in cols))


def read_ardupilot_truth(path: str | Path) -> VehicleTruth:
    from pymavlink import DFReader

    log = DFReader.DFReader_binary(str(path), zero_time_base=True)
    tp: list[float] = []
    pos: list[tuple[float, float, float]] = []
    ta: list[float] = []
    att: list[tuple[float, ...]] = []
    while True:
        m = log.recv_match(type=["SIM2", "SIM"])
        if m is None:
            break
        d = m.to_dict()
        if m.get_type() == "SIM2":
            tp.append(d["TimeUS"] * 1e-6)
            pos.append((d["PN"], d["PE"], d["PD"]))
        else:
            ta.append(d["TimeUS"] * 1e-6)
            if "Q1" in d:
                att.append((d["Q1"], d["Q2"], d["Q3"], d["Q4"]))
            else:
                att.append(_euler_zyx_deg_to_q(d["Roll"], d["Pitch"], d["Yaw"]))
    if len(tp) < 2 or len(ta) < 2:
        raise TruthError(
            f"{path}: no SIM2/SIM messages (LOG_BITMASK 831 and LOG_DISARMED 1 are needed)"
        )
    t1, p1 = _sorted_unique(np.array(tp), np.array(pos, dtype=float))
    t2, q2 = _sorted_unique(np.array(ta), np.array(att, dtype=float))
    return VehicleTruth(t1, p1, t2, _continuous(q2), "ardupilot dataflash SIM2/SIM")


def read_px4_truth(path: str | Path) -> VehicleTruth:
    try:
        from pyulog import ULog
    except ImportError as e:
        raise TruthError("reading PX4's ULog needs pyulog (pip install pyulog)") from e
    names = ["vehicle_local_position_groundtruth", "vehicle_attitude_groundtruth"]
    ulog = ULog(str(path), names)
    data = {d.name: d.data for d in ulog.data_list if d.multi_id == 0}
    if any(n not in data for n in names):
        raise TruthError(f"{path}: no {' / '.join(n for n in names if n not in data)} topic")
    lp, at = data[names[0]], data[names[1]]

    def stamp(d: dict[str, np.ndarray]) -> np.ndarray:
        t = d.get("timestamp_sample")
        if t is None or not np.any(t):
            t = d["timestamp"]
        return np.asarray(t, dtype=float) * 1e-6

    t1, p1 = _sorted_unique(stamp(lp), np.column_stack([lp["x"], lp["y"], lp["z"]]).astype(float))
    q = np.column_stack([at[f"q[{i}]"] for i in range(4)]).astype(float)
    t2, q2 = _sorted_unique(stamp(at), q)
    if len(t1) < 2 or len(t2) < 2:
        raise TruthError(f"{path}: fewer than 2 ground-truth samples")
    return VehicleTruth(t1, p1, t2, _continuous(q2), "px4 ulog *_groundtruth")


def read_truth(autopilot: str, path: str | Path) -> VehicleTruth:
    if autopilot == "ardupilot-sitl":
        return read_ardupilot_truth(path)
    return read_px4_truth(path)
