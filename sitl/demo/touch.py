"""The touch scenario's ground-station script: a press against the world's wall, then one
press per fault, each fault injected in the world (a PARAM_SET to the simulated autopilot)
a second into the press and lifted after ``FAULT_HOLD_S`` (the last left on: the run ends).

The wall: ``WALL_M`` north of the plate held ``WORK_BASE_M`` ahead of the base's axis, its
normal south, stiffness, damping and friction drawn from the seed
(``sitl.bench.touch.draw_wall``). Set force ``SET_FORCE_N``. Per controller:

- ``ours``: ARM_TOUCH north (world frame) at the set force for the press's time: the touch
  mode (``companion.control.touch``) tares, approaches, detects contact, presses, retracts;
- ``thesis``: the thesis's way, a position-controlled arm: the world goal walked north at
  the touch's approach speed (a SET_GOAL every 0.2 s) to a point ``F_set / NOMINAL_K_N_M``
  behind the wall (its place known, its stiffness guessed), held there, then back to the
  held point, which the arm reports (DEBUG_VECT ``GOAL_NED``);
- ``off``: compensation off: the same walk as a base-frame goal (base x is north while the
  drone heads north; how far, from where the drone was held), the drone's motion
  uncompensated.

The faults and the instant each takes effect in the world (the first physics step that runs
with it, printed by the world: ``sitl.world.World.apply_fault_param``):

- ``pose_stale``: the mocap stops (SIM_MOC_HZ 0; on the autopilot pose source the
  autopilot's pose messages are withheld, SIM_LINK_CUT 2): the first mocap sample not sent;
- ``link_lost``: the companion link silent both ways (SIM_LINK_CUT 1): the first step with
  nothing sent (the mocap comes over that link too);
- ``out_of_reach``: a steady push of ``PUSH_N`` south on the drone (SIM_PUSH_N), away from
  the wall, for ``FAULT_HOLD_S``: the first step pushed;
- ``servo_alarm``: servo 1's overload alarm latched (SIM_SRV_ALARM 1; its torque cut, as
  the XM430's Shutdown does): the first step with it. Last: the arm stays in FAULT.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

from companion.control.touch import TouchSettings
from sitl.bench.touch import WORK_BASE_M, draw_wall

from ..harness import GcsClient

__all__ = ["FAULTS", "SET_FORCE_N", "WALL_M", "wall_spec", "touch_script"]

WALL_M = 0.04  # the wall north of the plate held ahead of home (m): beyond the hover's wander
SET_FORCE_N = 2.0
NOMINAL_K_N_M = 3000.0  # the position baselines' guess of the wall's stiffness
APPROACH_M_S = TouchSettings().approach_speed_m_s  # the baselines walk their goal as fast
FAULTS = ("pose_stale", "link_lost", "out_of_reach", "servo_alarm")
FAULT_AFTER_S = 1.0  # pressing this long before the fault
FAULT_HOLD_S = 1.0  # the fault lasts this long; its figures are scored over it
PUSH_N = -8.0  # out_of_reach: the push on the drone, N north (south: away from the wall)
MOCAP_HZ = 100.0


def wall_spec(seed: int, wall_m: float = WALL_M) -> str:
    return draw_wall(seed, wall_m)


def _fault_param(kind: str, pose_source: str) -> tuple[str, float, float | None]:
    """(parameter, value during the fault, value after it; None: left on)."""
    if kind == "pose_stale":
        if pose_source == "mocap":
            return ("SIM_MOC_HZ", 0.0, MOCAP_HZ)
        return ("SIM_LINK_CUT", 2.0, 0.0)
    return {
        "link_lost": ("SIM_LINK_CUT", 1.0, 0.0),
        "out_of_reach": ("SIM_PUSH_N", PUSH_N, 0.0),
        "servo_alarm": ("SIM_SRV_ALARM", 1.0, None),
    }[kind]


def _held_goal_ned(gcs: GcsClient, seconds: float = 2.0) -> tuple[float, float, float] | None:
    """The world point the arm holds, NED, as it reports it (DEBUG_VECT ``GOAL_NED``)."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        gcs.pump(0.0)
        m = gcs.conn.recv_match(type="DEBUG_VECT", blocking=True, timeout=0.1)
        if m is not None and m.get_srcComponent() == gcs.tc and m.name.startswith("GOAL_NED"):
            return (float(m.x), float(m.y), float(m.z))
    return None


