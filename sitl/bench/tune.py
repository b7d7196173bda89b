"""``delta-companion bench tune``: the servo tuner on drawn chains, and the world's mocap
hold at the factory gains and at each controller's tuned gains.

1. **Tuner**: for every seed of ``--seeds``, the tuner on the chain ``sitl servos --arm-load
   --draw SEED`` simulates, for the thesis's way and for ours, and each again on the tuned
   arm (a re-run: how much its choice moves). Per tuning: accepted, duration, the verified
   sinusoid's plate RMSE at factory and tuned gains and their ratio, the peak PWM.
2. **Hold**: for every seed of ``--hold-seeds``, the demo's mocap hold (its config, its
   script; the world's servos drawn from the seed): off, each controller at the factory
   gains and at the gains the tuner chose for it on that chain, ours / thesis at each, and
   each hold's mean error (the standing offset) beside its RMSE.
3. **Robustness**: the gains tuned on the chain of ``--robust-from`` (for each
   controller) held on the chains of ``--hold-seeds`` (the others), beside each chain's own
   tuned figure.

By default everything runs in lockstep on a simulated clock (``sitl.bench.tune_lockstep``,
``sitl.bench.hold_lockstep``: the same tuner, driver, control loop and simulators, the
world and the chain stepped exactly as long as the code waits): the figures are the arm's
and the controllers', whatever the machine's load; what lockstep leaves out is the time a
bus transaction and a tick take. ``--real-time``: the tuner on ``sitl servos`` and the holds
in ``sitl world`` as the demo runs them; a run the machine starved (its health block:
scored on under 90 % of its ticks, or the world late by over 5 ms more than 5 % of the time;
a verification streamed slower than 6 ms a goal) is refused, not scored.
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


def _tune(controller: str, seed: int, folder: Path, lockstep: bool) -> dict[str, Any]:
    """The tuner's report on the chain drawn from ``seed``, with a re-run on the tuned arm:
    in lockstep (``tune_lockstep``) or on ``sitl servos`` in real time (the thesis's only)."""
    from sitl.demo.runs import DemoError
    from sitl.demo.tuning import tune_for

    if lockstep:
        from .tune_lockstep import tune_lockstep

        return tune_lockstep(controller, seed, rerun=True)
    try:
        return tune_for(controller, seed, folder / f"seed{seed}-{controller}",
                        rerun=controller == "thesis")  # fmt: skip
    except DemoError as e:
        return {"accepted": False, "fault": str(e)}


def tuner_part(seeds: list[int], folder: Path, lockstep: bool = True) -> dict[str, Any]:
    rows: dict[str, Any] = {}
    reports: dict[int, dict[str, Any]] = {}
    for seed in seeds:
        row: dict[str, Any] = {}
        for c in CONTROLLERS:
            _progress(f"tuning seed {seed}: {c} and its re-run")
            rep = _tune(c, seed, folder, lockstep)
            row[c] = _tuning_row(rep)
            reports.setdefault(seed, {})[c] = rep
            if "rerun" in rep:
                row[f"{c}_rerun"] = _tuning_row(rep["rerun"])
        for c in CONTROLLERS:  # the re-run on the tuned arm: how much its choice moves
            a = row[c]["p_gains"]
            b = row.get(f"{c}_rerun", {}).get("p_gains")
            row[f"rerun_p_change_{c}"] = (
                [y / x - 1.0 for x, y in zip(a, b, strict=True)] if a and b else None
            )
        row["rerun_p_change"] = row["rerun_p_change_thesis"]
        row["rerun_same_gains"] = bool(row.get("thesis_rerun", {}).get("p_gains")) and (
            row["thesis"]["gains"] == row["thesis_rerun"]["gains"]
        )
        from .tune_lockstep import sinusoid_pwm_needed

        # what following the sinusoid exactly asks of this chain's servos (of 885)
        row["sinusoid_pwm_needed"] = sinusoid_pwm_needed(seed)
        rows[str(seed)] = row
    ok = [r[c] for r in rows.values() for c in ("thesis", "ours")]
    # a starved tuning's sinusoid was streamed late: refused, not scored (counted)
    ratios = [
        max(r["sinusoid_tuned_to_factory"])
        for r in ok
        if r["sinusoid_tuned_to_factory"] and not r["starved"]
    ]
    summary = {
        "tunings": len(ok),
        "accepted": sum(bool(r["accepted"]) for r in ok),
        "faulted": sum(r["fault"] is not None for r in ok),
        "duration_s_max": max((r["duration_s"] or 0.0) for r in ok),
        "starved": sum(bool(r["starved"]) for r in ok),
        "worst_axis_tuned_to_factory": {
            c: [
                max(r[c]["sinusoid_tuned_to_factory"])
                for r in rows.values()
                if r[c]["sinusoid_tuned_to_factory"] and not r[c]["starved"]
            ]
            for c in CONTROLLERS
        },
        "worst_axis_tuned_to_factory_max": max(ratios) if ratios else None,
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
        "rerun_p_change_abs_max_by_controller": {
            c: max(
                (abs(v) for r in rows.values() for v in (r[f"rerun_p_change_{c}"] or [])),
                default=None,
            )
            for c in CONTROLLERS
        },
    }
    return {"per_seed": rows, "summary": summary, "_reports": reports}


# what a lockstep hold says of its mean error (``hold_lockstep``): the capture's (the hold
# point's own error against the truth, NED; its base-frame point's, base frame) and the
# servos' (where they stood against the IK of the goal, at the plate, base frame)
_PARTS = ("capture_error_m", "capture_base_point_error_base_m",
          "servo_standing_plate_mean_base_m", "servo_standing_plate_rms_base_m")  # fmt: skip
MIN_SCORED_FRACTION = 0.9  # a real-time hold scored on less of its ticks was starved
MAX_LATE_FRACTION = 0.05  # … or one whose world was late by over 5 ms this often


def _starved(health: dict[str, Any] | None) -> str | None:
    """Why a real-time run's figures are the machine's, not the arm's (None: they are not)."""
    h = health or {}
    sf, late = h.get("scored_fraction"), h.get("world_late_over_5ms_fraction")
    if sf is not None and sf < MIN_SCORED_FRACTION:
        return f"starved: scored on {sf:.0%} of its ticks (< {MIN_SCORED_FRACTION:.0%})"
    if late is not None and late > MAX_LATE_FRACTION:
        return f"starved: the world late by over 5 ms {late:.0%} of the time"
    return None


def _holds(specs: list[Any], folder: Path, lockstep: bool) -> dict[str, dict[str, Any]]:
    """Each hold's figures (``rmse_m``, ``mean_m``, …) or ``error``, by the spec's key: in
    lockstep (``hold_lockstep``) or as the demo runs them in real time (a starved run
    refused: ``_starved``)."""
    from sitl.demo.plan import run_plan
    from sitl.demo.score import score_hold
    from sitl.harness import HarnessError

    from .hold_lockstep import hold_lockstep

    out: dict[str, dict[str, Any]] = {}
    for sp in specs:
        if lockstep:
            _progress(f"hold seed {sp.seed}: {sp.controller} at {sp.gains} gains (lockstep)")
            tuned = json.loads(sp.tuned_config) if sp.tuned_config else None
            out[sp.key] = hold_lockstep(sp.seed, sp.controller, tuned_config=tuned,
                                        duration_s=sp.duration_s, settle_s=sp.settle_s,
                                        wind=sp.wind, servo_draw=sp.servo_draw)  # fmt: skip
            continue
        results: dict[str, Any] = {}
        try:
            run_plan([sp], folder, 1, results, _progress)
            r = score_hold(results[sp.key])
        except (HarnessError, KeyError) as e:
            out[sp.key] = {"error": str(e)}
            continue
        why = _starved(r.get("health"))
        out[sp.key] = {"error": why, "health": r.get("health")} if why else r
    return out


def _spec(controller: str, seed: int, gains: str, cfg: str, a: Any, draw: int) -> Any:
    from sitl.demo.runs import OFF_POSE_SOURCE, RunSpec

    src = OFF_POSE_SOURCE if controller == "off" else "mocap"
    return RunSpec("hold", controller, src, a.duration_s, seed, a.wind, "ardupilot", False,
                   a.settle_s, servo_draw=draw, gains=gains, tuned_config=cfg)  # fmt: skip


def hold_part(
    seeds: list[int], folder: Path, a: Any, reports: dict[int, dict[str, Any]]
) -> dict[str, Any]:
    """Per seed, the demo's mocap hold: off, each controller at the factory gains and at
    its own tuned gains (the tuner's on that seed's chain, as ``demo --gains both`` tunes),
    each run scored on its own. ``reports``: tunings already made, by seed (others made)."""
    from sitl.demo.score import ratio
    from sitl.demo.tuning import config_extra

    out: dict[str, Any] = {}
    for seed in seeds:
        row: dict[str, Any] = {"factory": {}, "tuned": {}, "mean_m": {}, "errors": {}}
        out[str(seed)] = row
        tuned: dict[str, str] = {}
        for c in CONTROLLERS:
            rep = reports.get(seed, {}).get(c) or _tune(c, seed, folder / "hold", a.lockstep)
            if "gains" not in rep and "found_gains" not in rep:
                row["errors"][f"tune-{c}"] = str(rep.get("fault"))
                continue
            tuned[c] = json.dumps(config_extra(rep))
            row.setdefault("tuning", {})[c] = {"accepted": rep.get("accepted"),
                                               **config_extra(rep)}  # fmt: skip
        specs = [_spec("off", seed, "factory", "", a, seed)]
        specs += [_spec(c, seed, "factory", "", a, seed) for c in CONTROLLERS]
        specs += [_spec(c, seed, "tuned", tuned[c], a, seed) for c in CONTROLLERS if c in tuned]
        got = _holds(specs, folder / f"hold-seed{seed}", a.lockstep)
        for sp in specs:
            r = got[sp.key]
            if r.get("error"):
                row["errors"][sp.key] = r["error"]
                continue
            row[sp.gains][sp.controller] = r["rmse_m"]
            row["mean_m"][f"{sp.controller}_{sp.gains}"] = r["mean_m"]
            parts = {k: r[k] for k in _PARTS if r.get(k) is not None}
            if parts:  # lockstep: the mean's parts against the truth
                row.setdefault("parts", {})[f"{sp.controller}_{sp.gains}"] = parts
            if "health" in r:
                row.setdefault("health", {})[sp.key] = r["health"]
            if sp.controller == "off":
                row["disturbance_rms_m"] = r["disturbance_rms_m"]
        for g in ("factory", "tuned"):
            if all(c in row[g] for c in CONTROLLERS):
                row[f"ratio_ours_to_thesis_{g}"] = ratio(row[g]["ours"], row[g]["thesis"])
    return out


def robust_part(
    source: dict[str, Any], from_seed: int, seeds: list[int], holds: dict[str, Any],
    folder: Path, a: Any,
) -> dict[str, Any]:  # fmt: skip
    """The gains tuned on ``from_seed``'s chain held on each of ``seeds``' chains (each
    its own world), beside that chain's own tuned figure."""
    from sitl.demo.tuning import config_extra

    out: dict[str, Any] = {"gains_from_seed": from_seed, "per_seed": {}}
    for c in CONTROLLERS:
        cfg = json.dumps(config_extra(source[c]))
        specs = [
            _spec(c, seed, "tuned", cfg, a, seed)
            for seed in seeds
            if seed != from_seed and holds.get(str(seed), {}).get("tuned", {}).get(c)
        ]
        got = _holds(specs, folder / f"robust-{c}", a.lockstep)
        for sp in specs:
            r, own = got[sp.key], holds[str(sp.seed)]["tuned"][c]
            cell = out["per_seed"].setdefault(str(sp.seed), {})
            if r.get("error"):
                cell[c] = {"error": r["error"]}
                continue
            cell[c] = {"rmse_m": r["rmse_m"], "own_tuned_rmse_m": own,
                       "to_own_tuned": _ratio(r["rmse_m"], own)}  # fmt: skip
    cells = out["per_seed"].values()
    out["worst_to_own_tuned"] = {
        c: max((max(v[c]["to_own_tuned"]) for v in cells if "rmse_m" in v.get(c, {})), default=None)
        for c in CONTROLLERS
    }
    return out


def run(args: argparse.Namespace) -> dict[str, Any]:
    seeds = [int(x) for x in args.seeds.split(",") if x.strip()]
    hold_seeds = [int(x) for x in args.hold_seeds.split(",") if x.strip()]
    folder = Path(args.folder or tempfile.mkdtemp(prefix="bench-tune-"))
    t0 = time.monotonic()
    _progress(f"bench tune: logs in {folder}")
    tuner = tuner_part(seeds, folder, args.lockstep)
    reports = tuner.pop("_reports")
    result: dict[str, Any] = {"folder": str(folder), "lockstep": args.lockstep, "tuner": tuner}
    if hold_seeds:
        holds = hold_part(hold_seeds, folder, args, reports)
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
            result["robust"] = robust_part(src, args.robust_from, hold_seeds, holds, folder, args)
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
            # its parts (lockstep): the servos' standing against the IK of the goal, and the
            # hold point's capture, each in z
            for key, part in (("servos", "servo_standing_plate_mean_base_m"),
                              ("capture", "capture_error_m")):  # fmt: skip
                out[f"hold_ours_{key}_z_m_{g}_max"] = max(
                    (
                        abs(h["parts"][f"ours_{g}"][part][2])
                        for h in holds
                        if part in h.get("parts", {}).get(f"ours_{g}", {})
                    ),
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
    p.add_argument(
        "--real-time", dest="lockstep", action="store_false",
        help="tune on `sitl servos` and hold in `sitl world` in real time (the figures then "
        "depend on the machine: starved runs are refused) instead of in lockstep",
    )  # fmt: skip
    p.set_defaults(handler=_handler)
