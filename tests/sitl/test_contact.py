"""The simulated surface: its force law, the joints' load, the push on the drone, mode 5."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from drivers.dynamixel.control_table import RAD_PER_TICK
from kinematics.fk import fk
from kinematics.geometry import THESIS_GEOMETRY
from kinematics.ik import ik
from kinematics.jacobian import jacobian
from kinematics.statics import joint_torques_of_plate_force, plate_force_from_joint_torques
from sitl.arm_contact import CONTACT_TRUTH_COLUMNS
from sitl.contact import ContactModel, Surface, SurfaceError, parse_surface
from sitl.servos import SimulatedServoChain
from sitl.servos.current import CurrentSense, cap_motor_torque_nm, goal_current_cap_a
from sitl.vehicle import SimConfig, VehicleSim
from sitl.world import World


def test_normal_force_is_a_spring_damper_that_never_pulls() -> None:
    c = ContactModel(Surface((1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), 2000.0, 10.0, 0.5))
    assert c.force_ned_n((0.99, 0.0, 0.0), (0.0, 0.0, 0.0)) == (0.0, 0.0, 0.0)
    f = c.force_ned_n((1.002, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert f == pytest.approx((-4.0, 0.0, 0.0))
    # moving in at 0.1 m/s adds c·v; pulling out fast cannot pull the plate
    assert c.force_ned_n((1.002, 0.0, 0.0), (0.1, 0.0, 0.0))[0] == pytest.approx(-5.0)
    assert c.force_ned_n((1.002, 0.0, 0.0), (-1.0, 0.0, 0.0)) == (0.0, 0.0, 0.0)
    assert not c.in_contact


def test_friction_sticks_below_mu_fn_and_slides_at_it() -> None:
    c = ContactModel(Surface((0.0, 0.0, 0.0), (0.0, 0.0, -1.0), 1000.0, 0.0, 0.5))
    c.force_ned_n((0.0, 0.0, 0.004), (0.0, 0.0, 0.0))  # 4 N normal, anchored at the origin
    f = c.force_ned_n((0.001, 0.0, 0.004), (0.0, 0.0, 0.0))
    assert f == pytest.approx((-1.0, 0.0, -4.0))  # stuck: the tangential spring, 1 N < 2 N
    f = c.force_ned_n((0.010, 0.0, 0.004), (0.0, 0.0, 0.0))
    assert f == pytest.approx((-2.0, 0.0, -4.0))  # sliding: μ·F_n
    f = c.force_ned_n((0.011, 0.0, 0.004), (0.0, 0.0, 0.0))
    assert f[0] == pytest.approx(-2.0)  # the anchor followed the plate
    f = c.force_ned_n((0.0095, 0.0, 0.004), (0.0, 0.0, 0.0))
    assert f[0] == pytest.approx(-0.5)  # stuck again, 2 mm behind where it slid to


def test_outside_the_patch_nothing_touches() -> None:
    c = ContactModel(Surface((0.0, 0.0, 0.0), (0.0, 0.0, -1.0), 1000.0, 0.0, 0.5, radius_m=0.1))
    assert c.force_ned_n((0.2, 0.0, 0.004), (0.0, 0.0, 0.0)) == (0.0, 0.0, 0.0)
    assert c.force_ned_n((0.05, 0.0, 0.004), (0.0, 0.0, 0.0))[2] == pytest.approx(-4.0)


def test_parse_surface_presets_overrides_and_refusals() -> None:
    s = parse_surface("floor k=5000 mu=0.3 point=1,2,-3")
    assert s.normal_ned == (0.0, 0.0, -1.0) and s.stiffness_n_m == 5000.0
    assert s.point_ned_m == (1.0, 2.0, -3.0) and s.friction == 0.3
    assert parse_surface("normal=0,2,0").normal_ned == (0.0, 1.0, 0.0)
    with pytest.raises(SurfaceError, match="stiffness_n_m must be in"):
        parse_surface("wall k=1")
    with pytest.raises(SurfaceError, match="key must be one of"):
        parse_surface("wall q=3")
    with pytest.raises(SurfaceError, match="preset must be one of"):
        parse_surface("ceiling")
    with pytest.raises(SurfaceError, match="normal must be a non-zero"):
        parse_surface("normal=0,0,0")


@pytest.mark.parametrize("theta", [(0.5, 0.5, 0.5), (0.2, 0.9, 0.6), (1.0, 0.4, 0.3)])
def test_holding_torque_of_a_plate_force_is_minus_j_transpose_f(theta: tuple[float, ...]) -> None:
    p = fk(THESIS_GEOMETRY, theta)
    f = np.array([1.5, -0.7, 2.0])
    tau = joint_torques_of_plate_force(THESIS_GEOMETRY, p, theta, f)
    np.testing.assert_allclose(tau, -jacobian(THESIS_GEOMETRY, p, theta).T @ f, atol=1e-12)
    np.testing.assert_allclose(plate_force_from_joint_torques(THESIS_GEOMETRY, p, theta, tau), f)
    # virtual work by finite differences: τ·δθ + F·δP = 0
    d = np.array([1e-6, -2e-6, 1.5e-6])
    dp = np.array(fk(THESIS_GEOMETRY, tuple(np.array(theta) + d))) - np.array(p)
    assert float(np.dot(tau, d)) == pytest.approx(-float(f @ dp), rel=1e-4)


def test_current_law_inverts_and_mode_5_caps_the_torque() -> None:
    s = CurrentSense(kt_nm_a=1.2, bend=0.1, stall_torque_nm=3.0)
    for tau in (-2.5, -0.3, 0.0, 0.7, 2.9):
        assert s.torque_nm(s.current_a(tau)) == pytest.approx(tau, abs=1e-12)
    assert goal_current_cap_a(3, 100, 1193) is None
    assert goal_current_cap_a(5, -100, 1193) == pytest.approx(0.269)
    assert goal_current_cap_a(5, 1000, 50) == pytest.approx(50 * 2.69e-3)
    tau, capped = cap_motor_torque_nm(-2.0, 0.269, s)
    assert capped and s.current_a(tau) == pytest.approx(-0.269)
    assert cap_motor_torque_nm(0.1, 0.269, s) == (0.1, False)


@functools.cache
def _world_pushing(mode: int, goal_current: int) -> tuple[World, SimulatedServoChain]:
    """Hovering at 5 m, a wall 3 cm ahead of the base's axis, the plate told to go 6 cm ahead."""
    sim = VehicleSim(SimConfig(seed=3))
    sim.start_airborne(5.0)
    wall = Surface((0.03, 0.0, -5.0), (-1.0, 0.0, 0.0), 3000.0, 10.0, 0.6)
    world = World(sim, None, surfaces=(wall,))
    chain = SimulatedServoChain((1, 2, 3), load_torque_fn=world.servo_load_torques_nm)
    for sid, servo in chain.servos.items():
        servo.current_sense = CurrentSense.draw(3, sid)
    world.servos = chain
    goal = ik(THESIS_GEOMETRY, (0.06, 0.0, -0.25))
    for sid, th in zip((1, 2, 3), goal, strict=True):
        s = chain.servos[sid]
        assert s.write(11, bytes([mode])) == 0
        assert s.write(102, goal_current.to_bytes(2, "little", signed=True)) == 0
        assert s.write(64, b"\x01") == 0
        assert s.write(116, round((th + math.pi) / RAD_PER_TICK).to_bytes(4, "little")) == 0
    for _ in range(1000):  # 2 s
        world.step()
    return world, chain


