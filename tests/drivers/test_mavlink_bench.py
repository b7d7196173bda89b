"""`delta-companion bench mavlink` runs end to end and reports its figures beside the baseline."""

from __future__ import annotations

import pytest

from tests._bench_args import MAVLINK_ARGS


@pytest.mark.slow
def test_bench_mavlink_json(bench_json):
    d = bench_json("mavlink", MAVLINK_ARGS)
    # its keys are pinned by tests/sitl/test_bench_keys.py (the same run); here its figures
    assert 0 < d["pose_ingest_us_p50"] <= d["pose_ingest_us_p99"] < 1e6
    # the floor receiver (blocking recv, stamp) saw every pose and reports real latencies
    assert 0 < d["floor_pose_ingest_us_p50"] <= d["floor_pose_ingest_us_p99"] < 1e6
    assert d["floor_flood_pose_lost"] == 0
    for q in ("p50", "p99"):
        diff = d[f"pose_ingest_us_{q}"] - d[f"floor_pose_ingest_us_{q}"]
        assert d[f"pose_ingest_over_floor_us_{q}"] == pytest.approx(diff, abs=0.11)
    assert d["flood_msgs_sent_per_round"] > 500
    # the header pre-filter skips the flood without decoding: faster than mavutil's loop
    assert d["decode_rate_msg_s"] > d["baseline_decode_rate_msg_s"]
