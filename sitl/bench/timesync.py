"""`delta-companion bench timesync`: sample-age error of the TIMESYNC clock mapping vs truth.

What is measured
    For each case the simulated flight controller (`sitl autopilot`, its own process) runs
    with its clock off by ``ppm`` and/or at a lockstep fraction of the host's monotonic
    clock; its ready line gives its boot time and clock rate, i.e. the truth: at monotonic
    time t the FC's clock reads ``(t − boot) · rate``. An :class:`AutopilotLink` talks to it
    over real UDP as the service does (its TIMESYNC requests).
    At every received sample (HIGHRES_IMU at 50 Hz, from ``warmup_s`` after the autopilot
    was found: the estimator's first seconds, 5 exchanges at 10 Hz then one every
    ``AutopilotLink.timesync_period_s``, are not steady state) the FC's true clock
    reading at that instant is mapped back to local time by each estimator; the difference
    to the instant is the error the link would make in the age of a sample stamped then
    (unclamped, in ms; the link's ``t_s`` additionally never exceeds the arrival time).

Estimators, side by side on the same exchanges
    skew:     :class:`drivers.mavlink.timesync.TimesyncEstimator` (offset + rate, line fit to
              the low-round-trip exchanges; what the link uses).
    min_rtt:  the previous estimator: offset of the minimum round trip of the last 32
              exchanges, no rate.

Reported per case: p50/p99/max |error| (ms) of each and the ratio max(min_rtt)/max(skew).
Goals: skew max ≤ 1 ms at ±200 ppm, ≤ 2 ms at a 1 % rate error (lockstep 0.99, +1 %).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections import deque
from typing import Any

from companion.cli import float_in
from sitl.bench.results import add_output_options, report

__all__ = ["register", "run_bench", "MinRttEstimator", "CASES"]

# (name, ppm, lockstep fraction)
CASES: tuple[tuple[str, float, float], ...] = (
    ("ppm_minus_200", -200.0, 1.0),
    ("ppm_plus_200", 200.0, 1.0),
    ("lockstep_0.99", 0.0, 0.99),
    ("rate_plus_1pct", 10_000.0, 1.0),
)


class MinRttEstimator:
    """The baseline: offset of the minimum round trip of the last ``window`` exchanges."""

    def __init__(self, window: int = 32) -> None:
        self._w: deque[tuple[int, float]] = deque(maxlen=window)
        self.offset_ns: float | None = None

    def add_exchange(self, t0: int, tc1: int, t3: int) -> None:
        rtt = t3 - t0
        if rtt < 0 or rtt > 100_000_000 or tc1 <= 0:
            return
        off = tc1 - (t0 + t3) / 2.0
        if self.offset_ns is not None and abs(off - self.offset_ns) > 500_000_000:
            self._w.clear()
        self._w.append((rtt, off))
        self.offset_ns = min(self._w)[1]

    def remote_to_local_ns(self, remote_ns: float) -> float | None:
        return None if self.offset_ns is None else remote_ns - self.offset_ns


def _pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * (len(s) - 1) + 0.5))]


def run_case(
    ppm: float, lockstep: float, *, duration_s: float = 20.0, warmup_s: float = 5.0
) -> dict[str, Any]:
    """One case: the two estimators' |error| (ms) against the FC's truth clock."""
    from drivers.mavlink.link import AutopilotLink, open_connection
    from drivers.samples import ImuSample

    proc = subprocess.Popen(
        [sys.executable, "-m", "companion", "sitl", "autopilot", "--flavor", "px4",
         "--airborne", "5", "--wind", "calm", "--duration", str(duration_s + warmup_s + 5),
         "--clock-ppm", str(ppm), "--lockstep", str(lockstep)],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    conn = None
    try:
        line = proc.stdout.readline() if proc.stdout else ""
        if not line:
            raise RuntimeError("sitl autopilot did not start")
        ready = json.loads(line)
        boot_s, rate = float(ready["boot_monotonic_s"]), float(ready["clock_rate"])
        conn = open_connection(ready["companion"], source_system=1, source_component=25)
        link = AutopilotLink(conn, rates_hz={"HIGHRES_IMU": 50.0})
        base = MinRttEstimator()
        add = link.timesync.add_exchange

        def both(t0: int, tc1: int, t3: int) -> bool:
            base.add_exchange(t0, tc1, t3)
            return add(t0, tc1, t3)

        link.timesync.add_exchange = both  # type: ignore[method-assign]
        errs: dict[str, list[float]] = {"skew": [], "min_rtt": []}
        t_give_up = time.monotonic() + 10.0
        while not link.found:
            link.poll(0.02)
            if time.monotonic() > t_give_up:
                raise RuntimeError("the simulated autopilot was not found in 10 s")
        t_measure = time.monotonic() + warmup_s
        t_end = t_measure + duration_s
        while (now := time.monotonic()) < t_end:
            samples = link.poll(0.02)
            if now < t_measure or not any(type(s) is ImuSample for s in samples):
                continue
            t = time.monotonic()
            remote_ns = (t - boot_s) * rate * 1e9  # the FC's clock now (truth)
            for name, est in (("skew", link.timesync), ("min_rtt", base)):
                local = est.remote_to_local_ns(remote_ns)
                if local is not None:
                    errs[name].append(abs(local * 1e-9 - t) * 1e3)
        out: dict[str, Any] = {"ppm": ppm, "lockstep": lockstep, "clock_rate": rate}
        for name, e in errs.items():
            if not e:
                raise RuntimeError(f"no samples measured for {name}")
            out[f"{name}_p50_ms"] = round(_pct(e, 0.5), 4)
            out[f"{name}_p99_ms"] = round(_pct(e, 0.99), 4)
            out[f"{name}_max_ms"] = round(max(e), 4)
        out["n_samples"] = len(errs["skew"])
        est = link.timesync.estimate
        out["skew_estimated_ppm"] = None if est is None else round(est.skew * 1e6, 2)
        out["skew_true_ppm"] = round((rate - 1.0) * 1e6, 2)
        out["ratio_max_min_rtt_over_skew"] = round(
            out["min_rtt_max_ms"] / max(out["skew_max_ms"], 1e-6), 2
        )
        return out
    finally:
        if conn is not None:
            conn.close()
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def run_bench(
    cases: tuple[tuple[str, float, float], ...] = CASES,
    *,
    duration_s: float = 20.0,
    warmup_s: float = 5.0,
) -> dict[str, Any]:
    load_start = os.getloadavg()[0]
    res = {
        name: run_case(ppm, ls, duration_s=duration_s, warmup_s=warmup_s) for name, ppm, ls in cases
    }
    goals = {"ppm_minus_200": 1.0, "ppm_plus_200": 1.0, "lockstep_0.99": 2.0}
    goals["rate_plus_1pct"] = 2.0
    return {
        "duration_s": duration_s,
        "warmup_s": warmup_s,
        "load_avg_1min": [round(load_start, 2), round(os.getloadavg()[0], 2)],  # start, end
        "cases": res,
        "goals_met": all(r["skew_max_ms"] <= goals.get(n, 2.0) for n, r in res.items()),
    }


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "timesync", help="TIMESYNC sample-age error vs the simulator's truth clock, vs min-RTT"
    )
    add_output_options(p)
    p.add_argument(
        "--duration", type=float_in(1.0, 600.0), default=20.0, help="s measured per case"
    )
    p.add_argument(
        "--warmup",
        type=float_in(0.0, 600.0),
        default=5.0,
        help="s after the autopilot is found, not measured",
    )
    p.set_defaults(handler=_handler)


def _handler(args: argparse.Namespace) -> int:
    r = run_bench(duration_s=args.duration, warmup_s=args.warmup)
    return report(args, r, text=_text)


def _text(r: dict[str, Any]) -> list[str]:
    """One line per case (its figures as key=value), then whether the goals were met."""
    cases = [
        f"{name:16s} " + " ".join(f"{k}={v}" for k, v in c.items())
        for name, c in r["cases"].items()
    ]
    return [*cases, f"goals_met {r['goals_met']}"]
