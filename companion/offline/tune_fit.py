"""The servo tuner's mathematics: fit one joint's model, predict its response, choose gains.

Pure functions (no I/O, no clock). Units: the servo frame (rad, rad/s, rad/s²), torque in
the servo's own PWM units (885 = the full supply voltage), so that nothing rests on the
datasheet's torque constant: the position loop acts in PWM, and the fit is in PWM.

Joint model (one servo with the arm on it, both as they run in place):

    PWM = J'·α + B'·ω + F'·sign(ω) + c + τ_arm(θ, ω, α) / a

``J'`` the servo's own (rotor + gear) inertia, ``B'`` its damping (back-EMF plus viscous
friction), ``F'`` Coulomb friction, ``c`` a constant that takes up what the arm model gets
wrong about the load (its gravity torque mostly), ``τ_arm`` the arm's inverse dynamics in
N·m (``kinematics.dynamics``; the legs' coupling) and ``a = τ_stall·(V/12 V)/885`` the
datasheet's N·m per PWM, used only to bring τ_arm into PWM units. The fit is the linear
least squares of this equation over the samples that move (|ω| above a threshold: the
sign of ω is then known), with each parameter's standard error from the residual's
variance (the scatter of the fit; it does not include a bias of the model). α comes from
central differences of the measured velocities, and every signal passes the same moving
average.

Position loop (e-manual "Position PID Gain", position control mode, a 1 ms cycle assumed):
``PWM = P/128·e + I/65536·Σe + D/16·Δe`` with e in pulses, clamped to the PWM limit. In SI:
``Kp' = P/128/δ`` PWM/rad, ``Kd' = D/16·10⁻³/δ`` PWM/(rad/s), ``Ki' = I/65536·10³/δ``
PWM/(rad·s), δ = 2π/4096 rad a pulse. ``simulate_joint`` runs that loop on the fitted model
(1 ms cycle and integration step, the 4096-pulse encoder, the command delay).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

__all__ = [
    "RAD_PER_PULSE",
    "PidGains",
    "JointFit",
    "fit_joint",
    "interval_means",
    "fit_command_delay",
    "simulate_joint",
    "simulate_joint_batch",
    "step_figures",
    "choose_gains",
    "Target",
]

RAD_PER_PULSE = 2.0 * math.pi / 4096
PROFILE_VELOCITY_UNIT_RAD_S = 0.229 * 2.0 * math.pi / 60.0
_CYCLE_S = 1e-3  # the servo's control cycle (assumed; the e-manual does not give it)
_SUBSTEP_S = 1e-3  # integration step: the control cycle


RETUNE_TOLERANCE = 0.25  # a tuned arm's gains are kept within this of the least error


@dataclass(frozen=True, slots=True)
class PidGains:
    """Position loop gains in the control table's units (0..16383 each)."""

    position_p_gain: int = 800
    position_i_gain: int = 0
    position_d_gain: int = 0
    feedforward_1st_gain: int = 0
    feedforward_2nd_gain: int = 0
    profile_velocity: int = 0  # 0.229 rev/min; 0: no profile (then FF1/FF2 do nothing)

    @property
    def kp_pwm_rad(self) -> float:
        return self.position_p_gain / 128.0 / RAD_PER_PULSE

    @property
    def kd_pwm_s_rad(self) -> float:
        return self.position_d_gain / 16.0 * _CYCLE_S / RAD_PER_PULSE

    @property
    def ki_pwm_rad_s(self) -> float:
        return self.position_i_gain / 65536.0 / _CYCLE_S / RAD_PER_PULSE

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