def test_position_mode_pushes_hard_into_the_wall_and_the_drone_feels_it() -> None:
    world, chain = _world_pushing(3, 1193)
    assert world.contact is not None and world.contact.in_contact
    fn, fe, fd = world.contact.force_ned_n
    assert fn < -3.0  # the position loop's stiffness behind 3 cm of wall: several newtons
    # the drone is pushed back (south) by the same force through the arm
    f_frd = world.sim.body.external_force_frd_n - world.arm_reaction_force_frd_n
    assert f_frd[0] == pytest.approx(fn, rel=0.2)
    # ... at the plate, ~0.37 m below the body's origin: a nose-down pitch torque r × F
    t_frd = world.sim.body.external_torque_frd_nm - world._arm_reaction_torque_frd_nm
    plate_frd = world.mount.offset_frd_m[2] + 0.25
    assert t_frd[1] == pytest.approx(plate_frd * f_frd[0], rel=0.25)
    # Present Current carries the load: some servo reads well above its hover current
    assert max(abs(chain.field(i, "present_current")) for i in (1, 2, 3)) > 40


@pytest.mark.slow
def test_mode_5_goal_current_caps_the_push() -> None:
    world_hi, _ = _world_pushing(3, 1193)
    world_lo, chain = _world_pushing(5, 60)
    assert world_lo.contact is not None and world_hi.contact is not None
    f_lo = -world_lo.contact.force_ned_n[0]
    f_hi = -world_hi.contact.force_ned_n[0]
    assert 0.0 < f_lo < 0.6 * f_hi
    # each servo's current sits at (or under) its cap of 60 units, noise aside
    assert all(abs(chain.field(i, "present_current")) <= 60 + 10 for i in (1, 2, 3))


