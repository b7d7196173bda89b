"""The pose path's share of ours' lockstep mocap hold error: ``python -m sitl.bench.hold_parts``.

The hold of ``sitl.bench.hold_lockstep`` (ours, the demo's config and script), its plate's
error against the truth (NED, per axis, the scored window) split exactly into three parts:

* ``capture_m``: the held world point's own error (the companion's goal − the true plate at
  the first HOLD_WORLD tick; constant over the window, the refinements all done before it);
* ``estimate``: each tick, the pose estimate's error mapped to the plate —
  world_from_base(base_from_world(goal, estimate), truth) − goal, the truth interpolated at
  the estimate's own time: where the plate would be if the arm put it exactly where the
  controller asked (of which ``estimate_attitude``: the attitude's error × the lever arm,
  ``estimate_position``: the body position's error);
* ``rest``: the plate − that point (the servos, the IK and the motion limiter, the delay).

Their RMS add in quadrature only as far as they are uncorrelated (``corr_estimate_rest``;
the servos pass part of the estimate's noise, so ``rest`` also holds the servos' response to
it). ``--oracle`` adds the same hold with the estimate replaced by the truth (``oest``), the
capture's smoothing replaced by the truth (``ocap``) and both (``oboth``): the hold's error
with a perfect pose path — what the servos and the held base point (encoder, friction) leave.

``--mocap-noise K_POS:K_ATT`` scales the simulated mocap's white noise (0.3 mm, 0.05°) for
the run (the filter's settings unchanged): how the floor follows the mocap's noise.
``--config JSON`` merges config tables into every run's (the former mocap filter:
``{"pose": {"mocap_accel_sigma_m_s2": 0.5, "mocap_attitude_smoothing_s": 0.04,
"mocap_imu_lag_fit": false, "mocap_capture_vertical_half_window_s": 0.5}}``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from typing import Any

import numpy as np

__all__ = ["hold_parts", "split"]


def _truth_at(steps: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """The body's true (position NED, q_ned_from_frd) at t, linear between physics steps."""
    ts = steps[:, 0]
    k = min(max(int(np.searchsorted(ts, t)), 1), len(ts) - 1)
    a = (t - ts[k - 1]) / (ts[k] - ts[k - 1])
    r = steps[k - 1] * (1.0 - a) + steps[k] * a
    return r[1:4], r[4:8] / np.linalg.norm(r[4:8])


class _Recorder:
    """The probe: the body's truth every physics step, the loop's pose, goal and the plate
    every tick; with ``oracle_estimate`` / ``oracle_capture`` it swaps the pose keeper's
    estimate / capture smoothing for the truth on its first call; ``mocap_noise`` scales the
    simulated mocap's noise then."""

    def __init__(self, oracle_estimate: bool, oracle_capture: bool, mocap_noise: Any) -> None:
        self.steps: list[tuple[float, ...]] = []
        self.ticks: list[dict[str, Any]] = []
        self._oe, self._oc, self._noise = oracle_estimate, oracle_capture, mocap_noise
        self._started = False
        self.world: Any = None

    def _start(self, world: Any, loop: Any) -> None:
        self._started = True
        self.world = world
        if self._noise is not None:
            est = world.sim.estimator
            s = est.settings
            est.set_settings(dataclasses.replace(
                s, mocap_pos_noise_m=s.mocap_pos_noise_m * self._noise[0],
                mocap_att_noise_deg=s.mocap_att_noise_deg * self._noise[1],
            ))  # fmt: skip
        if self._oe:
            loop.pose.estimator = _OracleEstimate(loop.pose.estimator, world)
        if self._oc:
            rec = self

            def smoothing(t_s: float) -> Any:
                def steps() -> Any:
                    yield
                    p, q = _truth_at(np.array(rec.steps), t_s)
                    return (tuple(p.tolist()), tuple(q.tolist()))

                return steps()

            loop.pose.smoothing = smoothing

    def __call__(self, what: str, world: Any, loop: Any) -> None:
        if not self._started:
            self._start(world, loop)
        s = world.sim.body.state
        t = world.t_of_step(world.k)
        if what == "step":
            self.steps.append((t, *s.position_ned_m.tolist(), *s.q_ned_from_frd.tolist()))
            return
        pose = loop.body_pose
        self.ticks.append({
            "t": t, "mode": loop.modes.mode.name,
            "pose": None if pose is None
            else (pose.t_s, tuple(pose.position_ned_m), tuple(pose.q_ned_from_frd)),
            "goal": loop.modes.goal_world_ned_m,
            "mount": (tuple(loop.ctl.base_position_frd_m), tuple(loop.ctl.q_frd_from_base)),
            "plate": world.true_plate_ned_m(),
        })  # fmt: skip


