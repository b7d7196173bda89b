"""``python -m sitl.bench.touch``: the touch mode against a simulated wall, one world per
seed (run side by side), force held measured against the world's truth.

Each seed: ``sitl world`` airborne in light wind with a wall ``--wall-m`` north of the plate
held 2 cm ahead of the base's axis (its normal south), mocap pose, the truth log at 200 Hz
with the contact's columns; ``run`` on it
(controller ``ours``); a ground station holds the world point, then sends ARM_TOUCH north at
``--force`` N for ``--seconds``. With ``--fault``, a second touch follows; once it presses,
ARM_TCH_FMAX_N is set below the set force (the force limit is exceeded): the arm must let go.

The figures (JSON on stdout, one entry per seed and their spread), from the truth's contact
force, the normal component:

- ``force_mean_n``, ``force_err_mean_n`` (mean of F − F_set), ``force_err_p95_n`` (95th
  percentile of |F − F_set|), ``force_peak_n``: over the press after ``SETTLE_S`` of contact
  and before its last 0.1 s (the approach's transient and the let-go excluded);
  ``contact_peak_n``: the peak over the whole contact, transient included;
- ``fault``: ``let_go`` (contact ended and did not come back), ``peak_n`` from the limit's
  change on, ``fall_ms``: from the force's last sample above 1.5 N to the first below 0.5 N.

Each world's ``pace_lag_p99_ms`` is reported (``worst_pace_lag_p99_ms`` over the seeds): a world
that falls behind real time freezes the physics while the companion's goal moves on and then
catches up in a burst, so its figures measure the machine's load, not the touch.

The wall's stiffness, damping and friction are drawn per seed (``draw_wall``) as are the
servos' torque laws (``sitl.servos.current``), so the figures carry the spread of both.

``--lockstep``: the same presses on the physics and the service's loop stepped in one
process (``sitl.bench.touch_lockstep``: the three ways, every fault, any wind and pose
source), figures that do not depend on the machine's load. ``--out FILE`` writes the JSON with
the command and the machine (``sitl.bench.results``), e.g. ``docs/results/touch.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import statistics
import sys
import threading
from pathlib import Path
from typing import Any

from sitl.bench.results import add_output_options, write_out
from sitl.harness import (
    ARM_COMPID,
    GcsClient,
    companion_config,
    read_json_line,
    start,
    stop,
    world_status,
)
from sitl.harness import write_config as _write_config

__all__ = ["draw_wall", "press_once", "press_seeds", "lockstep_seeds", "register", "main"]

SETTLE_S = 0.5  # the contact's first half second is the approach's transient
# the plate is held this far ahead of the base's axis (base x = forward = north) before the
# touch, the wall ``wall_m`` beyond it: the stowed plate, under the drone, stays clear of it.
# Not further: a press pushes the drone back and the arm reaches out after it (held 4 cm
# ahead, a 2 N press ran out of the arm's reach ~9 s into it on two of five seeds)
WORK_BASE_M = (0.02, 0.0, -0.24)
FAULT_LIMIT_N = 1.0  # ARM_TCH_FMAX_N during the fault press (below any set force ≥ 1.5 N)


def draw_wall(seed: int, wall_m: float) -> str:
    """The ``--surface`` of a wall ``wall_m`` north of the held plate (``WORK_BASE_M`` ahead
    of home), normal south: stiffness
    U(1500, 4000) N/m, damping U(5, 30) N·s/m, friction U(0.3, 0.8), drawn from ``seed``."""
    north_m = WORK_BASE_M[0] + wall_m
    rng = random.Random(seed * 104729 + 7)
    k = rng.uniform(1500.0, 4000.0)
    c = rng.uniform(5.0, 30.0)
    mu = rng.uniform(0.3, 0.8)
    return f"wall point={north_m:g},0,-5 normal=-1,0,0 k={k:.0f} c={c:.1f} mu={mu:.2f}"


def _set_arm_param_until_text(
    gcs: GcsClient, name: str, value: float, needle: str, seconds: float
) -> bool:
    """PARAM_SET to the arm (sent three times), then whether a STATUSTEXT with ``needle``
    came within ``seconds``; read from the first send on, since the arm may answer within
    one tick of the first."""
    seen = False
    for _ in range(3):
        gcs.conn.mav.param_set_send(gcs.ts, ARM_COMPID, name.encode(), float(value), 9)
        seen = gcs.wait_text(needle, 0.05) is not None or seen
    return seen or gcs.wait_text(needle, seconds) is not None


def _fault_press(gcs: GcsClient, force_n: float, out: dict[str, Any]) -> None:
    """A second press whose force limit is lowered below the set force once it presses."""
    from companion.control.arm_api import ArmCommand

    gcs.pump(0.5)  # back at the held point
    if (
        gcs.command_until_accepted(ArmCommand.TOUCH, [1.0, 0.0, force_n, 30.0, 1.0, 0.0, 0.0], 5.0)
        != 0
    ):
        raise RuntimeError("second ARM_TOUCH refused")
    out["fault_contact_reported"] = gcs.wait_text("touch: contact", 8.0) is not None
    gcs.pump(0.3)
    out["fault_reported"] = _set_arm_param_until_text(
        gcs, "ARM_TCH_FMAX_N", FAULT_LIMIT_N, "above the limit", 2.0
    )
    gcs.pump(0.5)


def press_once(
    seed: int, folder: Path, *, force_n: float, seconds: float, wall_m: float, fault: bool
) -> dict[str, Any]:
    """One world and companion: hold, touch (and a fault press), then the truth's figures."""
    from companion.control.arm_api import ArmCommand

    folder.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, MAVLINK20="1")
    truth = folder / "truth.csv"
    world = start(
        ["sitl", "world", "--wind", "light", "--seed", str(seed), "--airborne", "5",
         "--servo-baud", "4000000", "--mocap-hz", "100", "--duration", "60",
         "--truth-log", str(truth), "--truth-rate", "200",
         "--surface", draw_wall(seed, wall_m)],
        folder / "world.err", env,
    )  # fmt: skip
    comp = None
    gcs = None
    out: dict[str, Any] = {"seed": seed, "wall": draw_wall(seed, wall_m)}
    try:
        ready = read_json_line(world, 30.0)
        cfg = companion_config(
            servo_port=ready["servo_port"], autopilot_url=ready["companion"],
            folder=folder / "logs", pose_source="mocap", servo_timeout_s=0.02, mount=False,
            extra={"safety": {"auto_stow_on_landed": False, "auto_stow_on_disarmed": False,
                              "pose_stale_s": 1.0}, "log": {"tlog": False}},
        )  # fmt: skip
        path = _write_config(folder / "companion.toml", cfg)
        comp = start(["run", "--config", str(path), "--duration", "55"], folder / "c.err", env)
        gcs = GcsClient(ready["gcs"])
        if not gcs.wait_arm(20.0):
            raise RuntimeError(f"seed {seed}: no arm heartbeat")
        work = [1.0, 0.0, 0.0, 0.0, *WORK_BASE_M]  # base frame
        if gcs.command_until_accepted(
            ArmCommand.SET_GOAL, work, 15.0
        ) or gcs.command_until_accepted(ArmCommand.SET_MODE, [2.0], 5.0):
            raise RuntimeError(f"seed {seed}: the work point refused")
        gcs.pump(1.0)
        if gcs.command_until_accepted(ArmCommand.HOLD_CURRENT, [], 15.0) != 0:
            raise RuntimeError(f"seed {seed}: HOLD_CURRENT refused")
        gcs.pump(0.5)
        touch = [1.0, 0.0, force_n, seconds, 1.0, 0.0, 0.0]
        if gcs.command_until_accepted(ArmCommand.TOUCH, touch, 5.0) != 0:
            raise RuntimeError(f"seed {seed}: ARM_TOUCH refused")
        out["contact_reported"] = gcs.wait_text("touch: contact", 8.0) is not None
        out["done_reported"] = gcs.wait_text("touch done", seconds + 3.0) is not None
        if fault:
            try:
                _fault_press(gcs, force_n, out)
            except RuntimeError as e:
                out["fault_error"] = str(e)
    finally:
        if gcs is not None:
            gcs.close()
        stop(comp)
        stop(world)
    st = world_status(folder) or {}
    out["pace_lag_p99_ms"] = st.get("pace_lag_p99_ms")
    out.update(score(truth, force_n, fault))
    return out