def test_truth_log_records_the_contact(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from companion.offline.truth import TruthLogger, read_truth

    path = tmp_path / "truth.csv"
    truth = TruthLogger.open(path, extra_columns=CONTACT_TRUTH_COLUMNS)
    sim = VehicleSim(SimConfig(seed=1))
    sim.start_airborne(5.0)
    wall = Surface((0.03, 0.0, -5.0), (-1.0, 0.0, 0.0), 3000.0, 10.0, 0.6)
    world = World(sim, None, surfaces=(wall,), truth=truth)
    chain = SimulatedServoChain((1, 2, 3), load_torque_fn=world.servo_load_torques_nm)
    world.servos = chain
    goal = ik(THESIS_GEOMETRY, (0.06, 0.0, -0.25))
    for sid, th in zip((1, 2, 3), goal, strict=True):
        s = chain.servos[sid]
        assert s.write(64, b"\x01") == 0
        assert s.write(116, round((th + math.pi) / RAD_PER_TICK).to_bytes(4, "little")) == 0
    for _ in range(500):
        world.step()
    truth.close()
    t = read_truth(path)
    assert t["in_contact"][-1] == 1.0 and t["in_contact"][0] == 0.0
    assert t["contact_f_n"][-1] < -1.0 and t["contact_depth_m"][-1] > 0.0
    # the plate in the log sits inside the wall by the logged depth
    assert t["ee_n"][-1] - 0.03 == pytest.approx(t["contact_depth_m"][-1], abs=2e-3)


def test_the_plate_follows_the_drones_turn_and_motion_between_world_steps() -> None:
    """A drone yawing at 0.5 rad/s and moving east at 0.2 m/s, the joints still: at every
    servo sub-step the plate's depth behind an east wall is the exact one at that instant
    (the pose is the step's end, carried back by the velocity and the rates), so the plate
    does not jump at the steps' boundaries (held over the step, it jumped ~0.1 mm each)."""
    from sitl.arm_contact import ArmContact
    from sitl.servos.chain import substep_count

    g = THESIS_GEOMETRY
    p_base = (0.06, 0.0, -0.24)
    th = ik(g, p_base)
    r_fb = ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, -1.0))  # base z up, FRD z down
    off = (0.0, 0.0, 0.12)
    r_frd = (p_base[0] + off[0], -p_base[1] + off[1], -p_base[2] + off[2])
    w_z, v_e, dt = 0.5, 0.2, 0.002
    n = substep_count(dt)
    assert n == 4

    def exact_east(t: float) -> float:  # yaw ψ = w_z t about FRD z (down) from north
        psi = w_z * t
        return v_e * t + math.sin(psi) * r_frd[0] + math.cos(psi) * r_frd[1]

    # the plate 1 mm behind an east-facing wall at t = 0, sweeping east as the drone turns
    wall = Surface(point_ned_m=(0.0, exact_east(0.0) - 0.001, 0.0), normal_ned=(0.0, -1.0, 0.0),
                   stiffness_n_m=3000.0, damping_n_s_m=0.0, friction=0.0, radius_m=1.0)  # fmt: skip
    contact = ArmContact([wall], g, off, r_fb)
    depths: list[tuple[float, float]] = []
    for k in range(1, 4):  # steps ending at k·dt
        psi = w_z * k * dt
        c, s = math.cos(psi), math.sin(psi)
        r_nf = ((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))
        contact.begin_step((0.0, v_e * k * dt, 0.0), (0.0, v_e, 0.0), r_nf, list(th),
                           step_s=dt, substeps=n, rates_frd_rad_s=(0.0, 0.0, w_z))  # fmt: skip
        for j in range(n):
            contact.joint_torques_nm(th, (0.0, 0.0, 0.0))
            assert contact.in_contact
            depths.append(((k - 1) * dt + j * dt / n, contact.depth_m))
    for t, depth in depths:
        want = exact_east(t) - wall.point_ned_m[1]
        assert depth == pytest.approx(want, abs=2e-7), t  # first order in ω·dt: ~1e-8 m
    steps = [b[1] - a[1] for a, b in zip(depths, depths[1:], strict=False)]
    assert max(steps) - min(steps) < 1e-7  # as even across the steps' boundaries as within
