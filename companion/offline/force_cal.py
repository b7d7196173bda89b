"""`delta-companion servos calibrate-force`: each servo's torque constant (N·m per ampere of
Present Current) measured in place, from the torques the arm's own weight asks of it.

Joint angles are the thesis's θ (the config's calibration), torques positive turning a link
down (thesis sign, ``kinematics.dynamics``), currents in the same sign, plate positions the
base frame B (m). The bus side is the tuner's (``tune_bus.ServoIO``: one SYNC_READ of
Present PWM … Position per Goal Position sent; the same checks).

1. **Check and hold**: each id answers with a supported model in Operating Mode 3, no alarm;
   torque on, factory gains, Bus Watchdog 100 ms; Goal PWM capped to ``torque_cap_nm``
   (the moves are slow: a stall against anything in the way is a gentle push).
2. **Approach** the work point (config ``working_pose_m``; a minimum-jerk joint move).
3. **Spokes**: the plate goes out from the work point to ``spokes`` points on a circle of
   radius ``box_m`` (alternately ``box_m``/2 above and below) and back along the same line,
   at ``speed_m_s`` with 0.15 s ramps: every joint moves both ways over the same angles at
   the same speed. The legs' weight pulls each joint with a torque that changes with the
   pose (~0.04…0.09 N·m on the thesis arm over ±4 cm); every goal is checked against the
   box before it is sent, every read after.
4. **Fit**, per servo, least squares over the reads at constant speed with the joint moving
   (|ω| ≥ ``min_speed_rad_s``; static friction holds anything below it):

       i = τ_model / K_t + c_F·sign(ω) + i₀

   τ_model the arm's inverse dynamics at the measured θ, ω (``kinematics.dynamics``, the
   config's masses, gravity in the base frame of a level vehicle from the mount); c_F the
   friction at the moves' speed (Coulomb and viscous together: every move runs at about one
   speed, so the two cannot be told apart), what the moves out and back cancel. K_t's
   standard error from the residual, with the reads' correlation counted (N_eff from the
   residual's lag-1 autocorrelation).
5. **Refuse** (exit 1, nothing written) when the fit is poorly conditioned: fewer than
   ``min_reads`` usable reads, the torques the poses ask spanning less than
   ``min_span_nm``, K_t's relative standard error above ``max_rel_std``, or K_t outside
   [0.5, 2] × the datasheet's. The arm is held where it ends (goals := present positions,
   torque on), the RAM values found restored.

What the fit measures: the slope of current against torque between ~0.04 and ~0.09 N·m of
load plus friction. The XM430's current–torque curve bends (the torque per ampere falls with
load, the datasheet's 1.30 N·m/A is its stall point); a press of 2 N asks ~0.1–0.3 N·m, so
the slope is extrapolated over a few times its span. The masses' error (``[geometry]``'s
arm, the model) enters K_t in proportion: a known mass at the plate (``mass_kg``, a second
pass with it on) gives torques that do not rest on the arm's model.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from companion.offline.tune_bus import ArmOnBus, ServoIO, Trace, TuneFault
from drivers.dynamixel.control_table import SUPPORTED_MODELS
from kinematics import dynamics
from kinematics.ik import ik

__all__ = ["ForceCalSettings", "ForceCalibrator", "TorqueFit", "fit_torque_constant"]

DATASHEET_KT_NM_A = 3.0 / 2.3  # XM430-W210 at 12 V: 3.0 N·m stall at 2.3 A
_RAMP_S = 0.15
_SETTLE_S = 0.1  # after a ramp: the position loop's lag settles before reads count


@dataclass(frozen=True, slots=True)
class ForceCalSettings(ArmOnBus):
    masses: dynamics.Masses = dynamics.THESIS_MASSES
    gravity_base_m_s2: tuple[float, float, float] = (0.0, 0.0, -dynamics.GRAVITY_M_S2)
    stall_torque_nm: float = 3.0
    models: tuple[int, ...] = SUPPORTED_MODELS
    box_m: float = 0.04
    speed_m_s: float = 0.03
    spokes: int = 6
    period_s: float = 0.005
    torque_cap_nm: float = 0.8
    min_speed_rad_s: float = 0.05
    min_reads: int = 100
    min_span_nm: float = 0.02
    max_rel_std: float = 0.03
    mass_kg: float = 0.0  # a known mass at the plate for a second pass (0: none)


@dataclass(frozen=True, slots=True)
class TorqueFit:
    """One servo's fit (module docstring, step 4). ``problem``: why it is refused, or ''."""

    kt_nm_a: float
    kt_std_nm_a: float
    offset_a: float
    coulomb_a: float
    span_nm: float
    reads: int
    residual_a: float
    problem: str = ""

    def as_dict(self, servo_id: int) -> dict[str, Any]:
        return {
            "id": servo_id, "kt_nm_a": self.kt_nm_a, "kt_std_nm_a": self.kt_std_nm_a,
            "kt_rel_std": self.kt_std_nm_a / self.kt_nm_a if self.kt_nm_a > 0 else math.inf,
            "offset_a": self.offset_a, "coulomb_a": self.coulomb_a,
            "coulomb_nm": self.coulomb_a * self.kt_nm_a, "torque_span_nm": self.span_nm,
            "reads": self.reads, "residual_rms_a": self.residual_a, "problem": self.problem,
        }  # fmt: skip


