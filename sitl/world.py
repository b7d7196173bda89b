"""The simulated world in one process and on one clock: vehicle, autopilot, arm, IMU, truth.

Composition (``build_world``): a ``VehicleSim`` (physics at 500 Hz), the ``FlightController``
with a GCS link and a companion link, optionally the simulated servo chain (``sitl.servos``)
and the simulated IMU (``sitl.imu``) on ptys, and the truth log. ``World.step()`` advances
everything by one physics step; ``run_realtime`` paces the steps on ``time.monotonic()``,
serving the sockets (and the servo pty of a chain started with ``serve=False``) in one
``select`` while it waits, and measures how late each step was and the process's CPU.

Cost: the hot paths run on plain floats (numpy's per-call cost dominates on 3-vectors); the
arithmetic is that of the array forms they replaced (tests/sitl/_reference.py keeps those
as the tests' oracles), except that a few 3×3 products are now summed in index order, which differs
from numpy's ``@`` by an ulp (tests/sitl/test_world_fast.py pins the trajectory).

The true end effector in NED at every step is
    ee_ned = p_ned + R(q_ned_from_frd) · (mount_offset_frd + R(q_frd_from_base) · FK(θ_true)),
with the servo chain's true joint angles θ_true. The arm acts back on the vehicle twice:
its CoM shift (gravity torque r_cm × m g, in ``Multirotor``) and its inertial reaction: the
moving mass m_a (links, rods, plate: ``kinematics.dynamics.moving_mass_kg``) accelerating at
c̈ relative to the body pushes the body with F = −m_a c̈ at the moving CoM c (torque c × F),
c̈ the second difference of c(θ_true) in FRD over the physics steps, low-passed (τ 10 ms);
the rotational terms (ω × …) of the body's own motion are neglected (small rates in hover).
The joint load torques come from the effective gravity g − a_base in the base frame.
"""

from __future__ import annotations

import gc
import math
import select
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.offline.truth import TruthLogger
from kinematics.fk import fk
from kinematics.geometry import THESIS_GEOMETRY, Geometry
from kinematics.transforms import (
    BASE_POSITION_FRD_DEFAULT_M,
    Q_FRD_FROM_BASE_DEFAULT,
    multiply,
    normalize,
)
from sitl.arm_contact import CONTACT_TRUTH_COLUMNS, ArmContact
from sitl.autopilot.fc import FlightController, UdpLink
from sitl.contact import Surface
from sitl.servos.arm_load import THETA_STOP_RAD, joint_stop_torque_nm
from sitl.servos.chain import substep_count
from sitl.vehicle.arm import ArmMassModel, arm_mass_model
from sitl.vehicle.multirotor import GRAVITY_M_S2, _floats, quat_to_matrix, rotation_floats
from sitl.vehicle.sim import VehicleSim

__all__ = ["Mount", "World", "PaceStats", "run_realtime", "parse_mount", "MountError"]


class MountError(ValueError):
    """A malformed --mount value."""


@dataclass(frozen=True, slots=True)
class Mount:
    """Where the arm's base sits on the drone: origin offset in FRD (m) and q_frd_from_base."""

    offset_frd_m: tuple[float, float, float] = BASE_POSITION_FRD_DEFAULT_M
    q_frd_from_base: tuple[float, float, float, float] = Q_FRD_FROM_BASE_DEFAULT


def parse_mount(text: str) -> Mount:
    """'x,y,z' or 'x,y,z,qw,qx,qy,qz' (FRD metres, q_frd_from_base)."""
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError as exc:
        raise MountError(f"--mount must be numbers 'x,y,z[,qw,qx,qy,qz]', got {text!r}") from exc
    if len(vals) not in (3, 7) or not all(math.isfinite(v) for v in vals):
        raise MountError(f"--mount needs 3 or 7 finite numbers, got {text!r}")
    if any(abs(v) > 2.0 for v in vals[:3]):
        raise MountError(f"--mount offset must be within ±2 m, got {vals[:3]}")
    q = normalize(vals[3:]) if len(vals) == 7 else Q_FRD_FROM_BASE_DEFAULT
    return Mount((vals[0], vals[1], vals[2]), q)


