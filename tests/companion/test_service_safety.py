"""Safety behaviour of the service loop against the simulated servo chain on a real pty:
pose staleness at the timeout edge, what a restart says, reach episodes."""

import math

import pytest

from companion.control.arm_api import ArmMode, GoalFrame
from companion.control.controller import base_from_world
from companion.logs.ticklog import read_ticks
from drivers.samples import OdometrySample
from tests.companion._run_proc import refused_config
from tests.companion.test_service import _service, chain  # noqa: F401 - the fixture

Q = (1.0, 0.0, 0.0, 0.0)


class _Poses:
    """Odometry samples of a drone hovering at the origin, level, at chosen times."""

    def __init__(self) -> None:
        self.pending: list[OdometrySample] = []

    def at(self, rx_t: float, p=(0.0, 0.0, 0.0), *, age_s: float = 0.0) -> None:
        """A pose arriving at rx_t, measured age_s before."""
        self.pending.append(OdometrySample(rx_t - age_s, rx_t, p, Q, None, None, "autopilot"))

    def __call__(self, now: float) -> list[OdometrySample]:
        out = [s for s in self.pending if s.rx_t_s <= now]
        self.pending = [s for s in self.pending if s.rx_t_s > now]
        return out


def _events(tl):
    return [e["event"] for e in read_ticks(tl.path, events=True) if "event" in e]


@pytest.mark.slow
def test_poses_at_the_stale_edge_make_one_transition_not_one_per_pose(chain, tmp_path):  # noqa: F811
    """Issue 12 item 9: poses arriving right at the pose timeout flapped stale/fresh (92 log
    lines in 1.5 s); now at most a few transitions (stale, perhaps fresh again or stowed)."""
    svc, tl = _service(chain, tmp_path)
    poses = _Poses()
    svc.poll_samples = poses
    stale_s = svc.pose.stale_s
    t0, dt = 1000.0, 0.005
    t = t0
    for k in range(100):  # fresh poses at 100 Hz: hold the current point in the world
        poses.at(t0 + 0.01 * k)
    while t < t0 + 0.1:
        svc.tick(t)
        t += dt
    assert svc.commands.hold_current().ok
    assert svc.modes.mode == ArmMode.HOLD_WORLD
    # from now on poses at 100 Hz whose age on arrival is about the timeout (± 4 ms)
    for k in range(160):
        poses.at(t + 0.01 * k, age_s=stale_s - 0.004 * (-1) ** k)
    t_end = t + 1.5
    while t < t_end:
        svc.tick(t)
        t += dt
    svc.close()
    pose_lines = [e for e in _events(tl) if "pose stale" in e or "pose fresh" in e]
    assert 1 <= len(pose_lines) <= 3, pose_lines
    assert all(math.isfinite(c) for c in svc.ctl_state.theta_rad)


class _Component:
    """What the service tells the ground station (the MAVLink component's STATUSTEXTs)."""

    def __init__(self) -> None:
        self.texts: list[str] = []

    def statustext(self, text: str) -> None:
        self.texts.append(text)

    def service(self, now: float) -> None:
        pass


def test_first_statustext_says_a_restart_does_not_restore_the_mode(chain, tmp_path):  # noqa: F811
    """Issue 12 item 10: a restart forgets a hold (it comes up STOWED: safe) and says so."""
    svc, _ = _service(chain, tmp_path)
    svc.component = comp = _Component()
    svc.tick(1000.0)
    svc.close()
    assert svc.modes.mode == ArmMode.STOWED
    assert comp.texts and "STOWED" in comp.texts[0] and "restart" in comp.texts[0]


