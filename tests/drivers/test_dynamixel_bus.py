"""DynamixelBus and ArmServos against the simulated chain over a real pty, with faults."""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections.abc import Callable, Iterator

import pytest

from drivers.dynamixel import protocol as p
from drivers.dynamixel.arm import ArmServos, JointCalibration, ServoGains
from drivers.dynamixel.bus import (
    CorruptPacketError,
    DynamixelBus,
    HardwareAlarmError,
    PortGoneError,
    ServoTimeoutError,
    StatusPacketError,
    check_latency_timer,
    open_transport,
)
from drivers.dynamixel.control_table import RAD_PER_TICK, XM430, HardwareError
from sitl.servos import SimulatedServoChain
from tests._proc import stop_process

BAUD = 1_000_000
IDS = (1, 2, 3)


@pytest.fixture
def chain(servo_chain: Callable[..., SimulatedServoChain]) -> SimulatedServoChain:
    return servo_chain(IDS, baudrate=BAUD)


def make_bus(chain: SimulatedServoChain, timeout_s: float = 0.25) -> DynamixelBus:
    # generous slack: a loaded CI machine can stall a pty for tens of ms
    assert chain.port is not None
    return DynamixelBus(open_transport(chain.port, BAUD), baudrate=BAUD, timeout_s=timeout_s)


@pytest.fixture
def bus(chain: SimulatedServoChain) -> Iterator[DynamixelBus]:
    b = make_bus(chain)
    try:
        yield b
    finally:
        b.close()


CAL = (
    JointCalibration(1, zero_offset_ticks=2048, direction=1, min_rad=-0.5, max_rad=1.4),
    JointCalibration(2, zero_offset_ticks=2100, direction=-1, min_rad=-0.5, max_rad=1.4),
    JointCalibration(3, zero_offset_ticks=1990, direction=1, min_rad=-0.5, max_rad=1.4),
)


def test_ping_read_write_and_status_errors(bus: DynamixelBus) -> None:
    assert bus.ping(1) == (1030, 46)
    assert sorted(bus.scan(range(0, 6))) == [1, 2, 3]
    bus.write_field(2, "led", 1)
    assert bus.read_field(2, XM430.LED) == 1
    bus.write_field(2, XM430.TORQUE_ENABLE, 1)
    with pytest.raises(StatusPacketError) as e:
        bus.write_field(2, XM430.OPERATING_MODE, 1)  # EEPROM locked while torque on
    assert e.value.error == p.StatusError.ACCESS
    out = bus.sync_read(XM430.PRESENT_POSITION.address, 4, IDS)
    fast = bus.sync_read(XM430.PRESENT_POSITION.address, 4, IDS, fast=True)
    bulk = bus.bulk_read([(1, 132, 4), (3, 146, 1)])
    assert {k: v[1] for k, v in out.items()} == {k: v[1] for k, v in fast.items()}
    assert p.i32(out[1][1]) == 2048 and bulk[1][1] == out[1][1] and bulk[3][1][0] >= 20


def test_timeout_blocks_without_spinning(chain: SimulatedServoChain) -> None:
    b = make_bus(chain, timeout_s=0.08)
    try:
        chain.inject_no_reply(1)
        w0, c0 = time.monotonic(), time.process_time()
        with pytest.raises(ServoTimeoutError):
            b.ping(1)
        wall, cpu = time.monotonic() - w0, time.process_time() - c0
        assert 0.075 < wall < 0.3
        # the SDK spins ~20 ms of CPU in such a wait; a select-based wait costs ~nothing
        # (the simulator's threads share this process, hence the loose bound)
        assert cpu < 0.5 * wall, (cpu, wall)
        chain.clear_faults()
        assert b.ping(1)[0] == 1030
    finally:
        b.close()


def test_corrupt_reply_then_resync(chain: SimulatedServoChain, bus: DynamixelBus) -> None:
    chain.inject_corrupt_reply(2)
    with pytest.raises(CorruptPacketError):
        bus.read_field(2, XM430.PRESENT_POSITION)
    assert bus.read_field(2, XM430.PRESENT_POSITION) == 2048
    chain.inject_corrupt_reply(3)
    with pytest.raises(CorruptPacketError):
        bus.sync_read(132, 4, IDS)
    assert len(bus.sync_read(132, 4, IDS)) == 3