@dataclass(slots=True)
class PaceStats:
    """Lateness of the physics steps versus the monotonic schedule (s)."""

    steps: int = 0
    late_sum_s: float = 0.0
    late_max_s: float = 0.0
    late_over_5ms: int = 0
    slips: int = 0
    busy_s: float = 0.0
    wall_s: float = 0.0
    cpu_s: float = 0.0
    lags: list[float] = field(default_factory=list)

    def add(self, lag_s: float) -> None:
        self.steps += 1
        self.late_sum_s += lag_s
        if lag_s > self.late_max_s:
            self.late_max_s = lag_s
        if lag_s > 0.005:
            self.late_over_5ms += 1
        if len(self.lags) < 2_000_000:
            self.lags.append(lag_s)

    def summary(self) -> dict[str, float]:
        arr = np.array(self.lags) if self.lags else np.zeros(1)
        return {
            "steps": self.steps,
            "pace_lag_mean_ms": 1e3 * float(arr.mean()),
            "pace_lag_p99_ms": 1e3 * float(np.percentile(arr, 99)),
            "pace_lag_max_ms": 1e3 * self.late_max_s,
            "late_over_5ms_fraction": self.late_over_5ms / max(1, self.steps),
            "slips": self.slips,
            "step_busy_fraction": self.busy_s / max(1e-9, self.wall_s),
            "process_cpu_fraction_of_one_core": self.cpu_s / max(1e-9, self.wall_s),
        }