@dataclass(frozen=True, slots=True)
class JointFit:
    """One joint's fitted model (PWM units) with standard errors (``*_std``)."""

    inertia_pwm_s2: float
    damping_pwm_s: float
    coulomb_pwm: float
    offset_pwm: float
    inertia_std: float
    damping_std: float
    coulomb_std: float
    offset_std: float
    arm_inertia_pwm_s2: float  # the arm's reflected inertia at the work point (model)
    residual_pwm: float  # RMS of the fit's residual
    samples: int
    delay_s: float = 0.0  # command delay: goal written → acted on

    @property
    def total_inertia_pwm_s2(self) -> float:
        return self.inertia_pwm_s2 + self.arm_inertia_pwm_s2

    def si(self, nm_per_pwm: float, back_emf_nm_s: float) -> dict[str, float]:
        """The figures in N·m units through the datasheet's torque per PWM: rotor inertia
        (kg·m²), viscous friction beyond the back-EMF (N·m·s/rad), Coulomb friction (N·m)."""
        return {
            "rotor_inertia_kg_m2": self.inertia_pwm_s2 * nm_per_pwm,
            "rotor_inertia_std_kg_m2": self.inertia_std * nm_per_pwm,
            "viscous_nm_s": self.damping_pwm_s * nm_per_pwm - back_emf_nm_s,
            "viscous_std_nm_s": self.damping_std * nm_per_pwm,
            "friction_nm": self.coulomb_pwm * nm_per_pwm,
            "friction_std_nm": self.coulomb_std * nm_per_pwm,
            "load_offset_nm": self.offset_pwm * nm_per_pwm,
        }


def _local_slope(t: np.ndarray, y: np.ndarray, half: int) -> np.ndarray:
    """dy/dt at each sample: the slope of a line through the 2·half+1 samples around it."""
    n = len(t)
    out = np.zeros(n)
    for k in range(n):
        lo, hi = max(0, k - half), min(n, k + half + 1)
        tt, yy = t[lo:hi] - t[lo:hi].mean(), y[lo:hi]
        den = float(np.dot(tt, tt))
        out[k] = float(np.dot(tt, yy - yy.mean())) / den if den > 0 else 0.0
    return out


def _smooth(y: np.ndarray, half: int) -> np.ndarray:
    k = np.ones(2 * half + 1) / (2 * half + 1)
    pad = np.pad(y, half, mode="edge")
    return np.convolve(pad, k, mode="valid")


def interval_means(
    t_s: Sequence[float],
    goal_rad: Sequence[float],
    theta_rad: Sequence[float],
    omega_rad_s: Sequence[float],
    gains: PidGains,
    pwm_cap: float,
) -> tuple[np.ndarray, ...]:
    """Over each interval between two reads: its middle time, mean PWM, mean speed, mean
    acceleration and mean angle. A read of PWM is the value of one control cycle, at the
    end of an interval in which the error shrank since the last goal write: it is not the
    interval's mean, and at a 4 ms read period that biases J' by 10–20 %. The mean PWM of
    a P-only loop (the identification runs at the factory gains, P only) is known from
    the goal in force and the mean angle: Kp'·(goal − (θₖ + θₖ₊₁)/2), clamped to the cap."""
    if gains.position_i_gain or gains.position_d_gain:
        raise ValueError("interval means need a P-only position loop")
    t = np.asarray(t_s, float)
    g = np.asarray(goal_rad, float)
    x = np.asarray(theta_rad, float)
    w = np.asarray(omega_rad_s, float)
    dt = np.diff(t)
    x_mid = 0.5 * (x[1:] + x[:-1])
    u = np.clip(gains.kp_pwm_rad * (g[:-1] - x_mid), -pwm_cap, pwm_cap)
    return 0.5 * (t[1:] + t[:-1]), u, 0.5 * (w[1:] + w[:-1]), np.diff(w) / dt, x_mid