def fit_torque_constant(
    torque_nm: Sequence[float], current_a: Sequence[float], omega_rad_s: Sequence[float],
    *, min_reads: int = 100, min_span_nm: float = 0.02, max_rel_std: float = 0.03,
    kt_range_nm_a: tuple[float, float] = (0.5 * DATASHEET_KT_NM_A, 2.0 * DATASHEET_KT_NM_A),
) -> TorqueFit:  # fmt: skip
    """i = τ/K_t + c_F·sign(ω) + i₀ by least squares over reads already chosen
    (moving, at constant speed); refused (``problem``) when poorly conditioned."""
    tau = np.asarray(torque_nm, dtype=float)
    cur = np.asarray(current_a, dtype=float)
    om = np.asarray(omega_rad_s, dtype=float)
    n = len(tau)
    nan = TorqueFit(math.nan, math.inf, math.nan, math.nan, 0.0, n, math.nan)
    if n < min_reads:
        return replace(nan, problem=f"{n} usable reads (needs {min_reads}): the joint hardly "
                       "moved; a larger --box-m")  # fmt: skip
    span = float(np.percentile(tau, 97.5) - np.percentile(tau, 2.5))
    x = np.column_stack([tau, np.sign(om), np.ones(n)])
    coef, *_ = np.linalg.lstsq(x, cur, rcond=None)
    res = cur - x @ coef
    dof = max(1, n - 3)
    s2 = float(res @ res) / dof
    r0 = res[:-1] - res[:-1].mean()
    r1 = res[1:] - res[1:].mean()
    rho = float(r0 @ r1 / math.sqrt(float(r0 @ r0) * float(r1 @ r1))) if n > 2 else 0.0
    rho = max(0.0, min(0.99, rho if math.isfinite(rho) else 0.0))
    inflate = (1.0 + rho) / (1.0 - rho)  # n / N_eff
    try:
        cov = s2 * inflate * np.linalg.inv(x.T @ x)
    except np.linalg.LinAlgError:
        cov = np.full((3, 3), np.inf)
    a, std_a = float(coef[0]), math.sqrt(max(0.0, float(cov[0, 0])))
    kt = 1.0 / a if a > 0 else math.nan
    kt_std = std_a / (a * a) if a > 0 else math.inf
    fit = TorqueFit(kt, kt_std, float(coef[2]), float(coef[1]), span, n,
                    math.sqrt(float(res @ res) / n))  # fmt: skip
    if span < min_span_nm:
        return replace(fit, problem=f"the poses' torques span only {span:.3f} N·m (needs "
                       f"{min_span_nm:g}): a larger --box-m, or --mass-kg")  # fmt: skip
    if not (a > 0 and kt_range_nm_a[0] <= kt <= kt_range_nm_a[1]):
        return replace(fit, problem=f"K_t {kt:.3f} N·m/A outside [{kt_range_nm_a[0]:.2f}, "
                       f"{kt_range_nm_a[1]:.2f}]: the arm's model does not fit this arm "
                       "(masses, calibration, gravity)")  # fmt: skip
    if kt_std > max_rel_std * kt:
        return replace(fit, problem=f"K_t {kt:.3f} ± {kt_std:.3f} N·m/A: relative error "
                       f"{kt_std / kt:.1%} above {max_rel_std:.0%}; a larger --box-m, "
                       "slower moves or --mass-kg")  # fmt: skip
    return fit