class World:
    """Everything stepped together. ``servos``/``imu`` are optional plug-ins (duck-typed)."""

    def __init__(
        self,
        sim: VehicleSim,
        fc: FlightController | None,
        *,
        geometry: Geometry = THESIS_GEOMETRY,
        mount: Mount = Mount(),
        servos: Any = None,
        imu: Any = None,
        truth: TruthLogger | None = None,
        truth_every: int = 2,
        arm: ArmMassModel | None = None,
        has_arm: bool = True,
        surfaces: tuple[Surface, ...] = (),
    ) -> None:
        self.sim = sim
        self.fc = fc
        self.geometry = geometry
        self.mount = mount
        self.servos = servos
        self.imu = imu
        self.truth = truth
        self.truth_every = max(1, truth_every)
        self.has_arm = has_arm
        self.arm = arm or arm_mass_model(geometry)
        self._offset = np.array(mount.offset_frd_m)
        self._r_fb = quat_to_matrix(np.array(mount.q_frd_from_base))
        self._offset_t = tuple(float(v) for v in mount.offset_frd_m)
        self._r_fb_rows = tuple(tuple(row) for row in self._r_fb.tolist())
        self.theta_rad = np.array([0.5, 0.5, 0.5])
        self.k = 0
        self.t0_s = 0.0
        self.lag_s = 0.0
        self.ee_ned_m = np.full(3, np.nan)
        self.base_ned_m = np.zeros(3)
        self._plate_base = np.array(fk(geometry, tuple(self.theta_rad)))
        self._g_eff_base = (0.0, 0.0, -GRAVITY_M_S2)
        self._load_k = -1
        self._imu_next_t: float | None = None
        self._imu_k = 0
        self._imu_stalled = 0
        self._q_fb = np.array(mount.q_frd_from_base, dtype=float)
        self._load_nm = [0.0, 0.0, 0.0]
        self._com_prev: list[tuple[float, float, float]] = []  # moving CoM, FRD, last 2 steps
        self._acc_lp = [0.0, 0.0, 0.0]  # low-passed c̈ (FRD, m/s²)
        self.arm_reaction_force_frd_n = np.zeros(3)
        self._arm_reaction_torque_frd_nm = np.zeros(3)
        # the surfaces the plate can touch (sitl.arm_contact); None: no contact computed
        self.contact = (
            ArmContact(surfaces, geometry, self._offset_t, self._r_fb_rows) if surfaces else None
        )
        self.push_north_n = 0.0  # a fault (SIM_PUSH_N): a steady push on the drone, NED north
        cols = tuple(getattr(truth, "columns", ()))
        self._truth_contact = self.contact is not None and cols[-5:] == CONTACT_TRUTH_COLUMNS
        self._update_com()

    # ----------------------------------------------------------- arm coupling
    REACTION_TAU_S = 0.010
    MAX_REACTION_ACCEL_M_S2 = 50.0  # per axis; XM430s cannot swing the plate harder

    def _update_com(self, *, reaction: bool = False) -> None:
        """CoM shift of the arm into the vehicle; with ``reaction`` (every step while the
        servos move the arm) also the inertial reaction force/torque of the moving mass.

        Plain-float arithmetic (numpy's per-call cost dominates on 3-vectors): the products
        with the mount rotation are summed in index order, which equals numpy's ``@`` bit for
        bit when the mount is axis-aligned (the default and the demo's: entries 0, ±1) and to
        an ulp otherwise; everything else is elementwise, so identical."""
        if not self.has_arm:
            return
        m_total = self.sim.config.params.mass_kg
        try:
            com_b = self.arm.com_moving_base_m(self.theta_rad.tolist())
        except (ValueError, TypeError):
            self._com_prev.clear()  # no pose: restart the differences when it is back
            return
        b0, b1, b2 = _floats(com_b)
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._r_fb_rows
        o0, o1, o2 = self._offset_t
        c0 = o0 + (r00 * b0 + r01 * b1 + r02 * b2)
        c1 = o1 + (r10 * b0 + r11 * b1 + r12 * b2)
        c2 = o2 + (r20 * b0 + r21 * b1 + r22 * b2)
        mf, mm = self.arm.fixed_mass_kg, self.arm.moving_mass_kg
        self.sim.body.com_offset_frd_m = np.array(
            [(mf * o0 + mm * c0) / m_total, (mf * o1 + mm * c1) / m_total,
             (mf * o2 + mm * c2) / m_total]
        )  # fmt: skip
        if not reaction:
            return
        hist = self._com_prev
        com_frd = (c0, c1, c2)
        if len(hist) == 2 and math.isfinite(c0) and math.isfinite(c1) and math.isfinite(c2):
            dt = self.sim.dt_s
            k = 1.0 - math.exp(-dt / self.REACTION_TAU_S)
            m_a = mm
            h1, h0 = hist[1], hist[0]
            dt2 = dt * dt
            lp = self._acc_lp
            lim = self.MAX_REACTION_ACCEL_M_S2  # a jump of the pose is no acceleration
            for i in range(3):
                acc = (com_frd[i] - 2.0 * h1[i] + h0[i]) / dt2
                lp[i] += k * (min(lim, max(-lim, acc)) - lp[i])
            fx, fy, fz = -m_a * lp[0], -m_a * lp[1], -m_a * lp[2]
            body = self.sim.body
            body.external_force_frd_n = np.array([fx, fy, fz])
            body.external_torque_frd_nm = np.array(
                [c1 * fz - c2 * fy, c2 * fx - c0 * fz, c0 * fy - c1 * fx]
            )
            self.arm_reaction_force_frd_n = body.external_force_frd_n
            self._arm_reaction_torque_frd_nm = body.external_torque_frd_nm
            hist.pop(0)
        elif len(hist) == 2:
            hist.pop(0)
        hist.append(com_frd)

    def _apply_contact(self) -> None:
        """The surfaces' push on the plate reaches the drone through the arm: added to the
        arm's inertial reaction (``_update_com`` set it this step)."""
        assert self.contact is not None
        (fx, fy, fz), (tx, ty, tz) = self.contact.end_step()
        body = self.sim.body
        body.external_force_frd_n = self.arm_reaction_force_frd_n + (fx, fy, fz)
        body.external_torque_frd_nm = self._arm_reaction_torque_frd_nm + (tx, ty, tz)

    def effective_gravity_base_m_s2(self) -> tuple[float, float, float]:
        """g − a_base in the base frame (m/s²); a_base = the vehicle's acceleration (the
        rotational terms ω̇ × r and ω × (ω × r) of the offset mount are neglected).

        Plain floats: R(q)ᵀ v summed in index order (tests/sitl/_reference.py has the
        numpy form; they agree to an ulp, pinned by tests/sitl/test_world_fast.py)."""
        s = self.sim.body.state
        an, ae, ad = _floats(s.accel_ned_m_s2)
        gn, ge, gd = 0.0 - an, 0.0 - ae, GRAVITY_M_S2 - ad
        q00, q01, q02, q10, q11, q12, q20, q21, q22 = rotation_floats(s.q_ned_from_frd)
        fx = q00 * gn + q10 * ge + q20 * gd  # Rᵀ (g − a): the FRD components
        fy = q01 * gn + q11 * ge + q21 * gd
        fz = q02 * gn + q12 * ge + q22 * gd
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._r_fb_rows
        return (
            r00 * fx + r10 * fy + r20 * fz,
            r01 * fx + r11 * fy + r21 * fz,
            r02 * fx + r12 * fy + r22 * fz,
        )

    # Mechanical joint stops (θ, rad) of the upper links, as a stiff spring-damper: with the
    # torque off the arm falls onto them instead of through the singular stretched pose.
    MAX_LOAD_NM = 3.0

    def servo_load_torques_nm(
        self, positions_rad: Any, velocities_rad_s: Any, accelerations_rad_s2: Any
    ) -> Any:
        """The servo chain's ``load_torque_fn``: servo-frame angles (θ = angle − π)."""
        p0, p1, p2 = positions_rad
        pi = math.pi
        th0, th1, th2 = float(p0) - pi, float(p1) - pi, float(p2) - pi
        # The inverse dynamics is evaluated once per world step (the chain sub-steps at
        # 0.5 ms): the load is a 2 ms zero-order hold, the stops are evaluated every call.
        if self._load_k != self.k:
            self._load_k = self.k
            try:
                tau = self.arm.joint_torques_nm(
                    [th0, th1, th2], velocities_rad_s, accelerations_rad_s2, self._g_eff_base
                )
                # plain floats (exact): the per-substep sums below then skip numpy scalars
                self._load_nm = [v if math.isfinite(v) else 0.0 for v in map(float, tau)]
            except (ValueError, ArithmeticError):  # infeasible pose (e.g. while homing)
                self._load_nm = [0.0, 0.0, 0.0]
        t0, t1, t2 = self._load_nm
        lo, hi = THETA_STOP_RAD
        w0, w1, w2 = velocities_rad_s
        lim = self.MAX_LOAD_NM
        # joint_stop_torque_nm only where it is not zero; + 0.0 elsewhere turns −0.0 into 0.0
        # exactly as adding its zero would
        t0 += joint_stop_torque_nm(th0, w0, (lo, hi)) if (th0 > hi or th0 < lo) else 0.0
        t1 += joint_stop_torque_nm(th1, w1, (lo, hi)) if (th1 > hi or th1 < lo) else 0.0
        t2 += joint_stop_torque_nm(th2, w2, (lo, hi)) if (th2 > hi or th2 < lo) else 0.0
        if self.contact is not None:
            c0, c1, c2 = self.contact.joint_torques_nm((th0, th1, th2), velocities_rad_s)
            t0, t1, t2 = t0 + c0, t1 + c1, t2 + c2
        return [
            min(lim, max(-lim, t0)),
            min(lim, max(-lim, t1)),
            min(lim, max(-lim, t2)),
        ]

    # ----------------------------------------------------------- faults
    def apply_fault_param(self, name: str, value: float) -> dict[str, Any] | None:
        """A fault parameter the flight controller took (``FlightController.on_param``):
        SIM_SRV_ALARM (a servo id: its overload alarm latched, torque cut as the XM430's
        Shutdown does), SIM_PUSH_N (a steady push on the drone, NED north, N; with a servo
        chain), SIM_LINK_CUT and SIM_MOC_HZ (the FC's own). Returns the event with the
        instant it takes effect, ``t_s``: the first physics step that runs with it (the
        world's clock, that of the truth log); None for any other parameter."""
        if name == "SIM_SRV_ALARM" and value > 0:
            inject = getattr(self.servos, "inject_hardware_alarm", None)
            if inject is None:
                return None
            try:
                inject(int(value), 0x20)  # Overload Error
            except (KeyError, ValueError):
                return None
        elif name == "SIM_PUSH_N":
            self.push_north_n = float(value)
        elif name not in ("SIM_LINK_CUT", "SIM_MOC_HZ"):
            return None
        return {"event": "fault", "name": name, "value": value, "t_s": self.t_of_step(self.k + 1)}

    # ----------------------------------------------------------- stepping
    def t_of_step(self, k: int) -> float:
        return self.t0_s + k * self.sim.dt_s

    def step(self) -> None:
        """One physics step; the state is valid at t_of_step(k + 1) afterwards."""
        sim = self.sim
        dt = sim.dt_s
        sim.step()
        self.k += 1
        t = self.t_of_step(self.k)
        if self.servos is not None:
            if self.contact is not None:
                st = sim.body.state
                r = rotation_floats(st.q_ned_from_frd)
                self.contact.begin_step(
                    _floats(st.position_ned_m), _floats(st.velocity_ned_m_s),
                    ((r[0], r[1], r[2]), (r[3], r[4], r[5]), (r[6], r[7], r[8])),
                    self.theta_rad.tolist(), step_s=dt, substeps=substep_count(dt),
                    rates_frd_rad_s=_floats(st.rates_frd_rad_s),
                )  # fmt: skip
            self.servos.step(dt)
            try:
                pos = self.servos.true_positions_rad()
                self.theta_rad = np.array([pos[0], pos[1], pos[2]]) - math.pi
            except (ValueError, TypeError):
                pass
        if self.imu is not None:
            self._feed_imu(t)
        if self.servos is not None:
            self._update_com(reaction=True)
            if self.contact is not None:
                self._apply_contact()
            if self.push_north_n:
                r = rotation_floats(sim.body.state.q_ned_from_frd)  # NED ← FRD, row-major
                p = self.push_north_n
                sim.body.external_force_frd_n = sim.body.external_force_frd_n + (
                    p * r[0],
                    p * r[1],
                    p * r[2],
                )
        elif self.k % 10 == 0:
            self._update_com()
        self._g_eff_base = self.effective_gravity_base_m_s2()
        if self.fc is not None:
            self.fc.tick(t)
        if self.truth is not None and self.k % self.truth_every == 0:
            self._log(t)

    def _feed_imu(self, t: float) -> None:
        """Feed the simulated IMU (mounted at the base origin, frame = base, as the companion's
        default q_base_from_imu = identity) at its nominal sample times; the truth is that of
        the nearest physics step (≤ 1 ms away). Lever-arm terms are neglected."""
        imu = self.imu
        if self._imu_next_t is None:
            self._imu_next_t = t
        if t + 0.5 * self.sim.dt_s < self._imu_next_t:
            return
        s = self.sim.body.state
        r_bf = self._r_fb.T
        f = r_bf @ s.specific_force_frd_m_s2
        w = r_bf @ s.rates_frd_rad_s
        q = np.array(multiply(s.q_ned_from_frd, self._q_fb))
        while self._imu_next_t <= t + 0.5 * self.sim.dt_s:
            self._imu_k += 1
            # Nobody reading the pty (its buffer stays full, no byte goes out): feed only
            # every 25th sample until bytes flow again, to spare the CPU.
            idle = self._imu_stalled > 40
            if not idle or self._imu_k % 25 == 0:
                before = getattr(imu, "bytes_written", 0)
                try:
                    imu.feed(self._imu_next_t, f, w, q)
                except OSError:  # the reader went away: keep flying
                    pass
                if getattr(imu, "bytes_written", 1) == before:
                    self._imu_stalled += 1
                else:
                    self._imu_stalled = 0
            self._imu_next_t += 1.0 / float(imu.rate_hz)

    def _ee(self) -> None:
        """Base origin and true plate in NED for the truth log (plain floats: R(q) v summed
        in index order, an ulp from numpy's ``@``; the log keeps 7 digits)."""
        s = self.sim.body.state
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotation_floats(s.q_ned_from_frd)
        pn, pe, pd = _floats(s.position_ned_m)
        o0, o1, o2 = self._offset_t
        bn = pn + (r00 * o0 + r01 * o1 + r02 * o2)
        be = pe + (r10 * o0 + r11 * o1 + r12 * o2)
        bd = pd + (r20 * o0 + r21 * o1 + r22 * o2)
        self.base_ned_m = np.array([bn, be, bd])
        if not self.has_arm:
            self.ee_ned_m = np.full(3, np.nan)
            return
        try:
            plate = fk(self.geometry, self.theta_rad.tolist())
        except (ValueError, TypeError):
            self.ee_ned_m = np.full(3, np.nan)
            return
        self._plate_base = np.array(plate)
        x0, x1, x2 = _floats(plate)
        (f00, f01, f02), (f10, f11, f12), (f20, f21, f22) = self._r_fb_rows
        v0 = f00 * x0 + f01 * x1 + f02 * x2
        v1 = f10 * x0 + f11 * x1 + f12 * x2
        v2 = f20 * x0 + f21 * x1 + f22 * x2
        self.ee_ned_m = np.array(
            [bn + (r00 * v0 + r01 * v1 + r02 * v2), be + (r10 * v0 + r11 * v1 + r12 * v2),
             bd + (r20 * v0 + r21 * v1 + r22 * v2)]
        )  # fmt: skip

    def true_plate_ned_m(self) -> tuple[float, float, float]:
        """The true plate (NED, m) now, as the truth log writes it."""
        self._ee()
        e = self.ee_ned_m
        return (float(e[0]), float(e[1]), float(e[2]))

    def _log(self, t: float) -> None:
        assert self.truth is not None
        s = self.sim.body.state
        e = self.sim.estimate
        self._ee()
        th = self.theta_rad if self.has_arm else np.full(3, np.nan)
        w = self.sim.wind.wind_ned_m_s
        f = _floats  # plain floats format faster than numpy scalars (the same text)
        self.truth.write(
            [t, *f(s.position_ned_m), *f(s.velocity_ned_m_s), *f(s.q_ned_from_frd),
             *f(self.base_ned_m), *f(self.ee_ned_m), *f(th), *f(e.position_ned_m),
             *f(e.q_ned_from_frd), *f(w), self.lag_s,
             *(self.contact.truth_values() if self._truth_contact else ())]
        )  # fmt: skip


