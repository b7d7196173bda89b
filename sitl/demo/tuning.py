"""The demo's tuned gains: each controller's own, from ``delta-companion servos tune`` on a
chain drawn like the world's.

As a builder tunes on the bench before flying: ``delta-companion sitl servos --arm-load
--draw SEED`` (the thesis arm on servos whose figures are drawn from SEED, the same draw as
``sitl world --servo-draw SEED``), then ``delta-companion servos tune --port … --json
--controller C`` for C = thesis (the goals streamed as they are: per servo, the gains with
the least predicted error on the thesis sinusoid) and C = ours (one set for the three with
ours' own lag term τ₁, scored on the goals ours sends: ``companion.offline.tune_ours``).
The gains then go into the run's companion config (``[servos]`` per servo, ours' τ₁ chosen
on the sinusoid as ``[control] servo_lag_track_s``: the hold's own τ₁ the service derives
from the gains, b/K), and the servos get them at start-up as on the drone.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

from companion.offline.tune_cli import GAIN_KEYS

from ..harness import read_json_line, start, stop
from .runs import DemoError

__all__ = ["TUNE_ATTEMPTS", "config_extra", "tune_for", "tuning_summary"]

TUNE_ATTEMPTS = 3  # a loaded host can starve the chain mid-tune (the tuner then stops)


def tune_for(
    controller: str, draw: int, folder: Path, timeout_s: float = 120.0, *, rerun: bool = False
) -> dict[str, Any]:
    """The tuner's report for ``controller`` on the chain drawn from ``draw`` (up to
    ``TUNE_ATTEMPTS`` tries: a fault on a starved simulator is tried again, a rejection
    is final). Writes ``folder/tune-<controller>.json``; raises ``DemoError`` when every try
    faulted. The report's ``attempts`` says how many it took. ``rerun``: the accepted
    gains left in the servos' RAM and the tuner run again on that chain (``--no-factory``),
    its report under ``rerun``."""
    folder.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    faults: list[str] = []

    def tune(port: str, *extra: str) -> dict[str, Any]:
        cmd = [sys.executable, "-m", "companion", "servos", "tune", "--port", port,
               "--baud", "4000000", "--json", "--timeout", "0.2",
               "--controller", controller, *extra]  # fmt: skip
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env)
        lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
        return json.loads(lines[-1]) if lines else {"fault": p.stderr.strip()}

    for attempt in range(1, TUNE_ATTEMPTS + 1):
        chain = start(
            ["sitl", "servos", "--arm-load", "--draw", str(draw), "--baud", "4000000"],
            folder / f"chain-{controller}.err",
            env,
        )
        try:
            port = read_json_line(chain, 20.0)["port"]
            report = tune(port, *(["--write-ram"] if rerun else []))
            if rerun and "fault" not in report:
                report["rerun"] = tune(port, "--no-factory")
        except subprocess.TimeoutExpired:
            faults.append(f"no answer in {timeout_s:.0f} s")
            continue
        finally:
            stop(chain)
        report["attempts"] = attempt
        (folder / f"tune-{controller}.json").write_text(json.dumps(report, indent=2))
        if "fault" not in report:
            return report
        faults.append(str(report["fault"]))
    raise DemoError(f"servos tune --controller {controller} faulted {TUNE_ATTEMPTS} times: "
                    + " | ".join(faults))  # fmt: skip


def config_extra(report: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The companion config's tables for a tuner report's gains (accepted or not: a
    rejected tuning keeps the gains the servos had, the factory's)."""
    gains = report["gains"] if report.get("accepted") else report["found_gains"]
    servos: dict[str, Any] = {k: [int(g[k]) for g in gains] for k in GAIN_KEYS}
    servos["profile_acceleration"] = 0
    out: dict[str, dict[str, Any]] = {"servos": servos}
    lag = gains[0].get("servo_lag_s")
    if lag is not None:  # ours' τ₁ on a trajectory; the hold's the service derives (b/K)
        out["control"] = {"servo_lag_track_s": float(lag)}
    return out


def tuning_summary(report: dict[str, Any]) -> dict[str, Any]:
    """What the demo's summary keeps of a tuner report: accepted, tries, time, the gains in
    force and the verified sinusoid (plate RMSE per axis, factory and tuned)."""
    sin = report.get("verified", {}).get("sinusoid", {})
    return {
        "accepted": report.get("accepted"),
        "attempts": report.get("attempts"),
        "duration_s": report.get("duration_s"),
        "gains": config_extra(report),
        "sinusoid_rmse_m": {k: v.get("rmse_m") for k, v in sin.items()},
    }