@pytest.mark.slow
def test_goal_leaving_the_workspace_is_clamped_told_once_and_resumed_exactly(chain, tmp_path):  # noqa: F811
    """Issue 14, at the edge: a scripted drift of the drone takes the held world point out
    of the workspace and back; the goal is clamped to the nearest reachable point, the
    ground station told once (STATUSTEXT, and ArmFault.IK_INFEASIBLE in the state while
    clamped), and the hold follows the goal again the tick it is back in reach."""
    from companion import kin
    from companion.control.arm_api import ArmFault
    from companion.control.controller import Flags

    svc, tl = _service(chain, tmp_path)
    svc.component = comp = _Component()
    poses = _Poses()
    svc.poll_samples = poses
    t0, dt = 1000.0, 0.005
    T, D = 1.6, 1.4  # the drift: 0.35 m north and back in T s (≤ 0.7 m/s), from t0 + D
    for k in range(int((D + T + 0.8) / dt) + 1):  # a pose every tick: a smooth goal
        tk = t0 + dt * k
        x = 0.35 * math.sin(math.pi * (tk - t0 - D) / T) ** 2 if D <= tk - t0 <= D + T else 0.0
        poses.at(tk - 1e-6, (x, 0.0, 0.0))
    t = t0
    while t < t0 + 0.1:
        svc.tick(t)
        t += dt
    assert svc.commands.hold_current().ok  # from STOWED: at the working pose
    g = svc.modes.goal_world_ned_m
    rows = []  # (in reach, clamped flag, goal, limited, clamped point, IK_INFEASIBLE reported)
    while t < t0 + D + T + 0.8:
        cmd = svc.tick(t)
        t += dt
        if svc.modes.mode != ArmMode.HOLD_WORLD or cmd is None or t < t0 + D:
            continue
        goal = cmd.goal_base_m
        th = None
        if kin.workspace_margin_m(kin_g := svc.geometry, goal) >= svc.ctl.workspace_margin_m:
            try:
                th = kin.ik_least_travel(kin_g, goal)
            except kin.KinematicsError:
                th = None
        in_reach = th is not None and all(
            svc.ctl.joint_min_rad <= a <= svc.ctl.joint_max_rad for a in th
        )
        reported = bool(svc.commands.state().faults & ArmFault.IK_INFEASIBLE)
        flagged = bool(cmd.flags & (Flags.CLAMPED_WORKSPACE | Flags.JOINT_LIMITED))
        rows.append((in_reach, flagged, goal, cmd.limited_base_m, cmd.clamped_base_m, reported))
    svc.close()
    # the held point does not move with the drift (a refinement of the capture from these
    # exact poses would move it by rounding only)
    assert math.dist(svc.modes.goal_world_ned_m, g) < 1e-9
    out = [r for r in rows if not r[0]]
    assert len(out) > 20, "the drift must leave the workspace"
    # out of reach: clamped and reported, the plate at the nearest reachable point
    assert all(r[1] and r[5] for r in out)
    assert all(kin.workspace_margin_m(svc.geometry, r[4]) >= 0.0 for r in out)
    # the tick the goal is back in reach it is no longer clamped (the flag clears): the
    # target is the goal itself again; the motion limiter catches up with it (the goal came
    # back at 0.5 m/s) and once it is steady, the plate is exactly on it
    back = [i for i in range(1, len(rows)) if rows[i][0] and not rows[i - 1][0]]
    assert back
    for i in back:
        assert not rows[i][1] and not rows[i][5]
        assert math.dist(rows[i][4], rows[i][2]) < 1e-9
    assert all(r[0] and not r[1] and not r[5] for r in rows[back[-1] :])
    assert all(math.dist(r[3], r[2]) < 1e-6 for r in rows[-40:])
    told = [x for x in comp.texts if "out of reach" in x]
    assert len(told) == 1, comp.texts
    assert any("back in reach" in e for e in _events(tl))


@pytest.mark.slow
def test_a_geometry_that_cannot_reach_the_stow_pose_is_refused_at_load(chain, tmp_path):  # noqa: F811
    """Issue 12 item 7 (geometry): L 0.02, l 0.03 passed validation and wrote 60 packets to
    the servos; now exit 2, the field named, not a byte to the servos."""
    err = refused_config(
        tmp_path,
        f'[servos]\nport = "{chain.port}"\n'
        "[geometry]\nL_m = 0.02\nl_m = 0.03\nR_m = 0.0844\nr_m = 0.038\n",
    )
    assert "control.stow_position_m" in err and "not reachable" in err
    assert "control.working_pose_m" in err
    assert chain.packets_served == 0


def _hover(svc, poses, t0, duration_s, dt=0.005):
    """Fresh poses at 100 Hz (drone at the origin) and ticks for duration_s from t0."""
    for k in range(int(duration_s / 0.01) + 1):
        poses.at(t0 + 0.01 * k)
    t = t0
    while t < t0 + duration_s:
        svc.tick(t)
        t += dt
    return t