def _contacts(t: list[float], f: list[float], on: list[float]) -> list[tuple[int, int]]:
    """Index ranges [i, j] of contact, gaps under 0.2 s joined (a bounce is one contact)."""
    spans: list[tuple[int, int]] = []
    for k, c in enumerate(on):
        if c < 0.5:
            continue
        if spans and t[k] - t[spans[-1][1]] < 0.2:
            spans[-1] = (spans[-1][0], k)
        else:
            spans.append((k, k))
    return spans


def _p95(xs: list[float]) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(0.95 * len(s)))] if s else float("nan")


def score(truth: Path, force_n: float, fault: bool) -> dict[str, Any]:
    """The figures of the module docstring from a truth log."""
    from companion.offline.truth import read_truth

    t = read_truth(truth)
    ts = [float(v) for v in t["t_s"]]
    fn = [-float(v) for v in t["contact_f_n"]]  # the wall pushes south: −north is the press
    spans = _contacts(ts, fn, [float(v) for v in t["in_contact"]])
    res: dict[str, Any] = {"contacts": len(spans)}
    if not spans:
        return res
    i, j = spans[0]
    press = [fn[k] for k in range(i, j + 1) if ts[i] + SETTLE_S <= ts[k] <= ts[j] - 0.1]
    res["contact_s"] = ts[j] - ts[i]
    res["contact_peak_n"] = max(fn[i : j + 1])
    if press:
        err = [v - force_n for v in press]
        res["force_mean_n"] = statistics.fmean(press)
        res["force_err_mean_n"] = statistics.fmean(err)
        res["force_err_p95_n"] = _p95([abs(e) for e in err])
        res["force_peak_n"] = max(press)
    if fault and len(spans) >= 2:
        a, b = spans[1]
        above = [k for k in range(a, b + 1) if fn[k] > 1.5]
        last = above[-1] if above else a
        below = next((k for k in range(last, len(fn)) if fn[k] < 0.5), None)
        res["fault"] = {
            "let_go": len(spans) == 2 and ts[-1] - ts[b] > 0.5,
            "peak_n": max(fn[a : b + 1]),
            "fall_ms": None if below is None else 1000.0 * (ts[below] - ts[last]),
        }
    return res