def test_hardware_alarm_raises_with_bits(chain: SimulatedServoChain, bus: DynamixelBus) -> None:
    bus.write_field(3, XM430.TORQUE_ENABLE, 1)
    chain.inject_hardware_alarm(3, HardwareError.OVERLOAD | HardwareError.OVERHEATING)
    with pytest.raises(HardwareAlarmError) as e:
        bus.read_field(3, XM430.PRESENT_POSITION)
    assert e.value.servo_id == 3
    assert e.value.bits == HardwareError.OVERLOAD | HardwareError.OVERHEATING
    assert bus.read(3, 64, 1, check_alert=False) == b"\x00"  # shut down: torque off
    bus.reboot(3)
    assert bus.hardware_error(3) == HardwareError.NONE


def test_unplug_is_port_gone(chain: SimulatedServoChain, bus: DynamixelBus) -> None:
    assert bus.ping(1)[0] == 1030
    chain.unplug()
    with pytest.raises(PortGoneError):
        for _ in range(3):
            bus.ping(1)


def test_latency_timer_check(tmp_path, caplog) -> None:  # type: ignore[no-untyped-def]
    dev = tmp_path / "dev"
    dev.mkdir()
    (dev / "ttyUSB7").write_text("")
    link = dev / "serial-by-id-U2D2"
    link.symlink_to(dev / "ttyUSB7")
    sysdir = tmp_path / "sys" / "bus" / "usb-serial" / "devices" / "ttyUSB7"
    sysdir.mkdir(parents=True)
    (sysdir / "latency_timer").write_text("16\n")
    with caplog.at_level(logging.WARNING):
        assert check_latency_timer(str(link), sysfs_root=tmp_path / "sys") == 16
    assert "echo 1 | sudo tee /sys/bus/usb-serial/devices/ttyUSB7/latency_timer" in caplog.text
    assert 'ATTR{latency_timer}="1"' in caplog.text
    caplog.clear()
    (sysdir / "latency_timer").write_text("1\n")
    with caplog.at_level(logging.WARNING):
        assert check_latency_timer(str(link), sysfs_root=tmp_path / "sys") == 1
    assert caplog.text == ""
    assert check_latency_timer("/dev/pts/3", sysfs_root=tmp_path / "sys") is None


# ---- ArmServos ----------------------------------------------------------------------


def test_start_up_sequence_configures_servos(chain: SimulatedServoChain, bus: DynamixelBus) -> None:
    for s in chain.servos.values():  # a servo left at the factory 500 µs return delay
        assert s.return_delay_s == pytest.approx(0.0005)
    gains = ServoGains(
        position_p=900, position_i=10, position_d=30, profile_velocity=200, bus_watchdog_s=0.1
    )
    arm = ArmServos(bus, CAL, gains)
    arm.start()
    for cal in CAL:

        def f(name: str, sid: int = cal.servo_id) -> int:
            return chain.field(sid, name)

        lo, hi = sorted((cal.ticks(-0.5), cal.ticks(1.4)))
        assert (f("return_delay_time"), f("operating_mode"), f("torque_enable")) == (0, 3, 1)
        assert (f("min_position_limit"), f("max_position_limit")) == (lo, hi)
        assert (f("position_p_gain"), f("position_i_gain"), f("position_d_gain")) == (900, 10, 30)
        assert (f("profile_velocity"), f("bus_watchdog")) == (200, 5)
    arm.stop()
    assert all(chain.field(i, "torque_enable") == 0 for i in IDS)