def fit_joint(
    t_s: Sequence[float],
    pwm: Sequence[float],
    omega_rad_s: Sequence[float],
    arm_pwm: Sequence[float],
    *,
    alpha_rad_s2: Sequence[float] | None = None,
    arm_inertia_pwm_s2: float = 0.0,
    min_speed_rad_s: float = 0.08,
    half_window: int = 2,
) -> JointFit:
    """Least squares of ``PWM − τ_arm/a = J'α + B'ω + F'sign(ω) + c`` over the moving
    samples (or intervals: ``interval_means``, which gives ``alpha_rad_s2``). ``arm_pwm``:
    τ_arm/a at each (the arm's inverse dynamics, PWM). Raises ValueError when too few
    samples move or the regressors are degenerate."""
    t = np.asarray(t_s, float)
    w_raw = np.asarray(omega_rad_s, float)
    # one moving average on every signal (linear filters commute: the equation holds
    # between the filtered signals), α by central differences before it if not given
    a_raw = np.gradient(w_raw, t) if alpha_rad_s2 is None else np.asarray(alpha_rad_s2, float)
    alpha = _smooth(a_raw, half_window)
    w = _smooth(w_raw, half_window)
    y = _smooth(np.asarray(pwm, float) - np.asarray(arm_pwm, float), half_window)
    keep = np.abs(w) >= min_speed_rad_s
    keep[: half_window + 1] = False
    keep[-half_window - 1 :] = False
    n = int(keep.sum())
    if n < 40:
        span = float(t[-1] - t[0]) if len(t) > 1 else 0.0
        raise ValueError(
            f"only {n} moving samples to fit (need 40; {len(t)} reads in {span:.2f} s): "
            "the excitation too small or the reads too slow"
        )
    x = np.column_stack([alpha[keep], w[keep], np.sign(w[keep]), np.ones(n)])
    yk = y[keep]
    coef, *_ = np.linalg.lstsq(x, yk, rcond=None)
    res = yk - x @ coef
    dof = max(1, n - 4)
    s2 = float(res @ res) / dof
    try:
        cov = s2 * np.linalg.inv(x.T @ x)
    except np.linalg.LinAlgError as e:
        raise ValueError(f"degenerate excitation: {e}") from e
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    return JointFit(
        inertia_pwm_s2=float(coef[0]),
        damping_pwm_s=float(coef[1]),
        coulomb_pwm=float(coef[2]),
        offset_pwm=float(coef[3]),
        inertia_std=float(std[0]),
        damping_std=float(std[1]),
        coulomb_std=float(std[2]),
        offset_std=float(std[3]),
        arm_inertia_pwm_s2=float(arm_inertia_pwm_s2),
        residual_pwm=math.sqrt(s2),
        samples=n,
    )


def fit_command_delay(
    goal_t_s: Sequence[float],
    t_s: Sequence[float],
    goal_rad: Sequence[float],
    present_rad: Sequence[float],
    pwm: Sequence[float],
    gains: PidGains,
    *,
    max_delay_s: float = 0.012,
    step_s: float = 0.0005,
) -> float:
    """The delay d between writing a goal (at ``goal_t_s``) and the servo acting on it
    (states read at ``t_s``): the d for which the
    P and D terms of the goal written d earlier best explain the measured PWM (the I term's
    part is a slow offset, taken out with the mean)."""
    tg = np.asarray(goal_t_s, float)
    t = np.asarray(t_s, float)
    g = np.asarray(goal_rad, float)
    x = np.asarray(present_rad, float)
    u = np.asarray(pwm, float)
    best, best_d = math.inf, 0.0
    d = 0.0
    while d <= max_delay_s + 1e-12:
        # the goal is held between writes: the last write at or before t − d
        idx = np.searchsorted(tg, t - d, side="right") - 1
        gd = np.where(idx >= 0, g[np.clip(idx, 0, None)], g[0])
        e = gd - x
        de = np.gradient(e, t) * _CYCLE_S if gains.position_d_gain else 0.0
        pred = gains.kp_pwm_rad * e + gains.kd_pwm_s_rad / _CYCLE_S * de
        r = u - pred
        r = r - r.mean()
        cost = float(r @ r)
        if cost < best:
            best, best_d = cost, d
        d += step_s
    return best_d


