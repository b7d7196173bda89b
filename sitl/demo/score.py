"""Scoring one run's tick and truth logs: hold and tracking errors, their frequency bands,
the motion limiter's share, FK against the true plate (calibration)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from companion.control.arm_api import Flags

from ..harness import (
    Q_FRD_FROM_BASE,
)
from .runs import CALIB_GEOMETRY, CALIB_OFFSET_TICKS, MOCAP_PLATE_NOISE_M, DemoError, RunResult


def health(r: RunResult) -> dict[str, Any]:
    """How well the run kept real time: the world's pace lag, the companion's overruns and
    servo timeouts (a loaded machine shows here first)."""
    w = r.world_status or {}
    return {
        "world_pace_lag_p99_ms": w.get("pace_lag_p99_ms"),
        "world_late_over_5ms_fraction": w.get("late_over_5ms_fraction"),
        "companion_overruns": r.companion_summary.get("overruns"),
        "companion_servo_errors": r.companion_summary.get("servo_errors"),
    }


def _ticks_in(path: Path, t0: float, t1: float, mode: str) -> list[dict[str, Any]]:
    from companion.logs.reader import read_log

    return [t for t in read_log(path).ticks if t0 <= t["t"] <= t1 and t.get("mode") == mode]


def _arr(ticks: list[dict[str, Any]], key: str) -> np.ndarray:
    out = np.full((len(ticks), 3), np.nan)
    for i, t in enumerate(ticks):
        v = t.get(key)
        if v is not None and all(c is not None for c in v):
            out[i] = v
    return out


def _stats(err: np.ndarray) -> dict[str, Any]:
    from companion.offline.analyze import error_stats

    s = error_stats(err)
    return {"rmse_m": list(s.rmse_m), "mean_m": list(s.mean_m), "std_m": list(s.std_m), "n": s.n}


def limiter(ticks: list[dict[str, Any]]) -> dict[str, Any]:
    """How much the motion limiter did in the scored ticks: the fraction with RATE_LIMITED,
    and the RMS (per axis, base frame, m) of wanted − limited goal (what IK solved for)."""
    lim = [(k["flags"] & 2) != 0 for k in ticks]
    d = _arr(ticks, "goal_b") - _arr(ticks, "lim_b")
    clamped = np.array([(k["flags"] & 1) != 0 for k in ticks], bool)
    d = d[~clamped & np.all(np.isfinite(d), axis=1)]  # the workspace clamp is not the limiter
    rms = [float(v) for v in np.sqrt((d * d).mean(axis=0))] if len(d) else [math.nan] * 3
    return {"rate_limited_fraction": float(np.mean(lim)), "limited_minus_wanted_rms_m": rms}


def _spectral(
    truth: Any, capture: dict[str, Any], ticks: list[dict[str, Any]], t: np.ndarray, off: bool
) -> dict[str, Any]:
    """From the truth log over the scored stretch: the hold's error (true plate − where it
    was at the capture) split into frequency bands, its tilt-induced part (with the attitude
    each tick used; "off" uses none), and short holds (5 s windows each scored against its
    own start)."""
    from companion.offline.analyze import band_rmse, tilt_part, window_rmse

    w = truth.window(t[0], t[-1])
    if len(w.t_s) < 4:  # too little truth to split (a run scored on a few ticks): say so
        nan3 = [math.nan] * 3
        return {
            "band_rmse_m": {"lt_0p5_hz": nan3, "0p5_5_hz": nan3, "gt_5_hz": nan3},
            "tilt_part_rmse_m": nan3,
            "tilt_disturbance_rms_m": nan3,
            "window_5s_rmse_m": nan3,
        }
    t_capture = float(capture["t"])
    goal = truth.at(np.array([t_capture]))[0]
    q_used = None
    if not off:
        q_used = np.full((len(ticks), 4), np.nan)
        for i, k in enumerate(ticks):
            if k.get("q") is not None:
                q_used[i] = k["q"]
    return {
        "band_rmse_m": band_rmse(w.t_s, w.ee_ned_m - goal),
        **tilt_part(truth, t_capture, t, q_used, None if off else capture.get("q")),
        "window_5s_rmse_m": window_rmse(w.t_s, w.ee_ned_m, 5.0),
    }


def _disturbance(truth: Any, t0: float, t1: float) -> list[float]:
    w = truth.window(t0, t1)
    if w.base_ned_m is None or len(w.t_s) < 2:
        return [math.nan] * 3
    d = w.base_ned_m - w.base_ned_m.mean(axis=0)
    return [float(v) for v in np.sqrt((d * d).mean(axis=0))]


def _hold_capture_tick(r: RunResult) -> dict[str, Any]:
    """The first HOLD_WORLD tick after the GCS's HOLD_CURRENT."""
    from companion.logs.reader import read_log

    if r.t_hold is None:
        raise DemoError(f"{r.folder.name}: HOLD_CURRENT was never acknowledged (acks {r.acks})")
    for k in read_log(r.tick_log).ticks:
        if k.get("mode") == "HOLD_WORLD" and k["t"] >= r.t_hold - 1.0:
            return k
    raise DemoError(f"{r.folder.name}: no HOLD_WORLD tick after HOLD_CURRENT")