def run_realtime(
    world: World,
    links: list[UdpLink],
    *,
    duration_s: float | None = None,
    clock: Callable[[], float] = time.monotonic,
    stop: Callable[[], bool] = lambda: False,
    extra_fds: list[tuple[Any, Callable[[], None]]] | None = None,
    max_lag_s: float = 1.0,
) -> PaceStats:
    """Step the world in real time until duration_s, stop() or SIGINT/SIGTERM.

    Waiting happens in ``select`` on the link sockets (and extra fds with their handlers), so
    incoming MAVLink is served between steps. A step that is late is computed at once (catch
    up); if the world falls more than max_lag_s behind, the schedule slips (counted).
    """
    stats = PaceStats()
    stopping = {"flag": False}

    def _on_signal(_signum: int, _frame: Any) -> None:
        stopping["flag"] = True

    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            old[sig] = signal.signal(sig, _on_signal)
        except ValueError:  # not the main thread
            pass
    fds: dict[Any, Callable[[], None]] = {}
    fc = world.fc
    for link in links:
        fds[link.sock] = _reader(fc, link)
    for fd, fn in extra_fds or []:
        fds[fd] = fn
    rlist = list(fds)
    # A servo chain started with serve=False is served here, in the same select: no
    # server thread, no GIL hand-over per packet; its replies go out at their wire times.
    chain = world.servos if getattr(world.servos, "serves_in_caller", False) else None
    dt = world.sim.dt_s
    # Everything built so far (modules, the world) lives as long as the process: out of
    # the cyclic collector's sight, its rare full passes stay short (no pace-lag spike).
    gc.freeze()
    start = clock()
    cpu0 = time.process_time()
    world.t0_s = start - world.k * dt
    end = None if duration_s is None else start + duration_s
    busy = 0.0
    select_ = select.select

    def wait(until: float, now: float) -> float:
        """Serve the fds until the monotonic time ``until`` (once, without waiting, if it
        has passed); returns the time after."""
        while True:
            wake = until
            ready = rlist
            cfd = None
            if chain is not None:
                due = chain.next_write_s()
                if due is not None and due < wake:
                    wake = due
                cfd = chain.fileno()
                if cfd is not None:
                    ready = [*rlist, cfd]
            r, _, _ = select_(ready, [], [], max(0.0, wake - now))
            for fd in r:
                if chain is not None and fd is cfd:
                    chain.serve_readable()
                else:
                    fds[fd]()
            now = clock()
            if chain is not None:
                chain.write_due(now)
            if now >= until:
                return now

    try:
        while not stopping["flag"] and not stop():
            target = world.t_of_step(world.k + 1)
            if end is not None and target > end:
                break
            now = clock()
            if now < target:
                now = wait(target, now)
            elif chain is not None:
                chain.write_due(now)
            lag = now - target
            if lag > max_lag_s:
                stats.slips += 1
                world.t0_s += lag
                lag = 0.0
            world.lag_s = lag
            stats.add(lag)
            t_busy = clock()
            if lag > dt:  # behind: still serve the sockets, without waiting
                wait(t_busy, t_busy)
            world.step()
            busy += clock() - t_busy
    finally:
        gc.unfreeze()
        for sig, handler in old.items():
            signal.signal(sig, handler)
        stats.wall_s = clock() - start
        stats.busy_s = busy
        stats.cpu_s = time.process_time() - cpu0
    return stats


