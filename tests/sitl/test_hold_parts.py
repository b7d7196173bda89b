"""The lockstep hold's error split into its pose path's parts (sitl.bench.hold_parts)."""

from __future__ import annotations

import pytest

from sitl.bench.hold_parts import hold_parts


@pytest.mark.parametrize("oracle", [False, True])
def test_the_split_adds_up_to_the_hold(oracle: bool) -> None:
    r = hold_parts(2, oracle_estimate=oracle, duration_s=2.0, settle_s=4.0)
    # the split's total is the hold's own score, tick for tick
    assert r["total_rmse_m"] == pytest.approx(r["rmse_m"], rel=1e-9)
    assert r["goals_scored"] == 1
    if oracle:  # the truth as the estimate: nothing left of the estimate's part
        assert max(r["estimate_rms_m"]) < 1e-9
    else:  # the mocap's noise (0.3 mm, 0.05° at 100 Hz) leaves some, the filter most of it
        assert all(5e-5 < v < 3e-4 for v in r["estimate_rms_m"])
        assert all(0.0 < v < 1e-3 for v in r["rest_rms_m"])
