"""The plate's contact with the world's surfaces, felt by the servos and by the drone.

Frames: NED (world), FRD (body), base B (the arm's, z up; ``Mount`` of ``sitl.world``). At each
servo sub-step the true plate is

    p_ned = p_body + R_nf · (o_frd + R_fb · FK(θ)),   v_ned ≈ v_body + R_nf · R_fb · J(θ) θ̇

(the drone's pose given at the world step's end and carried back to each sub-step's time by
its velocity and body rates ω: held over the step, the plate jumped at every step by the
drone's turn over it, ~0.05 mm at 0.1 rad/s, and a stiff, damped wall chattered at the step's
rate, in contact for half of each step; ``v_ned`` adds R_nf · (ω × r), r = o_frd + R_fb·FK).
Each ``ContactModel`` gives the surface's force F on the plate (NED); the servos feel it as
the torques their motors must add to hold it, τ = −Jᵀ F_B (``kinematics.statics``; virtual
work: τ·δθ + F·δP = 0 with δP = J δθ; positive τ turns a link down, as
``kinematics.dynamics``; added to the arm's own demand, the servo model's τ_load), and the
drone as the force F at the plate, averaged over the step's sub-steps: F_frd = R_nfᵀ F and the
torque r × F_frd about the body origin, r = o_frd + R_fb·P (the arm is rigid in that
direction).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from kinematics.fk import fk
from kinematics.geometry import Geometry
from kinematics.jacobian import LegVectors, solve3
from kinematics.statics import joint_torques_of_plate_force
from sitl.contact import ContactModel, Surface

__all__ = ["ArmContact", "CONTACT_TRUTH_COLUMNS", "FAR_M"]

# the plate moves at most ~1 m/s relative to the drone and the drone at ~10 m/s: 2 cm is more
# than either covers in one 2 ms world step
FAR_M = 0.02

# the truth log's columns of the contact: the surfaces' summed force on the plate (NED, N),
# the deepest penetration (m) and 1.0 while anything touches
CONTACT_TRUTH_COLUMNS: tuple[str, ...] = (
    "contact_f_n", "contact_f_e", "contact_f_d", "contact_depth_m", "in_contact",
)  # fmt: skip

Mat3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]


def _mv(m: Mat3, v: Sequence[float]) -> tuple[float, float, float]:
    return (
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    )


def _mtv(m: Mat3, v: Sequence[float]) -> tuple[float, float, float]:
    return (
        m[0][0] * v[0] + m[1][0] * v[1] + m[2][0] * v[2],
        m[0][1] * v[0] + m[1][1] * v[1] + m[2][1] * v[2],
        m[0][2] * v[0] + m[1][2] * v[1] + m[2][2] * v[2],
    )


class ArmContact:
    """The surfaces and the plate: ``begin_step`` with the drone's pose, ``joint_torques_nm``
    at every servo sub-step, ``end_step`` for the force and torque on the drone (FRD)."""

    def __init__(
        self,
        surfaces: Sequence[Surface],
        geometry: Geometry,
        offset_frd_m: Sequence[float],
        r_frd_from_base: Mat3,
    ) -> None:
        self.contacts = [ContactModel(s) for s in surfaces]
        self.geometry = geometry
        self._o = (float(offset_frd_m[0]), float(offset_frd_m[1]), float(offset_frd_m[2]))
        self._r_fb = r_frd_from_base
        self._r_nf: Mat3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
        self._p_body = (0.0, 0.0, 0.0)
        self._v_body = (0.0, 0.0, 0.0)
        self._w_frd = (0.0, 0.0, 0.0)
        self._sum_f_frd = [0.0, 0.0, 0.0]
        self._sum_t_frd = [0.0, 0.0, 0.0]
        self._n = 0
        self._step_s = 0.0  # the pose's time is the step's end; sub-step j at −(step − j·h)
        self._h_s = 0.0
        self._far = False
        self.force_ned_n: tuple[float, float, float] = (0.0, 0.0, 0.0)  # last sub-step's
        self.depth_m = 0.0
        self.in_contact = False

    def begin_step(
        self,
        p_body_ned_m: Sequence[float],
        v_body_ned_m_s: Sequence[float],
        r_ned_from_frd: Mat3,
        theta_rad: Sequence[float] | None = None,
        *,
        step_s: float = 0.0,
        substeps: int = 1,
        rates_frd_rad_s: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> None:
        """The drone's pose for this step's sub-steps. With ``theta_rad`` (the joints at the
        step's start): the plate clear of every patch by more than ``FAR_M`` skips the
        sub-steps' contact computation (the plate cannot cover that within one step).
        ``step_s`` (s) and ``substeps``: the pose is the step's end, the joints' sub-step j
        (0, 1, … in the order of ``joint_torques_nm``'s calls) starts ``step_s`` − j·``step_s``
        / ``substeps`` before it; the position is carried back by the velocity, the attitude
        by ``rates_frd_rad_s``, that long (0: held, as a caller with no steps of its own has
        it)."""
        self._p_body = (float(p_body_ned_m[0]), float(p_body_ned_m[1]), float(p_body_ned_m[2]))
        self._v_body = (
            float(v_body_ned_m_s[0]), float(v_body_ned_m_s[1]), float(v_body_ned_m_s[2])
        )  # fmt: skip
        self._r_nf = r_ned_from_frd
        self._w_frd = (float(rates_frd_rad_s[0]), float(rates_frd_rad_s[1]),
                       float(rates_frd_rad_s[2]))  # fmt: skip
        self._step_s = float(step_s)
        self._h_s = float(step_s) / max(1, int(substeps))
        self._sum_f_frd = [0.0, 0.0, 0.0]
        self._sum_t_frd = [0.0, 0.0, 0.0]
        self._n = 0
        self._far = False
        if theta_rad is not None:
            try:
                plate = self._plate_ned(fk(self.geometry, theta_rad))
            except (ValueError, ArithmeticError):
                return
            self._far = all(c.clearance_m(plate) > FAR_M for c in self.contacts)
            if self._far:
                for c in self.contacts:
                    c.far()
                self._none()

    def _plate_ned(self, p_base: Sequence[float]) -> tuple[float, float, float]:
        r = _mv(self._r_fb, p_base)
        rel = _mv(self._r_nf, (r[0] + self._o[0], r[1] + self._o[1], r[2] + self._o[2]))
        pb = self._p_body
        return (pb[0] + rel[0], pb[1] + rel[1], pb[2] + rel[2])

    def joint_torques_nm(
        self, theta_rad: Sequence[float], omega_rad_s: Sequence[float],
        since_pose_s: float | None = None,
    ) -> tuple[float, float, float]:  # fmt: skip
        """The contact's load on the joints (N·m, as ``joint_torques``) at this sub-step;
        ``since_pose_s``: its time after the pose's (s), else the counted sub-step's."""
        dt = self._n * self._h_s - self._step_s if since_pose_s is None else since_pose_s
        self._n += 1
        if self._far:
            return (0.0, 0.0, 0.0)
        try:
            p = fk(self.geometry, theta_rad)
        except (ValueError, ArithmeticError):
            self._none()
            return (0.0, 0.0, 0.0)
        r_frd = _mv(self._r_fb, p)
        r_frd = (r_frd[0] + self._o[0], r_frd[1] + self._o[1], r_frd[2] + self._o[2])
        w = self._w_frd
        wxr = (w[1] * r_frd[2] - w[2] * r_frd[1], w[2] * r_frd[0] - w[0] * r_frd[2],
               w[0] * r_frd[1] - w[1] * r_frd[0])  # fmt: skip
        # the attitude dt from the pose's: R_nf (I + [ω×] dt), to first order
        rel = _mv(self._r_nf, (r_frd[0] + wxr[0] * dt, r_frd[1] + wxr[1] * dt,
                               r_frd[2] + wxr[2] * dt))  # fmt: skip
        pb, vb = self._p_body, self._v_body
        plate = (pb[0] + vb[0] * dt + rel[0], pb[1] + vb[1] * dt + rel[1],
                 pb[2] + vb[2] * dt + rel[2])  # fmt: skip
        legs = LegVectors(self.geometry, p, theta_rad)
        try:
            pdot_b = solve3(legs.d, [legs.v[i] * omega_rad_s[i] for i in range(3)])
        except (ValueError, ArithmeticError):
            pdot_b = (0.0, 0.0, 0.0)
        rb = _mv(self._r_fb, pdot_b)
        vr = _mv(self._r_nf, (rb[0] + wxr[0], rb[1] + wxr[1], rb[2] + wxr[2]))
        vb = self._v_body
        vel = (vb[0] + vr[0], vb[1] + vr[1], vb[2] + vr[2])
        f = [0.0, 0.0, 0.0]
        depth = 0.0
        touching = False
        for c in self.contacts:
            fc = c.force_ned_n(plate, vel)
            f[0] += fc[0]
            f[1] += fc[1]
            f[2] += fc[2]
            if c.in_contact:
                touching = True
                depth = max(depth, c.depth_m)
        self.force_ned_n = (f[0], f[1], f[2])
        self.depth_m = depth
        self.in_contact = touching
        if not touching:
            return (0.0, 0.0, 0.0)
        f_frd = _mtv(self._r_nf, f)
        s, t = self._sum_f_frd, self._sum_t_frd
        for i in range(3):
            s[i] += f_frd[i]
        t[0] += r_frd[1] * f_frd[2] - r_frd[2] * f_frd[1]
        t[1] += r_frd[2] * f_frd[0] - r_frd[0] * f_frd[2]
        t[2] += r_frd[0] * f_frd[1] - r_frd[1] * f_frd[0]
        f_base = _mtv(self._r_fb, f_frd)
        try:
            tau = joint_torques_of_plate_force(self.geometry, p, theta_rad, f_base)
        except (ValueError, ArithmeticError):
            return (0.0, 0.0, 0.0)
        return tau if all(math.isfinite(v) for v in tau) else (0.0, 0.0, 0.0)

    def _none(self) -> None:
        self.force_ned_n = (0.0, 0.0, 0.0)
        self.depth_m = 0.0
        self.in_contact = False

    def end_step(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """The force (N) and torque (N·m) on the drone, FRD, averaged over the sub-steps."""
        n = max(1, self._n)
        s, t = self._sum_f_frd, self._sum_t_frd
        return (s[0] / n, s[1] / n, s[2] / n), (t[0] / n, t[1] / n, t[2] / n)

    def truth_values(self) -> list[float]:
        f = self.force_ned_n
        return [f[0], f[1], f[2], self.depth_m, 1.0 if self.in_contact else 0.0]
