"""Score a real-SITL hold against the SITL's ground truth (pure functions on arrays).

Frames: NED (m) from the SITL's origin; q_ned_from_frd (w, x, y, z); the arm base at
``mount_frd_m`` in the body (FRD) frame, rotated by q_frd_from_base; θ the thesis joint
angles (rad). Times: host monotonic s (the companion's ticks, the servo chain's truth) and
FC s (the SITL's truth and the autopilot's estimate), joined by ``clock.ClockMap``.

On a 100 Hz grid of the scored window (host clock):
- the true plate: p(t) + R(t)·(mount + R_fb·FK(θ_true(t))); ``ours`` = its RMSE about the
  true plate at the capture (the first HOLD_WORLD tick), as the demo scores a hold;
- ``off``: the same flight with the joints frozen at the capture (no compensation);
- ``estimate``: the autopilot's estimate error carried to the plate point,
  e(t) = p̂ + R̂·r − (p + R·r) with r the true arm point; a perfect hold on that estimate
  moves the plate by e(t_capture) − e(t). ``ours / estimate`` ≤ 1.1 means the companion adds
  (almost) nothing to the estimate's own error.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from kinematics import transforms as tf

from .clock import ClockMap
from .truth import VehicleTruth

__all__ = ["rotmats", "plate_ned", "score_hold", "tick_stats", "rmse"]

GRID_HZ = 100.0


rotmats = tf.rotation_matrices  # (N, 4) (w, x, y, z) → (N, 3, 3)


def arm_point_frd(
    theta_rad: np.ndarray, mount_frd_m: Sequence[float], q_frd_from_base: Sequence[float]
) -> np.ndarray:
    """The plate centre in the body frame (FRD, m) for joint angles (N, 3)."""
    from kinematics.fk import fk_batch
    from kinematics.geometry import THESIS_GEOMETRY

    plate_b = fk_batch(THESIS_GEOMETRY, theta_rad, raise_infeasible=False)
    r_fb = rotmats(np.asarray([q_frd_from_base], dtype=float))[0]
    out: np.ndarray = np.asarray(mount_frd_m, dtype=float) + plate_b @ r_fb.T
    return out


def plate_ned(p: np.ndarray, q: np.ndarray, r_frd: np.ndarray) -> np.ndarray:
    out: np.ndarray = p + np.einsum("nij,nj->ni", rotmats(q), r_frd)
    return out


def rmse(err: np.ndarray) -> list[float]:
    e = err[np.isfinite(err).all(axis=1)]
    if len(e) == 0:
        return [math.nan] * 3
    return [float(v) for v in np.sqrt((e * e).mean(axis=0))]


def _interp_cols(t: np.ndarray, ts: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(t, ts, v[:, i]) for i in range(v.shape[1])])


def score_hold(
    *,
    truth: VehicleTruth,
    clock: ClockMap,
    theta_t_s: np.ndarray,
    theta_rad: np.ndarray,
    est_pos: tuple[np.ndarray, np.ndarray],
    est_att: tuple[np.ndarray, np.ndarray],
    t_capture_s: float,
    window_s: tuple[float, float],
    mount_frd_m: Sequence[float],
    q_frd_from_base: Sequence[float],
) -> dict[str, Any]:
    """Per-axis RMSE (m, NED) of the hold, of "off" and of the estimate carried to the plate.

    ``est_pos`` = (FC s, (N, 3) NED m), ``est_att`` = (FC s, (M, 4) q_ned_from_frd): the
    autopilot's estimate as streamed (LOCAL_POSITION_NED, ATTITUDE_QUATERNION)."""
    t0, t1 = window_s
    lo, hi = (float(v) for v in clock.to_host(np.array(truth.span())))
    t0, t1 = max(t0, lo), min(t1, hi, float(theta_t_s[-1]))
    if t1 - t0 < 1.0:
        raise ValueError(f"scored window {t0:.1f}–{t1:.1f} s is shorter than 1 s of truth")
    grid = np.arange(t0, t1, 1.0 / GRID_HZ)
    host = np.concatenate([[t_capture_s], grid])
    fc = clock.to_fc(host)
    p, q = truth.at(fc)
    th = _interp_cols(host, theta_t_s, theta_rad)
    r = arm_point_frd(th, mount_frd_m, q_frd_from_base)
    plate = plate_ned(p, q, r)
    ours = plate[1:] - plate[0]
    r_cap = np.repeat(r[:1], len(host), axis=0)
    plate_off = plate_ned(p, q, r_cap)
    off = plate_off[1:] - plate_off[0]
    pe = _interp_cols(fc, est_pos[0], est_pos[1])
    qe = _interp_cols(fc, est_att[0], est_att[1])
    qe /= np.linalg.norm(qe, axis=1, keepdims=True)
    e = plate_ned(pe, qe, r) - plate
    carried = e[0] - e[1:]
    out: dict[str, Any] = {
        "window_s": t1 - t0,
        "samples": len(grid),
        "ours_rmse_m": rmse(ours),
        "off_rmse_m": rmse(off),
        "estimate_carried_rmse_m": rmse(carried),
        "disturbance_rms_m": rmse(plate_off[1:] - plate_off[1:].mean(axis=0)),
    }
    out["ratio_ours_to_estimate"] = [
        a / b if b > 0 else math.nan
        for a, b in zip(out["ours_rmse_m"], out["estimate_carried_rmse_m"], strict=True)
    ]
    out["ratio_ours_to_off"] = [
        a / b if b > 0 else math.nan
        for a, b in zip(out["ours_rmse_m"], out["off_rmse_m"], strict=True)
    ]
    return out


def tick_stats(ticks: list[dict[str, Any]], window_s: tuple[float, float]) -> dict[str, Any]:
    """Stale ticks, workspace clamping and the longest unclamped stretch inside the window."""
    t0, t1 = window_s
    w = [k for k in ticks if t0 <= k["t"] <= t1]
    stale = [k for k in w if int(k.get("flags", 0)) & 32]
    hold = [k for k in w if k.get("mode") == "HOLD_WORLD"]
    clamped = [bool(int(k.get("flags", 0)) & 1) for k in hold]
    longest = run_start = 0.0
    prev_ok = False
    for k, c in zip(hold, clamped, strict=True):
        ok = not c
        if ok and not prev_ok:
            run_start = k["t"]
        if ok:
            longest = max(longest, k["t"] - run_start)
        prev_ok = ok
    late = np.array([float(k.get("late", 0.0)) for k in w]) if w else np.zeros(1)
    return {
        "ticks": len(w),
        "stale_ticks": len(stale),
        "hold_world_ticks": len(hold),
        "not_hold_world_ticks": len(w) - len(hold),
        "clamped_fraction": float(np.mean(clamped)) if clamped else math.nan,
        "longest_unclamped_s": longest,
        "tick_late_p99_ms": float(np.percentile(late, 99) * 1e3),
    }