@pytest.mark.slow
def test_hold_world_from_stowed_moves_to_the_working_pose_first(chain, tmp_path):  # noqa: F811
    """Issue 12 item 1: hold-world entered from STOWED took the stow point, near the top of
    the workspace; now it moves to the working pose (default: the workspace centre) and
    holds the world point there, and the ACK says so."""
    from kinematics.workspace import deepest_axis_point

    svc, _ = _service(chain, tmp_path)
    poses = _Poses()
    svc.poll_samples = poses
    t = _hover(svc, poses, 1000.0, 0.1)
    assert svc.modes.mode == ArmMode.STOWED
    r = svc.commands.set_mode(ArmMode.HOLD_WORLD)
    assert r.ok and "working pose" in r.reason, r
    t = _hover(svc, poses, t, 2.5)
    svc.close()
    centre = deepest_axis_point(svc.geometry)
    assert svc.modes.mode == ArmMode.HOLD_WORLD
    assert math.dist(svc.fk_base, centre) < 0.01, svc.fk_base
    assert math.dist(svc.last_cmd.goal_base_m, centre) < 1e-6


@pytest.mark.slow
@pytest.mark.parametrize("then", ["shutdown", "pose_lost"])
def test_a_hold_drifting_into_the_base_plane_then_stows(chain, tmp_path, then):  # noqa: F811
    """Issue 12 item 1, as seen in flight: a held world point drifting toward the base
    plane, off axis, froze the controller (IK_FAILED every tick) through the automatic and
    the shutdown stow. Now the arm keeps moving, and the stow on shutdown, or on pose loss,
    completes."""
    import dataclasses

    from companion import kin

    svc, _ = _service(chain, tmp_path)
    svc.modes.s = dataclasses.replace(svc.modes.s, stow_after_stale_s=0.3)
    poses = _Poses()
    svc.poll_samples = poses
    dt = 0.005
    t = _hover(svc, poses, 1000.0, 0.1)
    assert svc.commands.hold_current().ok
    t = _hover(svc, poses, t, 1.4)  # at the working pose
    g0 = svc.last_cmd.goal_base_m
    end = (-0.044, -0.144, -0.005)  # base frame; the base is (x, −y, −z) of FRD here
    d_ned = (-(end[0] - g0[0]), end[1] - g0[1], end[2] - g0[2])
    n = 100  # the drift, in 100 ticks as in the flight
    for k in range(n + (200 if then == "shutdown" else 60)):  # pose_lost: no more poses
        a = min(1.0, (k + 1) / n)
        poses.at(t + k * dt - 1e-6, (a * d_ned[0], a * d_ned[1], a * d_ned[2]))
    for _ in range(n + 60):
        svc.tick(t)
        t += dt
    if then == "shutdown":
        svc.request_stop()
    stow = svc.cfg.control.stow_position_m

    def stowed() -> bool:
        if then == "shutdown":
            return svc.modes.shutdown_complete(svc.fk_base)
        return (  # the move ended on the stow point, and the arm is there
            svc.modes.mode == ArmMode.STOWED
            and math.dist(svc.last_cmd.goal_base_m, stow) < 1e-9
            and math.dist(svc.fk_base, stow) < 0.01
        )

    for _ in range(int(4.0 / dt)):
        if stowed():
            break
        svc.tick(t)
        t += dt
    svc.close()
    assert stowed()
    assert svc.modes.mode == ArmMode.STOWED
    assert math.dist(svc.fk_base, svc.cfg.control.stow_position_m) < 0.015
    assert kin.workspace_margin_m(svc.geometry, svc.ctl_state.p_m) >= 0.0


@pytest.mark.slow
def test_the_hold_point_is_refined_once_from_both_sides_of_the_capture(chain, tmp_path):  # noqa: F811
    """Issue 14: HOLD_CURRENT captures the point from the estimates before it; 0.13 s later the
    loop refits it from the estimates on both sides, moves the held point by that sub-mm
    refinement without leaving HOLD_WORLD, and logs it. Noisy poses (0.3 mm) of a still drone
    at the origin: the refined point is closer to the truth than one noisy capture can be."""
    import numpy as np

    from companion.control.controller import world_from_base

    svc, tl = _service(chain, tmp_path, with_filter=True)
    poses = _Poses()
    svc.poll_samples = poses
    rng = np.random.default_rng(7)
    t0, dt = 1000.0, 0.005
    for k in range(300):
        poses.at(t0 + 0.01 * k, tuple(rng.normal(0.0, 0.0003, 3)))
    t = t0
    while t < t0 + 1.0:
        svc.tick(t)
        t += dt
    assert svc.commands.hold_current().ok
    captured = svc.modes.goal_world_ned_m
    p_base = svc.working_pose_m  # from STOWED the hold is taken at the working pose
    while t < t0 + 1.5:
        svc.tick(t)
        t += dt
    svc.close()
    assert svc.modes.mode == ArmMode.HOLD_WORLD
    refined = svc.modes.goal_world_ned_m
    assert refined != captured, [e for e in _events(tl) if "hold" in e]
    assert math.dist(refined, captured) < 0.002
    truth = world_from_base(
        p_base, _still_pose(), svc.ctl.base_position_frd_m, svc.ctl.q_frd_from_base
    )
    assert math.dist(refined, truth) < 0.0003  # 40 estimates of 0.3 mm-noisy poses
    assert sum("hold point refined" in e for e in _events(tl)) == 1


