"""The demo's report: its tables on the terminal and its plots."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from ..harness import (
    Q_FRD_FROM_BASE,
)
from .runs import RunResult


def plots_of(results: dict[str, RunResult], out: Path) -> list[str]:
    from companion.logs.reader import read_log
    from companion.offline.analyze import (
        hold_world_series,
        load_truth,
        plot_series,
        tracking_series,
    )

    paths: list[str] = []
    try:
        for key, r in results.items():
            if not key.endswith("-ours"):
                continue
            ticks = [
                t for t in read_log(r.tick_log).ticks if r.t_score[0] <= t["t"] <= r.t_score[1]
            ]
            folder = out / "plots" / key
            if key.startswith("tracking"):
                paths += [str(p) for p in plot_series(tracking_series(ticks, 0.0), folder, 2)]
            else:
                truth = load_truth(r.truth_log, Q_FRD_FROM_BASE)
                paths += [
                    str(p) for p in plot_series(hold_world_series(ticks, truth, 0.0), folder, 8)
                ]
    except Exception as e:  # noqa: BLE001 - plots are a bonus, never fail the demo
        paths.append(f"plot error: {e}")
    return paths


def _fmt3(v: list[float], scale: float = 1e3) -> str:
    return " ".join(f"{x * scale:8.2f}" for x in v)


def _print_health(sec: dict[str, Any]) -> None:
    parts = []
    for c in ("off", "thesis", "ours"):
        h = sec.get(c, {}).get("health") if isinstance(sec.get(c), dict) else None
        if h:
            lag = h.get("world_pace_lag_p99_ms")
            lag_s = "?" if lag is None else f"{lag:.0f}"
            parts.append(
                f"{c}: pace p99 {lag_s} ms, servo timeouts {h.get('companion_servo_errors')}"
            )
    if parts:
        print("   (" + "; ".join(parts) + ")")


DISTURBANCE_GOAL_M = 0.01  # moderate wind: ≥ 1 cm RMS of base motion per horizontal axis


def disturbance_below_goal(s: dict[str, Any], sec: dict[str, Any]) -> bool:
    """True when a moderate-wind scenario faced less than the goal's 1 cm RMS on a
    horizontal axis (the drone's slow wander does not fit a short scored window)."""
    d = sec.get("disturbance_rms_m") or [math.nan] * 3
    return s.get("wind") == "moderate" and not min(d[0], d[1]) >= DISTURBANCE_GOAL_M


def _print_disturbance_note(s: dict[str, Any], sec: dict[str, Any]) -> None:
    if disturbance_below_goal(s, sec):
        print(
            "   (below 1 cm RMS on a horizontal axis: most of the hover's motion is slower "
            "than 0.3 Hz and a short window misses it; the default --duration 25 meets it)"
        )


def _present(s: dict[str, Any], titled: Any) -> list[tuple[dict[str, Any], str]]:
    """(section, title) for each (key, title) whose section the summary has, in order."""
    return [(s[k], title) for k, title in titled if k in s]


def print_tables(s: dict[str, Any]) -> None:
    print(f"delta-companion demo — seed {s['seed']}, wind {s['wind']}, {s['flavor']}, "
          f"{s['duration_s']:.0f} s per run ({s['elapsed_s']:.0f} s in all)")  # fmt: skip
    print(
        "RMSE per axis in mm (x y z); disturbance = RMS of the base's true motion; holds "
        "are scored against where the plate truly was when the companion took the point"
    )
    for c, t in s.get("tuning", {}).items():
        g = t["gains"]["servos"]
        lag = t["gains"].get("control", {}).get("servo_lag_s")

        def per(k: str, g: dict[str, Any] = g) -> str:
            return "/".join(str(v) for v in g[k])

        print(f"tuned for {c}: P {per('position_p_gain')} I {per('position_i_gain')} "
              f"D {per('position_d_gain')} FF1 {per('feedforward_1st_gain')}"
              + ("" if lag is None else f", τ₁ {lag * 1e3:.1f} ms")
              + ("" if t["accepted"] else " (rejected: the servos' own gains kept)"))  # fmt: skip
    for t, title in _present(s, (
        ("tracking", "1. Tracking the thesis sinusoid: commanded vs FK of measured (Table 6.1)"),
        ("tracking_tuned", "1t. Tracking the thesis sinusoid, each controller at its tuned gains"),
    )):  # fmt: skip
        print(f"\n{title}")
        print(f"   thesis Table 6.1     {_fmt3(t['thesis_table_6_1_rmse_m'])}")
        print(f"   thesis way (here)    {_fmt3(t['thesis']['rmse_m'])}")
        print(f"   ours                 {_fmt3(t['ours']['rmse_m'])}")
        print(f"   ours / Table 6.1     {_fmt3(t['ratio_ours_to_table_6_1'], 1)}")
        print(f"   disturbance          {_fmt3(t['disturbance_rms_m'])}")
        _print_disturbance_note(s, t)
        _print_health(t)
    if "fk_vs_truth" in s:
        f = s["fk_vs_truth"]
        print("\n2. FK vs truth with injected calibration errors (Table 6.2)")
        print(f"   thesis Table 6.2     {_fmt3(f['thesis_table_6_2_rmse_m'])}")
        print(f"   before calibration   {_fmt3(f['rmse_m'])}")
        print(f"   after least squares  {_fmt3(f['calibrated']['rmse_m'])}  (held-out half)")
    for h, title in _present(s, (
        ("hold_world", "3. Hold a world point, mocap-grade pose (Table 6.3)"),
        ("hold_world_tuned", "3t. Hold a world point, mocap, each controller at its tuned gains"),
        ("hold_world_autopilot", "3b. Hold a world point, the autopilot's estimate"),
        ("hold_world_imu_only", "3c. Hold a world point, IMU only"),
        ("hold_world_gust_step", "3d. Hold a world point, mocap, the wind steps up a third in"),
    )):  # fmt: skip
        print(f"\n{title}")
        print(f"   disturbance          {_fmt3(h['disturbance_rms_m'])}")
        _print_disturbance_note(s, h)
        print(f"   thesis Table 6.3     {_fmt3(h['thesis_table_6_3_rmse_m'])}")
        for c in ("off", "thesis", "ours"):
            label = {"off": "off (one shared run)", "thesis": "thesis way (here)"}.get(c, c)
            print(f"   {label:<20} {_fmt3(h[c]['rmse_m'])}")
        print(f"   ours / thesis way    {_fmt3(h['ratio_ours_to_thesis_way'], 1)}")
        print(f"   ours / off           {_fmt3(h['ratio_ours_to_off'], 1)}")
        if "ratio_ours_to_off_0p5_5_hz" in h:
            print(f"   ours / off 0.5–5 Hz  {_fmt3(h['ratio_ours_to_off_0p5_5_hz'], 1)}")
            print(f"   tilt part ours / off {_fmt3(h['ratio_ours_tilt_part_to_off'], 1)}")
            print(f"   ours / off, 5 s      {_fmt3(h['ratio_ours_to_off_5s_windows'], 1)}")
        for c in ("off", "thesis", "ours"):
            a = h[c].get("after_step")
            if a:
                print(
                    f"   after step, {c:<8} {_fmt3(a['rmse_m'])}  (peak {_fmt3(a['peak_abs_m'])})"
                )
        lim = ", ".join(f"{c} {100 * h[c].get('rate_limited_fraction', 0.0):.1f} %"
                        for c in ("off", "thesis", "ours"))  # fmt: skip
        print(f"   (RATE_LIMITED on {lim} of the ticks)")
        _print_health(h)
    if "touch" in s:
        print_touch(s["touch"])


def _cell(v: Any, fmt: str = "{:.2f}") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "NO"
    return fmt.format(v)


def print_touch(t: dict[str, Any]) -> None:
    """The touch table: the three controllers side by side, the truth's force."""
    ctls = ("off", "thesis", "ours")
    print(f"\n4. Touch: the plate pressed on a wall at {t['set_force_n']:g} N "
          f"({t['pose_source']} pose; {t['wall']})")  # fmt: skip
    print(f"   {'':<44}" + "".join(f"{c:>18}" for c in ctls))

    def row(label: str, vals: list[str]) -> None:
        print(f"   {label:<44}" + "".join(f"{v:>18}" for v in vals))

    row("contact detected after (ms)", [
        " ".join(_cell(x, "{:.0f}") for x in t[c]["detect_latency_ms"]) or "—" for c in ctls
    ])  # fmt: skip
    row("force RMS error (N)", [_cell(t[c].get("force_rmse_n")) for c in ctls])
    row("force peak (N)", [_cell(t[c].get("force_peak_n")) for c in ctls])
    row("tangential slip RMS (mm)", [_cell(1e3 * t[c].get("slip_rmse_m", math.nan), "{:.1f}")
                                     for c in ctls])  # fmt: skip
    for key, label in (("in_contact", "estimate − truth RMS, contact (N)"),
                       ("free", "estimate RMS, untouched (N)")):  # fmt: skip
        row(label, [_cell(t[c]["estimate_rmse_n"].get(key)) for c in ctls])
    kinds = [f["kind"] for f in t["ours"]["faults"]]
    for i, kind in enumerate(kinds):
        cells = []
        for c in ctls:
            fl = t[c]["faults"][i] if i < len(t[c]["faults"]) else {}
            ms = fl.get("force_below_0p5_n_after_ms")
            cells.append(f"{_cell(ms, '{:.0f}')} ms/{_cell(fl.get('peak_n'), '{:.1f}')} N/"
                         f"{_cell(fl.get('retracted'))}")  # fmt: skip
        row(f"{kind}: < 0.5 N after/peak/retracted", cells)
    _print_health(t)
    if not t.get("worlds_kept_real_time", True):
        print("   (a world ran more than 50 ms behind real time: its physics froze and caught up "
              "in bursts, so these figures measure the machine's load; `delta-companion bench "
              "touch --lockstep` measures the same on any machine)")  # fmt: skip