@pytest.mark.slow
def test_ticks_track_goals_in_thesis_angles(chain: SimulatedServoChain, bus: DynamixelBus) -> None:
    with ArmServos(bus, CAL) as arm:
        goal = (0.3, 0.6, -0.2)
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end:
            state = arm.tick(goal)
            if all(
                abs(a - b) < 2 * RAD_PER_TICK for a, b in zip(state.theta_rad, goal, strict=True)
            ):
                break
            time.sleep(0.005)
        assert state.theta_rad == pytest.approx(goal, abs=2 * RAD_PER_TICK)
        # servo frame: ticks = zero + direction·θ·4096/2π (joint 2 turns the other way)
        ticks = chain.present_ticks()
        assert abs(ticks[1] - (2100 - 0.6 * 4096 / (2 * math.pi))) <= 2
        assert all(h == HardwareError.NONE for h in state.hardware_error)
        assert all(20 <= t <= 60 for t in state.temperature_c)
        # a goal beyond the joint limit is clamped, never sent
        state = None
        for _ in range(200):
            state = arm.tick((3.0, 0.6, -0.2))
            time.sleep(0.005)
        assert state is not None and state.theta_rad[0] == pytest.approx(1.4, abs=3 * RAD_PER_TICK)
    assert all(chain.field(i, "torque_enable") == 0 for i in IDS)


def test_tick_faults(chain: SimulatedServoChain, bus: DynamixelBus) -> None:
    with ArmServos(bus, CAL) as arm:
        arm.tick((0.1, 0.1, 0.1))
        chain.inject_no_reply(2, count=2)  # deaf to the tick's SYNC_WRITE and SYNC_READ
        with pytest.raises(ServoTimeoutError):
            arm.tick((0.1, 0.1, 0.1))
        chain.inject_corrupt_reply(1, count=1)
        with pytest.raises(CorruptPacketError):
            arm.tick((0.1, 0.1, 0.1))
        assert arm.tick((0.1, 0.1, 0.1)).theta_rad is not None  # resynchronised
        chain.inject_hardware_alarm(3, HardwareError.OVERHEATING)
        with pytest.raises(HardwareAlarmError) as e:
            arm.tick((0.1, 0.1, 0.1))
        assert e.value.servo_id == 3 and e.value.bits == HardwareError.OVERHEATING
        assert e.value.state.hardware_error[2] == HardwareError.OVERHEATING
    assert all(chain.field(i, "torque_enable") == 0 for i in IDS)


def test_exit_on_exception_leaves_torque_off_or_hold(
    chain: SimulatedServoChain, bus: DynamixelBus
) -> None:
    with pytest.raises(RuntimeError):
        with ArmServos(bus, CAL) as arm:
            arm.tick((0.2, 0.2, 0.2))
            raise RuntimeError("controller crashed")
    assert all(chain.field(i, "torque_enable") == 0 for i in IDS)
    b2 = make_bus(chain)
    with ArmServos(b2, CAL, stop_policy="hold") as arm:
        for _ in range(5):
            arm.tick((0.5, 0.5, 0.5))
    assert all(chain.field(i, "torque_enable") == 1 for i in IDS)  # still holding
    time.sleep(0.3)
    for cal in CAL:  # stopped where it was (not at the 0.5 rad goal) and holds it
        g, pos = (
            chain.field(cal.servo_id, "goal_position"),
            chain.field(cal.servo_id, "present_position"),
        )
        assert abs(g - pos) <= 2 and abs(g - cal.ticks(0.5)) > 20


@pytest.mark.slow
def test_watchdog_stop_is_rearmed(chain: SimulatedServoChain, bus: DynamixelBus) -> None:
    with ArmServos(bus, CAL, ServoGains(bus_watchdog_s=0.04)) as arm:
        arm.tick((0.0, 0.0, 0.0))
        time.sleep(0.15)  # the companion "hangs": the servos stop by themselves
        assert chain.field(1, "bus_watchdog") == -1
        arm.tick((0.4, 0.4, 0.4))  # refused goal, watchdog re-armed
        assert arm.watchdog_trips >= 3  # one per servo (more if CI stalls us again)
        for _ in range(100):
            st = arm.tick((0.4, 0.4, 0.4))
            time.sleep(0.005)
        assert st.theta_rad == pytest.approx((0.4, 0.4, 0.4), abs=3 * RAD_PER_TICK)


def _tick_until_back(arm: ArmServos, goal, timeout_s: float):  # type: ignore[no-untyped-def]
    """Tick every 5 ms as the loop does; (state, longest tick s, ticks that raised)."""
    deadline, longest, gone = time.monotonic() + timeout_s, 0.0, 0
    while time.monotonic() < deadline:
        t0 = time.monotonic()
        try:
            state = arm.tick(goal)
            return state, max(longest, time.monotonic() - t0), gone
        except PortGoneError:
            gone += 1
        longest = max(longest, time.monotonic() - t0)
        time.sleep(0.005)
    raise AssertionError(f"not back in {timeout_s} s ({gone} ticks raised)")