class ForceCalibrator(ServoIO):
    """One calibration run on ``bus`` (opened by the caller); ``run()`` returns the report
    (``accepted`` False with each servo's ``problem`` when refused). A ``TuneFault`` leaves
    the arm held. ``wait_for_mass(text)`` blocks until the operator has put the known mass
    on (only with ``mass_kg`` > 0)."""

    def __init__(
        self, bus: Any, settings: ForceCalSettings, *,
        wait_for_mass: Callable[[str], None] | None = None, **kw: Any,
    ) -> None:  # fmt: skip
        super().__init__(bus, settings, **kw)
        self.s: ForceCalSettings = settings
        self.wait_for_mass = wait_for_mass

    # ---- moves -----------------------------------------------------------------------

    def _ik(self, p: Sequence[float]) -> list[float]:
        try:
            th = ik(self.s.geometry, p)
        except Exception as e:  # noqa: BLE001 - unreachable: a usage mistake in the box
            raise TuneFault(f"plate point {[round(v, 3) for v in p]} unreachable ({e}): "
                            "a smaller --box-m") from e  # fmt: skip
        return [float(th[0]), float(th[1]), float(th[2])]

    def spoke_ends(self) -> list[tuple[float, float, float]]:
        s, w = self.s, self.s.work_point_m
        out = []
        for k in range(s.spokes):
            a = 2.0 * math.pi * k / s.spokes
            dz = 0.5 * s.box_m * (1.0 if k % 2 == 0 else -1.0)
            r = s.box_m * math.sqrt(0.75)  # the point with its dz on the box's sphere
            out.append((w[0] + r * math.cos(a), w[1] + r * math.sin(a), w[2] + dz))
        return out

    def spoke(self, end: Sequence[float]) -> tuple[Trace, list[bool]]:
        """Out to ``end`` and back at constant speed; the trace and which reads count."""
        w, v = self.s.work_point_m, self.s.speed_m_s
        length = math.dist(w, end)
        cruise = max(0.0, length / v - _RAMP_S)  # trapezoid: ramps of _RAMP_S at each end
        leg = cruise + 2.0 * _RAMP_S
        u = [(e - a) / length for a, e in zip(w, end, strict=True)]

        def dist_at(t: float) -> float:  # along the line, 0 … length … 0
            back = t > leg
            tt = min(t - leg if back else t, leg)
            if tt < _RAMP_S:
                d = 0.5 * v * tt * tt / _RAMP_S
            elif tt < _RAMP_S + cruise:
                d = 0.5 * v * _RAMP_S + v * (tt - _RAMP_S)
            else:
                r = leg - tt
                d = length - 0.5 * v * r * r / _RAMP_S
            return length - d if back else d

        def goal_at(t: float) -> tuple[Sequence[float], tuple[float, float, float]]:
            d = dist_at(t)
            p = (w[0] + u[0] * d, w[1] + u[1] * d, w[2] + u[2] * d)
            g = self._ik(p)
            if not self.in_box(g, 1e-4):
                raise TuneFault("calibration goal outside the box: --box-m too small")
            return g, p

        tr = self.stream(2.0 * leg + _SETTLE_S, self.s.period_s, goal_at, self.box_check)
        lo, hi = _RAMP_S + _SETTLE_S, _RAMP_S + cruise
        use = [
            (lo <= t <= hi or lo + leg <= t <= hi + leg) and not st
            for t, st in zip(tr.t_s, tr.stale, strict=True)
        ]
        return tr, use

    def _model(self, masses: dynamics.Masses, th: Sequence[float], om: Sequence[float]) -> Any:
        try:
            return dynamics.joint_torques(
                self.s.geometry, masses, th, om, (0.0, 0.0, 0.0), self.s.gravity_base_m_s2
            )
        except Exception:  # noqa: BLE001 - infeasible / singular: no model there
            return None

    def sweep(self, masses: dynamics.Masses, rows: list[list[tuple[float, float, float]]]) -> None:
        """Every spoke once; each usable read's (τ_model, i, ω) appended per servo."""
        work = self._ik(self.s.work_point_m)
        for k, end in enumerate(self.spoke_ends()):
            self.log(f"spoke {k + 1}/{len(self.spoke_ends())}")
            tr, use = self.spoke(end)
            for th, om, cu, ok in zip(tr.theta, tr.omega, tr.current_a, use, strict=True):
                if not ok:
                    continue
                tau = self._model(masses, th, om)
                if tau is None:
                    continue
                for j in range(3):
                    if abs(om[j]) >= self.s.min_speed_rad_s:
                        rows[j].append((float(tau[j]), cu[j], om[j]))
        self.stream(0.1, self.s.period_s, lambda _t: (work, None))

    # ---- the procedure ---------------------------------------------------------------

    def run(self) -> dict[str, Any]:
        """The whole procedure; the report. Raises TuneFault (after ``hold``) on a fault."""
        t_start = self.clock()
        report = self.run_held(self._run)
        undone = self.hold()
        if undone:
            report["not_restored"] = undone
        report["duration_s"] = self.clock() - t_start
        return report

    def _run(self) -> dict[str, Any]:
        s = self.s
        self.start_hold()
        self.log("approach: to the work point")
        self.move_to(self._ik(s.work_point_m), 0.5, s.period_s, min_s=0.3, settle_s=0.1)
        cap = round(min(self.pwm_limit, 885.0 * s.torque_cap_nm / s.stall_torque_nm))
        self._goal_pwm(cap)
        rows: list[list[tuple[float, float, float]]] = [[], [], []]
        self.sweep(s.masses, rows)
        if s.mass_kg > 0.0:
            if self.wait_for_mass is None:
                raise TuneFault("mass_kg given but no way to wait for the operator")
            self.hold_goals()
            self.wait_for_mass(f"attach {s.mass_kg:g} kg at the plate's centre, then Enter")
            self.sweep(s.masses.with_payload(s.masses.payload_kg + s.mass_kg), rows)
        fits = []
        for r in rows:
            tau, cur, om = zip(*r, strict=True) if r else ((), (), ())
            fits.append(fit_torque_constant(
                tau, cur, om, min_reads=s.min_reads, min_span_nm=s.min_span_nm,
                max_rel_std=s.max_rel_std,
            ))  # fmt: skip
        for sid, f in zip(s.ids, fits, strict=True):
            self.log(f"servo {sid}: K_t {f.kt_nm_a:.4f} ± {f.kt_std_nm_a:.4f} N·m/A "
                     f"{f.problem}")  # fmt: skip
        return {
            "accepted": not any(f.problem for f in fits),
            "torque_constant_nm_a": [f.kt_nm_a for f in fits],
            "servos": [f.as_dict(sid) for sid, f in zip(s.ids, fits, strict=True)],
            "datasheet_kt_nm_a": DATASHEET_KT_NM_A * s.stall_torque_nm / 3.0,
            "mass_kg": s.mass_kg,
        }