def score_hold(r: RunResult) -> dict[str, Any]:
    from companion.offline.analyze import load_truth

    truth = load_truth(r.truth_log, Q_FRD_FROM_BASE)
    ticks = _ticks_in(r.tick_log, *r.t_score, "HOLD_WORLD")
    if len(ticks) < 10:
        raise DemoError(f"{r.folder.name}: only {len(ticks)} HOLD_WORLD ticks (acks {r.acks})")
    t_all = np.array([k["t"] for k in ticks])
    keep = truth.in_pace(t_all)
    ticks = [k for k, ok in zip(ticks, keep, strict=True) if ok]
    if len(ticks) < 10:
        raise DemoError(f"{r.folder.name}: the simulator fell behind real time for the whole run")
    t = t_all[keep]
    ee = truth.at(t)
    capture = _hold_capture_tick(r)
    t_capture = float(capture["t"])
    # The GCS said "hold the current end-effector position": the goal is where the plate
    # truly was when the companion took it (its first HOLD_WORLD tick), the same reference
    # for every controller and pose source (for "off", which uses no pose, and for IMU
    # only, which has no world position, it is the only one). It includes the error of the
    # companion's own capture of that point (one pose sample, FK of measured joints).
    goal = np.repeat(truth.at(np.array([t_capture])), len(t), axis=0)
    out = _stats(ee - goal)
    out["t_capture"] = t_capture
    if r.spec.pose_source != "imu" and r.spec.controller != "off":
        # beside it: against the world goal the companion itself set from its pose source
        # (this adds the pose source's own bias at the moment of the hold)
        out["vs_own_goal"] = _stats(ee - _arr(ticks, "goal_w"))
    out["disturbance_rms_m"] = _disturbance(truth, t[0], t[-1])
    out["clamped_fraction"] = float(np.mean([(k["flags"] & 1) != 0 for k in ticks]))
    out.update(limiter(ticks))
    out.update(_spectral(truth, capture, ticks, t, r.spec.controller == "off"))
    if r.t_step is not None:
        after = t >= r.t_step
        if after.sum() >= 10:
            err = ee[after] - goal[after]
            out["after_step"] = {
                **_stats(err),
                "peak_abs_m": [float(v) for v in np.max(np.abs(err), axis=0)],
                "t_step": r.t_step,
            }
    out["health"] = {**health(r), "scored_fraction": float(keep.mean())}
    return out