@pytest.mark.slow
def test_the_hold_point_is_where_the_plate_is_on_the_first_tick_that_holds_it(chain, tmp_path):  # noqa: F811
    """Issue 14: HOLD_CURRENT is handled at the end of a tick; the hold begins on the next one.
    In a drone drifting at 0.2 m/s the plate moves 1 mm between them: the held point (after the
    refinement) is the plate's world point at the first HOLD_WORLD tick's pose time, not at
    the pose time of the tick that handled the command."""
    from companion.control.controller import BodyPose, world_from_base

    v = 0.2
    svc, tl = _service(chain, tmp_path, with_filter=True)
    poses = _Poses()
    svc.poll_samples = poses
    t0, dt = 1000.0, 0.005
    for k in range(300):  # a level drone drifting north at v, 100 Hz
        poses.at(t0 + 0.01 * k, (v * 0.01 * k, 0.0, 0.0))
    t = t0
    while t < t0 + 1.0:
        svc.tick(t)
        t += dt
    t_handled = svc.body_pose.t_s  # the pose time of the tick that handles the command
    assert svc.commands.hold_current().ok
    p_base = svc.working_pose_m  # from STOWED the hold is taken at the working pose
    while t < t0 + 1.5:
        svc.tick(t)
        t += dt
    svc.close()
    assert sum("hold point refined" in e for e in _events(tl)) == 1, _events(tl)
    first = next(k for k in read_ticks(tl.path) if k.get("mode") == "HOLD_WORLD")
    assert first["pose_t"] - t_handled > 0.004  # a tick later

    def point(t_s: float):
        pose = BodyPose(t_s, (v * (t_s - t0), 0.0, 0.0), Q)
        return world_from_base(p_base, pose, svc.ctl.base_position_frd_m, svc.ctl.q_frd_from_base)

    held = svc.modes.goal_world_ned_m
    assert math.dist(held, point(first["pose_t"])) < 0.0001, (held, point(first["pose_t"]))
    assert math.dist(held, point(t_handled)) > 0.0008


def test_hold_current_takes_the_servos_encoders_into_account(chain, tmp_path):  # noqa: F811
    """With the load feed-forward (ours), the held base point is where the servos stand: where
    the encoders agree with the reference angles (within half a tick), midway between the
    reference and the tick's edge on the side each servo last came from (servos stop short of
    their reference against friction); else the encoder's reading (its tick's centre).
    Without it (the thesis's way), the commanded target."""
    from companion import kin

    tick = 2 * math.pi / 4096
    for controller in ("ours", "thesis"):
        svc, _ = _service(chain, tmp_path / controller, controller=controller)
        poses = _Poses()
        svc.poll_samples = poses
        t0, dt = 1000.0, 0.005
        for k in range(100):
            poses.at(t0 + 0.01 * k)
        assert svc.commands.set_goal(GoalFrame.BASE, (0.0, 0.0, -0.24)).ok
        assert svc.commands.set_mode(ArmMode.HOLD_BODY).ok
        t = t0
        while t < t0 + 0.4:
            svc.tick(t)
            t += dt
        ref = svc.ctl_state.theta_rad
        target = svc.modes.last_target_m()
        came_from = list(svc.approach_sign)  # each joint's last motion, as the loop saw it
        got = {}
        for name, off in (("agrees", (0.3, -0.4, 0.0)), ("disagrees", (2.0, 0.0, -1.2))):
            svc.theta_meas = tuple(r + o * tick for r, o in zip(ref, off, strict=True))
            assert svc.commands.hold_current().ok
            got[name] = base_from_world(
                svc.modes.goal_world_ned_m,
                svc.body_pose,
                svc.ctl.base_position_frd_m,
                svc.ctl.q_frd_from_base,
            )
            assert svc.commands.set_mode(ArmMode.HOLD_BODY).ok
        svc.close()
        if controller == "thesis":
            for name in got:
                assert math.dist(got[name], target) < 1e-9, (name, got[name], target)
            continue
        assert any(came_from), came_from  # the approach moved the joints

        def short_of(r: float, o: float, c: int) -> float:  # reading r + o ticks agrees
            return 0.5 * (r + r + o * tick - math.copysign(0.5 * tick, c)) if c else r

        stands = tuple(
            short_of(r, o, c) for r, o, c in zip(ref, (0.3, -0.4, 0.0), came_from, strict=True)
        )
        assert math.dist(got["agrees"], kin.fk(svc.geometry, stands)) < 1e-6
        assert math.dist(got["agrees"], kin.fk(svc.geometry, ref)) > 1e-6
        moved = (ref[0] + 2.0 * tick, short_of(ref[1], 0.0, came_from[1]), ref[2] - 1.2 * tick)
        assert math.dist(got["disagrees"], kin.fk(svc.geometry, moved)) < 1e-6
        assert math.dist(got["disagrees"], got["agrees"]) > 1e-4


