"""The demo end to end: real subprocesses (`sitl world`, `delta-companion run`), UDP and a pty."""

import json
import os
import subprocess
import sys

import pytest


@pytest.mark.slow
@pytest.mark.world
@pytest.mark.alone
def test_demo_json_contract_and_hold_world(tmp_path):
    env = dict(os.environ, HOME=str(tmp_path), MAVLINK20="1")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "companion",
            "demo",
            "--json",
            "--seed",
            "3",
            "--duration",
            "3",
            "--scenarios",
            "tracking,hold_world",
            "--settle",
            "2",
            "--no-plots",
            "--out",
            str(tmp_path / "demo"),
        ],  # fmt: skip
        capture_output=True,
        text=True,
        timeout=170,
        env=env,
    )
    if r.returncode != 0 and "fell behind real time for the whole run" in r.stderr:
        # the demo scores nothing then (it says so and exits 1): a machine too slow or too
        # busy to run the simulated world in real time cannot judge the controllers
        pytest.skip(f"this machine did not keep the simulated world in real time: {r.stderr}")
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads(r.stdout.strip().splitlines()[-1])
    hw = s["hold_world"]
    for c in ("off", "thesis", "ours"):
        assert len(hw[c]["rmse_m"]) == 3
        assert len(hw[c]["disturbance_rms_m"]) == 3
        assert sorted(hw[c]["band_rmse_m"]) == ["0p5_5_hz", "gt_5_hz", "lt_0p5_hz"]
        assert len(hw[c]["tilt_part_rmse_m"]) == 3 and len(hw[c]["window_5s_rmse_m"]) == 3
        assert 0.0 <= hw[c]["rate_limited_fraction"] <= 1.0
    # The demo scores only the ticks at which the simulated world kept real time (it drops
    # ±50 ms around every late step, and refuses to score, above, when nothing is left): what
    # it scored is judged, and a miss fails. Each message carries the run's health block so a
    # reader sees how loaded the machine was.
    why = {c: hw[c].get("health") for c in ("off", "thesis", "ours")}
    # the thesis's way has no limiter; ours' does not engage on noise in a hold
    assert hw["thesis"]["rate_limited_fraction"] == 0.0, why
    assert max(hw["thesis"]["limited_minus_wanted_rms_m"]) == 0.0, why
    assert hw["ours"]["rate_limited_fraction"] < 0.01, why
    assert max(hw["ours"]["limited_minus_wanted_rms_m"]) <= 0.0001, why
    # the drone really moved, and compensation removed most of it (same load for all three)
    assert min(hw["off"]["disturbance_rms_m"][:2]) > 0.003, why
    for k in range(3):
        assert hw["ours"]["rmse_m"][k] < 0.3 * hw["off"]["rmse_m"][k], why
        assert hw["ours"]["rmse_m"][k] < hw["thesis"]["rmse_m"][k], why
    tr = s["tracking"]
    why_tr = {c: tr[c].get("health") for c in ("thesis", "ours")}
    for k in range(3):
        assert tr["ours"]["rmse_m"][k] < tr["thesis"]["rmse_m"][k], why_tr
    # the absolute goals (README): hold within 2 mm; track within half the thesis's Table 6.1
    assert max(hw["ours"]["rmse_m"]) < 0.002, why
    thesis = tr["thesis_table_6_1_rmse_m"]
    assert all(tr["ours"]["rmse_m"][k] <= 0.5 * thesis[k] for k in range(3)), why_tr
    assert (tmp_path / "demo" / "summary.json").exists()
    assert list((tmp_path / "demo").glob("hold-mocap-ours/*.tlog"))


# ------------------------------------------------------------------ fast: the demo's plumbing


def test_parallel_setting_from_env(monkeypatch):
    from sitl import demo

    monkeypatch.delenv("DELTA_DEMO_PARALLEL", raising=False)
    # 1.5 worlds (with their companions) per core, at most 3
    assert [demo.plan.parallel_from_env(n) for n in (1, 2, 3, 4, 6, 16)] == [1, 1, 1, 2, 3, 3]
    monkeypatch.setenv("DELTA_DEMO_PARALLEL", "2")
    assert demo.plan.parallel_from_env() == 2
    for bad in ("0", "4", "two"):
        monkeypatch.setenv("DELTA_DEMO_PARALLEL", bad)
        with pytest.raises(demo.DemoError, match="DELTA_DEMO_PARALLEL"):
            demo.plan.parallel_from_env()


