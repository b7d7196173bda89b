"""The touch over the real processes, as ``demo --scenarios touch`` runs it
(``sitl.demo.touch``): `sitl world` with a wall drawn from the seed, `run` on it, a ground
station holding the plate and pressing it north at 2 N, then a press whose mocap stops (pose
stale); scored by the demo's own ``score_touch`` against the world's truth, not the
companion's estimate. One world, controller ``ours``, light wind; the spread over seeds and
the Goals' figures are the lockstep bench's (``delta-companion bench touch --lockstep``,
docs/touch.md), which a loaded machine cannot disturb."""

from __future__ import annotations

import pytest

from sitl.demo.runs import RunSpec, run_one
from sitl.demo.score import FORCE_LIMIT_N, score_touch
from sitl.demo.touch import SET_FORCE_N

SEED = 1
PRESS_S = 1.0
# the world must keep real time for the figures to mean anything (sitl.demo.score.health)
MAX_PACE_LAG_P99_MS = 50.0

pytestmark = [pytest.mark.slow, pytest.mark.world]


@pytest.fixture(scope="module")
def touch_run(tmp_path_factory):  # type: ignore[no-untyped-def]
    """(the run, its scores); the tick log is MCAP, so its /arm/touch messages are checked
    against their schema too."""
    spec = RunSpec("touch", "ours", "mocap", PRESS_S, SEED, "light", "ardupilot", False, 0.0,
                   touch_wall_m=0.015)  # fmt: skip
    r = run_one(
        spec, tmp_path_factory.mktemp("touch"), touch_faults=("pose_stale",), log_format="mcap"
    )
    res = score_touch(r, SET_FORCE_N)
    lag = res["health"]["world_pace_lag_p99_ms"]
    if lag is not None and lag > MAX_PACE_LAG_P99_MS:
        pytest.skip(
            f"the simulated world ran {lag:.0f} ms behind real time (p99): machine overloaded"
        )
    return r, res


@pytest.fixture(scope="module")
def touch(touch_run):  # type: ignore[no-untyped-def]
    return touch_run[1]


def test_the_touch_messages_are_valid_against_their_schema(touch_run) -> None:  # type: ignore[no-untyped-def]
    from tests.companion.test_log_schemas import validate_log

    counts, errors, _carried, modes, _levels = validate_log(touch_run[0].tick_log)
    assert not errors, errors
    valid, total = counts["delta.Touch"]
    assert total > 0 and valid == total, counts  # the press's phase and force, every tick
    assert all(v == t for v, t in counts.values()), counts


def test_the_demo_figures_are_all_there(touch) -> None:  # type: ignore[no-untyped-def]
    for key in ("detect_latency_ms", "force_rmse_n", "force_peak_n", "set_force_n",
                "slip_rmse_m", "estimate_rmse_n", "faults"):  # fmt: skip
        assert key in touch, key
    assert set(touch["estimate_rmse_n"]) == {"in_contact", "free"}
    assert len(touch["detect_latency_ms"]) == 2, touch  # the press and the fault's press
    assert [f["kind"] for f in touch["faults"]] == ["pose_stale"]
    assert set(touch["faults"][0]) >= {"kind", "force_below_0p5_n_after_ms", "peak_n",
                                       "retracted"}  # fmt: skip


def test_the_press_holds_the_set_force(touch) -> None:  # type: ignore[no-untyped-def]
    assert not touch["notes"], touch["notes"]
    assert touch["contact_s"] >= 0.8 * PRESS_S, touch  # pressed for (about) the time asked
    # contact seen soon after the truth's first touch, on every approach: the lockstep bench
    # sees it 40-56 ms after (docs/touch.md: the estimate must pass 0.45 N, above its own
    # excursions untouched); real time adds a few ticks' scheduling
    assert all(x is not None and 0.0 <= x <= 90.0 for x in touch["detect_latency_ms"]), touch
    assert touch["force_rmse_n"] <= 1.0, touch
    assert touch["force_peak_n"] < FORCE_LIMIT_N + 1.0, touch
    assert touch["estimate_rmse_n"]["free"] <= 0.4, touch


def test_a_stale_pose_lets_go_at_once(touch) -> None:  # type: ignore[no-untyped-def]
    f = touch["faults"][0]
    assert f["t_fault_from"] == "world" and f["force_at_fault_n"] > 1.0, f  # it was pressing
    assert f["force_below_0p5_n_after_ms"] is not None, f
    assert f["force_below_0p5_n_after_ms"] <= 150.0, f
    assert f["retracted"] and f["peak_n"] < FORCE_LIMIT_N, f