def simulate_joint(
    fit: JointFit,
    gains: PidGains,
    t_s: Sequence[float],
    goal_rad: Sequence[float],
    *,
    disturbance_pwm: Callable[[float], float] | None = None,
    start_rad: float | None = None,
    pwm_limit: float = 885.0,
) -> tuple[list[float], list[float]]:
    """The joint's present position (rad) and PWM at each ``t_s`` (read just before that
    sample's goal write), the goal ``goal_rad[k]`` written at ``t_s[k]`` and acted on after
    ``fit.delay_s``, through the rectangular profile when ``gains.profile_velocity`` is set
    (the trajectory runs toward the goal at that speed; FF1 acts on its velocity). Starts
    at rest at ``start_rad`` (default: where the load leaves it below the first goal), the
    integral holding the load there. Friction: Coulomb F' while turning, and holding at rest
    up to F' (no separate stiction figure is identified)."""
    j = max(fit.total_inertia_pwm_s2, 1e-6)
    b, f, c = fit.damping_pwm_s, max(fit.coulomb_pwm, 0.0), fit.offset_pwm
    kp = gains.position_p_gain / 128.0
    ki = gains.position_i_gain / 65536.0
    kd = gains.position_d_gain / 16.0
    kff1 = gains.feedforward_1st_gain / 4.0
    # rectangular profile (Profile Acceleration 0): the trajectory runs at Profile Velocity
    v_prof = gains.profile_velocity * PROFILE_VELOCITY_UNIT_RAD_S / RAD_PER_PULSE * _CYCLE_S
    dist = disturbance_pwm or (lambda _t: 0.0)
    hold0 = c + dist(t_s[0])  # PWM that holds the joint at the start
    if start_rad is not None:
        theta = start_rad
    elif ki > 0 or kp <= 0:
        theta = goal_rad[0]
    else:  # P only: it stands off its goal by the holding PWM over Kp
        theta = goal_rad[0] - hold0 / kp * RAD_PER_PULSE
    omega = 0.0
    integral = hold0 / ki if ki > 0 else 0.0
    traj = goal_rad[0] / RAD_PER_PULSE
    prev_e = 0.0
    pwm = 0.0
    out_x, out_u = [], []
    t = t_s[0]
    k_goal = 0  # the goal in force
    next_cycle = t
    n = len(t_s)
    for k in range(n):
        t_end = t_s[k]
        while t < t_end - 1e-12:
            if t >= next_cycle - 1e-12:
                while k_goal + 1 < n and t_s[k_goal + 1] + fit.delay_s <= t + 1e-12:
                    k_goal += 1
                goal_p = goal_rad[k_goal] / RAD_PER_PULSE
                tv = 0.0  # pulses per ms
                if v_prof > 0 and abs(goal_p - traj) > v_prof:
                    tv = math.copysign(v_prof, goal_p - traj)
                    traj += tv
                else:
                    traj = goal_p
                e = traj - round(theta / RAD_PER_PULSE)
                integral += e
                if ki > 0:
                    cap = pwm_limit / ki
                    integral = min(max(integral, -cap), cap)
                pwm = kp * e + ki * integral + kd * (e - prev_e) + kff1 * tv
                pwm = min(max(pwm, -pwm_limit), pwm_limit)
                prev_e = e
                next_cycle += _CYCLE_S
            h = min(_SUBSTEP_S, t_end - t)
            drive = pwm - c - dist(t) - b * omega
            if abs(omega) < 1e-4 and abs(drive) <= f:
                omega = 0.0
            else:
                fr = f * (
                    math.copysign(1.0, omega) if abs(omega) >= 1e-4 else math.copysign(1.0, drive)
                )
                omega_new = omega + (drive - fr) / j * h
                if omega != 0.0 and omega_new * omega < 0 and abs(drive) <= f:
                    omega_new = 0.0
                omega = omega_new
            theta += omega * h
            t += h
        out_x.append(theta)
        out_u.append(pwm)
    return out_x, out_u


