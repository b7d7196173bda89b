"""The demo's mocap hold on the simulated physics and the real control loop, stepped in
lockstep (no real time): what ``delta-companion bench tune`` holds with by default.

One process steps the world (vehicle in wind, the flight controller holding position and
sending its streams and the mocap pose over a real UDP socket (its epoch stamps on a wall
clock that follows the simulated one, so that the link maps them onto the exposures as it
does in real time), the servo chain drawn from
the seed with each servo's torque law, as ``sitl world --servo-draw SEED``) every 2 ms, and
on a 5 ms grid (the service's 200 Hz) the companion's
:class:`~companion.control.loop.ControlLoop` as ``companion.service.build_loop`` builds it,
its servos driven by the service's own driver (``companion.service.servos_from_config``:
the configured gains written at start-up, one sync write and one sync read a tick) over a
``sitl.servos.loopback`` transport, the autopilot link on the same clock. The config is the
demo's (``sitl.demo.runs.run_config``: its mount, rates, the tuned gains' tables). What it
leaves out is the time the loop, the bus and the sockets take: the figures are the arm's
and the controller's, not the machine's.

The ground station's script is the demo's hold: the work point as a base goal in HOLD_BODY,
``settle_s``, HOLD_CURRENT, a second's blend, then ``duration_s`` scored. Figures, per axis
(NED, m), against where the true plate was at the first HOLD_WORLD tick (as
``sitl.demo.score.score_hold``): ``rmse_m``, ``mean_m`` (the standing offset), ``std_m``;
``disturbance_rms_m`` (the drone's base about its mean).
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["hold_lockstep"]

T0_S = 1000.0  # the world's clock at step 0
WALL_AT_T0_S = 1.7e9  # the Unix-epoch time at step 0: the mocap's stamps, as the link maps them
PERIOD_S = 0.005  # the service's 200 Hz
BLEND_S = 1.0  # after HOLD_CURRENT, as the demo scores


def hold_lockstep(
    seed: int, controller: str, *, tuned_config: dict[str, Any] | None = None,
    duration_s: float = 20.0, settle_s: float = 8.0, wind: str = "moderate",
    servo_draw: int | None = None, probe: Callable[[str, Any, Any], None] | None = None,
) -> dict[str, Any]:  # fmt: skip
    """One hold of ``controller`` (off | thesis | ours) on a fresh world of ``seed``, its
    servos drawn from ``servo_draw`` (default: ``seed``), at the factory gains or at
    ``tuned_config`` (``sitl.demo.tuning.config_extra`` of a tuner report). ``probe``
    (diagnostics: ``sitl.bench.hold_parts``) is called as ``probe(what, world, loop)`` after
    every physics step ("step") and after every tick of the loop ("tick")."""
    from companion.config import parse_config
    from companion.control.arm_api import ArmMode, GoalFrame
    from companion.control.pose_source import make_estimator
    from companion.service import build_loop, servos_from_config
    from drivers.dynamixel.bus import DynamixelBus
    from drivers.mavlink.link import AutopilotLink, open_connection
    from kinematics.fk import fk_or_none
    from sitl.autopilot.fc import FlightController
    from sitl.autopilot.flavors import FLAVORS
    from sitl.autopilot.transport import open_udp_link
    from sitl.demo.runs import OFF_POSE_SOURCE, RunSpec, run_config
    from sitl.harness import MOUNT_FRD_M, Q_FRD_FROM_BASE, WORK_POINT_BASE_M
    from sitl.servos import SimulatedServoChain
    from sitl.servos.current import CurrentSense
    from sitl.servos.loopback import LoopbackTransport, SimClock
    from sitl.servos.model import draw_motor_params
    from sitl.vehicle import WIND_PRESETS, SimConfig, VehicleSim
    from sitl.world import Mount, World

    draw = seed if servo_draw is None else servo_draw
    pose_source = OFF_POSE_SOURCE if controller == "off" else "mocap"
    sim = VehicleSim(SimConfig(seed=seed, wind=WIND_PRESETS[wind]))
    sim.start_airborne(5.0)
    clock = SimClock(t0_s=T0_S)

    def wall_clock() -> float:  # the wall clock, on the simulated clock: the mocap's
        return clock.now() - T0_S + WALL_AT_T0_S  # epoch stamps map onto its exposures

    flavor = FLAVORS["ardupilot"]
    fc_link = open_udp_link("companion", 0, default_streams_hz=flavor.companion_streams_hz)
    fc = FlightController(
        sim, [fc_link], flavor, clock=clock.now, boot_t_s=T0_S,
        mocap_hz=100.0 if pose_source == "mocap" else 0.0, wall_clock=wall_clock,
    )  # fmt: skip
    fc.mode = flavor.after_takeoff_mode
    world = World(sim, fc, mount=Mount(MOUNT_FRD_M, Q_FRD_FROM_BASE))
    world.t0_s = T0_S
    chain = SimulatedServoChain(
        (1, 2, 3), model_number=1030, clock=clock.now,
        load_torque_fn=world.servo_load_torques_nm, motors=draw_motor_params(draw, 3, 1030),
    )  # fmt: skip
    for sid, s in chain.servos.items():  # as sitl.world.make_servo_chain
        s.current_sense = CurrentSense.draw(
            seed, sid, kt_nm_a=s.motor.stall_torque_nm / s.motor.stall_current_a,
            stall_torque_nm=s.motor.stall_torque_nm,
        )  # fmt: skip
    world.servos = chain
    url = f"udpout:127.0.0.1:{fc_link.sock.getsockname()[1]}"
    gains = "tuned" if tuned_config else "factory"
    spec = RunSpec("hold", controller, pose_source, duration_s, seed, wind, "ardupilot",
                   False, settle_s, servo_draw=draw, gains=gains,
                   tuned_config=json.dumps(tuned_config) if tuned_config else "")  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="hold-lockstep-") as tmp:
        cfg = parse_config(run_config(spec, {"servo_port": "/dev/null", "companion": url},
                                      Path(tmp)))  # fmt: skip
    conn = open_connection(url, source_system=1, source_component=25)
    rates = {k: v for k, v in cfg.autopilot.rates.items() if v > 0}
    link = AutopilotLink(conn, rates_hz=rates, link_timeout_s=cfg.autopilot.link_timeout_s,
                         clock=clock.now, wall_clock=wall_clock)  # fmt: skip
    bus = DynamixelBus(LoopbackTransport(chain), baudrate=cfg.servos.baud, clock=clock.now,
                       timeout_s=cfg.servos.timeout_s)  # fmt: skip
    servos = servos_from_config(cfg, bus=bus, clock=clock.now, sleep=lambda _s: None)
    loop = build_loop(
        cfg, servos, poll_samples=lambda _t: link.poll(0.0), link=link,
        estimator=make_estimator(cfg), clock=clock.now, pose_sync=False,
    )  # fmt: skip

    def step() -> float:
        world.step()
        clock.advance_to(world.t_of_step(world.k))
        fc.handle_readable(fc_link)
        if probe is not None:
            probe("step", world, loop)
        return clock.now() - T0_S

    try:
        conn.mav.heartbeat_send(18, 8, 0, 0, 4)
        for _ in range(5):
            step()
        loop.start()
        loop.commands.set_goal(GoalFrame.BASE, WORK_POINT_BASE_M)
        loop.commands.set_mode(ArmMode.HOLD_BODY)
        t_hold: float | None = None
        t_cap: float | None = None
        goal: tuple[float, float, float] | None = None
        rows: list[tuple[float, float, float, float]] = []
        base: list[tuple[float, float, float]] = []
        joints: list[tuple[Any, Any, Any]] = []  # true θ, IK of the limited goal, θ sent
        own_goal: Any = None
        capture_base: list[float] | None = None
        next_tick = 0.0
        t = 0.0
        while t_hold is None or t < t_hold + BLEND_S + duration_s:
            t = step()
            if world.k % 500 == 0:
                conn.mav.heartbeat_send(18, 8, 0, 0, 4)
            if t + 1e-9 < next_tick:
                continue
            next_tick += PERIOD_S
            loop.tick(clock.now())
            if probe is not None:
                probe("tick", world, loop)
            if t_hold is not None and t_cap is None and loop.modes.mode == ArmMode.HOLD_WORLD:
                t_cap, goal = t, world.true_plate_ned_m()  # its first HOLD_WORLD tick
            if t_hold is None and t >= settle_s:
                held_b = loop.commands._held_plate_m()  # the base point ours holds
                true_b = fk_or_none(cfg.geometry, world.theta_rad.tolist())
                if loop.commands.hold_current().ok:
                    t_hold = t
                    if held_b is not None and true_b is not None:
                        capture_base = [float(a - b) for a, b in zip(held_b, true_b, strict=True)]
            if t_hold is not None and t >= t_hold + BLEND_S:
                if loop.modes.mode != ArmMode.HOLD_WORLD:
                    raise RuntimeError(f"hold left HOLD_WORLD for {loop.modes.mode.name} at {t}")
                rows.append((t, *world.true_plate_ned_m()))
                cmd = loop.last_cmd
                if cmd is not None:
                    joints.append((world.theta_rad.copy(), cmd.theta_ref_rad, cmd.theta_goal_rad))
                own_goal = loop.modes.goal_world_ned_m
                p = sim.body.state.position_ned_m
                base.append((float(p[0]), float(p[1]), float(p[2])))
    finally:
        conn.close()
        fc_link.sock.close()
    assert goal is not None
    err = np.array([r[1:] for r in rows]) - np.array(goal)
    standing = _standing(cfg.geometry, joints)
    b = np.array(base)
    b -= b.mean(axis=0)
    return {
        "rmse_m": [float(v) for v in np.sqrt((err * err).mean(axis=0))],
        "mean_m": [float(v) for v in err.mean(axis=0)],
        "std_m": [float(v) for v in err.std(axis=0)],
        "n": len(rows),
        "disturbance_rms_m": [float(v) for v in np.sqrt((b * b).mean(axis=0))],
        "t_capture_s": t_cap,
        # the companion's own world goal against the truth at the capture (its capture's
        # error: one pose sample and FK of the measured joints), NED
        "capture_error_m": [float(a - b) for a, b in zip(own_goal, goal, strict=True)]
        if own_goal is not None
        else None,
        # of which the base-frame point's (the held joint angles' FK − the true plate's, base
        # frame; the rest is the pose's)
        "capture_base_point_error_base_m": capture_base,
        **standing,
        "lockstep": True,
        "servo_errors": int(getattr(loop, "servo_errors", 0) or 0),
    }


def _standing(geometry: Any, joints: list[tuple[Any, Any, Any]]) -> dict[str, Any]:
    """Where the servos stood against what the controller solved for: per joint the mean of
    true θ − IK of the limited goal (rad; the servos' standing error, feed-forward's job) and
    of θ sent − that IK (rad: what the feed-forward added), and the plate's mean FK(true θ) −
    FK(IK) in the base frame (m)."""
    from kinematics.fk import fk_or_none

    if not joints:
        return {}
    th = np.array([j[0] for j in joints], float)
    ref = np.array([j[1] for j in joints], float)
    sent = np.array([j[2] for j in joints], float)
    d = []
    for a, b in zip(th, ref, strict=True):
        pa, pb = fk_or_none(geometry, a), fk_or_none(geometry, b)
        if pa is not None and pb is not None:
            d.append([x - y for x, y in zip(pa, pb, strict=True)])
    plate = np.array(d) if d else np.full((1, 3), np.nan)
    return {
        "servo_standing_mean_rad": [float(v) for v in (th - ref).mean(axis=0)],
        "servo_standing_rms_rad": [float(v) for v in np.sqrt(((th - ref) ** 2).mean(axis=0))],
        "feedforward_mean_rad": [float(v) for v in (sent - ref).mean(axis=0)],
        "servo_standing_plate_mean_base_m": [float(v) for v in plate.mean(axis=0)],
        "servo_standing_plate_rms_base_m": [float(v) for v in np.sqrt((plate**2).mean(axis=0))],
    }