def press_seeds(
    seeds: list[int], folder: Path, *, force_n: float = 2.0, seconds: float = 1.5,
    wall_m: float = 0.025, fault_seed: int | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Every seed's press side by side (threads around the processes), and the spread."""
    results: dict[int, dict[str, Any]] = {}
    errors: list[str] = []

    def one(seed: int) -> None:
        try:
            results[seed] = press_once(
                seed, folder / f"seed{seed}", force_n=force_n, seconds=seconds, wall_m=wall_m,
                fault=seed == fault_seed,
            )  # fmt: skip
        except Exception as e:  # noqa: BLE001 - reported with the seed
            errors.append(f"seed {seed}: {e}")

    threads = [threading.Thread(target=one, args=(s,)) for s in seeds]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    runs = [results[s] for s in seeds if s in results]
    out: dict[str, Any] = {"set_force_n": force_n, "seconds": seconds, "runs": runs}
    # a world behind real time freezes the physics while the companion's goal moves on, then
    # catches up in a burst: its figures measure the machine, not the touch
    lags = [w for w in (world_status(folder / f"seed{s}") for s in seeds) if w]
    out["worst_pace_lag_p99_ms"] = max(
        (w.get("pace_lag_p99_ms") or 0.0 for w in lags), default=None
    )
    if errors:
        out["errors"] = errors
    for key in ("force_err_mean_n", "force_err_p95_n", "force_peak_n", "contact_peak_n"):
        vals = [r[key] for r in runs if key in r]
        if vals:
            out[key] = {"median": statistics.median(vals), "min": min(vals), "max": max(vals)}
    return out


def _spread(vals: list[float]) -> dict[str, float]:
    vals = [v for v in vals if v is not None and math.isfinite(v)]
    if not vals:
        return {}
    return {"median": statistics.median(vals), "min": min(vals), "max": max(vals)}


def lockstep_seeds(
    seeds: list[int], *, force_n: float, seconds: float, wall_m: float, fault: bool = False,
    wind: str = "light", pose_source: str = "mocap", kt: str = "calibrated",
    current_mode: bool = False,
) -> dict[str, Any]:  # fmt: skip
    """Each seed's press the three ways in lockstep (``sitl.bench.touch_lockstep``), the
    spread of each figure, the ratios of ours to the thesis's way; with ``fault``, every
    fault on every seed for ours and on the first seed for the baselines. ``kt``
    "calibrated": each seed's servos calibrated first (``servos calibrate-force`` with
    ``CAL_MASS_KG`` at the plate, on the seed's chain in lockstep: ``sitl.bench.force_cal``),
    ours configured with what it fitted, and ours once more with the datasheet's
    (``ours_datasheet_kt``, no faults); "datasheet": the datasheet's only. ``current_mode``:
    ours once more pressing in Operating Mode 5 (``ours_current_mode``, no faults:
    ``sitl.bench.touch_current_mode``)."""
    from sitl.bench.touch_lockstep import FAULTS, WAYS, press_lockstep

    out: dict[str, Any] = {"set_force_n": force_n, "seconds": seconds, "lockstep": True,
                           "wind": wind, "pose_source": pose_source, "wall_m": wall_m,
                           "kt": kt}  # fmt: skip
    kw = {"force_n": force_n, "wall_m": wall_m, "wind": wind, "pose_source": pose_source}
    kts: dict[int, Any] = {s: None for s in seeds}
    ways: list[str] = list(WAYS)
    if kt == "calibrated":
        out["calibration"] = _calibrate(seeds, kts)
        ways.append("ours_datasheet_kt")
    if current_mode:
        ways.append("ours_current_mode")
    for way in ways:
        w, k_of = (way, kts) if way != "ours_datasheet_kt" else ("ours", dict.fromkeys(seeds))
        cm = way == "ours_current_mode"
        runs = [
            {"seed": s, **press_lockstep(s, way="ours" if cm else w, seconds=seconds,
                                         kt_nm_a=k_of[s], current_mode=cm, **kw)}
            for s in seeds
        ]  # fmt: skip
        sec: dict[str, Any] = {"runs": runs}
        for key in ("force_rmse_n", "force_err_mean_n", "force_err_p95_n", "force_peak_n",
                    "slip_rmse_m", "contact_s", "estimate_err_mean_n"):  # fmt: skip
            sec[key] = _spread([r.get(key) for r in runs])
        sec["detect_latency_ms"] = [x for r in runs for x in r.get("detect_latency_ms", [])]
        sec["estimate_rmse_n"] = {
            k: _spread([(r.get("estimate_rmse_n") or {}).get(k) for r in runs])
            for k in ("in_contact", "free")
        }
        if fault and way in WAYS:
            fseeds = seeds if way == "ours" else seeds[:1]
            sec["faults"] = [
                {"seed": s, **press_lockstep(s, way=way, fault=kind, kt_nm_a=kts[s], **kw)}
                for kind in FAULTS for s in fseeds
            ]  # fmt: skip
            if way == "ours":  # every approach: the press's and each fault run's
                sec["detect_latency_ms"] += [f.get("detect_latency_ms") for f in sec["faults"]]
        out[way] = sec
    for key in ("force_rmse_n", "slip_rmse_m"):
        a, b = out["ours"][key], out["thesis"][key]
        if a and b and b["median"]:
            out[f"ratio_ours_to_thesis_{key}"] = a["median"] / b["median"]
    out.update(worst_of_ours(out["ours"]))
    return out


CAL_MASS_KG = 0.2  # the known mass of the bench's calibration


def _calibrate(seeds: list[int], kts: dict[int, Any]) -> dict[str, Any]:
    """Each seed's servos calibrated (``sitl.bench.force_cal``); ``kts`` filled with what
    was accepted (None where refused: the datasheet's); the fit beside the drawn truth."""
    from sitl.bench.force_cal import calibrate_lockstep
    from sitl.servos.model import draw_motor_params

    out: dict[str, Any] = {"mass_kg": CAL_MASS_KG, "seeds": {}}
    for s in seeds:
        rep, truth = calibrate_lockstep(s, mass_kg=CAL_MASS_KG, motors=draw_motor_params(s, 3))
        if rep["accepted"]:
            kts[s] = rep["torque_constant_nm_a"]
        out["seeds"][str(s)] = {
            "accepted": rep["accepted"],
            "fitted_kt_nm_a": rep["torque_constant_nm_a"],
            "fitted_kt_std_nm_a": [f["kt_std_nm_a"] for f in rep["servos"]],
            "drawn_kt_nm_a": [truth[i]["kt_nm_a"] for i in (1, 2, 3)],
            "drawn_bend": [truth[i]["bend"] for i in (1, 2, 3)],
            "datasheet_kt_nm_a": rep["datasheet_kt_nm_a"],
        }
    return out


def worst_of_ours(sec: dict[str, Any]) -> dict[str, Any]:
    """Ours' worst over the seeds, the figures the Goals bound (``ours_worst_*``): detection
    latency, force RMS error and peak, slip, the estimate's RMS error in and out of contact;
    per fault kind the slowest fall below 0.5 N (out of reach: from the goal leaving the
    workspace, the push's start beside it), the highest peak, whether every run retracted."""

    def worst(vals: list[Any]) -> float | None:
        v = [x for x in vals if x is not None and math.isfinite(x)]
        return max(v) if v else None

    runs = sec["runs"]
    lat = sec["detect_latency_ms"]
    out: dict[str, Any] = {
        "ours_worst_detect_latency_ms": None if None in lat else worst(lat),
        "ours_worst_force_rmse_n": worst([r.get("force_rmse_n") for r in runs]),
        "ours_worst_force_peak_n": worst([r.get("force_peak_n") for r in runs]),
        "ours_worst_slip_rmse_m": worst([r.get("slip_rmse_m") for r in runs]),
        "ours_worst_estimate_in_contact_n": worst(
            [(r.get("estimate_rmse_n") or {}).get("in_contact") for r in runs]
        ),
        "ours_worst_estimate_free_n": worst(
            [(r.get("estimate_rmse_n") or {}).get("free") for r in runs]
        ),
    }
    faults = sec.get("faults") or []
    if faults:
        kinds: dict[str, dict[str, Any]] = {}
        for f in faults:
            k = kinds.setdefault(f["kind"], {"below_0p5_n_ms": [], "peak_n": [], "retracted": []})
            ms = f.get("force_below_0p5_n_after_ms")
            if "force_below_0p5_n_after_out_of_reach_ms" in f:  # from when it was out of reach
                ms = f["force_below_0p5_n_after_out_of_reach_ms"]
            k["below_0p5_n_ms"].append(math.inf if ms is None else ms)
            k["peak_n"].append(f.get("peak_n"))
            k["retracted"].append(bool(f.get("retracted")))

        def slowest(ms: list[float]) -> float | None:  # None: it never fell below 0.5 N
            return None if math.inf in ms else max(ms)

        out["ours_worst_faults"] = {
            kind: {"below_0p5_n_ms": slowest(v["below_0p5_n_ms"]), "peak_n": worst(v["peak_n"]),
                   "all_retracted": all(v["retracted"])}
            for kind, v in kinds.items()
        }  # fmt: skip
        out["ours_worst_fault_below_0p5_n_ms"] = slowest(
            [v for k in kinds.values() for v in k["below_0p5_n_ms"]]
        )
        push = [f.get("force_below_0p5_n_after_ms") for f in faults if f["kind"] == "out_of_reach"]
        out["ours_worst_out_of_reach_from_push_ms"] = worst(push)
    return out


def _add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--force", type=float, default=2.0, help="set force (N)")
    p.add_argument("--seconds", type=float, default=1.5, help="time pressing (s)")
    p.add_argument("--wall-m", type=float, default=0.025, help="wall north of home (m)")
    p.add_argument(
        "--fault", action="store_true",
        help="faults during a press: the force limit exceeded on the first seed; with "
        "--lockstep also the pose stale, the link lost, a servo alarm and the drone pushed out "
        "of reach, each on every seed for ours and on the first for the baselines",
    )  # fmt: skip
    add_output_options(p)  # the result is JSON on stdout either way
    p.add_argument(
        "--logs",
        type=Path,
        default=None,
        help="folder for the real-time worlds' logs (default: a new temporary one)",
    )
    p.add_argument(
        "--wind",
        default="light",
        choices=("calm", "light", "moderate", "gusty"),
        help="wind preset (--lockstep; the real-time worlds fly in light wind)",
    )
    p.add_argument(
        "--kt", default="calibrated", choices=("calibrated", "datasheet"),
        help="--lockstep: the servos' torque constants ours uses: calibrated per seed first "
        "(servos calibrate-force with 0.2 kg, beside ours on the datasheet's), or the "
        "datasheet's",
    )  # fmt: skip
    p.add_argument(
        "--current-mode", action="store_true",
        help="--lockstep: ours once more, pressing in Current-based Position mode (Operating "
        "Mode 5, the set force's current as the cap) instead of the admittance law",
    )  # fmt: skip
    p.add_argument("--pose-source", default="mocap", choices=("mocap", "autopilot"),
                   help="the companion's pose source (--lockstep)")  # fmt: skip
    p.add_argument(
        "--lockstep", action="store_true",
        help="the touch law and, beside it, position control behind the wall, on the physics "
        "stepped in one process (sitl.bench.touch_lockstep): no real time, the same figures "
        "on any machine",
    )  # fmt: skip


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "touch", help="presses against a simulated wall per seed, force held vs the truth"
    )
    _add_args(p)
    p.set_defaults(handler=_run)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.bench.touch", description=__doc__)
    _add_args(p)
    return _run(p.parse_args(argv))