def simulate_joint_batch(
    fit: JointFit,
    gains: Sequence[PidGains],
    t_s: Sequence[float],
    goal_rad: Sequence[float],
    *,
    disturbance_pwm: Callable[[float], float] | None = None,
    start_rad: float | None = None,
    pwm_limit: float = 885.0,
) -> tuple[np.ndarray, np.ndarray]:
    """``simulate_joint`` for several gain sets at once (arrays: samples × gain sets): the
    same arithmetic on arrays (the gain search runs dozens; one alone is faster in
    ``simulate_joint``'s plain floats)."""
    jm = max(fit.total_inertia_pwm_s2, 1e-6)
    b, f, c = fit.damping_pwm_s, max(fit.coulomb_pwm, 0.0), fit.offset_pwm
    kp = np.array([g.position_p_gain / 128.0 for g in gains])
    ki = np.array([g.position_i_gain / 65536.0 for g in gains])
    kd = np.array([g.position_d_gain / 16.0 for g in gains])
    kff1 = np.array([g.feedforward_1st_gain / 4.0 for g in gains])
    # rectangular profile (Profile Acceleration 0): the trajectory runs at Profile Velocity
    v_prof = np.array(
        [g.profile_velocity * PROFILE_VELOCITY_UNIT_RAD_S / RAD_PER_PULSE * _CYCLE_S for g in gains]
    )
    has_i = ki > 0
    ki_safe = np.where(has_i, ki, 1.0)
    dist = disturbance_pwm or (lambda _t: 0.0)
    hold0 = c + dist(t_s[0])  # PWM that holds the joint at the start
    n_g = len(gains)
    if start_rad is not None:
        theta = np.full(n_g, float(start_rad))
    else:  # P only: it stands off its goal by the holding PWM over Kp
        off = np.where(has_i | (kp <= 0), 0.0, hold0 / np.where(kp > 0, kp, 1.0))
        theta = goal_rad[0] - off * RAD_PER_PULSE
    omega = np.zeros(n_g)
    integral = np.where(has_i, hold0 / ki_safe, 0.0)
    traj = np.full(n_g, goal_rad[0] / RAD_PER_PULSE)
    prev_e = np.zeros(n_g)
    pwm = np.zeros(n_g)
    n = len(t_s)
    out_x = np.empty((n, n_g))
    out_u = np.empty((n, n_g))
    t = t_s[0]
    next_cycle = t
    k_goal = 0  # the goal in force
    cap = pwm_limit / ki_safe
    for k in range(n):
        t_end = t_s[k]
        while t < t_end - 1e-12:
            if t >= next_cycle - 1e-12:  # the servo's control cycle
                while k_goal + 1 < n and t_s[k_goal + 1] + fit.delay_s <= t + 1e-12:
                    k_goal += 1
                goal_p = goal_rad[k_goal] / RAD_PER_PULSE
                d = goal_p - traj
                move = (v_prof > 0) & (np.abs(d) > v_prof)
                tv = np.where(move, np.copysign(v_prof, d), 0.0)  # pulses per ms
                traj = np.where(move, traj + tv, goal_p)
                e = traj - np.round(theta / RAD_PER_PULSE)
                integral = integral + e
                integral = np.where(has_i, np.clip(integral, -cap, cap), integral)
                pwm = kp * e + ki * integral + kd * (e - prev_e) + kff1 * tv
                pwm = np.clip(pwm, -pwm_limit, pwm_limit)
                prev_e = e
                next_cycle += _CYCLE_S
            h = min(next_cycle - t, t_end - t)  # to the next cycle or the next read
            drive = pwm - c - dist(t) - b * omega
            moving = np.abs(omega) >= 1e-4
            held = ~moving & (np.abs(drive) <= f)
            fr = f * np.where(moving, np.sign(omega), np.sign(drive))
            omega_new = omega + (drive - fr) / jm * h
            stops = (omega != 0.0) & (omega_new * omega < 0) & (np.abs(drive) <= f)
            omega = np.where(held | stops, 0.0, omega_new)
            theta = theta + omega * h
            t += h
        out_x[k] = theta
        out_u[k] = pwm
    return out_x, out_u