@pytest.mark.parametrize("parallel", [1, 2])
def test_run_plan_runs_at_most_parallel_at_once(monkeypatch, tmp_path, parallel):
    import threading
    import time

    from sitl import demo

    lock = threading.Lock()
    live = [0]
    peak = [0]
    gates = []

    def fake_run_one(spec, out, *, verbose=False, start_gate=None, cancel=None):
        gates.append(start_gate)
        with lock:
            live[0] += 1
            peak[0] = max(peak[0], live[0])
        time.sleep(0.15)
        with lock:
            live[0] -= 1
        return f"{spec.scenario}-{spec.pose_source}-{spec.controller}"

    monkeypatch.setattr(demo.plan, "run_one", fake_run_one)
    plan = [
        demo.RunSpec("hold", c, src, 1.0, 1, "moderate", "ardupilot")
        for src in ("mocap", "imu")
        for c in ("off", "thesis", "ours")
    ]
    results = {}
    demo.plan.run_plan(plan, tmp_path, parallel, results)
    assert sorted(results) == sorted(f"hold-{s.pose_source}-{s.controller}" for s in plan)
    assert all(results[k] == k for k in results)
    assert peak[0] == parallel
    if parallel > 1:  # one shared start gate (a lock) for all runs
        assert len({id(g) for g in gates}) == 1 and hasattr(gates[0], "acquire")
    else:
        assert gates == [None] * len(plan)


def test_run_plan_reports_every_failed_run(monkeypatch, tmp_path):
    from sitl import demo

    def fake_run_one(spec, out, *, verbose=False, start_gate=None, cancel=None):
        if spec.controller != "ours":
            raise demo.DemoError(f"boom {spec.controller}")
        return "ok"

    monkeypatch.setattr(demo.plan, "run_one", fake_run_one)
    plan = [demo.RunSpec("hold", c, "mocap", 1.0, 1, "moderate", "ardupilot") for c in
            ("off", "thesis", "ours")]  # fmt: skip
    with pytest.raises(demo.DemoError, match="hold-mocap-off: boom off.*hold-mocap-thesis"):
        demo.plan.run_plan(plan, tmp_path, 2, {})