class _Script:
    """One controller's presses; ``marks`` what the scoring needs (monotonic s)."""

    def __init__(self, gcs: GcsClient, controller: str, pose_source: str, wall_m: float) -> None:
        from companion.control.arm_api import ArmCommand

        self.gcs = gcs
        self.c = ArmCommand
        self.controller = controller
        self.pose_source = pose_source
        self.wall_north_m = WORK_BASE_M[0] + wall_m
        self.held: tuple[float, float, float] | None = None
        self.marks: dict[str, Any] = {"approaches": [], "faults": [], "notes": []}

    def note(self, text: str) -> None:
        self.marks["notes"].append(text)

    def hold(self) -> bool:
        """The plate at the work point (HOLD_BODY), then held in the world (HOLD_CURRENT)."""
        c, g = self.c, self.gcs
        work = [1.0, 0.0, 0.0, 0.0, *WORK_BASE_M]
        if g.command_until_accepted(c.SET_GOAL, work, 10.0) != 0:
            return False
        if g.command_until_accepted(c.SET_MODE, [2.0], 5.0) != 0:  # HOLD_BODY
            return False
        g.pump(1.0)
        if g.command_until_accepted(c.HOLD_CURRENT, [], 15.0) != 0:
            return False
        g.pump(0.5)  # the blend into the compensated hold
        if self.controller != "ours":
            self.held = _held_goal_ned(g)
        return True

    # ---------------------------------------------------------------- one press
    def _walk(self, to_m: float) -> None:
        """The baselines' approach: the goal north from the held point by ``to_m`` at
        APPROACH_M_S, a SET_GOAL every 0.2 s."""
        g = self.gcs
        t0 = time.monotonic()
        while True:
            k = min(to_m, APPROACH_M_S * (time.monotonic() - t0))
            self._goal_at(k)
            if k >= to_m:
                return
            g.pump(0.2)

    def _goal_at(self, k: float) -> None:
        c, g = self.c, self.gcs
        if self.controller == "off":
            x, y, z = WORK_BASE_M
            g.command(c.SET_GOAL, [1.0, 0.0, 0.0, 0.0, x + k, y, z], timeout_s=0.3)
        elif self.held is not None:
            n, e, d = self.held
            g.command(c.SET_GOAL, [0.0, 0.0, 0.0, 0.0, n + k, e, d], timeout_s=0.3)

    def press(self, seconds: float, kind: str) -> float | None:
        """Start a press; returns when it presses (ours: the companion reported contact;
        the baselines: their goal behind the wall), None if it never did."""
        c, g = self.c, self.gcs
        t = time.monotonic()
        self.marks["approaches"].append({"kind": kind, "t_start": t})
        if self.controller == "ours":
            r = g.command_until_accepted(c.TOUCH, [1.0, 0.0, SET_FORCE_N, seconds, 1.0, 0, 0],
                                         5.0)  # fmt: skip
            if r != 0:
                self.note(f"{kind}: ARM_TOUCH answered {r}")
                return None
            return g.wait_text(("touch: contact", "touch let go", "touch ended"), 8.0)
        if self.held is None:
            self.note(f"{kind}: the arm reported no held point (GOAL_NED)")
            return None
        # to F_set / K behind the wall, whose place is known
        self._walk(self.wall_north_m + SET_FORCE_N / NOMINAL_K_N_M - self.held[0])
        return time.monotonic()

    def let_go(self) -> None:
        """The baselines back to the held point (ours retracts by itself)."""
        if self.controller != "ours":
            self._goal_at(0.0)

    # ---------------------------------------------------------------- the script
    def main_press(self, seconds: float) -> None:
        g = self.gcs
        t = self.press(seconds, "press")
        if t is None:
            return
        if self.controller == "ours":
            done = g.wait_text(("touch done", "touch let go", "touch ended"), seconds + 5.0)
            self.marks["press_end"] = done
        else:
            g.pump(seconds)
            self.marks["press_end"] = time.monotonic()
            self.let_go()
        g.pump(1.0)

    def fault(self, kind: str, last: bool = False) -> None:
        g = self.gcs
        name, on, off = _fault_param(kind, self.pose_source)
        if self.press(30.0, kind) is None:
            self.note(f"{kind}: the press never pressed; the fault injected anyway")
        g.pump(FAULT_AFTER_S)
        ok = g.param_set(name, on, timeout_s=1.0)
        t = time.monotonic()
        self.marks["faults"].append({"kind": kind, "param": name, "value": on, "t_sent": t,
                                     "accepted": ok})  # fmt: skip
        g.pump(max(0.0, t + FAULT_HOLD_S - time.monotonic()))
        self.marks["faults"][-1]["t_end"] = time.monotonic()
        if off is None or last:  # nothing follows: the run ends with the fault on
            return
        g.param_set(name, off, timeout_s=2.0)
        if self.controller == "ours":
            self.gcs.command(self.c.TOUCH, [0.0], timeout_s=0.5)  # whatever is left of it
        else:
            self.let_go()
        g.pump(1.0)
        if not self.hold():
            self.note(f"after {kind}: the hold was refused")


def touch_script(
    gcs: GcsClient, controller: str, pose_source: str, press_s: float,
    faults: Sequence[str] = FAULTS, wall_m: float = WALL_M,
) -> dict[str, Any]:  # fmt: skip
    """The whole script on one world (``faults``: which, in this order; servo_alarm, which
    leaves the arm in FAULT, last); the marks for ``sitl.demo.score.score_touch``."""
    s = _Script(gcs, controller, pose_source, wall_m)
    if not s.hold():
        s.note("the hold was refused")
        return s.marks
    s.marks["t_hold"] = time.monotonic()
    s.main_press(press_s)
    for i, kind in enumerate(faults):
        s.fault(kind, last=i == len(faults) - 1)
    return s.marks
