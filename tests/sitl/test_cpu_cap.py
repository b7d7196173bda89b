"""The companion on a quarter of a core (``sitl.cpu_cap``): the demo's mocap hold with the
``delta-companion run`` process capped, its 200 Hz and its hold as uncapped."""

from __future__ import annotations

import os

import pytest

from sitl.cpu_cap import CpuCap


@pytest.mark.slow
def test_a_quarter_of_a_core_holds_200_hz_and_the_mocap_hold(tmp_path):
    from companion.logs.reader import read_log
    from sitl.demo.runs import RunSpec, run_one
    from sitl.demo.score import score_hold

    spec = RunSpec("hold", "ours", "mocap", 2.5, 3, "moderate", "ardupilot", settle_s=1.0)
    with CpuCap(0.25) as cap:
        r = run_one(spec, tmp_path, cpu_cap=cap)
        throttled = cap.throttled()
    why = {"cap": cap.how, "loadavg": os.getloadavg(), "world": r.world_status}
    lag_ms = (r.world_status or {}).get("pace_lag_p99_ms")
    if lag_ms is None or lag_ms > 20.0:
        # the simulated servo chain answers from the world's process: a world that fell
        # behind real time makes the ticks wait on it, whatever the companion's CPU
        pytest.skip(f"this machine did not keep the simulated world in real time: {why}")
    if cap.mode == "quota":  # the cap bit: the quota stopped the companion, period after period
        assert throttled is not None and throttled > 100, why
    t0, t1 = r.t_score
    ticks = [k for k in read_log(r.tick_log).ticks if t0 <= k["t"] <= t1 and "ovr" in k]
    # 200 Hz held: a tick every 5 ms over the whole scored stretch, ≤ 1 % of them late by
    # more than a period
    assert len(ticks) >= 0.97 * 200.0 * (t1 - t0), (len(ticks), why)
    overruns = ticks[-1]["ovr"] - ticks[0]["ovr"]
    assert overruns <= 0.01 * len(ticks), (overruns, len(ticks), why)
    # the hold within its goal (README: 2 mm RMS per axis) against the world's truth
    hold = score_hold(r)
    assert max(hold["rmse_m"]) < 0.002, (hold["rmse_m"], hold["health"], why)
