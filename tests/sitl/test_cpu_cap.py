"""The companion on a quarter of a core (``sitl.cpu_cap``): the demo's mocap hold with the
``delta-companion run`` process capped, its 200 Hz and its hold as uncapped."""

from __future__ import annotations

import os

import numpy as np
import pytest

from sitl.cpu_cap import CpuCap


@pytest.mark.slow
def test_a_quarter_of_a_core_holds_200_hz_and_the_mocap_hold(tmp_path):
    from companion.logs.reader import read_log
    from companion.offline.analyze import load_truth
    from sitl.demo.runs import DemoError, RunSpec, run_one
    from sitl.demo.score import score_hold
    from sitl.harness import Q_FRD_FROM_BASE

    spec = RunSpec("hold", "ours", "mocap", 2.5, 3, "moderate", "ardupilot", settle_s=1.0)
    with CpuCap(0.25) as cap:
        r = run_one(spec, tmp_path, cpu_cap=cap)
        throttled = cap.throttled()
    why = {"cap": cap.how, "loadavg": os.getloadavg(), "world": r.world_status}
    t0, t1 = r.t_score
    ticks = [k for k in read_log(r.tick_log).ticks if t0 <= k["t"] <= t1 and "late" in k]
    # judged where the simulated world kept real time, as the demo scores (its servo chain
    # answers from the world's process: a world behind makes the ticks wait on it)
    keep = load_truth(r.truth_log, Q_FRD_FROM_BASE).in_pace(np.array([k["t"] for k in ticks]))
    lag_ms = (r.world_status or {}).get("pace_lag_mean_ms", 0.0)
    if lag_ms > 20.0 or keep.sum() < 0.5 * len(ticks):
        pytest.skip(f"this machine did not keep the simulated world in real time: {why}")
    judged = [k for k, ok in zip(ticks, keep, strict=True) if ok]
    if cap.mode == "quota":  # the cap bit: the quota stopped the companion, period after period
        assert throttled is not None and throttled >= 20, why
    # 200 Hz held: the ticks every 5 ms, ≤ 1 % of them more than a period late
    assert len(ticks) >= 0.95 * 200.0 * (t1 - t0), (len(ticks), why)
    late = sum(1 for k in judged if k["late"] > 0.005)
    assert late <= 0.01 * len(judged), (late, len(judged), why)
    # the hold within its goal (README: 2 mm RMS per axis) against the world's truth
    try:
        hold = score_hold(r)
    except DemoError as e:
        pytest.skip(f"{e}: {why}")
    assert max(hold["rmse_m"]) < 0.002, (hold["rmse_m"], hold["health"], why)
