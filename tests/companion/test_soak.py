"""`delta-companion bench soak --json`, short: the world, the companion holding, a flood, the
no-flood baseline; every key there and in its range."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest


@pytest.mark.slow
def test_bench_soak_json_keys_and_ranges(tmp_path):
    env = dict(os.environ, HOME=str(tmp_path))
    r = subprocess.run(
        [sys.executable, "-m", "companion", "bench", "soak", "--json"]
        + ["--duration", "1.5", "--baseline-duration", "1", "--rate", "200", "--flood", "1000"],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    for pre in ("", "baseline_"):
        assert 0.0 <= res[f"{pre}overrun_fraction"] <= 1.0
        assert 0.0 < res[f"{pre}max_tick_gap_ms"] < 10_000.0
        assert -50.0 < res[f"{pre}rss_growth_mb"] < 50.0
        assert res[f"{pre}poses_lost"] >= 0
        assert 0.0 < res[f"{pre}cpu_fraction"] < 2.5
        assert res[f"{pre}loadavg_1m"] >= 0.0
        assert res[f"{pre}ticks"] > 0.2 * 200 * res[f"{pre}duration_s"]
        assert res[f"{pre}poses_read"] > 0  # mocap poses reached the companion
    assert res["flood_sent"] > 500  # the flood ran (1000 frames/s for 1.5 s)