class _OracleEstimate:
    """The pose filter still fed, but answering with the truth (its other figures kept):
    the lockstep lead is 0, and a query ahead is carried by the true velocity and rates."""

    def __init__(self, inner: Any, world: Any) -> None:
        self._inner = inner
        self._world = world

    def update(self, s: Any) -> Any:
        return self._inner.update(s)

    def __getattr__(self, k: str) -> Any:
        return getattr(self._inner, k)

    def estimate_at(self, t_s: float) -> Any:
        from estimators.common import integrate_quat

        e = self._inner.estimate_at(t_s)
        st = self._world.sim.body.state
        dt = t_s - self._world.t_of_step(self._world.k)
        p = st.position_ned_m + st.velocity_ned_m_s * dt
        w = tuple(st.rates_frd_rad_s.tolist())
        q = integrate_quat(tuple(st.q_ned_from_frd.tolist()), w, dt)
        return dataclasses.replace(
            e, position_ned_m=tuple(p.tolist()), q_ned_from_frd=q,
            velocity_ned_m_s=tuple(st.velocity_ned_m_s.tolist()), rates_frd_rad_s=w,
        )  # fmt: skip


def split(rec: _Recorder, n_scored: int) -> dict[str, Any]:
    """The scored window's error in parts (module docstring), m, NED per axis."""
    from companion.control.controller import BodyPose, base_from_world, world_from_base

    steps = np.array(rec.steps)
    hw = [tk for tk in rec.ticks if tk["mode"] == "HOLD_WORLD"]
    truth_goal = np.array(hw[0]["plate"])
    scored = hw[-n_scored:]
    total, est, att, pos, rest = [], [], [], [], []
    for tk in scored:
        g = tk["goal"]
        mb, mq = tk["mount"]
        t_p, p_e, q_e = tk["pose"]
        p_t, q_t = _truth_at(steps, t_p)
        tru = BodyPose(t_p, tuple(p_t.tolist()), tuple(q_t.tolist()))
        asked = base_from_world(g, BodyPose(t_p, p_e, q_e), mb, mq)
        w = np.array(world_from_base(asked, tru, mb, mq))
        w_att = world_from_base(base_from_world(g, BodyPose(t_p, tru.position_ned_m, q_e), mb, mq),
                                tru, mb, mq)  # fmt: skip
        plate = np.array(tk["plate"])
        total.append(plate - truth_goal)
        est.append(w - np.array(g))
        att.append(np.array(w_att) - np.array(g))
        pos.append(p_t - np.array(p_e))
        rest.append(plate - w)
    goals = {tk["goal"] for tk in scored}
    a, b = np.array(est), np.array(rest)

    def rms(x: Any) -> list[float]:
        x = np.asarray(x)
        return [float(v) for v in np.sqrt((x * x).mean(axis=0))]

    def corr(k: int) -> float | None:
        sa, sb = a[:, k].std(), b[:, k].std()
        return float(np.corrcoef(a[:, k], b[:, k])[0, 1]) if sa > 0 and sb > 0 else None

    return {
        "total_rmse_m": rms(total),
        "capture_m": [float(v) for v in np.array(scored[0]["goal"]) - truth_goal],
        "estimate_rms_m": rms(a),
        "estimate_attitude_rms_m": rms(att),
        "estimate_position_rms_m": rms(pos),
        "rest_rms_m": rms(b),
        "corr_estimate_rest": [corr(k) for k in range(3)],
        "goals_scored": len(goals),  # 1: no refinement inside the window
    }


