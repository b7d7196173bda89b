"""`delta-companion servos tune`: identify each joint in place, choose its position-loop
gains, verify them on the arm, and write them (config; the servos' RAM if asked).

Every move is a stream of Goal Positions (SYNC_WRITE) at a fixed period, each followed by
one SYNC_READ of Realtime Tick … Present Position (120…135; ``tune_bus``). Joint angles
are the thesis's θ (config calibration), plate positions the base frame B (m).

1. **Check**: each id answers with a supported model, Operating Mode 3 (position), no
   hardware alarm. The RAM gains, profile, Goal PWM and Bus Watchdog found are kept.
2. **Hold**: torque on where the arm stands (if it was off), Bus Watchdog 100 ms (if the
   tuner falls silent the servos stop where they are, torque on), factory gains
   (P 800, I 0, D 0); Goal PWM capped to ``--ident-torque-nm`` for the identification.
3. **Approach**: a minimum-jerk joint move to the work point (config ``working_pose_m``).
4. **Excite**: each joint follows the sum of three sines (frequencies distinct per joint,
   1.1–7.6 Hz, 0.03 rad together) faded in and out over 0.15 s: direction reversals for
   the Coulomb term, acceleration for the inertia, speed for the damping; all three joints
   at once (distinct frequencies keep their coupling apart). Every goal is checked against
   the box (``--box-m`` about the work point, FK) before it is sent, every read after.
5. **Fit** (``tune_fit``): per joint J', B', F', c with standard errors (on the means over
   each read interval, on the servos' own clock) and the command delay; **choose** P/I/D,
   then FF1 with a rectangular profile, with the least predicted error on the
   verification sinusoid under ``tune_fit.Target`` (step overshoot, D cap).
6. **Verify** at the factory gains and at the chosen ones, full PWM: a 10 mm plate step
   down and back, then the thesis sinusoid (§6.1: x, y 5 cm 1 Hz, z 8 cm 2 Hz about
   z = −0.24 m) faded in and out over 0.15 s and measured over the 1 s between, streamed
   at 200 Hz as the service streams it. Each read is compared with the model's prediction.
7. **Accept** when the tuned sinusoid beats the factory's and no check tripped.

Anything unexpected — a servo that does not answer, an alarm bit, the plate out of the box,
a joint further than ``--max-deviation-rad`` (plus half its predicted tracking error) from
the model's prediction, or far from its goal where there is no prediction, servos whose
clock stands for more than 8 ms in over 30 % of a move's reads (they do not keep real
time: a starved simulator) — stops it: goals := present positions (torque kept, the arm
held), the gains found restored, exit 1. Reads while the clock stood are neither checked
nor scored. The servos' EEPROM is never written (gains are RAM in the XM430).

Just over 600 lines because the tuning run is one job: identify, choose, verify and apply
share one safety rule (the arm held on any surprise) that must not be split.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.control.trajectories import THESIS_SINUSOID, min_jerk
from companion.offline import tune_fit as tf
from companion.offline.tune_bus import FACTORY, FAR_RAD, ArmOnBus, ServoIO, Trace, TuneFault
from companion.offline.tune_ours import FeedForwardPath, choose_common_gains
from drivers.dynamixel.control_table import SUPPORTED_MODELS, XM430
from kinematics import dynamics
from kinematics.fk import fk_or_none
from kinematics.geometry import Geometry
from kinematics.ik import ik

__all__ = ["TuneSettings", "TuneFault", "Tuner", "FACTORY"]

_EXCITE_HZ = (1.1, 2.9, 6.1)
_STEP_DOWN_S, _STEP_BACK_S, _STEP_END_S = 0.05, 0.3, 0.55  # the plate step: down, back, end
_EXCITE_SCALE = (1.0, 1.13, 1.25)  # per joint: distinct frequencies


@dataclass(frozen=True, slots=True)
class TuneSettings(ArmOnBus):
    stall_torque_nm: float = 3.0
    no_load_speed_rpm: float = 77.0
    box_m: float = 0.02
    ident_s: float = 1.0
    ident_amplitude_rad: float = 0.03
    ident_torque_nm: float = 1.2
    ident_period_s: float = 0.004
    verify_period_s: float = 0.005
    step_m: float = 0.01
    max_deviation_rad: float = 0.2
    verify_factory: bool = True
    models: tuple[int, ...] = SUPPORTED_MODELS
    target: tf.Target = field(default_factory=tf.Target)
    # "thesis": the verification goals streamed as they are (the thesis's way);
    # "ours": with ours' feed-forward at the gains tried (``feedforward``: the three
    # servos' gains → ``companion.control.servo_ff.servo_model_ff`` of the config)
    controller: str = "thesis"
    feedforward: Callable[[Sequence[tf.PidGains]], dict[str, float]] | None = None


def _smoothstep(x: float) -> float:
    return min_jerk(min(max(x, 0.0), 1.0))[0]


class Tuner(ServoIO):
    """One tuning run on ``bus`` (opened by the caller). ``run()`` returns the report; a
    ``TuneFault`` leaves the arm held (``hold()`` has been called)."""

    def __init__(self, bus: Any, settings: TuneSettings, **kw: Any) -> None:
        super().__init__(bus, settings, **kw)
        self.masses = dynamics.Masses()
        self._arm_cache: dict[Any, tuple[np.ndarray, np.ndarray]] = {}

    def work_theta(self) -> tuple[float, float, float]:
        w = ik(self.s.geometry, self.s.work_point_m)
        return float(w[0]), float(w[1]), float(w[2])

    def excite(self, work: Sequence[float]) -> Trace:
        dur, amp, fade = self.s.ident_s, self.s.ident_amplitude_rad / 3.0, 0.15

        def goal_at(t: float) -> tuple[Sequence[float], None]:
            env = _smoothstep(t / fade) * _smoothstep((dur - t) / fade)
            g = []
            for j in range(3):
                x = sum(
                    math.sin(2 * math.pi * f * _EXCITE_SCALE[j] * t + 0.7 * i)
                    for i, f in enumerate(_EXCITE_HZ)
                )
                g.append(work[j] + env * amp * x)
            if not self.in_box(g, 0.0):
                raise TuneFault("identification goal outside the box: --box-m too small")
            return g, None

        return self.stream(dur, self.s.ident_period_s, goal_at, self.box_check)

    def arm_torques(
        self, theta: Sequence[float], omega: Sequence[float], alpha: Sequence[float]
    ) -> np.ndarray:
        try:
            return np.asarray(
                dynamics.joint_torques(self.s.geometry, self.masses, theta, omega, alpha)
            )
        except Exception:  # noqa: BLE001 - infeasible / singular: no arm model there
            return np.zeros(3)

    def fit(self, tr: Trace, work: Sequence[float]) -> list[tf.JointFit]:
        # the states on the servo's own clock (of reads that found the same state, the
        # last goal sent before it is the one in force), put on ours where a read was freshest
        ts_all = np.asarray(tr.servo_t_s)
        keep = np.concatenate([np.diff(ts_all) > 0, [True]])
        ts = ts_all[keep]
        t = ts + float(np.min(np.asarray(tr.read_t_s)[keep] - ts))
        om = np.asarray(tr.omega)[keep]
        th = np.asarray(tr.theta)[keep]
        pwm = np.asarray(tr.pwm)[keep]
        goal = np.asarray(tr.goal)[keep]
        cap = min(self.pwm_limit, 885.0 * self.s.ident_torque_nm / self.s.stall_torque_nm)
        per_joint = [
            tf.interval_means(t, goal[:, j], th[:, j], om[:, j], FACTORY, round(cap))
            for j in range(3)
        ]
        # an interval much longer than the usual spans a stall of the servos' clock (the
        # P law's mean over it is not known): left out
        dt = np.diff(t)
        ok = dt <= 2.5 * max(self.s.ident_period_s, float(np.median(dt)))
        per_joint = [tuple(x[ok] for x in pj) for pj in per_joint]
        tm = per_joint[0][0]
        th_m = np.column_stack([pj[4] for pj in per_joint])
        om_m = np.column_stack([pj[2] for pj in per_joint])
        al_m = np.column_stack([pj[3] for pj in per_joint])
        arm = np.array(
            [self.arm_torques(a, w, b) for a, w, b in zip(th_m, om_m, al_m, strict=True)]
        )
        arm_pwm = arm / self.nm_per_pwm
        base = self.arm_torques(work, (0, 0, 0), (0, 0, 0))
        fits = []
        for j in range(3):
            unit = [0.0, 0.0, 0.0]
            unit[j] = 1.0
            j_arm = float(self.arm_torques(work, (0, 0, 0), unit)[j] - base[j]) / self.nm_per_pwm
            fj = tf.fit_joint(
                tm,
                per_joint[j][1],
                om_m[:, j],
                arm_pwm[:, j],
                alpha_rad_s2=al_m[:, j],
                arm_inertia_pwm_s2=j_arm,
            )
            delay = tf.fit_command_delay(
                np.asarray(tr.t_s), t, np.asarray(tr.goal)[:, j], th[:, j], pwm[:, j], FACTORY
            )
            fits.append(
                tf.JointFit(
                    **{**{f: getattr(fj, f) for f in fj.__dataclass_fields__}, "delay_s": delay}
                )
            )
        return fits

    # verification moves: (duration, goal_at, measured window)
    def step_plan(
        self,
    ) -> tuple[
        float,
        Callable[[float], tuple[Sequence[float], tuple[float, float, float]]],
        tuple[float, float],
    ]:
        w = self.s.work_point_m
        low = (w[0], w[1], w[2] - self.s.step_m)
        tw, tl = ik(self.s.geometry, w), ik(self.s.geometry, low)

        def goal_at(t: float) -> tuple[Sequence[float], tuple[float, float, float]]:
            if _STEP_DOWN_S <= t < _STEP_BACK_S:
                return tl, low
            return tw, w

        return _STEP_END_S, goal_at, (_STEP_DOWN_S, _STEP_END_S)

    def sinusoid_plan(
        self,
    ) -> tuple[
        float,
        Callable[[float], tuple[Sequence[float], tuple[float, float, float]]],
        tuple[float, float],
    ]:
        fade, hold = 0.15, 1.0
        sin = THESIS_SINUSOID
        c = sin.centre_m

        def plate(t: float) -> tuple[float, float, float]:
            env = _smoothstep(t / fade) * _smoothstep((2 * fade + hold - t) / fade)
            q = sin.at(t - fade).p
            return (
                c[0] + env * (q[0] - c[0]),
                c[1] + env * (q[1] - c[1]),
                c[2] + env * (q[2] - c[2]),
            )

        def goal_at(t: float) -> tuple[Sequence[float], tuple[float, float, float]]:
            pt = plate(t)
            return ik(self.s.geometry, pt), pt

        return 2 * fade + hold, goal_at, (fade, fade + hold)

    def for_controller(
        self,
        plan: Any,
        gains: Sequence[tf.PidGains],
        *,
        step: bool = False,
        lag_s: float | None = None,
    ) -> Any:
        """``plan`` as the configured controller sends it at ``gains``: the thesis's way
        as planned; ours with its feed-forward θ + τ₁θ̇ + τ₂θ̈ + (τ_load + τ_fric)/K
        (``ControllerSettings``; θ̇, θ̈ by central differences of the planned path; a
        step's path has none, so only its holding load); ``lag_s``: τ₁ as chosen, else
        the service's own from the gains)."""
        ff = self.s.feedforward
        if self.s.controller != "ours" or ff is None:
            return plan
        terms = ff(gains)
        if lag_s is not None:
            terms = {**terms, "servo_lag_s": lag_s}
        dur, goal_at, window = plan

        def goal_ff(t: float) -> tuple[Sequence[float], tuple[float, float, float]]:
            path = self.ff_path(goal_at, [t], step)
            return [float(v) for v in path.goals(terms)[0]], goal_at(t)[1]

        return dur, goal_ff, window

    def ff_path(self, goal_at: Any, ts: Sequence[float], step: bool = False) -> FeedForwardPath:
        """The planned joint path at ``ts`` with its rates and accelerations (central
        differences, ±2.5 ms; none on a step's path) and the arm's load along it."""
        h = 2.5e-3
        th = np.array([goal_at(t)[0] for t in ts], float)
        if step:
            wd = ac = np.zeros_like(th)
        else:
            lo = np.array([goal_at(t - h)[0] for t in ts], float)
            hi = np.array([goal_at(t + h)[0] for t in ts], float)
            wd, ac = (hi - lo) / (2 * h), (hi - 2 * th + lo) / (h * h)
        load = np.array([self.arm_torques(a, w, b) for a, w, b in zip(th, wd, ac, strict=True)])
        return FeedForwardPath(th, wd, ac, load)

    def predict(
        self,
        fits: Sequence[tf.JointFit],
        gains: Sequence[tf.PidGains],
        plan: Any,
        start: Sequence[float] | None = None,
        times: Sequence[float] | None = None,
    ) -> tuple[list[float], list[list[float]], list[list[float]]]:
        """The fitted model's joint angles along ``plan`` with goals sent at ``times``
        (default: every ``verify_period_s``): (times, goals, angles)."""
        dur, goal_at, _ = plan
        per = self.s.verify_period_s
        ts = list(times) if times is not None else [k * per for k in range(round(dur / per) + 1)]
        goals = [list(goal_at(t)[0]) for t in ts]
        xs = []
        for j in range(3):
            gj = [g[j] for g in goals]
            dist = self._disturbance(fits[j], j, ts, goals)
            x, _ = tf.simulate_joint(
                fits[j],
                gains[j],
                ts,
                gj,
                disturbance_pwm=dist,
                start_rad=None if start is None else start[j],
                pwm_limit=self.pwm_limit,
            )
            xs.append(x)
        return ts, goals, [[xs[j][k] for j in range(3)] for k in range(len(ts))]

    def _disturbance(
        self, fit: tf.JointFit, j: int, ts: Sequence[float], goals: Sequence[Sequence[float]]
    ) -> Callable[[float], float]:
        """PWM the arm asks of joint j along the planned goals, its own inertia taken out
        (that is in the fit's total inertia)."""
        key = (tuple(ts), tuple(tuple(g) for g in goals))
        if key not in self._arm_cache:  # the arm's dynamics once per plan, for all joints
            g = np.asarray(goals)
            t = np.asarray(ts)
            w = np.column_stack([np.gradient(g[:, i], t) for i in range(3)])
            a = np.column_stack([np.gradient(w[:, i], t) for i in range(3)])
            tau = np.array([self.arm_torques(g[k], w[k], a[k]) for k in range(len(t))])
            self._arm_cache = {key: (tau / self.nm_per_pwm, a)}
        tau_pwm, acc = self._arm_cache[key]
        vals = [float(v) for v in tau_pwm[:, j] - fit.arm_inertia_pwm_s2 * acc[:, j]]
        times = list(ts)
        last = len(vals) - 1

        def dist(tt: float) -> float:
            return vals[min(last, max(0, bisect.bisect_right(times, tt) - 1))]

        return dist

    # ---- verification and the whole run ----------------------------------------------

    def verify(
        self, fits: Sequence[tf.JointFit], gains: Sequence[tf.PidGains], plan: Any
    ) -> dict[str, Any]:
        """Run ``plan`` at ``gains``; the measured and the predicted figures. A read further
        than ``max_deviation_rad`` from the prediction stops it (a move the model did not
        predict)."""
        dur, goal_at, (w0, w1) = plan
        ts, _, pred = self.predict(fits, gains, plan)
        per = self.s.verify_period_s
        lim = self.s.max_deviation_rad

        def predicted(t: float) -> list[float]:
            return pred[min(len(pred) - 1, max(0, round(t / per)))]

        def check(_k: int, t: float, g: Sequence[float], th: Sequence[float], stale: bool) -> None:
            # beyond the model's error plus half the tracking error it predicts (a late
            # send shifts the goal it lags behind); a stale read (the servos' clock stood:
            # its state is older than this time) only against a gross departure
            x = predicted(t)
            for j in range(3):
                allowed = (FAR_RAD if stale else lim) + 0.5 * abs(x[j] - g[j])
                if abs(th[j] - x[j]) > allowed:
                    raise TuneFault(
                        f"joint {j + 1}: {th[j]:.4f} rad where the model predicted {x[j]:.4f} "
                        f"(> {allowed:.3f} rad apart): a move the model did not predict"
                    )

        self.write_gains(gains)
        tr = self.stream(dur, per, goal_at, check)
        keep = [k for k, t in enumerate(tr.t_s) if w0 <= t <= w1 and not tr.stale[k]]
        meas = _plate_rmse(
            self.s.geometry, [tr.theta[k] for k in keep], [tr.plate_cmd[k] for k in keep]
        )
        # the prediction for the goals as they were sent (a loaded host sends late)
        _, _, pred_sent = self.predict(fits, gains, plan, times=tr.t_s)
        want = _plate_rmse(
            self.s.geometry, [pred_sent[k] for k in keep], [tr.plate_cmd[k] for k in keep]
        )
        want_planned = _plate_rmse(
            self.s.geometry,
            [pred[k] for k, t in enumerate(ts) if w0 <= t <= w1],
            [goal_at(t)[1] for t in ts if w0 <= t <= w1],
        )
        jr = [
            math.sqrt(sum((tr.theta[k][j] - tr.goal[k][j]) ** 2 for k in keep) / len(keep))
            for j in range(3)
        ]
        late = [tr.read_t_s[k] - tr.t_s[k] for k in range(len(tr.t_s))]
        return {
            "rmse_m": meas,
            "rmse_joint_rad": jr,
            "predicted_rmse_m": want,
            "predicted_at_period_rmse_m": want_planned,
            "max_pwm": [max(abs(u[j]) for u in tr.pwm) for j in range(3)],
            "samples": len(keep),
            "stale_samples": sum(tr.stale[k] for k, t in enumerate(tr.t_s) if w0 <= t <= w1),
            "mean_period_s": (tr.t_s[-1] - tr.t_s[0]) / max(1, len(tr.t_s) - 1),
            "max_half_exchange_s": max(late),
        }

    def verify_set(
        self,
        fits: Sequence[tf.JointFit],
        gains: Sequence[tf.PidGains],
        work: Sequence[float],
        lag_s: float | None = None,
    ) -> dict[str, Any]:
        out: dict[str, Any] = {"gains": [g.as_dict() for g in gains]}
        self.write_gains(gains)
        self.move_to(work, 0.8, self.s.verify_period_s)
        step = self.for_controller(self.step_plan(), gains, step=True, lag_s=lag_s)
        out["step"] = self.verify(fits, gains, step)
        sin = self.for_controller(self.sinusoid_plan(), gains, lag_s=lag_s)
        self.move_to(sin[1](0.0)[0], 0.8, self.s.verify_period_s)
        out["sinusoid"] = self.verify(fits, gains, sin)
        return out

    def run(self, *, write_ram: bool = False) -> dict[str, Any]:
        """The whole procedure; the report. Raises TuneFault (after ``hold``) on a fault."""
        t_start = self.clock()
        return self.run_held(lambda: self._run(t_start, write_ram))

    def _run(self, t_start: float, write_ram: bool) -> dict[str, Any]:
        s = self.s
        self.start_hold()
        work = self.work_theta()
        self.log("approach: to the work point")
        self.move_to(work, 0.8, s.verify_period_s)
        hold = self.stream(0.15, s.verify_period_s, lambda _t: (work, None))
        standing = [hold.theta[-1][j] - work[j] for j in range(3)]
        self.log("identification: three sines per joint")
        cap = round(min(self.pwm_limit, 885.0 * self.s.ident_torque_nm / self.s.stall_torque_nm))
        self._goal_pwm(cap)
        tr = self.excite(work)
        fits = self.fit(tr, work)
        self.log(
            "fit: "
            + ", ".join(
                f"J'={f.inertia_pwm_s2:.2f} B'={f.damping_pwm_s:.1f} F'={f.coulomb_pwm:.1f}"
                for f in fits
            )
        )
        self.rearm_watchdog()
        self._goal_pwm(round(self.pwm_limit))  # verified at the full PWM, as the service runs
        sin, step = self.sinusoid_plan(), self.step_plan()
        chosen, predicted = [], []
        lag_s: float | None = None  # ours' τ₁, chosen with its gains
        found = [self.found_gains(sid) for sid in s.ids]  # kept if as good (a re-run)
        ts_s, goals_s, _ = self.predict(fits, [FACTORY] * 3, sin)
        ts_t, goals_t, _ = self.predict(fits, [FACTORY] * 3, step)
        edge = [k for k, t in enumerate(ts_t) if t < _STEP_BACK_S]  # the step down only
        ts_t, goals_t = [ts_t[k] for k in edge], [goals_t[k] for k in edge]
        if s.controller == "ours" and s.feedforward is not None:  # one set for the three
            common, lag_s, figs = choose_common_gains(
                fits,
                self.ff_path(sin[1], ts_s),
                ts_s,
                [self._disturbance(fits[j], j, ts_s, goals_s) for j in range(3)],
                [
                    (ts_t, [g[j] for g in goals_t], goals_t[0][j],
                     self._disturbance(fits[j], j, ts_t, goals_t))
                    for j in range(3)
                ],
                s.feedforward,
                target=s.target,
                pwm_limit=self.pwm_limit,
                current=found[0] if len(set(found)) == 1 else FACTORY,
            )  # fmt: skip
            chosen, predicted = [common] * 3, figs
        else:  # the thesis's way: each servo its own
            for j in range(3):
                gj = [g[j] for g in goals_s]
                gt = [g[j] for g in goals_t]
                g, pr = tf.choose_gains(
                    fits[j],
                    (ts_s, gj, self._disturbance(fits[j], j, ts_s, goals_s)),
                    (ts_t, gt, gt[0], self._disturbance(fits[j], j, ts_t, goals_t)),
                    target=s.target,
                    pwm_limit=self.pwm_limit,
                    current=found[j],
                )
                chosen.append(g)
                predicted.append(pr)
        self.log(
            "chosen: "
            + ", ".join(
                f"P{g.position_p_gain} I{g.position_i_gain} D{g.position_d_gain}" for g in chosen
            )
        )
        verified: dict[str, Any] = {"step": {}, "sinusoid": {}}
        if s.verify_factory:
            self.log("verify: factory gains")
            f_res = self.verify_set(fits, [FACTORY] * 3, work)
            verified["step"]["factory"], verified["sinusoid"]["factory"] = (
                f_res["step"],
                f_res["sinusoid"],
            )
        self.log("verify: tuned gains")
        t_res = self.verify_set(fits, chosen, work, lag_s)
        verified["step"]["tuned"], verified["sinusoid"]["tuned"] = t_res["step"], t_res["sinusoid"]
        self.move_to(work, 0.8, s.verify_period_s)
        tuned_e = _norm(verified["sinusoid"]["tuned"]["rmse_m"])
        fac = verified["sinusoid"].get("factory")
        accepted = fac is None or tuned_e < _norm(fac["rmse_m"])
        if write_ram and accepted:
            self.write_gains(chosen)
            for sid in s.ids:
                self.bus.write(sid, XM430.BUS_WATCHDOG.address, b"\x00")
        else:
            self.restore()
        self.hold_goals()
        nm, b_emf = self.nm_per_pwm, s.stall_torque_nm / (s.no_load_speed_rpm * 2 * math.pi / 60)
        return {
            "accepted": accepted,
            "duration_s": self.clock() - t_start,
            "gains": [
                {"id": sid, **g.as_dict(), **({} if lag_s is None else {"servo_lag_s": lag_s})}
                for sid, g in zip(s.ids, chosen, strict=True)
            ],
            "found_gains": [{"id": sid, **self.found_gains(sid).as_dict()} for sid in s.ids],
            "identified": [
                {
                    "id": sid,
                    "inertia_pwm_s2": f.inertia_pwm_s2,
                    "inertia_std_pwm_s2": f.inertia_std,
                    "damping_pwm_s": f.damping_pwm_s,
                    "damping_std_pwm_s": f.damping_std,
                    "coulomb_pwm": f.coulomb_pwm,
                    "coulomb_std_pwm": f.coulomb_std,
                    "load_offset_pwm": f.offset_pwm,
                    "arm_inertia_pwm_s2": f.arm_inertia_pwm_s2,
                    "command_delay_s": f.delay_s,
                    "fit_residual_pwm": f.residual_pwm,
                    "samples": f.samples,
                    "standing_error_rad": standing[k],
                    **f.si(nm, b_emf),
                }
                for k, (sid, f) in enumerate(zip(s.ids, fits, strict=True))
            ],
            "predicted": [{"id": sid, **pr} for sid, pr in zip(s.ids, predicted, strict=True)],
            "verified": verified,
            "controller": s.controller,
            "target": {
                "objective": "least predicted RMS joint error on the verification sinusoid"
                + (
                    " as ours sends it (its feed-forward at each candidate's gains)"
                    if s.controller == "ours"
                    else " streamed as planned (the thesis's way)"
                ),
                "max_overshoot": s.target.max_overshoot,
                "max_position_d_gain": s.target.max_d,
            },
            "nm_per_pwm": nm,
            "written_to_ram": bool(write_ram and accepted),
        }


def _norm(v: Sequence[float]) -> float:
    return math.sqrt(sum(x * x for x in v))


def _plate_rmse(
    geometry: Geometry, thetas: Sequence[Sequence[float]], cmds: Sequence[Sequence[float]]
) -> list[float]:
    """Per-axis RMSE (m, base frame) of FK(θ) against the plate command."""
    sq = [0.0, 0.0, 0.0]
    n = 0
    for th, c in zip(thetas, cmds, strict=True):
        pt = fk_or_none(geometry, th)
        if pt is None:
            return [math.inf] * 3
        for i in range(3):
            sq[i] += (pt[i] - c[i]) ** 2
        n += 1
    return [math.sqrt(x / n) if n else math.nan for x in sq]
