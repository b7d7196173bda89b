"""The servo tuner on a drawn chain, stepped on a simulated clock (no real time): what
``delta-companion bench tune`` runs by default.

The same ``companion.offline.tune.Tuner`` as ``servos tune`` (its settings from the config as
``servos tune`` builds them, ``tune_cli.tune_settings``), the same ``DynamixelBus`` packets,
the same simulated chain as ``sitl servos --arm-load --draw SEED`` (each servo's figures
drawn from SEED, the thesis arm's load), but the bus is a ``sitl.servos.loopback``
transport and the tuner's clock and sleep are the chain's simulated time: the chain's
physics advances exactly as long as the tuner waits, however busy the machine. What it
leaves out is the time a transaction takes on the wire and in the host (about 0.1 ms per
exchange at 4 Mbaud; a real host's scheduling), so the verification streams keep their
5 ms period exactly.
"""

from __future__ import annotations

from typing import Any

__all__ = ["drawn_chain", "sinusoid_pwm_needed", "tune_lockstep"]

SETTLE_S = 1.0  # the chain stands this long before the tuner starts (as a started process)


def drawn_chain(draw: int | None, clock: Any) -> Any:
    """``sitl servos --arm-load --draw DRAW``'s chain (ids 1–3, XM430-W210) on ``clock``."""
    from sitl.servos import SimulatedServoChain
    from sitl.servos.arm_load import make_arm_load
    from sitl.servos.model import draw_motor_params

    motors = draw_motor_params(draw, 3, 1030) if draw is not None else None
    return SimulatedServoChain(
        (1, 2, 3), baudrate=4_000_000, model_number=1030, clock=clock.now,
        load_torque_fn=make_arm_load(), motors=motors,
    )  # fmt: skip


def tune_lockstep(
    controller: str, draw: int | None, *, rerun: bool = False, cfg: Any = None
) -> dict[str, Any]:
    """The tuner's report (as ``servos tune --json`` prints it, ``fault`` on a fault) for
    ``controller`` on the chain drawn from ``draw``. ``rerun``: the accepted gains left in
    the servos' RAM and the tuner run again on that chain without the factory verification,
    its report under ``rerun``."""
    from companion.config import Config
    from companion.offline.tune import TuneFault, Tuner
    from companion.offline.tune_cli import tune_settings
    from drivers.dynamixel.bus import DynamixelBus, DynamixelError
    from sitl.servos.loopback import LoopbackTransport, SimClock

    cfg = cfg if cfg is not None else Config()
    clock = SimClock()
    chain = drawn_chain(draw, clock)
    clock.chain = chain
    clock.sleep(SETTLE_S)

    def once(verify_factory: bool, write_ram: bool) -> dict[str, Any]:
        bus = DynamixelBus(
            LoopbackTransport(chain), baudrate=4_000_000, clock=clock.now, timeout_s=0.05
        )
        s = tune_settings(cfg, controller, verify_factory=verify_factory)
        tuner = Tuner(bus, s, clock=clock.now, sleep=clock.sleep)
        try:
            return tuner.run(write_ram=write_ram)
        except (TuneFault, DynamixelError) as e:
            return {"accepted": False, "fault": str(e), "duration_s": 0.0}

    report = once(True, rerun)
    report["attempts"] = 1
    report["lockstep"] = True
    if rerun and "fault" not in report:
        clock.sleep(0.5)
        report["rerun"] = once(False, False)
    return report


def sinusoid_pwm_needed(draw: int | None) -> list[float]:
    """Per joint, the largest PWM (of 885 at 12 V) the chain drawn from ``draw`` needs to
    follow the thesis sinusoid exactly: 885·(ω/ω₀ + τ/τ_stall), τ the arm's load
    (``kinematics.dynamics``) + the rotor's J·α + Coulomb and viscous friction, along the
    path's IK sampled every 1 ms (the servo model's own figures: what no gain can beat)."""
    import numpy as np

    from companion.control.trajectories import THESIS_SINUSOID
    from kinematics import dynamics
    from kinematics.geometry import THESIS_GEOMETRY
    from kinematics.ik import ik
    from sitl.servos.model import draw_motor_params, motor_params_for

    dt = 1e-3
    ts = np.arange(0.0, 1.0 + dt, dt)
    th = np.array([ik(THESIS_GEOMETRY, THESIS_SINUSOID.at(float(t)).p) for t in ts])
    w = np.gradient(th, dt, axis=0)
    a = np.gradient(w, dt, axis=0)
    m_arm = dynamics.Masses()
    tau = np.array(
        [dynamics.joint_torques(THESIS_GEOMETRY, m_arm, th[k], w[k], a[k]) for k in range(len(ts))]
    )
    motors = draw_motor_params(draw, 3, 1030) if draw is not None else [motor_params_for(1030)] * 3
    out = []
    for j, m in enumerate(motors):
        load = tau[:, j] + m.inertia_kg_m2 * a[:, j] + m.viscous_nm_s * w[:, j]
        load = load + np.sign(w[:, j]) * m.friction_nm
        pwm = 885.0 * (w[:, j] / m.no_load_speed_rad_s + load / m.stall_torque_nm)
        out.append(float(np.max(np.abs(pwm))))
    return out
