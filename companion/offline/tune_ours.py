"""The gains ``servos tune --controller ours`` chooses: one set for the three servos (ours'
feed-forward is one for the three: its stiffness K and lag τ₁ are the mean servo's,
``companion.control.servo_ff``), each candidate scored on every joint with the goals ours
sends at that candidate's gains, θ + τ₁θ̇ + τ₂θ̈ + (τ_load + F·tanh(θ̇/0.05))/K, the error
taken against θ (the path ours is asked to follow). Ours' own lag term τ₁ is chosen with
them: b/K (``servo_model_ff``) covers the loop's lag, not the command's delay (the bus,
the servo's cycle, the 200 Hz hold), which stays while b/K shrinks with P, so each
candidate is scored with τ₁ = b/K + each of ``LAG_EXTRA_S``. D = 0 is among ours'
candidates: the D term acts on the error, which a lead keeps small. No integral gain: the
load feed-forward is ours' answer to the static load."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from companion.offline import tune_fit as tf

__all__ = ["FeedForwardPath", "choose_common_gains", "LAG_EXTRA_S", "OURS_D_GAINS"]

LAG_EXTRA_S = (0.0, 0.0025, 0.005, 0.0075, 0.01)  # added to b/K in ours' τ₁ (s)
OURS_D_GAINS = (0, 1500, 3000)


class FeedForwardPath:
    """A planned joint path (samples × 3) with its rates, accelerations and the arm's
    load torque (N·m) along it; ``goals(terms)`` is what ours sends with the feed-forward
    ``terms`` (``servo_model_ff``'s keys)."""

    def __init__(self, theta: Any, omega: Any, alpha: Any, load_nm: Any) -> None:
        self.theta, self.omega = np.asarray(theta), np.asarray(omega)
        self.alpha, self.load_nm = np.asarray(alpha), np.asarray(load_nm)

    def goals(self, terms: dict[str, float]) -> np.ndarray:
        k = terms.get("servo_stiffness_nm_rad", 0.0)
        out = (
            self.theta
            + terms.get("servo_lag_s", 0.0) * self.omega
            + terms.get("servo_accel_ff_s2", 0.0) * self.alpha
        )
        if k > 0.0:
            fr = terms.get("friction_nm", 0.0) * np.tanh(self.omega / 0.05)
            out = out + (self.load_nm + fr) / k
        return np.asarray(out)


def choose_common_gains(
    fits: Sequence[tf.JointFit],
    path: FeedForwardPath,
    t_s: Sequence[float],
    disturbances: Sequence[Callable[[float], float]],
    steps: Sequence[tuple[Sequence[float], Sequence[float], float, Callable[[float], float]]],
    feedforward: Callable[[Sequence[tf.PidGains]], dict[str, float]],
    *,
    target: tf.Target | None = None,
    pwm_limit: float = 885.0,
    current: tf.PidGains | None = None,
) -> tuple[tf.PidGains, float, list[dict[str, float]]]:
    """One gain set for the three joints: the candidates of every joint's grid (and
    ``current``) that meet ``target`` on every joint's step, with the least summed
    predicted RMS joint error on the sinusoid as ours sends it; then FF1 with a
    rectangular profile on the best two, as ``tune_fit.choose_gains`` does. Returns the
    gains, ours' τ₁ (s) and each joint's predicted figures."""
    # no integral for ours: its load feed-forward moves the goal by τ_load/K for a P loop to
    # stand on its reference, and an integral walks the servo onto that moved goal instead
    # (lockstep, seed 3, I 2100: the servos stood 0.37 mm low in z through a whole hold)
    target = replace(target or tf.Target(), d_gains=OURS_D_GAINS, integral_ratios=(0.0,),
                     i_ratios=())  # fmt: skip
    gs = path.theta

    def lagged(g: tf.PidGains) -> list[dict[str, float]]:
        t = feedforward([g] * 3)
        return [{**t, "servo_lag_s": t.get("servo_lag_s", 0.0) + x} for x in LAG_EXTRA_S]

    def score(
        gains: list[tf.PidGains],
    ) -> list[tuple[float, tf.PidGains, list[dict[str, float]]]]:
        cands = [g for g in gains for _ in LAG_EXTRA_S]
        terms = [t for g in gains for t in lagged(g)]
        goals = [path.goals(t) for t in terms]  # per candidate: n × 3
        total = np.zeros(len(cands))
        ok = np.ones(len(cands), bool)
        figs: list[list[dict[str, float]]] = [[] for _ in cands]
        for j, fit in enumerate(fits):
            g_j = np.column_stack([g[:, j] for g in goals])
            x, _ = tf.simulate_joint_batch(
                fit, cands, t_s, g_j, disturbance_pwm=disturbances[j], pwm_limit=pwm_limit
            )
            rms = np.sqrt(np.mean((x - gs[:, j][:, None]) ** 2, axis=0))
            tt, gt, _start, dist_t = steps[j]
            xs, _ = tf.simulate_joint_batch(
                fit, cands, tt, gt, disturbance_pwm=dist_t, pwm_limit=pwm_limit
            )
            for i in range(len(cands)):
                col = [float(v) for v in xs[:, i]]
                if not (math.isfinite(float(rms[i])) and all(map(math.isfinite, col))):
                    ok[i] = False
                    continue
                sf = tf.step_figures(tt, col, col[0], gt[-1])
                ok[i] &= sf["overshoot_fraction"] <= target.max_overshoot
                figs[i].append(
                    {
                        "sinusoid_rms_rad": float(rms[i]),
                        **sf,
                        "servo_lag_s": terms[i]["servo_lag_s"],
                    }
                )
            total += rms**2
        return [(float(math.sqrt(total[i])), cands[i], figs[i]) for i in range(len(cands)) if ok[i]]

    grid: list[tf.PidGains] = []
    for fit in fits:
        grid += [g for g in tf._candidates(fit, target) if g not in grid]
    if current is not None and current not in grid:
        grid.append(current)
    scored = sorted(score(grid), key=lambda c: c[0])
    if not scored:
        raise ValueError("no common gains meet the target on every joint's fitted model")
    dt = np.diff(np.asarray(t_s))
    speed = float(np.max(np.abs(np.diff(gs, axis=0)) / dt[:, None]))
    damping = sum(max(f.damping_pwm_s, 0.0) for f in fits) / len(fits)
    ff_full = 4.0 * damping * tf.RAD_PER_PULSE * 1000.0
    more = [
        replace(
            g0,
            feedforward_1st_gain=min(16383, round(frac * ff_full)),
            profile_velocity=min(32767, math.ceil(factor * speed / tf.PROFILE_VELOCITY_UNIT_RAD_S)),
        )
        for _, g0, _ in scored[:2]
        for factor in target.profile_speed_factors
        for frac in target.ff1_fractions
    ]
    ranked = scored + score(more)
    best = tf.prefer_integral(ranked, target.integral_tolerance, current)
    return best[1], best[2][0]["servo_lag_s"], best[2]