class _MocapAndImu:
    """A still, level drone at the origin as a mocap system (100 Hz, 0.3 mm and 0.05° white
    noise, 5 ms late) and the autopilot's IMU (200 Hz, 0.03 m/s² and 0.003 rad/s white
    noise, 10 ms late) report it."""

    def __init__(self, t0: float, duration_s: float, seed: int) -> None:
        import numpy as np

        from drivers.samples import ImuSample
        from estimators.common import GRAVITY_M_S2, integrate_quat

        rng = np.random.default_rng(seed)
        self.pending: list = []
        for k in range(int(duration_s * 100)):
            t = t0 + 0.01 * k
            p = tuple(rng.normal(0.0, 0.0003, 3))
            q = integrate_quat(Q, tuple(rng.normal(0.0, math.radians(0.05), 3)), 1.0)
            self.pending.append(OdometrySample(t, t + 0.005, p, q, None, None, "mocap"))
        for k in range(int(duration_s * 200)):
            t = t0 + 0.005 * k + 0.002
            f = tuple(rng.normal(0.0, 0.03, 3) + (0.0, 0.0, -GRAVITY_M_S2))
            w = tuple(rng.normal(0.0, 0.003, 3))
            self.pending.append(ImuSample(t, t + 0.01, f, w, "frd", "autopilot"))
        self.pending.sort(key=lambda s: s.rx_t_s)

    def __call__(self, now: float) -> list:
        n = sum(1 for s in self.pending if s.rx_t_s <= now)
        out, self.pending = self.pending[:n], self.pending[n:]
        return out


@pytest.mark.slow
def test_the_hold_point_is_smoothed_from_the_mocap_and_the_imu_around_it(chain, tmp_path):  # noqa: F811
    """Issue 14: half a second after the hold began the point is smoothed once more, from the
    mocap samples and the IMU of ±0.5 s around that instant (``estimators.pose_smoother``):
    100 samples rather than the 20 the first refinement fits; the hold stays in HOLD_WORLD.
    Over eight noise draws the smoothed point is 40 % nearer the truth than the refined one
    on average, and always within 0.2 mm of it."""
    from companion.control.controller import world_from_base

    refined_err, smoothed_err = [], []
    for seed in range(8):
        svc, tl = _service(chain, tmp_path / str(seed), with_filter=True, source="mocap")
        t0, dt = 1000.0, 0.005
        svc.poll_samples = _MocapAndImu(t0, 2.5, seed)
        t = t0
        while t < t0 + 1.0:
            svc.tick(t)
            t += dt
        assert svc.commands.hold_current().ok
        t_hold = t
        p_base = svc.working_pose_m  # from STOWED the hold is taken at the working pose
        truth = world_from_base(
            p_base, _still_pose(), svc.ctl.base_position_frd_m, svc.ctl.q_frd_from_base
        )
        while t < t_hold + 0.3:  # the first refinement (0.13 s), not yet the smoothing
            svc.tick(t)
            t += dt
        refined = svc.modes.goal_world_ned_m
        while t < t_hold + 0.8:
            svc.tick(t)
            t += dt
        svc.close()
        events = _events(tl)
        assert svc.modes.mode == ArmMode.HOLD_WORLD
        assert sum("hold point refined" in e for e in events) == 1, events
        assert sum("hold point smoothed" in e for e in events) == 1, events
        refined_err.append(math.dist(refined, truth))
        smoothed_err.append(math.dist(svc.modes.goal_world_ned_m, truth))
    # here: refined 0.11–0.32 mm, smoothed 0.05–0.15 mm (0.42 × on average)
    assert max(smoothed_err) < 0.0002, smoothed_err
    assert sum(smoothed_err) < 0.6 * sum(refined_err), (smoothed_err, refined_err)


def _still_pose():
    from companion.control.controller import BodyPose

    return BodyPose(0.0, (0.0, 0.0, 0.0), Q)