def hold_parts(
    seed: int, tuned_config: dict[str, Any] | None = None, *, oracle_estimate: bool = False,
    oracle_capture: bool = False, mocap_noise: tuple[float, float] | None = None, **kw: Any,
) -> dict[str, Any]:  # fmt: skip
    """One lockstep hold of ours on ``seed``'s world (``hold_lockstep``), its figures and
    their split (``split``)."""
    from sitl.bench.hold_lockstep import hold_lockstep

    rec = _Recorder(oracle_estimate, oracle_capture, mocap_noise)
    r = hold_lockstep(seed, "ours", tuned_config=tuned_config, probe=rec, **kw)
    return {"rmse_m": r["rmse_m"], "mean_m": r["mean_m"], **split(rec, r["n"])}


def _tuned(seed: int) -> dict[str, Any]:
    from sitl.bench.tune_lockstep import tune_lockstep
    from sitl.demo.tuning import config_extra

    return config_extra(tune_lockstep("ours", seed))


def _seeds(text: str) -> list[int]:
    try:
        return [int(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"must be integers joined by commas, got {text!r}"
        ) from None


def _noise(text: str) -> tuple[float, ...]:
    try:
        k = tuple(float(v) for v in text.split(":"))
    except ValueError:
        k = ()
    if len(k) != 2 or not all(math.isfinite(v) and v >= 0.0 for v in k):
        raise argparse.ArgumentTypeError(f"must be K_POS:K_ATT, two scales >= 0, got {text!r}")
    return k


def _tables(text: str) -> dict[str, Any]:
    try:
        t = json.loads(text)
    except json.JSONDecodeError as e:
        raise argparse.ArgumentTypeError(f"must be a JSON object of tables: {e}") from None
    if not (isinstance(t, dict) and all(isinstance(v, dict) for v in t.values())):
        raise argparse.ArgumentTypeError('must be a JSON object of tables ({"pose": {...}})')
    return t


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.bench.hold_parts", description=__doc__)
    p.add_argument("--seeds", type=_seeds, default=[1, 2, 3, 4, 5],
                   help="worlds (and servo draws), e.g. 1,2,3")  # fmt: skip
    p.add_argument("--gains", default="both", choices=("factory", "tuned", "both"))
    p.add_argument("--oracle", action="store_true", help="also with the truth's pose path")
    p.add_argument("--mocap-noise", type=_noise, default=None,
                   help="K_POS:K_ATT, the mocap's noise scaled")  # fmt: skip
    p.add_argument("--config", type=_tables, default={},
                   help="JSON config tables merged into each run's")  # fmt: skip
    p.add_argument("--out", help="write the JSON here")
    a = p.parse_args(argv)
    noise = a.mocap_noise
    variants = {"real": (False, False)}
    if a.oracle:
        variants |= {"oest": (True, False), "ocap": (False, True), "oboth": (True, True)}
    out: dict[str, Any] = {
        "command": "python -m sitl.bench.hold_parts " + " ".join(argv or sys.argv[1:])
    }
    for seed in a.seeds:
        gains = ("factory", "tuned") if a.gains == "both" else (a.gains,)
        for g in gains:
            cfg = _tuned(seed) if g == "tuned" else {}
            for table, keys in a.config.items():
                cfg[table] = {**cfg.get(table, {}), **keys}
            for name, (oe, oc) in variants.items():
                r = hold_parts(seed, cfg or None, oracle_estimate=oe, oracle_capture=oc,
                               mocap_noise=noise)  # fmt: skip
                out[f"{seed}/{g}/{name}"] = r
                f = lambda x: "/".join(f"{1e3 * v:.3f}" for v in x)  # noqa: E731
                print(f"seed {seed} {g} {name}: hold {f(r['rmse_m'])} mm; capture "
                      f"{f(r['capture_m'])}, estimate {f(r['estimate_rms_m'])} (attitude "
                      f"{f(r['estimate_attitude_rms_m'])}, position "
                      f"{f(r['estimate_position_rms_m'])}), rest {f(r['rest_rms_m'])}",
                      file=sys.stderr, flush=True)  # fmt: skip
    text = json.dumps(out, indent=1)
    if a.out:
        with open(a.out, "w") as fh:
            fh.write(text + "\n")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