def score_tracking(r: RunResult) -> dict[str, Any]:
    from companion.offline.analyze import load_truth

    ticks = _ticks_in(r.tick_log, *r.t_score, "TRACK")
    if len(ticks) < 10:
        raise DemoError(f"{r.folder.name}: only {len(ticks)} TRACK ticks (acks {r.acks})")
    truth = load_truth(r.truth_log, Q_FRD_FROM_BASE)
    t_all = np.array([k["t"] for k in ticks])
    keep = truth.in_pace(t_all)
    ticks = [k for k, ok in zip(ticks, keep, strict=True) if ok]
    if len(ticks) < 10:
        raise DemoError(f"{r.folder.name}: the simulator fell behind real time for the whole run")
    out = _stats(_arr(ticks, "fk_b") - _arr(ticks, "goal_b"))
    t = t_all[keep]
    out["disturbance_rms_m"] = _disturbance(truth, t[0], t[-1])
    out.update(limiter(ticks))
    out["health"] = {**health(r), "scored_fraction": float(keep.mean())}
    return out


def score_fk_vs_truth(r: RunResult, seed: int) -> dict[str, Any]:
    """FK of reported angles vs the true plate (base frame) under the injected errors; then
    least-squares calibration on the first half, scored on the second half."""
    from companion.offline.analyze import load_truth
    from kinematics.calibration import ArmParameters, calibrate, fk_batch
    from kinematics.geometry import Geometry

    truth = load_truth(r.truth_log, Q_FRD_FROM_BASE)
    ticks = _ticks_in(r.tick_log, *r.t_score, "TRACK")
    t_all = np.array([k.get("tm") or k["t"] for k in ticks])  # when the joints were read
    keep = truth.in_pace(t_all)
    ticks = [k for k, ok in zip(ticks, keep, strict=True) if ok]
    t = t_all[keep]
    if len(t) < 20:
        raise DemoError(f"{r.folder.name}: the simulator fell behind real time for the whole run")
    th = _arr(ticks, "th_meas")
    fk_b = _arr(ticks, "fk_b")
    true_b = truth.at(t, "ee_base_m")
    before = _stats(fk_b - true_b)
    believed = Geometry(**CALIB_GEOMETRY)
    rng = np.random.default_rng(seed)
    mocap = true_b + rng.normal(0.0, MOCAP_PLATE_NOISE_M, true_b.shape)
    n = len(t) // 2
    res = calibrate(believed, th[:n], mocap[:n], lengths="common")
    after_fk = fk_batch(res.params, th[n:])
    after = _stats(after_fk - true_b[n:])
    same = fk_batch(ArmParameters.from_geometry(believed), th[n:])
    before_half = _stats(same - true_b[n:])
    return {
        **before,
        "disturbance_rms_m": _disturbance(truth, t[0], t[-1]),
        "injected": {
            "zero_offset_ticks_error": list(CALIB_OFFSET_TICKS),
            "believed_l_m": CALIB_GEOMETRY["l_m"],
            "true_l_m": 0.2430,
        },
        "calibrated": {
            **after,
            "before_same_half": before_half,
            "fitted_offset_rad": list(res.params.offset_rad),
            "fitted_L_m": res.params.L_m[0],
            "fitted_l_m": res.params.l_m[0],
            "pairs_fit": n,
            "pairs_scored": len(t) - n,
        },
        "scored_fraction": float(keep.mean()),
    }


def ratio(a: list[float], b: list[float]) -> list[float]:
    return [x / y if y else math.nan for x, y in zip(a, b, strict=True)]


def band_ratios(sec: dict[str, Any]) -> None:
    """Ours against off on the same run, in the 0.5–5 Hz band and in the tilt-induced part
    (the IMU-only goals: ≤ 0.4 and ≤ 0.2 per axis)."""
    o, u = sec["off"], sec["ours"]
    if "band_rmse_m" in o and "band_rmse_m" in u:
        sec["ratio_ours_to_off_0p5_5_hz"] = ratio(
            u["band_rmse_m"]["0p5_5_hz"], o["band_rmse_m"]["0p5_5_hz"]
        )
        sec["ratio_ours_tilt_part_to_off"] = ratio(u["tilt_part_rmse_m"], o["tilt_part_rmse_m"])
        sec["ratio_ours_to_off_5s_windows"] = ratio(u["window_5s_rmse_m"], o["window_5s_rmse_m"])


