"""The touch on the simulated physics and the real control loop, stepped in lockstep (no
real time): what ``delta-companion bench touch --lockstep`` measures.

One process steps the world (vehicle in wind, the flight controller holding position and
sending its streams and the mocap pose over a real UDP socket, its epoch stamps on a wall
clock that follows the simulated one as ``hold_lockstep``'s do, the servo chain with each
servo's motor, inertia and friction drawn (``sitl.servos.model.draw_motor_params``) and its
torque law and Present Current noise, a wall drawn per seed
(``sitl.bench.touch.draw_wall``: stiffness, damping, friction) and placed ``wall_m`` north of
the plate where the hold is taken) and, every other physics step (250 Hz), the companion's
:class:`~companion.control.loop.ControlLoop` as ``companion.service.build_loop`` builds it
(the pose source's samples through its estimator, the autopilot link on the same clock), its
servos read and written in-process (:class:`InProcessServos`: the registers a sync read
returns, a latched alarm raised as the driver raises it). Everything runs on the world's
clock, so the figures do not depend on the machine's load; what it leaves out is the time the
loop, the bus and the sockets take.

Three ways per seed, in the same run, each on a fresh world of that seed (the demo's
controllers, ``sitl.demo.touch``):

- ``ours``: ARM_TOUCH north at the set force (``loop.commands.touch``), controller ``ours``;
- ``thesis`` (the thesis's way, a position-controlled arm): controller ``thesis``, the world
  goal walked north at the touch's approach speed to F_set / ``NOMINAL_K_N_M`` behind the
  wall (its place known, its stiffness not), held there for the press's time;
- ``off``: compensation off: the same walk as a base-frame goal (HOLD_BODY).

Figures (the truth's normal force at the plate, as ``demo --scenarios touch`` names them):
``detect_latency_ms`` (the companion's contact after the truth's first touch; ``ours`` only),
``force_rmse_n`` and ``force_mean_n`` over the press after ``SETTLE_S`` of contact,
``force_peak_n`` over the whole contact, ``slip_rmse_m`` (the plate's motion along the wall
from where it first touched), ``estimate_rmse_n`` (``ours``: the estimate against the truth in
contact, and untouched while approaching). A fault run (``FAULTS``, injected ``FAULT_AFTER_S``
into the contact as the world process takes it: ``sitl.world.World.apply_fault_param``):
``force_below_0p5_n_after_ms`` from the first physics step that runs with the fault,
``peak_n`` from then on, ``retracted``.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from companion.control.arm_api import ArmMode, Flags, GoalFrame
from companion.control.touch import TouchPhase, TouchSettings
from drivers.dynamixel.arm import ArmState
from drivers.dynamixel.bus import HardwareAlarmError
from drivers.dynamixel.control_table import (
    CURRENT_UNIT_A,
    RAD_PER_TICK,
    VELOCITY_UNIT_RAD_S,
    HardwareError,
)

__all__ = ["FAULTS", "NOMINAL_K_N_M", "SETTLE_S", "WAYS", "InProcessServos", "press_lockstep"]

WAYS = ("ours", "thesis", "off")
_OUT_OF_REACH = int(Flags.CLAMPED_WORKSPACE | Flags.JOINT_LIMITED)
FAULTS = ("force_limit", "pose_stale", "link_lost", "servo_alarm", "out_of_reach")
FAULT_AFTER_S = 1.0  # into the contact
FAULT_LIMIT_N = 1.0  # force_limit: the limit lowered below the set force
FAULT_SCORED_S = 1.5  # a fault's figures over this long after it
PUSH_N = -8.0  # out_of_reach: a steady push on the drone, N north (south: from the wall)

NOMINAL_K_N_M = 3000.0  # the position baselines' guess of the wall's stiffness
APPROACH_M_S = TouchSettings().approach_speed_m_s  # the baselines walk their goal as fast
SETTLE_S = 0.5
HOLD_AT_S = 3.0  # world time of the hold; the touch 1.5 s later
T0_S = 1000.0  # the world's clock at step 0
AUTOPILOT_RATES_HZ = {"ATTITUDE_QUATERNION": 100, "LOCAL_POSITION_NED": 50, "HIGHRES_IMU": 200}


class InProcessServos:
    """The loop's ``ServoPort`` on a simulated chain's registers, without a bus: goals
    written, position / velocity / current read back as a sync read returns them; a latched
    hardware error raised as ``HardwareAlarmError`` with the state, as the driver does."""

    def __init__(self, chain: Any, clock: Callable[[], float], ids: Sequence[int] = (1, 2, 3)):
        self.chain = chain
        self.clock = clock
        self.ids = tuple(ids)

    def start(self) -> None:
        for sid in self.ids:
            self.chain.servos[sid].write(64, b"\x01")  # Torque Enable

    def present_theta_rad(self) -> tuple[float, float, float]:
        f = self.chain.field
        a, b, c = (f(i, "present_position") * RAD_PER_TICK - math.pi for i in self.ids)
        return (a, b, c)

    def tick(self, theta_goal_rad: Sequence[float]) -> ArmState:
        for sid, a in zip(self.ids, theta_goal_rad, strict=True):
            ticks = round((float(a) + math.pi) / RAD_PER_TICK)
            self.chain.servos[sid].write(116, ticks.to_bytes(4, "little"))
        f = self.chain.field
        w = tuple(f(i, "present_velocity") * VELOCITY_UNIT_RAD_S for i in self.ids)
        c = tuple(f(i, "present_current") * CURRENT_UNIT_A for i in self.ids)
        hw = tuple(HardwareError(self.chain.servos[i].hardware_error) for i in self.ids)
        st = ArmState(self.clock(), self.present_theta_rad(), w, c, (40.0,) * 3, hw)  # type: ignore[arg-type]
        for sid, bits in zip(self.ids, hw, strict=True):
            if bits:
                raise HardwareAlarmError(sid, bits, st)
        return st

    def stop(self, policy: Any = None) -> None:
        pass


def press_lockstep(
    seed: int, *, way: str = "ours", force_n: float = 2.0, seconds: float = 2.0,
    wall_m: float = 0.025, wind: str = "light", fault: str | None = None,
    pose_source: str = "mocap", kt_nm_a: Sequence[float] | None = None,
    current_mode: bool = False,
) -> dict[str, Any]:  # fmt: skip
    """One press on a fresh world of ``seed``; its figures (module docstring). ``fault``
    (one of ``FAULTS``), injected ``FAULT_AFTER_S`` into the contact: the figures of the
    let-go instead. ``kt_nm_a``: the servos' torque constants the companion is configured
    with (``servos.torque_constant_nm_a``; None: the datasheet's). ``current_mode`` (ours):
    the press in Operating Mode 5 instead of the admittance law
    (``sitl.bench.touch_current_mode``)."""
    from companion.config import parse_config
    from companion.control.pose_source import make_estimator
    from companion.service import build_loop
    from drivers.mavlink.link import AutopilotLink, open_connection
    from sitl.autopilot.fc import FlightController
    from sitl.autopilot.flavors import FLAVORS
    from sitl.autopilot.transport import open_udp_link
    from sitl.bench.hold_lockstep import WALL_AT_T0_S
    from sitl.bench.touch import draw_wall
    from sitl.contact import parse_surface
    from sitl.harness import companion_config
    from sitl.servos import SimulatedServoChain
    from sitl.servos.current import CurrentSense
    from sitl.servos.model import draw_motor_params
    from sitl.vehicle import WIND_PRESETS, SimConfig, VehicleSim
    from sitl.world import World

    if way not in WAYS:
        raise ValueError(f"way must be one of {', '.join(WAYS)}, got {way!r}")
    sim = VehicleSim(SimConfig(seed=seed, wind=WIND_PRESETS[wind]))
    sim.start_airborne(5.0)
    now = [T0_S]

    def clock() -> float:
        return now[0]

    def wall_clock() -> float:  # the wall clock, on the simulated clock: the mocap's
        return now[0] - T0_S + WALL_AT_T0_S  # epoch stamps map onto its exposures

    flavor = FLAVORS["ardupilot"]
    fc_link = open_udp_link("companion", 0, default_streams_hz=flavor.companion_streams_hz)
    mocap_hz = 100.0 if pose_source == "mocap" else 0.0
    fc = FlightController(
        sim, [fc_link], flavor, clock=clock, boot_t_s=T0_S, mocap_hz=mocap_hz,
        wall_clock=wall_clock,
    )  # fmt: skip
    fc.mode = flavor.after_takeoff_mode
    wall = parse_surface(draw_wall(seed, wall_m))
    world = World(sim, fc, surfaces=(wall,))
    world.t0_s = T0_S
    chain = SimulatedServoChain(  # each servo's motor and friction drawn from the seed
        (1, 2, 3), load_torque_fn=world.servo_load_torques_nm, motors=draw_motor_params(seed, 3)
    )
    for sid, s in chain.servos.items():
        m = s.motor
        s.current_sense = CurrentSense.draw(
            seed, sid, kt_nm_a=m.stall_torque_nm / m.stall_current_a,
            stall_torque_nm=m.stall_torque_nm,
        )  # fmt: skip
    world.servos = chain
    url = f"udpout:127.0.0.1:{fc_link.sock.getsockname()[1]}"
    controller = "ours" if way == "ours" else way
    extra: dict[str, dict[str, Any]] = {
        "safety": {"auto_stow_on_landed": False, "auto_stow_on_disarmed": False},
        "control": {"controller": controller},
    }
    if kt_nm_a is not None:
        extra["servos"] = {"torque_constant_nm_a": [float(k) for k in kt_nm_a]}
    if pose_source == "autopilot":
        extra["autopilot.rates_hz"] = dict(AUTOPILOT_RATES_HZ)
    with tempfile.TemporaryDirectory(prefix="touch-lockstep-") as tmp:
        tables = companion_config(
            servo_port="/dev/null", autopilot_url=url, folder=Path(tmp),
            pose_source=pose_source, servo_timeout_s=0.02, mount=False, extra=extra,
        )  # fmt: skip
        cfg = parse_config(tables)
    conn = open_connection(url, source_system=1, source_component=25)
    rates = {k: v for k, v in cfg.autopilot.rates.items() if v > 0}
    link = AutopilotLink(conn, rates_hz=rates, link_timeout_s=cfg.autopilot.link_timeout_s,
                         clock=clock, wall_clock=wall_clock)  # fmt: skip
    loop = build_loop(
        cfg, InProcessServos(chain, clock), poll_samples=lambda _t: link.poll(0.0), link=link,
        estimator=make_estimator(cfg), clock=clock, pose_sync=False,
    )  # fmt: skip
    if current_mode and way == "ours":
        from sitl.bench.touch_current_mode import CurrentModePress

        CurrentModePress(chain, loop.touch, force_n)
    try:
        run = _Run(world, fc, fc_link, conn, loop, way, force_n, wall, wall_m, now, pose_source)
        return run.press(seconds, fault)
    finally:
        conn.close()
        fc_link.sock.close()


Row = tuple[float, float, float, bool, int, float, float]  # t, F, estimate, touch, phase, e, d


class _Run:
    """One world and loop stepped together, the ground station's script on the loop's
    commands."""

    def __init__(
        self, world: Any, fc: Any, fc_link: Any, conn: Any, loop: Any, way: str,
        force_n: float, wall: Any, wall_m: float, now: list[float], pose_source: str,
    ) -> None:  # fmt: skip
        self.world, self.fc, self.fc_link, self.conn, self.loop = world, fc, fc_link, conn, loop
        self.way, self.force_n, self.wall, self.wall_m, self.now = way, force_n, wall, wall_m, now
        self.pose_source = pose_source

    def step(self) -> float:
        self.world.step()
        self.now[0] = self.world.t_of_step(self.world.k)
        self.fc.handle_readable(self.fc_link)
        return self.now[0] - T0_S

    def press(self, seconds: float, fault: str | None) -> dict[str, Any]:
        from sitl.bench.touch import WORK_BASE_M

        loop, world = self.loop, self.world
        self.conn.mav.heartbeat_send(18, 8, 0, 0, 4)  # the companion speaks first
        for _ in range(5):
            self.step()
        loop.start()
        held: float | None = None
        started: float | None = None
        placed = False
        hold_ned: tuple[float, float, float] | None = None
        # the baselines' walk: from the held point to F_set / K behind the wall
        behind = self.wall.point_ned_m[0] + self.force_n / NOMINAL_K_N_M
        end_s = HOLD_AT_S + 1.5 + 0.3 + 2.0 * abs(self.wall_m) / APPROACH_M_S + seconds + 1.5
        if fault is not None:
            seconds = 30.0  # pressing until the fault
            end_s += FAULT_AFTER_S + FAULT_SCORED_S + 1.0
        rows: list[Row] = []
        modes: list[str] = []
        t = 0.0
        t_contact = t_fault = t_arrived = t_reach = None
        while t < end_s:
            t = self.step()
            if world.k % 2:
                continue
            if world.k % 500 == 0:
                self.conn.mav.heartbeat_send(18, 8, 0, 0, 4)
            loop.tick(self.now[0])
            if not placed and t >= HOLD_AT_S - 1.5:  # the work point ahead, HOLD_BODY
                placed = loop.commands.set_goal(GoalFrame.BASE, WORK_BASE_M).ok
                placed = placed and loop.commands.set_mode(ArmMode.HOLD_BODY).ok
            if placed and held is None and t >= HOLD_AT_S and loop.commands.hold_current().ok:
                held = t
                hold_ned = loop.modes.goal_world_ned_m
                # the wall wall_m north of the plate where it is held (the drone's drift in
                # the wind before the hold moved it by up to 4 cm from the drawn place)
                self._place_wall(world.true_plate_ned_m()[0] + self.wall_m)
                behind = self.wall.point_ned_m[0] + self.force_n / NOMINAL_K_N_M
            if held is not None and started is None and t >= held + 1.5:
                if self.way == "ours":
                    r = loop.commands.touch(GoalFrame.WORLD_NED, (1.0, 0.0, 0.0),
                                            force_n=self.force_n, seconds=seconds)  # fmt: skip
                    started = t if r.ok else None
                elif self.way == "off":
                    started = t if loop.commands.set_mode(ArmMode.HOLD_BODY).ok else None
                else:
                    started = t
            if started is not None and self.way != "ours" and hold_ned is not None:
                k = min(behind - hold_ned[0], APPROACH_M_S * (t - started))
                if t_arrived is None and k >= behind - hold_ned[0]:
                    t_arrived = t
                if world.k % 50 == 0 or t_arrived == t:  # a ground station's 0.2 s
                    if self.way == "thesis":
                        g = (hold_ned[0] + k, hold_ned[1], hold_ned[2])
                        loop.commands.set_goal(GoalFrame.WORLD_NED, g)
                    else:
                        x, y, z = WORK_BASE_M
                        loop.commands.set_goal(GoalFrame.BASE, (x + k, y, z))
                if t_arrived is not None and t >= t_arrived + seconds and fault is None:
                    break
            c = world.contact
            tch = loop.touch
            est = tch.press_force_n if tch.active else math.nan
            ee = world.true_plate_ned_m()
            rows.append((t, -c.force_ned_n[0], est, c.in_contact, int(tch.phase), ee[1], ee[2]))
            modes.append(loop.modes.mode.name)
            cmd = loop.last_cmd
            if (
                t_fault is not None
                and t_reach is None
                and cmd is not None
                and int(cmd.flags) & _OUT_OF_REACH
            ):
                t_reach = t  # the goal left the arm's workspace (clamped or a joint limit)
            if t_contact is None and c.in_contact:
                t_contact = t
            if (
                fault is not None
                and t_fault is None
                and t_contact
                and t >= t_contact + FAULT_AFTER_S
            ):
                t_fault = t + world.sim.dt_s  # the first physics step that runs with it
                self._inject(fault)
        if fault is not None:
            return _score_fault(rows, modes, fault, t_fault, t_reach)
        return _score(rows, self.way, self.force_n, seconds, started)

    def _place_wall(self, north_m: float) -> None:
        for cm in self.world.contact.contacts:
            p = cm.surface.point_ned_m
            cm.surface = dataclasses.replace(cm.surface, point_ned_m=(north_m, p[1], p[2]))
            self.wall = cm.surface

    def _inject(self, fault: str) -> None:
        fc, loop = self.fc, self.loop
        if fault == "force_limit":  # what a PARAM_SET of ARM_TCH_FMAX_N does
            loop.touch.set_max_force_n(FAULT_LIMIT_N)
        elif fault == "pose_stale":  # the mocap stops; the autopilot's pose messages withheld
            if self.pose_source == "mocap":
                fc.set_param("SIM_MOC_HZ", 0.0)
            else:
                fc.set_param("SIM_LINK_CUT", 2.0)
        elif fault == "link_lost":
            fc.set_param("SIM_LINK_CUT", 1.0)
        elif fault == "servo_alarm":
            self.world.apply_fault_param("SIM_SRV_ALARM", 1.0)
        elif fault == "out_of_reach":
            self.world.apply_fault_param("SIM_PUSH_N", PUSH_N)
        else:
            raise ValueError(f"fault must be one of {', '.join(FAULTS)}, got {fault!r}")


def _rms(xs: list[float]) -> float:
    return math.sqrt(statistics.fmean(x * x for x in xs)) if xs else math.nan


def _score_fault(
    rows: list[Row], modes: list[str], kind: str, t_fault: float | None, t_reach: float | None
) -> dict[str, Any]:
    """``force_below_0p5_n_after_ms`` from the fault's first physics step, ``peak_n`` over
    ``FAULT_SCORED_S`` from it, and ``retracted``: untouched for the last half second of
    that and the arm not limp (a mode with a target: not DISABLED); ``out_of_reach_after_ms``:
    when the arm's goal first left its workspace (the push's effect), and the force below
    0.5 N after that instant. ``detect_latency_ms``: the approach's contact after the truth's
    first touch, as in ``_score``."""
    t0 = next((r[0] for r in rows if r[3]), None)  # the approach's, as in _score
    det = next((r[0] for r in rows if r[4] == TouchPhase.PRESS), None)
    lat = None if t0 is None or det is None else 1e3 * (det - t0)
    if t_fault is None:
        return {"kind": kind, "injected": False, "detect_latency_ms": lat}
    after = [r for r in rows if t_fault <= r[0] <= t_fault + FAULT_SCORED_S]
    below = next((r[0] for r in after if r[1] < 0.5), None)
    tail = [r for r in after if r[0] >= t_fault + FAULT_SCORED_S - 0.5]
    mode = modes[len([r for r in rows if r[0] <= t_fault + FAULT_SCORED_S]) - 1]
    reach: dict[str, Any] = {}
    if kind == "out_of_reach" and t_reach is not None:
        below_r = next((r[0] for r in after if r[0] >= t_reach and r[1] < 0.5), None)
        reach = {
            "out_of_reach_after_ms": 1e3 * (t_reach - t_fault),
            "force_below_0p5_n_after_out_of_reach_ms": None if below_r is None
            else 1e3 * max(0.0, below_r - t_reach),
        }  # fmt: skip
    return {
        **reach,
        "kind": kind,
        "detect_latency_ms": lat,
        "force_below_0p5_n_after_ms": None if below is None else 1000.0 * (below - t_fault),
        "peak_n": max(r[1] for r in after),
        "retracted": not any(r[3] for r in tail) and mode != "DISABLED",
        "mode": mode,
    }


def _score(
    rows: list[Row], way: str, force_n: float, seconds: float, started: float | None
) -> dict[str, Any]:
    if started is not None:  # a touch before the press began (the drone blown onto the
        rows = [r for r in rows if r[0] >= started]  # wall while holding) is not its contact
    on = [r for r in rows if r[3]]
    res: dict[str, Any] = {"contact_s": (on[-1][0] - on[0][0]) if on else 0.0}
    if not on:
        return res
    t0 = on[0][0]
    first = next(r for r in rows if r[3])
    det = next((r[0] for r in rows if r[4] == TouchPhase.PRESS), None)
    res["detect_latency_ms"] = [None if det is None or way != "ours" else 1e3 * (det - t0)]
    if det is not None and way == "ours":
        res["force_at_detect_n"] = next(r[1] for r in rows if r[0] >= det)
    t1 = t0 + seconds if way == "ours" else rows[-1][0]
    press = [r for r in rows if t0 + SETTLE_S <= r[0] <= t1 - 0.1]
    err = [r[1] - force_n for r in press]
    res["force_peak_n"] = max(r[1] for r in on)
    if err:
        res["force_err_mean_n"] = statistics.fmean(err)
        res["force_rmse_n"] = _rms(err)
        res["force_err_p95_n"] = _p95([abs(e) for e in err])
        res["slip_rmse_m"] = _rms([math.hypot(r[5] - first[5], r[6] - first[6]) for r in press])
    if way == "ours":
        inside = [r[2] - r[1] for r in press if not math.isnan(r[2])]
        free = [r[2] for r in rows if r[4] == TouchPhase.APPROACH and not r[3]]
        res["estimate_err_mean_n"] = statistics.fmean(inside) if inside else math.nan
        res["estimate_rmse_n"] = {"in_contact": _rms(inside), "free": _rms(free)}
    return res


def _p95(xs: list[float]) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(0.95 * len(s)))] if s else math.nan
