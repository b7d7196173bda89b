"""The companion on a quarter of a core (``sitl.cpu_cap``): the demo's mocap hold, the first
half of its scored stretch as it runs, the second with the ``delta-companion run`` process
capped; 200 Hz and the hold as uncapped."""

from __future__ import annotations

import os

import numpy as np
import pytest

from sitl.cpu_cap import CpuCap

_HALF_S = 2.0


@pytest.mark.slow
@pytest.mark.world
@pytest.mark.alone  # it judges the companion's CPU share: no neighbour test beside it
@pytest.mark.xfail(
    strict=False,
    reason="200 Hz at a quarter core is borderline on a 2-core EPYC VM: 0, 0, 0, 1.06 and 2.3 % "
    "of the capped ticks late on five idle runs against the 1 % goal (the CPU per tick is the "
    "open work; see docs/deploy.md)",
)
def test_a_quarter_of_a_core_holds_200_hz_and_the_mocap_hold(tmp_path):
    from companion.logs.reader import read_log
    from companion.offline.analyze import load_truth
    from sitl.demo.runs import DemoError, RunSpec, run_one
    from sitl.demo.score import score_hold
    from sitl.harness import Q_FRD_FROM_BASE

    spec = RunSpec("hold", "ours", "mocap", 2 * _HALF_S, 3, "moderate", "ardupilot", settle_s=1.0)
    with CpuCap(0.25) as cap:
        r = run_one(spec, tmp_path, cpu_cap=cap, cpu_cap_after_s=_HALF_S)
        throttled = cap.throttled()
    why = {"cap": cap.how, "loadavg": os.getloadavg(), "world": r.world_status}
    t0, t1 = r.t_score
    ticks = [k for k in read_log(r.tick_log).ticks if t0 <= k["t"] <= t1 and "late" in k]
    # judged where the simulated world kept within a period of real time (its servo chain
    # answers from the world's process: a world behind makes the ticks wait on it)
    truth = load_truth(r.truth_log, Q_FRD_FROM_BASE)
    keep = truth.in_pace(np.array([k["t"] for k in ticks]), max_lag_s=0.005)
    # the cap lands a moment after its time (the GCS's pump): a margin before the capped half
    free = [k for k, ok in zip(ticks, keep, strict=True) if ok and k["t"] < t0 + _HALF_S]
    capped = [k for k, ok in zip(ticks, keep, strict=True) if ok and k["t"] > t0 + _HALF_S + 0.1]
    if min(len(free), len(capped)) < 100:
        pytest.skip(f"the world kept real time for {len(free)} + {len(capped)} ticks: {why}")
    if cap.mode == "quota":  # the cap bit: the quota stopped the companion, period after period
        assert throttled is not None and throttled >= 20, why

    def late(part):  # ticks more than a period late (a late tick re-phases the next deadline)
        return sum(1 for k in part if k["late"] > 0.005) / len(part)

    figures = {"late_capped": late(capped), "late_uncapped": late(free), **why}
    if os.getloadavg()[0] > (os.cpu_count() or 1):
        # more runnable work than cores: the others' processes and the quota's stops add up
        # (at load 8-10 on 2 cores: 4 % capped, 1-2 % uncapped), which says nothing of the cap
        pytest.skip(f"the machine is busier than its cores: {figures}")
    # 200 Hz held: the capped half ≤ 1 % of its ticks late beyond what the same machine made
    # late uncapped, in the same run (on an idle machine: ≤ 1 %)
    assert late(capped) <= late(free) + 0.01, figures
    # the hold within its goal (README: 2 mm RMS per axis) against the world's truth
    try:
        hold = score_hold(r)
    except DemoError as e:
        pytest.skip(f"{e}: {why}")
    assert max(hold["rmse_m"]) < 0.002, (hold["rmse_m"], hold["health"], why)
