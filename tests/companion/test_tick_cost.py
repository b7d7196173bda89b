"""The tick's cost by stage (companion.control.tick_cost) on the loop against the simulated
servo chain on a real pty."""

import time

import pytest

from companion.config import parse_config
from companion.control.arm_api import ArmMode, GoalFrame
from companion.control.tick_cost import STAGES, StageTimes, lap_cost_s
from companion.logs.ticklog import TickLogWriter, read_ticks
from companion.service import build_loop, servos_from_config


@pytest.fixture(scope="module")
def held_loop(servo_chain_module, tmp_path_factory):
    """A loop holding a base-frame point on the chain, with its JSONL tick log."""
    chain = servo_chain_module((1, 2, 3))
    folder = tmp_path_factory.mktemp("tick-cost")
    cfg = parse_config(
        {
            "servos": {"port": chain.port, "timeout_s": 0.02},
            "control": {"start_mode": "stowed", "rate_hz": 200},
            "log": {"folder": str(folder)},
        }
    )
    tl = TickLogWriter(folder / "ticks.jsonl", header={"test": True})
    svc = build_loop(cfg, servos_from_config(cfg), tick_log=tl, pose_sync=False)
    svc.start()
    svc.commands.set_goal(GoalFrame.BASE, (0.0, 0.0, -0.2))
    svc.modes.request_mode(ArmMode.HOLD_BODY)
    svc.run_window(0.3)
    yield svc
    svc.close()


def test_stages_add_up_to_the_loop_threads_cpu_and_count_every_tick(held_loop):
    svc = held_loop
    st = StageTimes()
    svc.stage_times = st
    ticks0, c0, w0 = svc.stats.ticks, time.thread_time(), time.perf_counter()
    svc.run_window(0.6)
    cpu, wall = time.thread_time() - c0, time.perf_counter() - w0
    svc.stage_times = None
    assert st.ticks == svc.stats.ticks - ticks0 > 50
    # every CPU second of the window is charged to some stage, once (the window's last wait
    # after its last tick is the only part not charged)
    assert 0.8 * cpu <= sum(st.cpu_s) <= cpu + 1e-3
    assert 0.8 * wall <= sum(st.wall_s) <= wall + 1e-3
    cpu_us, wall_us = st.cpu_us_per_tick(), st.wall_us_per_tick()
    assert list(cpu_us) == list(STAGES)
    assert all(v >= 0.0 for v in cpu_us.values())
    # the servo transaction waits on the wire and the simulated chain: more wall than CPU
    assert wall_us["servo_io"] > cpu_us["servo_io"] > 0.0
    assert cpu_us["control"] > 0.0 and cpu_us["logging"] > 0.0
    # waiting is mostly sleeping in select: most of the wall time, little of the CPU
    assert wall_us["wait"] > 0.2 * 1e6 * svc.period_s
    assert cpu_us["wait"] < wall_us["wait"] / 5


def test_stage_timing_costs_a_few_microseconds_per_lap():
    assert 0.0 < lap_cost_s(2000) < 20e-6


def _run_and_read_events(chain, folder, *, baud, rate_hz):
    cfg = parse_config(
        {
            "servos": {"port": chain.port, "timeout_s": 0.02, "baud": baud},
            "control": {"start_mode": "stowed", "rate_hz": rate_hz},
            "log": {"folder": str(folder)},
        }
    )
    tl = TickLogWriter(folder / "ticks.jsonl", header={"test": True})
    svc = build_loop(cfg, servos_from_config(cfg), tick_log=tl, pose_sync=False)
    svc.cost_window_s = 0.6
    svc.start()
    svc.run(1.0)  # closes the tick log
    events = [e["event"] for e in read_ticks(folder / "ticks.jsonl", events=True) if "event" in e]
    return svc, events


def test_the_start_says_once_when_the_rate_leaves_under_half_a_period_free(servo_chain, tmp_path):
    # 50 Hz over a 57600-baud servo bus: the transaction's ~100 bytes take ~18 ms of the
    # 20 ms period on the wire alone
    chain = servo_chain((1, 2, 3))
    svc, events = _run_and_read_events(chain, tmp_path, baud=57600, rate_hz=50)
    cost = svc.tick_cost
    assert cost is not None and cost.ticks >= 15
    assert cost.servo_wait_s > 0.010 and cost.too_slow
    said = [e for e in events if "under half the period free" in e]
    assert len(said) == 1
    assert f"holds about {cost.holds_hz:.0f} Hz" in said[0] and "at 50 Hz" in said[0]
    assert 10.0 < cost.holds_hz < 30.0
    assert svc.stage_times is None  # the timing ends with the window


def test_the_start_says_nothing_when_the_board_has_room(servo_chain, tmp_path):
    chain = servo_chain((1, 2, 3))
    # 20 Hz at 4 Mbaud: a few ms of a 50 ms period, even with the simulated chain's physics
    # in this process (counted in its CPU)
    svc, events = _run_and_read_events(chain, tmp_path, baud=4_000_000, rate_hz=20)
    cost = svc.tick_cost
    assert cost is not None and not cost.too_slow and cost.busy_s < 0.025
    assert cost.holds_hz > 20.0
    assert not [e for e in events if "period free" in e]
