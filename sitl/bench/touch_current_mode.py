"""The touch's press in the XM430's Current-based Position Control Mode (Operating Mode 5)
instead of the admittance law: a bench-only variant of ours for the lockstep bench
(``bench touch --lockstep --current-mode``), to measure which holds the force better.

What a companion doing it would do, done here on the simulated chain's registers:

- before the approach, Operating Mode 5 (set with the torque off, as the e-manual asks) with
  Goal Current at Current Limit: the approach runs as in position mode;
- at contact, the admittance law off and the goal moved ``DEPTH_M`` behind where the plate
  stood, at the touch's goal speed (1 cm/s); every tick, each servo's Goal Current set to
  the current of the torque that holds the set force at the plate beside the arm's own
  dynamics at the read pose,
  |τ_model + τ(F_set)| / K_t (``kinematics.dynamics``, ``kinematics.statics``, the
  companion's calibrated K_t): the position loop, its goal out of reach behind the surface,
  saturates at that cap, so the motor's torque is the set force's whatever the drone does.

The touch session's own checks (force limit, contact lost, pose stale, …) run unchanged.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from drivers.dynamixel.control_table import CURRENT_UNIT_A, XM430

__all__ = ["DEPTH_M", "CurrentModePress"]

DEPTH_M = 0.008  # the goal this far behind the plate at contact: the position loop saturates
# the caps kept this long after a let-go: lifted while the goal is still behind the surface,
# the full current drove the plate into it (5 N at once, seen)
RELEASE_S = 0.5


class CurrentModePress:
    """Wraps ``touch.update`` of a loop's touch session on ``chain`` (module docstring)."""

    def __init__(self, chain: Any, touch: Any, force_n: float) -> None:
        self.chain, self.touch, self.force_n = chain, touch, force_n
        self._pressing = False
        self._end = self._t = 0.0
        self._released: float | None = None
        self._update = touch.update
        touch.update = self.update
        for s in chain.servos.values():  # Operating Mode 5, no cap yet (torque off to set it)
            on = s.table[XM430.TORQUE_ENABLE.address]
            s.table[XM430.TORQUE_ENABLE.address] = 0
            s.table[XM430.OPERATING_MODE.address] = 5
            limit = int.from_bytes(s.table[XM430.CURRENT_LIMIT.address :][:2], "little")
            s.table[XM430.GOAL_CURRENT.address : XM430.GOAL_CURRENT.address + 2] = limit.to_bytes(
                2, "little"
            )
            s.table[XM430.TORQUE_ENABLE.address] = on

    def _caps(self, inp: Any) -> None:
        from kinematics import dynamics as kd
        from kinematics.statics import joint_torques_of_plate_force

        t = self.touch
        th, p = inp.theta_rad, inp.fk_base_m
        if th is None or p is None:
            return
        d = t._d_base
        f_wall = (-self.force_n * d[0], -self.force_n * d[1], -self.force_n * d[2])
        try:
            model = kd.joint_torques_at_pose(
                t.geometry, t.masses, p, th, inp.omega_rad_s or (0.0,) * 3, (0.0,) * 3,
                inp.gravity_base_m_s2,
            )  # fmt: skip
            ext = joint_torques_of_plate_force(t.geometry, p, th, f_wall)
        except (ValueError, ArithmeticError):
            return
        kt = t.settings.kt_nm_a
        for k, sid in enumerate((1, 2, 3)):
            units = round(abs(float(model[k]) + ext[k]) / kt[k] / CURRENT_UNIT_A)
            s = self.chain.servos[sid]
            s.write(XM430.GOAL_CURRENT.address, max(1, min(1193, units)).to_bytes(2, "little"))

    def update(self, inp: Any) -> list[str]:
        from companion.control.touch import TouchPhase

        t = self.touch
        ev = self._update(inp)
        if t.phase == TouchPhase.PRESS and not self._pressing:
            self._pressing = True
            t.settings = dataclasses.replace(t.settings, admittance_m_n_s=0.0, admittance_p_m_n=0.0)
            self._end = t._s + DEPTH_M
            self._t = inp.now_s
        if self._pressing and t.phase == TouchPhase.PRESS:
            # deeper at the touch's own goal speed: a jump would throw the plate's and the
            # legs' inertia at the surface, a blow no current cap limits
            dt, self._t = inp.now_s - self._t, inp.now_s
            t._s = t._depth = min(self._end, t._s + t.settings.max_goal_speed_m_s * dt)
            self._caps(inp)
        elif self._pressing:  # let go: the caps kept until the goal is out of the surface
            self._pressing = False
            self._released = inp.now_s
        elif self._released is not None and inp.now_s - self._released >= RELEASE_S:
            self._released = None  # no cap: the retract as in position mode
            for s in self.chain.servos.values():
                s.write(XM430.GOAL_CURRENT.address, (1193).to_bytes(2, "little"))
        return ev