def step_figures(
    t_s: Sequence[float], x_rad: Sequence[float], start: float, goal: float
) -> dict[str, float]:
    """Overshoot (fraction of the step), 10–90 % rise time (s), final error (rad), RMS error."""
    span = goal - start
    sign = math.copysign(1.0, span)
    frac = [(x - start) / span for x in x_rad]
    t10 = next((t for t, f in zip(t_s, frac, strict=True) if f >= 0.1), math.nan)
    t90 = next((t for t, f in zip(t_s, frac, strict=True) if f >= 0.9), math.nan)
    over = max(0.0, max(sign * (x - goal) for x in x_rad)) / abs(span)
    return {
        "overshoot_fraction": over,
        "rise_10_90_s": t90 - t10,
        "final_error_rad": x_rad[-1] - goal,
    }


@dataclass(frozen=True, slots=True)
class Target:
    """What the tuner aims for: the least predicted RMS error on the verification
    sinusoid (joint space), with a predicted overshoot ≤ ``max_overshoot`` on the 10 mm
    plate step, and ``position_d_gain`` ≤ ``max_d`` (one encoder pulse in one cycle moves
    the PWM by D/16: 3000 → 188 of 885). The thesis sinusoid's 8 cm at 2 Hz in z asks for
    most of the servos' no-load speed, so the PWM may saturate on it: the model has the
    limit, and no headroom is asked for."""

    max_overshoot: float = 0.10
    max_d: int = 3000
    max_p: int = 6000
    zetas: tuple[float, ...] = (0.45, 0.6, 0.8)
    d_gains: tuple[int, ...] = (1500, 3000)
    integral_ratios: tuple[float, ...] = (0.0, 0.15)  # ωi/ωn
    ff1_fractions: tuple[float, ...] = (0.5, 1.0)  # of the FF1 that cancels B'
    profile_speed_factors: tuple[float, ...] = (1.2, 2.5)  # over the sinusoid's top speed
    # of the candidates within this fraction of the least sinusoid error, the one with the
    # most integral: the sinusoid does not score the standing error that friction and an
    # unmodelled load leave a P loop (±F/Kp), which the integral walks out
    integral_tolerance: float = 0.10
    i_ratios: tuple[float, ...] = (0.02, 0.05, 0.1)  # ωi/ωn tried on the chosen gains


def _candidates(fit: JointFit, target: Target) -> list[PidGains]:
    j = max(fit.total_inertia_pwm_s2, 1e-6)
    out = []
    for d in target.d_gains:
        if d > target.max_d:
            continue
        kd = d / 16.0 * _CYCLE_S / RAD_PER_PULSE
        damping = max(fit.damping_pwm_s, 0.0) + kd
        for z in target.zetas:
            wn = damping / (2.0 * z * j)
            kp = j * wn * wn
            p = round(kp * 128.0 * RAD_PER_PULSE)
            p = min(max(p, 100), target.max_p)
            for r in target.integral_ratios:
                ki = (p / 128.0 / RAD_PER_PULSE) * wn * r
                i = min(16383, round(ki * 65536.0 * _CYCLE_S * RAD_PER_PULSE))
                out.append(PidGains(p, i, d))
    return out


