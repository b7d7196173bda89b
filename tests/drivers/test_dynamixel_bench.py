"""`bench servos` end to end (short run): the simulator in its own process, both clients."""

from __future__ import annotations

import pytest

from sitl.bench.servos import run_bench


@pytest.mark.slow
def test_bench_servos_reports_both_clients() -> None:
    res = run_bench(ticks=120, blocks=2, baud=4_000_000)
    for key in ("tick_ms_p50", "tick_ms_p99", "cpu_us_per_tick", "sdk_cpu_us_per_tick"):
        assert res[key] > 0
    assert res["sdk_failed_ticks"] == 0
    # 0.29 ms of bytes at 4 Mbps: a tick can not be faster than the wire
    assert res["tick_ms_p50"] > 0.25
    assert res["tick_ms_p99"] >= res["tick_ms_p50"]