def _reader(fc: FlightController | None, link: UdpLink) -> Callable[[], None]:
    def read() -> None:
        if fc is not None:
            fc.handle_readable(link)
        else:  # no FC: drain and drop
            try:
                link.sock.recv(65536)
            except OSError:
                pass

    return read


# ----------------------------------------------------------------------------- plug-ins
def make_servo_chain(
    world: World,
    ids_text: str,
    baudrate: int,
    *,
    serve_in_thread: bool = True,
    draw: int | None = None,
) -> tuple[Any, str | None, str]:
    """The simulated servo chain of ``sitl.servos`` on a pty, or (None, None, why).
    ``serve_in_thread=False``: ``run_realtime`` serves its pty in its own select. ``draw``:
    each servo's figures drawn from that seed (``draw_motor_params``, the same chain as
    ``sitl servos --draw``), else the datasheet's."""
    try:
        ids = [int(v) for v in ids_text.split(",")]
    except ValueError:
        return None, None, f"bad --servo-ids {ids_text!r}"
    try:
        from sitl.servos import SimulatedServoChain
    except ImportError as exc:
        return None, None, f"no servo chain: sitl.servos not available ({exc})"

    if len(ids) != 3:
        return None, None, "the Delta arm needs exactly 3 servo ids"
    motors = None
    if draw is not None:
        from sitl.servos.model import draw_motor_params

        motors = draw_motor_params(draw, len(ids), 1030)
    chain = SimulatedServoChain(
        ids, baudrate=baudrate, model_number=1030, clock=time.monotonic,
        load_torque_fn=world.servo_load_torques_nm, motors=motors,
    )  # fmt: skip
    # Present Current with each servo's own torque law and the reading's noise
    from sitl.servos.current import CurrentSense

    seed = int(getattr(world.sim.config, "seed", 0))
    for sid, servo in chain.servos.items():
        servo.current_sense = CurrentSense.draw(
            seed, sid, kt_nm_a=servo.motor.stall_torque_nm / servo.motor.stall_current_a,
            stall_torque_nm=servo.motor.stall_torque_nm,
        )  # fmt: skip
    # the world steps its physics on the one clock
    chain.start(run_physics=False, serve=serve_in_thread)
    return chain, str(chain.port), ""


def make_imu(world: World, *, rate_hz: float = 200.0, seed: int = 0) -> tuple[Any, str | None, str]:
    """The simulated Xsens IMU of ``sitl.imu`` on a pty, fed by the world (push mode)."""
    try:
        from sitl.imu import SimulatedImu
    except ImportError as exc:
        return None, None, f"no IMU: sitl.imu not available ({exc})"
    imu = SimulatedImu(rate_hz=rate_hz, seed=seed, clock=time.monotonic)
    return imu, str(imu.port), ""