def test_unplug_never_blocks_a_tick_and_the_port_is_reopened_in_the_background(
    chain: SimulatedServoChain, bus: DynamixelBus
) -> None:
    def reopen() -> DynamixelBus:
        return make_bus(chain)

    arm = ArmServos(bus, CAL, reconnect=reopen, reconnect_interval_s=0.1)
    with arm:
        arm.tick((0.2, 0.2, 0.2))
        writes: list[tuple[int, bytes]] = []
        servo1 = chain.servos[1]
        real_write = servo1.write

        def spy(address: int, data: bytes) -> int:
            writes.append((address, bytes(data)))
            return real_write(address, data)

        servo1.write = spy  # type: ignore[method-assign]
        chain.unplug()
        timer = threading.Timer(0.3, chain.replug)
        timer.start()
        try:
            t0 = time.monotonic()
            state, longest, gone = _tick_until_back(arm, (0.2, 0.2, 0.2), 3.0)
            assert time.monotonic() - t0 >= 0.25
        finally:
            timer.join()
        # each tick while unplugged raised at once (the old code blocked in one tick)
        # (the old tick blocked until the replug, >= 0.25 s)
        assert gone >= 5 and longest < 0.2, (gone, longest)
        assert arm.reconnects == 1 and len(state.theta_rad) == 3 and not arm.port_gone
        # configured servos keep their torque through a reconnect: the arm does not drop
        assert writes and (64, b"\x00") not in writes
        assert all(chain.field(i, "torque_enable") == 1 for i in IDS)
        chain.unplug()  # and gone for good: every tick raises PortGoneError, at once
        for _ in range(5):
            t0 = time.monotonic()
            with pytest.raises(PortGoneError):
                arm.tick((0.2, 0.2, 0.2))
            assert time.monotonic() - t0 < 0.2
        assert arm.port_gone and arm.reconnect_error


def test_world_mode_caller_steps_physics() -> None:
    # a one-process world: the pty server runs, physics advances only when stepped
    chain = SimulatedServoChain(IDS, baudrate=BAUD).start(run_physics=False)
    b = make_bus(chain)
    try:
        with ArmServos(b, CAL, ServoGains(bus_watchdog_s=0.0)) as arm:
            before = arm.tick((0.5, 0.5, 0.5)).theta_rad
            assert before == pytest.approx(tuple(c.theta_rad(2048) for c in CAL), abs=1e-9)
            for _ in range(500):
                chain.step(0.001)
            after = arm.tick((0.5, 0.5, 0.5)).theta_rad
            assert after == pytest.approx((0.5, 0.5, 0.5), abs=3 * RAD_PER_TICK)
            true = chain.true_positions_rad()
            assert true[0] == pytest.approx(2048 * RAD_PER_TICK + 0.5, abs=3 * RAD_PER_TICK)
    finally:
        b.close()
        chain.close()


@pytest.mark.slow
def test_physics_catch_up_does_not_hold_up_replies() -> None:
    # A physics step that catches up after the thread was starved (here 100 ms of substeps,
    # each made CPU-bound, 0.5 ms, by the load model) must not stall the packet server: a
    # real servo answers within Return Delay Time + bytes whatever its host is doing. The
    # step used to hold the lock throughout (a ~100 ms wait), then re-took it at once after
    # each substep while holding the GIL (10-25 ms).
    def busy_load(pos, vel, acc):  # type: ignore[no-untyped-def]
        t_end = time.perf_counter() + 0.0005
        while time.perf_counter() < t_end:
            pass
        return [0.0, 0.0, 0.0]

    chain = SimulatedServoChain(IDS, baudrate=BAUD, load_torque_fn=busy_load).start(
        run_physics=False
    )
    b = make_bus(chain, timeout_s=1.0)
    try:
        assert b.ping(1)[0] == 1030
        waits = []
        for _ in range(3):
            stepper = threading.Thread(target=chain.step, args=(0.1,))  # 200 substeps
            stepper.start()
            time.sleep(0.01)
            t0 = time.monotonic()
            b.ping(2)
            waits.append(time.monotonic() - t0)
            still_stepping = stepper.is_alive()
            stepper.join()
            assert still_stepping, "the step ended before the ping: nothing was tested"
        waits.sort()
        assert waits[1] < 0.008, f"pings waited {[round(w * 1e3, 1) for w in waits]} ms"
    finally:
        b.close()
        chain.close()


