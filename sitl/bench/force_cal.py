"""`servos calibrate-force` on a simulated chain stepped in lockstep (no real time).

The chain (``sitl.servos``: the thesis arm's load on a level base, each servo's torque law
and Present Current noise drawn from the seed as the touch bench draws them,
``CurrentSense.draw``) is served on a real pty; the calibrator (``companion.offline.
force_cal``) talks to it over ``DynamixelBus`` as it would to a real chain, on a clock that
advances only when it sleeps, and its sleeps step the chain's physics. Its figures do not
depend on the machine's load. The drawn truth is returned beside the report for the caller
to compare (the calibrator never sees it).
"""

from __future__ import annotations

import math
from typing import Any

__all__ = ["calibrate_lockstep", "drawn_senses"]

BAUD = 4_000_000


def drawn_senses(seed: int, motors: Any = None) -> dict[int, Any]:
    """Each servo's ``CurrentSense`` of ``seed`` (as ``sitl.bench.touch_lockstep`` and the
    world draw them), for the datasheet's motor or ``motors`` (id order)."""
    from sitl.servos.current import CurrentSense
    from sitl.servos.model import motor_params_for

    out = {}
    for k, sid in enumerate((1, 2, 3)):
        m = motors[k] if motors is not None else motor_params_for(1030)
        out[sid] = CurrentSense.draw(
            seed, sid, kt_nm_a=m.stall_torque_nm / m.stall_current_a,
            stall_torque_nm=m.stall_torque_nm,
        )  # fmt: skip
    return out


def calibrate_lockstep(
    seed: int, *, motors: Any = None, mass_kg: float = 0.0, **settings: Any
) -> tuple[dict[str, Any], dict[str, Any]]:
    """(the calibrator's report, the drawn truth per servo: ``kt_nm_a``, ``bend``)."""
    from companion.config import Config, working_pose_of
    from companion.offline.force_cal import ForceCalibrator, ForceCalSettings
    from drivers.dynamixel.bus import DynamixelBus, open_transport
    from drivers.dynamixel.control_table import XM430
    from kinematics.fk import fk_or_none
    from kinematics.statics import joint_torques_of_plate_force
    from sitl.servos.arm_load import make_arm_load
    from sitl.servos.chain import SimulatedServoChain

    now = [0.0]

    def clock() -> float:
        return now[0]

    payload = [0.0]
    arm = make_arm_load()
    geo = Config().geometry

    def load(pos: Any, vel: Any, acc: Any) -> Any:
        """The arm's load plus the known mass's weight (its inertia left out: the chain's
        explicit load coupling is unstable with 0.2 kg more at the plate; the moves that
        count are at constant speed)."""
        tau = list(arm(pos, vel, acc))
        if payload[0] > 0.0:
            th = [a - math.pi for a in pos]
            p = fk_or_none(geo, th)
            if p is not None:
                w = joint_torques_of_plate_force(geo, p, th, (0.0, 0.0, -9.81 * payload[0]))
                tau = [t + float(x) for t, x in zip(tau, w, strict=True)]
        return tau

    chain = SimulatedServoChain((1, 2, 3), clock=clock, load_torque_fn=load, motors=motors)
    senses = drawn_senses(seed, motors)
    for sid, s in chain.servos.items():
        s.current_sense = senses[sid]
        s.table[XM430.RETURN_DELAY_TIME.address] = 0  # as the service sets it (no wait)
    chain.start(run_physics=False, serve=True)

    def sleep(dt_s: float) -> None:
        step = 0.001
        while dt_s > 1e-9:
            h = min(step, dt_s)
            chain.step(h)
            now[0] += h
            dt_s -= h

    def put_mass_on(_text: str) -> None:
        payload[0] = mass_kg
        sleep(0.3)

    cfg = Config()
    bus = DynamixelBus(open_transport(str(chain.port), BAUD), baudrate=BAUD, timeout_s=0.1)
    try:
        sleep(0.2)
        s = cfg.servos
        cal = ForceCalibrator(
            bus,
            ForceCalSettings(
                ids=s.ids, zero_offset_ticks=s.zero_offset_ticks, direction=s.direction,
                geometry=cfg.geometry, work_point_m=working_pose_of(cfg.control, cfg.geometry),
                mass_kg=mass_kg, **settings,
            ),
            clock=clock, sleep=sleep, wait_for_mass=put_mass_on,
        )  # fmt: skip
        report = cal.run()
    finally:
        bus.close()
        chain.close()
    truth = {sid: {"kt_nm_a": c.kt_nm_a, "bend": c.bend} for sid, c in senses.items()}
    return report, truth