def choose_gains(
    fit: JointFit,
    sinusoid: tuple[Sequence[float], Sequence[float], Callable[[float], float]],
    step: tuple[Sequence[float], Sequence[float], float, Callable[[float], float]],
    *,
    target: Target = Target(),
    pwm_limit: float = 885.0,
    current: PidGains | None = None,
) -> tuple[PidGains, dict[str, float]]:
    """The candidate gains (a grid over D, damping ratio and integral ratio around the
    fitted model; ``current`` among them) that meet ``target`` with the least predicted
    sinusoid RMS error. ``sinusoid`` = (t_s, goal_rad, disturbance), ``step`` = (t_s,
    goal_rad, start_rad, disturbance). Returns the gains and their predicted figures."""
    ts, gs, dist_s = sinusoid
    tt, gt, _start, dist_t = step

    def score(cands: Sequence[PidGains]) -> list[tuple[float, PidGains, dict[str, float]]]:
        x, _ = simulate_joint_batch(fit, cands, ts, gs, disturbance_pwm=dist_s, pwm_limit=pwm_limit)
        rms = np.sqrt(np.mean((x - np.asarray(gs)[:, None]) ** 2, axis=0))
        xs, _ = simulate_joint_batch(
            fit, cands, tt, gt, disturbance_pwm=dist_t, pwm_limit=pwm_limit
        )
        out = []
        for i, g in enumerate(cands):
            col = [float(v) for v in xs[:, i]]
            if not (math.isfinite(float(rms[i])) and all(map(math.isfinite, col))):
                continue
            sf = step_figures(tt, col, col[0], gt[-1])
            if sf["overshoot_fraction"] <= target.max_overshoot:
                out.append((float(rms[i]), g, {"sinusoid_rms_rad": float(rms[i]), **sf}))
        return out

    scored = score(_candidates(fit, target) + ([current] if current is not None else []))
    if not scored:
        raise ValueError("no candidate gains meet the target on the fitted model")
    scored.sort(key=lambda c: c[0])
    # then, on the best few, velocity feed-forward through a rectangular profile: FF1 =
    # 4·B'·δ·1000 would cancel the damping's lag (KFF1 = FF1/4 PWM per pulse/ms of the
    # trajectory's velocity); the profile's speed, a multiple of the sinusoid's top speed
    speed = max(
        abs(b - a) / (t1 - t0) for a, b, t0, t1 in zip(gs, gs[1:], ts, ts[1:], strict=False)
    )
    ff_full = 4.0 * max(fit.damping_pwm_s, 0.0) * RAD_PER_PULSE * 1000.0
    more = [
        replace(
            g0,
            feedforward_1st_gain=min(16383, round(frac * ff_full)),
            profile_velocity=min(32767, math.ceil(factor * speed / PROFILE_VELOCITY_UNIT_RAD_S)),
        )
        for _, g0, _ in scored[:2]
        for factor in target.profile_speed_factors
        for frac in target.ff1_fractions
    ]
    ranked = scored + score(more)
    top = min(ranked, key=lambda c: c[0])[1]
    ranked += score(integral_variants(top, fit.total_inertia_pwm_s2, target))
    best = prefer_integral(ranked, target.integral_tolerance, current)
    return best[1], best[2]


def integral_variants(g: PidGains, inertia_pwm_s2: float, target: Target) -> list[PidGains]:
    """``g`` with an integral term: ωi = ratio · ωn for each of ``target.i_ratios``, ωn the
    loop's natural frequency on the fitted inertia (I capped at its 16383)."""
    kp = g.position_p_gain / 128.0 / RAD_PER_PULSE
    wn = math.sqrt(kp / max(inertia_pwm_s2, 1e-6))
    out = []
    for r in target.i_ratios:
        i = min(16383, round(kp * wn * r * 65536.0 * _CYCLE_S * RAD_PER_PULSE))
        if i > 0:
            out.append(replace(g, position_i_gain=i))
    return out


def prefer_integral(
    scored: Sequence[tuple[float, PidGains, Any]],
    tolerance: float,
    current: PidGains | None = None,
) -> Any:
    """Of ``scored`` (error, gains, figures) within ``tolerance`` of the least error: the
    ``current`` gains (those found on the arm: a re-run on a tuned arm keeps what it need
    not change; the objective is flat near its least, and a fit's noise would otherwise
    move the choice between candidates far apart), else the one with the largest I gain
    (ties: the least error). Gains found that are not the factory's (a tuned arm) are kept
    within ``RETUNE_TOLERANCE`` of the least: a re-run replaces them only for a choice
    predicted that much better (one joint of ten drawn chains moved P 78 % on a 10 % band)."""
    least = min(c[0] for c in scored)
    if current is not None and current != PidGains():
        keep = max(tolerance, RETUNE_TOLERANCE)
        for c in scored:
            if c[1] == current and c[0] <= least * (1.0 + keep):
                return c
    near = [c for c in scored if c[0] <= least * (1.0 + tolerance)]
    for c in near:
        if current is not None and c[1] == current:
            return c
    return min(near, key=lambda c: (-c[1].position_i_gain, c[0]))