def test_replug_behind_a_stable_link_reconnects_and_reruns_start_up(tmp_path) -> None:  # type: ignore[no-untyped-def]
    # as with /dev/serial/by-id/...: the configured port is a link that udev re-creates
    link = str(tmp_path / "servo-bus")
    chain = SimulatedServoChain(IDS, baudrate=BAUD, link_path=link).start()

    def reopen() -> DynamixelBus:
        return DynamixelBus(open_transport(link, BAUD), baudrate=BAUD, timeout_s=0.25)

    arm = ArmServos(reopen(), CAL, reconnect=reopen, reconnect_interval_s=0.1)
    try:
        with arm:
            arm.tick((0.2, 0.2, 0.2))
            chain.unplug()
            assert not os.path.lexists(link)
            old_port = chain.port
            for s in chain.servos.values():  # the adapter's power cycle also reset the servos
                s.write(64, b"\x00")
                s.table[9] = 250  # factory Return Delay Time
            timer = threading.Timer(0.2, chain.replug)
            timer.start()
            try:
                state, _, _ = _tick_until_back(arm, (0.2, 0.2, 0.2), 3.0)
            finally:
                timer.join()
            assert os.path.realpath(link) == chain.port and old_port is not None
            assert arm.reconnects == 1 and len(state.theta_rad) == 3
            for i in IDS:  # start-up ran again on the new port
                assert chain.field(i, "return_delay_time") == 0
                assert chain.field(i, "torque_enable") == 1
        assert all(chain.field(i, "torque_enable") == 0 for i in IDS)
    finally:
        chain.close()
    assert not os.path.lexists(link)


@pytest.mark.slow
def test_killed_companion_leaves_servos_stopped_by_the_watchdog(tmp_path) -> None:  # type: ignore[no-untyped-def]
    # the worst exit: the process is SIGKILLed mid-motion (no finally, no torque off); the
    # Bus Watchdog start-up armed stops the servos by themselves: never left driving
    import signal
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    chain = SimulatedServoChain(IDS, baudrate=BAUD).start()
    script = tmp_path / "client.py"
    script.write_text(
        "import sys, time\n"
        "from drivers.dynamixel.arm import ArmServos, JointCalibration, ServoGains\n"
        "from drivers.dynamixel.bus import DynamixelBus, open_transport\n"
        f"bus = DynamixelBus(open_transport({chain.port!r}, {BAUD}), baudrate={BAUD},"
        " timeout_s=0.25)\n"
        "arm = ArmServos(bus, [JointCalibration(i) for i in (1, 2, 3)],"
        " ServoGains(bus_watchdog_s=0.06, profile_velocity=20))\n"
        "arm.start()\n"
        "print('ticking', flush=True)\n"
        "while True:\n"
        "    arm.tick((1.2, 1.2, 1.2))\n"
        "    time.sleep(0.005)\n"
    )
    proc = subprocess.Popen(
        [sys.executable, str(script)],
        stdout=subprocess.PIPE,
        text=True,
        cwd=root,
        env=dict(os.environ, PYTHONPATH=str(root)),
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ticking"
        time.sleep(0.2)  # moving slowly (profile) toward a goal 1.2 rad away
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=5)
        time.sleep(0.3)
        stopped = chain.true_positions_rad()
        assert all(chain.field(i, "bus_watchdog") == -1 for i in IDS)
        time.sleep(0.3)
        moved = [abs(a - b) for a, b in zip(chain.true_positions_rad(), stopped, strict=True)]
        assert max(moved) < 3 * RAD_PER_TICK, moved  # holding, not driving to the goal
        assert all(abs(t - (math.pi + 1.2)) > 0.3 for t in stopped)  # stopped short of it
    finally:
        stop_process(proc)
        chain.close()
