"""``delta-companion bench tune``: the servo tuner on drawn chains, and the world's mocap
hold at the factory gains and at each controller's tuned gains.

1. **Tuner**: for every seed of ``--seeds``, ``servos tune`` on ``sitl servos --arm-load
   --draw SEED`` for the thesis's way and for ours, and the thesis's tuning again (a re-run
   on the same chain: how much its choice moves). Per tuning: accepted, tries, duration,
   the verified sinusoid's plate RMSE at factory and tuned gains and their ratio.
2. **Hold**: for every seed of ``--hold-seeds``, ``demo --gains both --scenarios
   hold_world`` (the world's servos drawn from the seed): each controller's mocap hold at
   factory and at its tuned gains, ours / thesis at each.
3. **Robustness**: the gains tuned on the chain of ``--robust-from`` (for each
   controller) held on the chains of ``--hold-seeds``, beside each chain's own tuned figure.

Everything moves in real time: run it on a quiet machine (the load is in ``machine``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from .results import add_out_option, run_and_report

__all__ = ["register", "run"]

CONTROLLERS = ("thesis", "ours")
STARVED_PERIOD_S = 0.006  # a verification streamed slower than this (5 ms asked) was starved


def _progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _ratio(a: Any, b: Any) -> list[float]:
    return [x / y if y else math.nan for x, y in zip(a, b, strict=True)]


def _tuning_row(rep: dict[str, Any]) -> dict[str, Any]:
    sin = rep.get("verified", {}).get("sinusoid", {})
    fac, tun = sin.get("factory", {}).get("rmse_m"), sin.get("tuned", {}).get("rmse_m")
    return {
        "accepted": rep.get("accepted"),
        "attempts": rep.get("attempts"),
        "duration_s": rep.get("duration_s"),
        "fault": rep.get("fault"),
        "p_gains": [g["position_p_gain"] for g in rep.get("gains", [])],
        "gains": rep.get("gains"),
        "sinusoid_factory_rmse_m": fac,
        "sinusoid_tuned_rmse_m": tun,
        "sinusoid_tuned_to_factory": _ratio(tun, fac) if fac and tun else None,
        # the fitted model's, with the goals at the planned 5 ms: what a host that kept the
        # period would have measured (the model predicted the measured within a factor 2)
        "predicted_tuned_to_factory": _ratio(
            sin["tuned"]["predicted_at_period_rmse_m"], sin["factory"]["predicted_at_period_rmse_m"]
        )
        if "factory" in sin and "tuned" in sin
        else None,
        "max_pwm": sin.get("tuned", {}).get("max_pwm"),
        # the stream's period (goal: 5 ms): a starved host sends late, and its figures show it
        "mean_period_s": {k: v.get("mean_period_s") for k, v in sin.items()},
        "starved": any((v.get("mean_period_s") or 0.0) > STARVED_PERIOD_S for v in sin.values()),
    }


def tuner_part(seeds: list[int], folder: Path) -> dict[str, Any]:
    from sitl.demo.runs import DemoError
    from sitl.demo.tuning import tune_for

    rows: dict[str, Any] = {}
    reports: dict[int, dict[str, Any]] = {}
    for seed in seeds:
        row: dict[str, Any] = {}
        for c in CONTROLLERS:
            _progress(f"tuning seed {seed}: {c}" + (" and its re-run" if c == "thesis" else ""))
            try:
                rep = tune_for(c, seed, folder / f"seed{seed}-{c}", rerun=c == "thesis")
            except DemoError as e:
                rep = {"accepted": False, "fault": str(e)}
            row[c] = _tuning_row(rep)
            reports.setdefault(seed, {})[c] = rep
            if "rerun" in rep:
                row[f"{c}_rerun"] = _tuning_row(rep["rerun"])
        a = row["thesis"]["p_gains"]
        b = row.get("thesis_rerun", {}).get("p_gains")
        row["rerun_p_change"] = (
            [y / x - 1.0 for x, y in zip(a, b, strict=True)] if a and b else None
        )
        row["rerun_same_gains"] = bool(b) and row["thesis"]["gains"] == row["thesis_rerun"]["gains"]
        rows[str(seed)] = row
    ok = [r[c] for r in rows.values() for c in ("thesis", "ours")]
    ratios = [max(r["sinusoid_tuned_to_factory"]) for r in ok if r["sinusoid_tuned_to_factory"]]
    summary = {
        "tunings": len(ok),
        "accepted": sum(bool(r["accepted"]) for r in ok),
        "faulted": sum(r["fault"] is not None for r in ok),
        "duration_s_max": max((r["duration_s"] or 0.0) for r in ok),
        "worst_axis_tuned_to_factory": {
            c: [
                max(r[c]["sinusoid_tuned_to_factory"])
                for r in rows.values()
                if r[c]["sinusoid_tuned_to_factory"]
            ]
            for c in CONTROLLERS
        },
        "worst_axis_tuned_to_factory_max": max(ratios) if ratios else None,
        "starved": sum(bool(r["starved"]) for r in ok),
        "worst_axis_tuned_to_factory_unstarved": {
            c: [
                max(r[c]["sinusoid_tuned_to_factory"])
                for r in rows.values()
                if r[c]["sinusoid_tuned_to_factory"] and not r[c]["starved"]
            ]
            for c in CONTROLLERS
        },
        "predicted_worst_axis_tuned_to_factory": {
            c: [
                max(r[c]["predicted_tuned_to_factory"])
                for r in rows.values()
                if r[c]["predicted_tuned_to_factory"]
            ]
            for c in CONTROLLERS
        },
        "rerun_same_gains": sum(bool(r["rerun_same_gains"]) for r in rows.values()),
        "rerun_p_change_abs_max": max(
            (abs(v) for r in rows.values() for v in (r["rerun_p_change"] or [])), default=None
        ),
    }
    return {"per_seed": rows, "summary": summary, "_reports": reports}


def hold_part(
    seeds: list[int], folder: Path, duration_s: float, settle_s: float, wind: str
) -> dict[str, Any]:
    """Per seed, the demo's mocap hold: off, each controller at the factory gains and at
    its own tuned gains (tuned as ``demo --gains both`` tunes), each run scored on its own
    (a run the loaded host left behind real time is reported as such, the others kept)."""
    from sitl.demo.plan import run_plan
    from sitl.demo.runs import OFF_POSE_SOURCE, RunSpec
    from sitl.demo.score import ratio, score_hold
    from sitl.demo.tuning import config_extra, tune_for
    from sitl.harness import HarnessError

    out: dict[str, Any] = {}
    for seed in seeds:
        row: dict[str, Any] = {"factory": {}, "tuned": {}, "mean_m": {}, "errors": {}}
        out[str(seed)] = row
        tuned: dict[str, str] = {}
        for c in CONTROLLERS:
            try:
                rep = tune_for(c, seed, folder / f"hold-seed{seed}" / "tuning")
                tuned[c] = json.dumps(config_extra(rep))
                row.setdefault("tuning", {})[c] = {"accepted": rep.get("accepted"),
                                                   **config_extra(rep)}  # fmt: skip
            except HarnessError as e:
                row["errors"][f"tune-{c}"] = str(e)

        plan = [
            RunSpec("hold", c, src, duration_s, seed, wind, "ardupilot", False, settle_s,
                    servo_draw=seed, gains=gains,
                    tuned_config=tuned.get(c, "") if gains == "tuned" else "")
            for c, src, gains in [("off", OFF_POSE_SOURCE, "factory")]
            + [(c, "mocap", "factory") for c in CONTROLLERS]
            + [(c, "mocap", "tuned") for c in CONTROLLERS if c in tuned]
        ]  # fmt: skip
        results: dict[str, Any] = {}
        try:
            run_plan(plan, folder / f"hold-seed{seed}", 1, results, _progress)
        except HarnessError as e:  # the runs that went are in results
            row["errors"]["runs"] = str(e)
        for sp in plan:
            if sp.key not in results:
                continue
            try:
                r = score_hold(results[sp.key])
            except HarnessError as e:
                row["errors"][sp.key] = str(e)
                continue
            row[sp.gains][sp.controller] = r["rmse_m"]
            row["mean_m"][f"{sp.controller}_{sp.gains}"] = r["mean_m"]
            row.setdefault("health", {})[sp.key] = r.get("health")
            if sp.controller == "off":
                row["disturbance_rms_m"] = r["disturbance_rms_m"]
        for g in ("factory", "tuned"):
            if all(c in row[g] for c in CONTROLLERS):
                row[f"ratio_ours_to_thesis_{g}"] = ratio(row[g]["ours"], row[g]["thesis"])
    return out


def robust_part(
    source: dict[str, Any],
    from_seed: int,
    seeds: list[int],
    holds: dict[str, Any],
    folder: Path,
    duration_s: float,
    settle_s: float,
    wind: str,
) -> dict[str, Any]:
    from sitl.demo.plan import run_plan
    from sitl.demo.runs import RunSpec
    from sitl.demo.score import score_hold
    from sitl.demo.tuning import config_extra
    from sitl.harness import HarnessError

    out: dict[str, Any] = {"gains_from_seed": from_seed, "per_seed": {}}
    for c in CONTROLLERS:
        cfg = json.dumps(config_extra(source[c]))
        plan = [
            RunSpec("hold", c, "mocap", duration_s, seed, wind, "ardupilot", False, settle_s,
                    servo_draw=seed, gains="tuned", tuned_config=cfg)
            for seed in seeds
        ]  # fmt: skip
        results: dict[str, Any] = {}
        for spec in plan:  # one world each, its own folder
            own = holds.get(str(spec.seed), {}).get("tuned", {}).get(c)
            if own is None:  # no own tuned hold on that chain to compare with
                continue
            try:
                run_plan([spec], folder / f"robust-{c}-seed{spec.seed}", 1, results, _progress)
                r = score_hold(results[spec.key])
            except HarnessError as e:
                out["per_seed"].setdefault(str(spec.seed), {})[c] = {"error": str(e)}
                continue
            out["per_seed"].setdefault(str(spec.seed), {})[c] = {
                "rmse_m": r["rmse_m"],
                "own_tuned_rmse_m": own,
                "to_own_tuned": _ratio(r["rmse_m"], own),
                "health": r.get("health"),
            }
    out["worst_to_own_tuned"] = {
        c: max(
            (
                max(v[c]["to_own_tuned"])
                for v in out["per_seed"].values()
                if "rmse_m" in v.get(c, {})
            ),
            default=None,
        )
        for c in CONTROLLERS
    }
    return out


def run(args: argparse.Namespace) -> dict[str, Any]:
    seeds = [int(x) for x in args.seeds.split(",") if x.strip()]
    hold_seeds = [int(x) for x in args.hold_seeds.split(",") if x.strip()]
    folder = Path(args.folder or tempfile.mkdtemp(prefix="bench-tune-"))
    t0 = time.monotonic()
    _progress(f"bench tune: logs in {folder}")
    tuner = tuner_part(seeds, folder)
    reports = tuner.pop("_reports")
    result: dict[str, Any] = {"folder": str(folder), "tuner": tuner}
    if hold_seeds:
        holds = hold_part(hold_seeds, folder, args.duration_s, args.settle_s, args.wind)
        result["hold"] = holds

        def worst(g: str, c: str) -> float | None:
            return max((max(h[g][c]) for h in holds.values() if c in h[g]), default=None)

        def worst_ratio(g: str) -> float | None:
            k = f"ratio_ours_to_thesis_{g}"
            return max((max(h[k]) for h in holds.values() if k in h), default=None)

        worst_ = {
            "seeds_scored": {
                g: sum(all(c in h[g] for c in CONTROLLERS) for h in holds.values())
                for g in ("factory", "tuned")
            },  # fmt: skip
            "ours_tuned_rmse_m_max": worst("tuned", "ours"),
            "ratio_tuned_max": worst_ratio("tuned"),
            "ours_factory_rmse_m_max": worst("factory", "ours"),
            "ratio_factory_max": worst_ratio("factory"),
        }
        result["hold_summary"] = worst_
        if args.robust_from is not None:
            src = reports.get(args.robust_from)
            if src is None or not all(k in src for k in CONTROLLERS):
                raise ValueError(f"--robust-from {args.robust_from} must be one of --seeds")
            result["robust"] = robust_part(src, args.robust_from, hold_seeds, holds, folder,
                                           args.duration_s, args.settle_s, args.wind)  # fmt: skip
    result["elapsed_s"] = time.monotonic() - t0
    result.update(flat(result))
    return result


def flat(result: dict[str, Any]) -> dict[str, Any]:
    """The headline figures as top-level keys (the README's table reads these)."""
    t = result["tuner"]["summary"]
    out: dict[str, Any] = {
        "tune_count": t["tunings"],
        "tune_accepted": t["accepted"],
        "tune_duration_s_max": t["duration_s_max"],
        "tune_starved": t.get("starved"),
    }
    for c in CONTROLLERS:
        w = t["worst_axis_tuned_to_factory"][c]
        out[f"tune_{c}_tuned_to_factory_median"] = sorted(w)[len(w) // 2] if w else None
        out[f"tune_{c}_tuned_to_factory_max"] = max(w) if w else None
        w = t["predicted_worst_axis_tuned_to_factory"][c]
        out[f"tune_{c}_predicted_tuned_to_factory_max"] = max(w) if w else None
    hs = result.get("hold_summary")
    if hs:
        out.update({f"hold_{k}": v for k, v in hs.items() if k != "seeds_scored"})
        holds = result["hold"].values()
        for g in ("factory", "tuned"):
            for c in CONTROLLERS:
                out[f"hold_{g}_{c}_rmse_m_max"] = max(
                    (max(h[g][c]) for h in holds if c in h[g]), default=None
                )
            out[f"hold_ours_mean_z_m_{g}_max"] = max(
                (abs(h["mean_m"][f"ours_{g}"][2]) for h in holds if f"ours_{g}" in h["mean_m"]),
                default=None,
            )
    rb = result.get("robust")
    if rb:
        for c in CONTROLLERS:
            out[f"robust_{c}_to_own_tuned_max"] = rb["worst_to_own_tuned"][c]
    return out


def _handler(args: argparse.Namespace) -> int:
    return run_and_report(args, "tune", lambda: run(args))


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    what = "servos tune on drawn chains; the mocap hold at factory and tuned gains"
    p = subparsers.add_parser("tune", help=what, description=__doc__)
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.add_argument("--json", action="store_true", help="print JSON")
    add_out_option(p)
    p.add_argument("--seeds", default="1,2,3,4,5,6,7,8,9,10", help="chains to tune (1…10)")
    p.add_argument("--hold-seeds", default="1,2,3,4,5", help="worlds to hold in ('' none)")
    p.add_argument("--robust-from", type=int, default=6, help="the chain whose gains go round")
    p.add_argument("--duration-s", type=float, default=20.0, help="scored hold (20 s)")
    p.add_argument("--settle-s", type=float, default=8.0, help="settle before the hold (8 s)")
    p.add_argument("--wind", default="moderate", choices=("calm", "light", "moderate", "gusty"))
    p.add_argument("--folder", help="where the runs' logs go (default: a temporary folder)")
    p.set_defaults(handler=_handler)