@pytest.mark.parametrize(
    ("argv", "runs"),
    [
        ([], {("hold", "off"), ("hold", "thesis"), ("hold", "ours")}),  # the short default
        (["--scenarios", "touch"], {("touch", "off"), ("touch", "thesis"), ("touch", "ours")}),
        (["--all"], None),
        (["--gains", "both"], None),
    ],
)
def test_default_demo_is_the_mocap_hold_and_all_runs_every_scenario(
    monkeypatch, tmp_path, capsys, argv, runs
):
    from companion.cli import main
    from sitl import demo

    seen = []

    def fake_run_one(spec, out, *, verbose=False, start_gate=None, cancel=None):
        seen.append(spec)
        raise demo.DemoError("stop here")

    tuned: list[str] = []

    def fake_tune_for(controller, draw, folder):  # the tuner's report, as it prints it
        tuned.append(controller)
        g = dict.fromkeys(("position_i_gain", "position_d_gain", "feedforward_1st_gain",
                           "feedforward_2nd_gain", "profile_velocity"), 0)  # fmt: skip
        g["position_p_gain"] = 2000 + draw
        lag = {"servo_lag_s": 0.02} if controller == "ours" else {}
        return {"accepted": True, "gains": [{"id": i, **g, **lag} for i in (1, 2, 3)]}

    monkeypatch.setattr(demo.plan, "run_one", fake_run_one)
    monkeypatch.setattr(demo.plan, "tune_for", fake_tune_for)
    monkeypatch.setenv("DELTA_DEMO_PARALLEL", "1")
    assert main(["demo", *argv, "--seed", "4", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert all(s.servo_draw == 4 for s in seen)  # every world's servos drawn from the seed
    if "--gains" in argv:  # each controller tuned once, its own gains in its tuned runs
        assert tuned == ["thesis", "ours"]
        assert [(s.controller, s.gains) for s in seen if s.gains == "tuned"] == [
            ("thesis", "tuned"), ("ours", "tuned")]  # fmt: skip
        for s in seen:
            cfg = json.loads(s.tuned_config) if s.tuned_config else {}
            assert cfg.get("servos", {}).get("position_p_gain", [800] * 3) == (
                [2004] * 3 if s.gains == "tuned" else [800] * 3
            )
            assert ("control" in cfg) == (s.gains == "tuned" and s.controller == "ours")
        assert len(seen) == 5  # the factory three and the two tuned
    elif runs is not None:
        assert {(s.scenario, s.controller) for s in seen} == runs
        scenario = next(iter(runs))[0]
        assert f"run 1/3: {scenario} / " in err and "elapsed, about" in err and "left" in err
    else:  # every scenario of the full set: 1 shared off + 3 sources x 2 + gust 3 + tracking 2
        assert len(seen) == 12 and {s.scenario for s in seen} == {"hold", "gust", "tracking"}
        assert {s.pose_source for s in seen if s.scenario == "hold"} >= {"mocap", "imu"}
    assert main(["demo", "--all", "--scenarios", "hold_world", "--out", str(tmp_path)]) == 2
    assert "give one of them" in capsys.readouterr().err


def test_progress_line_counts_down_from_the_finished_runs():
    from sitl.demo.plan import progress_line
    from sitl.demo.runs import RunSpec

    s = RunSpec("hold", "thesis", "mocap", 25.0, 1, "moderate", "ardupilot", False, 15.0)
    assert progress_line(s, 2, 3, 50.0, [50.0], 1).endswith("0:50 elapsed, about 1:40 left")
    assert "about 0:50 left" in progress_line(s, 2, 4, 50.0, [50.0, 50.0], 2)


def test_an_interrupted_plan_cancels_its_running_runs(monkeypatch, tmp_path):
    import concurrent.futures
    import threading
    import time

    from sitl import demo

    seen: list[threading.Event] = []

    def fake_run_one(spec, out, *, verbose=False, start_gate=None, cancel=None):
        seen.append(cancel)
        assert cancel.wait(5.0), "the run was never told to stop"
        raise demo.DemoError("cancelled")

    real = concurrent.futures.Future.exception

    def interrupted_wait(self, timeout=None):
        end = time.monotonic() + 5.0
        while not seen and time.monotonic() < end:  # the first run is under way …
            time.sleep(0.01)
        monkeypatch.setattr(concurrent.futures.Future, "exception", real)
        raise KeyboardInterrupt  # … when Ctrl-C (or SIGTERM) reaches the waiting main thread

    monkeypatch.setattr(demo.plan, "run_one", fake_run_one)
    monkeypatch.setattr(concurrent.futures.Future, "exception", interrupted_wait)
    plan = [demo.RunSpec("hold", c, "mocap", 1.0, 1, "moderate", "ardupilot") for c in
            ("off", "thesis", "ours")]  # fmt: skip
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        demo.plan.run_plan(plan, tmp_path, 1, {})
    assert time.monotonic() - t0 < 3.0
    assert len(seen) == 1 and seen[0].is_set()  # the running run was told; no other began


def test_disturbance_goal_flag():
    from sitl.demo import disturbance_below_goal

    moderate = {"wind": "moderate"}
    assert disturbance_below_goal(moderate, {"disturbance_rms_m": [0.012, 0.009, 0.02]})
    assert not disturbance_below_goal(moderate, {"disturbance_rms_m": [0.012, 0.011, 0.002]})
    assert disturbance_below_goal(moderate, {"disturbance_rms_m": [float("nan"), 0.02, 0.02]})
    assert not disturbance_below_goal({"wind": "calm"}, {"disturbance_rms_m": [0.0, 0.0, 0.0]})


def test_limiter_figures_of_a_run_leave_the_workspace_clamp_out():
    from sitl import demo

    def tick(goal, lim, flags):
        return {"goal_b": goal, "lim_b": lim, "flags": flags}

    ticks = [tick([0.0, 0.0, -0.24], [0.0, 0.0, -0.24], 0) for _ in range(6)]
    ticks += [tick([0.0, 0.0, -0.24], [0.0, 0.002, -0.24], 2)]  # limited: 2 mm off in y
    ticks += [tick([0.4, 0.0, -0.24], [0.2, 0.0, -0.24], 1)]  # clamped: not the limiter's
    out = demo.score.limiter(ticks)
    assert out["rate_limited_fraction"] == 1 / 8
    assert out["limited_minus_wanted_rms_m"] == pytest.approx([0.0, 0.002 / 7**0.5, 0.0])
