"""The touch over the real processes: `sitl world` with a wall drawn from the seed, `run` on
it, a ground station holding the plate and pressing it north at 2 N (``sitl.bench.touch``);
the force is the world's truth, not the companion's estimate. A second press has its force
limit lowered below the set force: it must let go. One world: two or three side by side
fall behind real time on a 2-core machine; the spread over seeds is the lockstep bench's
(``delta-companion bench touch --lockstep --seeds 1 2 3``, docs/touch.md)."""

from __future__ import annotations

import pytest

from sitl.bench.touch import FAULT_LIMIT_N, press_seeds

SEEDS = (1,)
SET_N = 2.0
# the worlds must keep real time for the figures to mean anything (sitl.bench.touch)
MAX_PACE_LAG_P99_MS = 50.0

pytestmark = [pytest.mark.slow, pytest.mark.world]


@pytest.fixture(scope="module")
def presses(tmp_path_factory):  # type: ignore[no-untyped-def]
    res = press_seeds(list(SEEDS), tmp_path_factory.mktemp("touch"), force_n=SET_N,
                      seconds=1.5, wall_m=0.015, fault_seed=SEEDS[0])  # fmt: skip
    lag = res.get("worst_pace_lag_p99_ms")
    if lag is not None and lag > MAX_PACE_LAG_P99_MS:
        pytest.skip(
            f"a simulated world ran {lag:.0f} ms behind real time (p99): machine overloaded"
        )
    assert not res.get("errors"), res
    return res


def test_the_press_holds_the_set_force_on_every_seed(presses) -> None:  # type: ignore[no-untyped-def]
    runs = presses["runs"]
    assert [r["seed"] for r in runs] == list(SEEDS)
    for r in runs:
        assert r["contact_reported"] and r["done_reported"], r
        assert r["contact_s"] >= 1.0, r  # pressed for (about) the time asked, not a bounce
        # measured one world at a time (docs/touch.md): mean −0.51 … +0.28 N, p95 0.75 …
        # 3.4 N (the drone pushed 4 cm toward the wall by the contact's moment on seed 2)
        assert abs(r["force_err_mean_n"]) <= 0.7, r
        assert r["force_err_p95_n"] <= 4.0, r
        assert r["contact_peak_n"] < 7.0, r  # the default 5 N limit and the let-go's lag


def test_exceeding_the_force_limit_lets_go(presses) -> None:  # type: ignore[no-untyped-def]
    r = presses["runs"][0]
    assert "fault_error" not in r and r["fault_contact_reported"] and r["fault_reported"], r
    f = r["fault"]
    assert f["let_go"], f  # contact ended and did not come back
    assert f["fall_ms"] is not None and f["fall_ms"] <= 300.0, f
    assert f["peak_n"] < 7.0 and FAULT_LIMIT_N < SET_N