# ------------------------------------------------------------------------------ touch

_OUT_OF_REACH = int(Flags.CLAMPED_WORKSPACE | Flags.JOINT_LIMITED)
TOUCH_SETTLE_S = 0.5  # a press's first half second is the approach's transient
FORCE_LIMIT_N = 5.0  # the touch's default limit (ARM_TCH_FMAX_N)


def world_fault_events(folder: Path) -> list[dict[str, Any]]:
    """The faults the world took, each with the instant it took effect (``t_s``, the world's
    clock: the first physics step that ran with it), from ``folder/world.err``."""
    import json

    out = []
    try:
        lines = (folder / "world.err").read_text().splitlines()
    except OSError:
        return out
    for line in lines:
        if line.startswith('{"event"'):
            try:
                ev = json.loads(line)
            except json.JSONDecodeError:
                continue
            if ev.get("event") == "fault":
                out.append(ev)
    return out


def _spans(t: np.ndarray, on: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [i, j] of contact, gaps under 0.2 s joined (a bounce is one contact)."""
    spans: list[tuple[int, int]] = []
    for k in np.flatnonzero(on):
        if spans and t[k] - t[spans[-1][1]] < 0.2:
            spans[-1] = (spans[-1][0], int(k))
        else:
            spans.append((int(k), int(k)))
    return spans


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x * x))) if len(x) else math.nan


def score_touch(r: RunResult, set_force_n: float) -> dict[str, Any]:
    """The touch run's figures against the truth's contact force (its normal component; the
    wall's normal is south, so the press is −F_north) and plate; the fields of the demo's
    ``touch.<controller>`` (docs/touch.md)."""
    from companion.logs.reader import read_log
    from companion.offline.truth import read_truth

    marks = r.touch or {}
    tr = read_truth(r.truth_log)
    t = tr["t_s"]
    if "contact_f_n" not in tr or len(t) < 10:
        raise DemoError(f"{r.folder.name}: the truth log has no contact columns")
    f = -tr["contact_f_n"]
    on = tr["in_contact"] >= 0.5
    ticks = read_log(r.tick_log).ticks
    tk_t = np.array([k["t"] for k in ticks])
    tk_phase = np.array([int(k.get("tch") or 0) for k in ticks])
    tk_est = np.array([math.nan if k.get("f_tch") is None else k["f_tch"] for k in ticks])
    ours = r.spec.controller == "ours"
    apps = marks.get("approaches", [])
    out: dict[str, Any] = {"set_force_n": set_force_n, "detect_latency_ms": []}
    main: tuple[float, float] | None = None
    for i, a in enumerate(apps):
        t_end = apps[i + 1]["t_start"] if i + 1 < len(apps) else t[-1]
        k = np.flatnonzero(on & (t >= a["t_start"]) & (t < t_end))
        if not len(k):
            out["detect_latency_ms"].append(None)
            continue
        t_touch = float(t[k[0]])
        lat = None
        if ours:
            d = np.flatnonzero((tk_t >= a["t_start"]) & (tk_t < t_end) & (tk_phase == 3))
            lat = None if not len(d) else 1e3 * (float(tk_t[d[0]]) - t_touch)
        out["detect_latency_ms"].append(lat)
        if a["kind"] == "press":
            span = next(s for s in _spans(t, on) if s[0] <= k[0] <= s[1])
            end = float(t[span[1]])
            if marks.get("press_end") is not None:
                end = min(end, float(marks["press_end"]))
            main = (t_touch, end)
            out["contact_s"] = end - t_touch
            out["force_peak_n"] = float(np.max(f[span[0] : span[1] + 1]))
    if main is None:
        out.update(force_rmse_n=math.nan, force_peak_n=math.nan, slip_rmse_m=math.nan)
    else:
        t_touch, end = main
        w = (t >= t_touch + TOUCH_SETTLE_S) & (t <= end - 0.1)
        out["force_rmse_n"] = _rms(f[w] - set_force_n)
        out["force_mean_n"] = float(np.mean(f[w])) if w.any() else math.nan
        i0 = int(np.searchsorted(t, t_touch))
        de = tr["ee_e"][w] - tr["ee_e"][i0]
        dd = tr["ee_d"][w] - tr["ee_d"][i0]
        out["slip_rmse_m"] = _rms(np.sqrt(de * de + dd * dd))
    est: dict[str, Any] = {"in_contact": None, "free": None}
    if ours and main is not None:
        f_at = np.interp(tk_t, t, f)
        on_at = np.interp(tk_t, t, on.astype(float)) >= 0.5
        has = np.isfinite(tk_est)
        inside = has & (tk_t >= main[0] + TOUCH_SETTLE_S) & (tk_t <= main[1] - 0.1)
        free = has & (tk_phase == 2) & ~on_at
        est = {"in_contact": _rms(tk_est[inside] - f_at[inside]), "free": _rms(tk_est[free])}
    out["estimate_rmse_n"] = est
    out["faults"] = _score_faults(r, marks, t, f, on, ticks)
    out["force_limit_n"] = FORCE_LIMIT_N
    out["notes"] = marks.get("notes", [])
    out["health"] = health(r)
    return out


def _score_faults(
    r: RunResult, marks: dict[str, Any], t: np.ndarray, f: np.ndarray, on: np.ndarray,
    ticks: list[dict[str, Any]],
) -> list[dict[str, Any]]:  # fmt: skip
    """Per injected fault: from the instant it took effect in the world to its end."""
    events = world_fault_events(r.folder)
    used: set[int] = set()
    out = []
    for fl in marks.get("faults", []):
        t_fault, source = fl["t_sent"], "gcs"
        for i, ev in enumerate(events):
            if (
                i not in used
                and ev["name"] == fl["param"]
                and abs(ev["value"] - fl["value"]) < 1e-6
            ):
                used.add(i)
                t_fault, source = float(ev["t_s"]), "world"
                break
        t_end = float(fl.get("t_end", t_fault + 1.5))
        w = (t >= t_fault) & (t <= t_end)
        below = np.flatnonzero(w & (f < 0.5))
        tail = (t >= t_end - 0.5) & (t <= t_end)
        mode = next((k["mode"] for k in reversed(ticks) if k["t"] <= t_end), None)
        i0 = int(np.searchsorted(t, t_fault))
        reach: dict[str, Any] = {}
        if fl["kind"] == "out_of_reach":  # when the push put the goal beyond the arm's reach
            t_r = next((k["t"] for k in ticks if t_fault <= k["t"] <= t_end
                        and int(k.get("flags", 0)) & _OUT_OF_REACH), None)  # fmt: skip
            if t_r is not None:
                b = np.flatnonzero(w & (t >= t_r) & (f < 0.5))
                reach = {"out_of_reach_after_ms": 1e3 * (t_r - t_fault),
                         "force_below_0p5_n_after_out_of_reach_ms": None if not len(b)
                         else 1e3 * max(0.0, float(t[b[0]]) - t_r)}  # fmt: skip
        out.append({
            **reach,
            "kind": fl["kind"],
            "force_below_0p5_n_after_ms": None if not len(below)
            else 1e3 * (float(t[below[0]]) - t_fault),
            "peak_n": float(np.max(f[w])) if w.any() else math.nan,
            "retracted": bool(not on[tail].any()) and mode not in (None, "DISABLED"),
            "force_at_fault_n": float(f[min(i0, len(f) - 1)]),
            "mode_after": mode,
            "t_fault_from": source,
            "injected": bool(fl.get("accepted")),
        })  # fmt: skip
    return out