def _run(a: argparse.Namespace) -> int:
    if not 0.2 <= a.force <= 5.0:
        print("delta-companion: --force must be in [0.2, 5] N", file=sys.stderr)
        return 2
    if not 0.5 <= a.seconds <= 60.0:
        print("delta-companion: --seconds must be in [0.5, 60] s", file=sys.stderr)
        return 2
    if not 0.005 <= a.wall_m <= 0.08:
        print("delta-companion: --wall-m must be in [0.005, 0.08] m", file=sys.stderr)
        return 2
    import tempfile

    if a.lockstep:
        res = lockstep_seeds(
            a.seeds, force_n=a.force, seconds=a.seconds, wall_m=a.wall_m, fault=a.fault,
            wind=a.wind, pose_source=a.pose_source, kt=a.kt, current_mode=a.current_mode,
        )  # fmt: skip
        write_out(a, res)
        print(json.dumps(res))
        return 0
    folder = a.logs or Path(tempfile.mkdtemp(prefix="touch-bench-"))
    res = press_seeds(
        a.seeds, folder, force_n=a.force, seconds=a.seconds, wall_m=a.wall_m,
        fault_seed=a.seeds[0] if a.fault else None,
    )  # fmt: skip
    (folder / "touch.json").write_text(json.dumps(res, indent=2))
    write_out(a, res)
    print(json.dumps(res))
    return 1 if res.get("errors") else 0


if __name__ == "__main__":
    raise SystemExit(main())
