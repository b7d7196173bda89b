"""`delta-companion bench imu-hold`: the IMU-only hold against arm-off, band by band.

The demo's hold (``delta-companion demo --scenarios hold_world_imu_only``) takes minutes per
run; this replays its inputs in seconds: the vehicle of ``sitl.vehicle`` (seeded wind,
airborne at 5 m as the demo's world) and the IMU its autopilot reports (the estimate
model's specific force and gyro, 200 Hz, the autopilot's attitude beside each sample as
``companion.control.pose_source`` passes it), fed to the companion's own
``estimators.imu_translation.ImuTranslation`` built by ``make_estimator`` from a config.
Per seed the IMU's noise constants are drawn (``draw_settings``: each 0.5–2 × its
default, log-uniform). Every ``step_s`` a hold starts (the capture) and lasts ``hold_s``;
per hold and axis (NED, m):

- ``off``: the plate's true motion since the capture, p(t) + R(t) b − (p(t_c) + R(t_c) b)
  (b: the plate in FRD);
- ``ours``: the plate with the arm placing it perfectly at the world point from (p̂, q̂):
  p + R R̂ᵀ (g − p̂) − (p_c + R_c b), g = p̂_c + R̂_c b (the estimator's share: no servo
  lag); on an axis the estimator leaves to the drone (``world_axis_gain`` 0) g's component
  is that of p̂ + R̂ b, as ``companion.control.axis_gain.partial_goal`` does;
- ``translation``: the body's translation since the capture less the estimate's,
  Δp − Δp̂ (what the band filter leaves);
- ``tilt``: (R R̂ᵀ R̂_c − R_c) b, the tilt part with the attitude used ((R − R_c) b on an
  axis left to the drone);
- ``leak``: the band filter's answer to the attitude's tilt error alone ((R̂ − R) f through
  a copy of it), the part of the translation error the tilt error puts in.

Each is split into frequency bands (``BANDS_HZ``) by ``companion.offline.analyze.band_rmse``
on each hold (the squares of the bands add up to the whole-spectrum square).
RMS over each hold, then RMS over the holds of a run (a seed). Per seed ``goals`` gives the
figures the goals are stated in (whole spectrum per axis and its horizontal mean, 0.5–5 Hz,
the tilt part against the plate's own tilt motion, and the slow-translation bound: the
body's translation below 0.1 Hz over off, what an estimate exact above 0.1 Hz would leave),
``axis_gain_median`` the estimator's run-time gain per axis; the top-level ``goals`` the
worst or mean of those over the seeds. ``--gust-step``: the mean wind's speed steps up by
the demo's ``GUST_STEP_M_S`` a third into the first hold (the demo's gust step).
The estimate is compared with the truth of the IMU sample's own instant (the estimate
model's 10 ms latency taken out: the prediction's job, not the filter's).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from drivers.samples import ImuSample
from sitl.bench.results import add_output_options, report

__all__ = ["BANDS_HZ", "draw_settings", "fly", "holds", "register", "replay", "run"]

F64 = NDArray[np.float64]

PLATE_FRD_M = (0.0, 0.0, 0.36)  # the demo's mount (0, 0, 0.12) + its work point 0.24 m below
IMU_RATE_HZ = 200.0
BANDS_HZ: tuple[tuple[str, float, float], ...] = (
    ("lt_0p05_hz", 0.0, 0.05),
    ("0p05_0p1_hz", 0.05, 0.1),
    ("0p1_0p2_hz", 0.1, 0.2),
    ("0p2_0p5_hz", 0.2, 0.5),
    ("0p5_1_hz", 0.5, 1.0),
    ("1_2_hz", 1.0, 2.0),
    ("2_5_hz", 2.0, 5.0),
    ("gt_5_hz", 5.0, math.inf),
)
# the IMU's and the autopilot attitude's noise constants drawn per seed (0.5–2 ×, log-uniform)
DRAWN = (
    "accel_noise_m_s2",
    "accel_bias_m_s2",
    "accel_bias_instability_m_s2",
    "gyro_noise_rad_s",
    "gyro_bias_rad_s",
    "gyro_bias_instability_rad_s",
    "att_bias_deg",
    "att_noise_deg",
)


def _rot(q: F64) -> F64:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def draw_settings(seed: int) -> Any:
    """The estimate model's settings with the ``DRAWN`` constants each scaled by a factor
    drawn log-uniform in [0.5, 2] from ``seed`` (its own stream: the flight's are apart)."""
    from sitl.vehicle.estimate import EstimateSettings

    base = EstimateSettings()
    rng = np.random.default_rng([seed, 29])
    f = np.exp(rng.uniform(math.log(0.5), math.log(2.0), len(DRAWN)))
    return dataclasses.replace(
        base, **{k: getattr(base, k) * float(v) for k, v in zip(DRAWN, f, strict=True)}
    )


def fly(
    seed: int, duration_s: float, wind: str = "moderate", gust_step_s: float | None = None
) -> dict[str, F64]:
    """The vehicle's truth and its autopilot's IMU at 200 Hz over ``duration_s``: t, p, q
    (truth at the sample's instant), f, w (as reported, 10 ms old), qa (the autopilot's
    attitude); the noise constants from ``draw_settings(seed)``. ``gust_step_s``: the mean
    wind's speed steps up by the demo's ``GUST_STEP_M_S`` that long after the start."""
    from sitl.demo.runs import GUST_STEP_M_S
    from sitl.vehicle import WIND_PRESETS, SimConfig, VehicleSim

    sim = VehicleSim(SimConfig(seed=seed, wind=WIND_PRESETS[wind], estimate=draw_settings(seed)))
    sim.start_airborne(5.0)
    stepped = gust_step_s is None
    n = int(duration_s * IMU_RATE_HZ)
    out = {k: np.zeros((n, w)) for k, w in (("p", 3), ("q", 4), ("f", 3), ("w", 3), ("qa", 4))}
    out["t"] = np.zeros(n)
    lag = int(round(0.010 / sim.dt_s))  # the estimate model's IMU latency, in steps
    hist_p: list[F64] = []
    hist_q: list[F64] = []
    t0 = sim.t_s
    for i in range(n):
        if not stepped and sim.t_s - t0 >= gust_step_s:
            w = sim.wind.settings
            sim.set_wind(dataclasses.replace(w, speed_m_s=w.speed_m_s + GUST_STEP_M_S))
            stepped = True
        t_next = t0 + (i + 1) / IMU_RATE_HZ - 0.5 * sim.dt_s  # 2 or 3 steps of 2 ms
        while sim.t_s < t_next:
            sim.step()
            s = sim.body.state
            hist_p.append(np.array(s.position_ned_m, dtype=float))
            hist_q.append(np.array(s.q_ned_from_frd, dtype=float))
        e = sim.estimate
        k = max(0, len(hist_p) - 1 - lag)
        out["t"][i] = sim.t_s
        out["p"][i] = hist_p[k]
        out["q"][i] = hist_q[k]
        out["f"][i] = e.accel_frd_m_s2
        out["w"][i] = e.gyro_frd_rad_s
        out["qa"][i] = e.q_ned_from_frd
        if len(hist_p) > 4 * lag:
            del hist_p[: len(hist_p) - 2 * lag]
            del hist_q[: len(hist_q) - 2 * lag]
    return out


def replay(flight: dict[str, F64], make: Callable[[], Any]) -> dict[str, F64]:
    """The estimator ``make()`` over the flight: p̂ and q̂ at each sample (zeros and the
    attitude until it reports itself healthy), its per-axis run-time gain w, and the leak: a
    copy of its band filter (at the same w) fed the tilt error's acceleration alone,
    (R̂ − R) f (NED)."""
    from estimators.complementary_highpass import AccelNed, ComplementaryHighpass

    est = make()
    b = est.band
    leak_f = ComplementaryHighpass(
        crossover_hz=b.crossover_hz, dc_block_hz=b.dc_block_hz, rolloff_hz=b.rolloff_hz,
        gain=b.gain, max_gap_s=b.max_gap_s,
    )  # fmt: skip
    n = len(flight["t"])
    ph = np.zeros((n, 3))
    qh = np.zeros((n, 4))
    leak = np.zeros((n, 3))
    wg = np.zeros((n, 3))
    for i in range(n):
        t = float(flight["t"][i])
        s = ImuSample(
            t, t, tuple(flight["f"][i]), tuple(flight["w"][i]), "frd", "autopilot",
            tuple(flight["qa"][i]),
        )  # fmt: skip
        est.update(s)
        e = est.estimate_at(t)
        ph[i] = e.position_ned_m if e.healthy else (0.0, 0.0, 0.0)
        qh[i] = e.q_ned_from_frd
        da = (_rot(qh[i]) - _rot(flight["q"][i])) @ flight["f"][i]
        leak_f.update(AccelNed(t, (float(da[0]), float(da[1]), float(da[2]))))
        wg[i] = b.scale
        leak_f.set_scale(b.scale)
        leak[i] = leak_f.displacement_ned_m
    ww = np.array(getattr(est, "world_axis_gain", (1.0, 1.0, 1.0)), dtype=float)
    return {"p_hat": ph, "q_hat": qh, "leak": leak, "w": wg, "world_w": ww}


def holds(
    flight: dict[str, F64],
    est: dict[str, F64] | None,
    *,
    start_s: float = 23.0,
    hold_s: float = 25.0,
    step_s: float = 5.0,
) -> dict[str, list[dict[str, list[float]]]]:
    """Per hold (captures every ``step_s`` from ``start_s``) and part (module docstring), the
    band RMS per axis ({band: [N, E, D]}, plus "all": the whole spectrum). ``est`` None:
    the arm-off parts only."""
    from companion.offline.analyze import band_rmse

    t = flight["t"]
    b = np.array(PLATE_FRD_M)
    rt = np.array([_rot(q) for q in flight["q"]])
    p = flight["p"]
    plate = p + rt @ b
    res: dict[str, list[dict[str, list[float]]]] = {"off": [], "body": [], "tilt_off": []}
    if est is not None:
        res.update({"ours": [], "translation": [], "tilt": [], "leak": []})
        rh = np.array([_rot(q) for q in est["q_hat"]])
        ph = est["p_hat"]

    def bands(ts: F64, d: F64) -> dict[str, list[float]]:
        r = band_rmse(ts, d, bands=BANDS_HZ)
        r["all"] = [float(v) for v in np.sqrt(np.mean(d * d, axis=0))]
        return r

    tc = start_s
    while tc + hold_s <= t[-1]:
        i0 = int(np.searchsorted(t, tc))
        i1 = int(np.searchsorted(t, tc + hold_s))
        sl = slice(i0, i1)
        res["off"].append(bands(t[sl], plate[sl] - plate[i0]))
        res["body"].append(bands(t[sl], p[sl] - p[i0]))
        res["tilt_off"].append(bands(t[sl], np.einsum("nij,j->ni", rt[sl], b) - rt[i0] @ b))
        if est is not None:
            goal_w = ph[i0] + rh[i0] @ b
            # an axis left to the drone (companion.control.axis_gain.partial_goal): the goal
            # moves to where the frozen target now is, p̂ + R̂ b
            frozen = ph[sl] + np.einsum("nij,j->ni", rh[sl], b)
            goal_w = goal_w + (1.0 - est["world_w"]) * (frozen - goal_w)
            rel = np.einsum("nij,nkj->nik", rt[sl], rh[sl])  # R R̂ᵀ
            ee = p[sl] + np.einsum("nij,nj->ni", rel, goal_w - ph[sl])
            res["ours"].append(bands(t[sl], ee - plate[i0]))
            res["translation"].append(bands(t[sl], (p[sl] - p[i0]) - (ph[sl] - ph[i0])))
            tilt = np.einsum("nij,j->ni", rel, rh[i0] @ b) - rt[i0] @ b
            ww = est["world_w"]  # on an axis left to the drone, its own tilt motion is left
            tilt = ww * tilt + (1.0 - ww) * (plate[sl] - plate[i0] - (p[sl] - p[i0]))
            res["tilt"].append(bands(t[sl], tilt))
            lk = est["leak"]
            res["leak"].append(bands(t[sl], lk[sl] - lk[i0]))
        tc += step_s
    return res


def _pool(rows: list[dict[str, list[float]]]) -> dict[str, list[float]]:
    """RMS over the holds, per band and axis."""
    return {
        k: [float(v) for v in np.sqrt(np.mean(np.square([r[k] for r in rows]), axis=0))]
        for k in rows[0]
    }


def _band(part: dict[str, list[float]], names: Sequence[str]) -> list[float]:
    """The RMS of the bands ``names`` together, per axis."""
    return [float(math.sqrt(sum(part[k][a] ** 2 for k in names))) for a in range(3)]


_SLOW = ("lt_0p05_hz", "0p05_0p1_hz")
_FAST = ("0p5_1_hz", "1_2_hz", "2_5_hz")


def _goals(row: dict[str, Any]) -> dict[str, Any]:
    """One seed's figures against the goals, per axis: whole spectrum ours / off (``all``)
    and its horizontal mean, 0.5–5 Hz ours / off, tilt part ours / the plate's own tilt
    motion, and ``bound_slow_translation``: the body's translation below 0.1 Hz over off,
    what is left if everything above 0.1 Hz were taken out exactly."""
    r = row["ratio_ours_to_off"]["all"]
    return {
        "all": r,
        "all_horizontal_mean": 0.5 * (r[0] + r[1]),
        "band_0p5_5_hz": _ratio(_band(row["ours"], _FAST), _band(row["off"], _FAST)),
        "tilt_part": _ratio(row["tilt"]["all"], row["tilt_off"]["all"]),
        "bound_slow_translation": _ratio(_band(row["body"], _SLOW), row["off"]["all"]),
    }


def _worst_of(per: dict[str, Any], goal: str, axes: tuple[int, ...]) -> float:
    """The largest per-seed ``goals[goal]`` over the seeds and ``axes``."""
    return max(max(r["goals"][goal][a] for a in axes) for r in per.values())


def _mean_of(
    per: dict[str, Any], value: Callable[[dict[str, Any]], float], seeds: Any = None
) -> float:
    """The mean of ``value(row)`` over the seeds (those of ``seeds`` run; NaN if none)."""
    rows = [r for s, r in per.items() if seeds is None or int(s) in seeds]
    return float(np.mean([value(r) for r in rows])) if rows else math.nan


def _ratio(a: Sequence[float], b: Sequence[float]) -> list[float]:
    return [float(x / y) if y > 0 else math.nan for x, y in zip(a, b, strict=True)]


def run(
    seeds: Sequence[int],
    make: Callable[[], Any],
    *,
    duration_s: float = 90.0,
    wind: str = "moderate",
    start_s: float = 23.0,
    hold_s: float = 25.0,
    gust_step: bool = False,
) -> dict[str, Any]:
    """Per seed the parts' band RMS pooled over the holds and ours / off per band; over the
    seeds the worst (largest) ratio of each band on any axis and the median whole-spectrum
    ratio per axis. ``gust_step``: the mean wind steps up a third into the first hold."""
    per: dict[str, Any] = {}
    step_s = start_s + hold_s / 3.0 if gust_step else None
    for seed in seeds:
        fl = fly(seed, duration_s, wind, step_s)
        est = replay(fl, make)
        h = holds(fl, est, start_s=start_s, hold_s=hold_s)
        row: dict[str, Any] = {k: _pool(v) for k, v in h.items()}
        row["ratio_ours_to_off"] = {k: _ratio(row["ours"][k], row["off"][k]) for k in row["off"]}
        row["goals"] = _goals(row)
        i0 = int(np.searchsorted(fl["t"], start_s))
        row["axis_gain_median"] = [float(v) for v in np.median(est["w"][i0:], axis=0)]
        st = draw_settings(seed)
        row["drawn"] = {k: getattr(st, k) for k in DRAWN}
        row["holds"] = len(h["off"])
        per[str(seed)] = row
    names = [*(n for n, _, _ in BANDS_HZ), "all"]
    worst = {k: max(max(r["ratio_ours_to_off"][k]) for r in per.values()) for k in names}
    alls = [r["ratio_ours_to_off"]["all"] for r in per.values()]
    med = [float(np.median([r[a] for r in alls])) for a in range(3)]
    bands_only = {k: v for k, v in worst.items() if k != "all"}

    def worst_of(axes: tuple[int, ...]) -> float:
        return max(
            max(r["ratio_ours_to_off"][k][a] for a in axes)
            for r in per.values()
            for k in bands_only
        )

    return {
        "seeds": per,
        "worst_ratio_ours_to_off": worst,
        "worst_band": max(bands_only, key=lambda k: bands_only[k]),
        "worst_band_ratio": max(bands_only.values()),
        "worst_ratio_horizontal": {
            k: max(max(r["ratio_ours_to_off"][k][:2]) for r in per.values()) for k in names
        },
        "worst_ratio_vertical": {
            k: max(r["ratio_ours_to_off"][k][2] for r in per.values()) for k in names
        },
        "worst_band_ratio_horizontal": worst_of((0, 1)),
        "worst_band_ratio_vertical": worst_of((2,)),
        "worst_all_ratio": worst["all"],
        "median_ratio_ours_to_off_all": med,
        "median_ratio_horizontal_all": float(np.median([0.5 * (r[0] + r[1]) for r in alls])),
        "mean_ratio_horizontal_all": float(np.mean([0.5 * (r[0] + r[1]) for r in alls])),
        "goals": {
            "worst_axis_all": max(max(r) for r in alls),
            "worst_all_horizontal": max(max(r[:2]) for r in alls),
            "worst_all_vertical": max(r[2] for r in alls),
            "mean_all_horizontal": float(np.mean([0.5 * (r[0] + r[1]) for r in alls])),
            "mean_all_horizontal_seeds_1_12": _mean_of(
                per, lambda r: r["goals"]["all_horizontal_mean"], range(1, 13)
            ),
            "worst_band_0p5_5_hz_horizontal": _worst_of(per, "band_0p5_5_hz", (0, 1)),
            "worst_band_0p5_5_hz_vertical": _worst_of(per, "band_0p5_5_hz", (2,)),
            "worst_tilt_part_horizontal": _worst_of(per, "tilt_part", (0, 1)),
            "worst_tilt_part_vertical": _worst_of(per, "tilt_part", (2,)),
            "mean_bound_slow_translation_horizontal": _mean_of(
                per, lambda r: float(np.mean(r["goals"]["bound_slow_translation"][:2]))
            ),
        },
        "hold_s": hold_s,
        "wind": wind,
        "gust_step": gust_step,
    }


def plot(res: dict[str, Any], band_filter: Any, path: str) -> None:
    """PNG: |H| and |1 − H| of the band filter (N and D axes, 200 Hz) over frequency, and
    the measured ours / off of each band (worst seed; horizontal and vertical) as steps over
    its band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8.0, 4.5))
    f = np.logspace(-3, 2, 600)
    for axis, name in ((0, "N, E"), (2, "D")):
        h = np.array(band_filter.responses(list(f), 1.0 / IMU_RATE_HZ, axis))
        ax.semilogx(f, np.abs(1.0 - h), label=f"|1 − H| {name} (translation left)")
        ax.semilogx(f, np.abs(h), "--", label=f"|H| {name} (followed)")
    for key, color, label in (
        ("worst_ratio_horizontal", "k", "measured plate ours / off, N, E (worst axis & seed)"),
        ("worst_ratio_vertical", "tab:purple", "measured plate ours / off, D (worst seed)"),
    ):
        for name, lo, hi in BANDS_HZ:
            v = res[key][name]
            ax.hlines(v, max(lo, 1e-3), min(hi, 100.0), colors=color, linewidth=2.5)
        ax.plot([], [], color=color, linewidth=2.5, label=label)
    ax.axhline(1.0, color="grey", linewidth=0.8)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("ratio")
    ax.set_ylim(0.0, 1.4)
    ax.legend(fontsize=8, loc="lower left")
    ax.set_title("IMU only: the band filter and the hold it gives (bench imu-hold)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _make_from(args: argparse.Namespace) -> Callable[[], Any]:
    from companion.config import Config, load_config
    from companion.control.pose_source import make_estimator

    def make() -> Any:
        cfg = load_config(args.config) if args.config else Config()
        pose = dataclasses.replace(cfg.pose, source="imu", imu_settle_s=args.settle_s)
        names = ("imu_crossover_hz", "imu_crossover_vertical_hz", "imu_gain_horizontal",
                 "imu_gain_vertical")  # fmt: skip
        for name in names:
            v = getattr(args, name)
            if v is not None:
                pose = dataclasses.replace(pose, **{name: v})
        return make_estimator(dataclasses.replace(cfg, pose=pose))

    return make


def _handler(args: argparse.Namespace) -> int:
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError:
        print(
            f"delta-companion bench imu-hold: --seeds must be comma-separated integers, "
            f"got {args.seeds!r}",
            file=sys.stderr,
        )
        return 2
    if not seeds or not 30.0 + args.hold_s <= args.duration_s <= 3600.0:
        print(
            "delta-companion bench imu-hold: --seeds needs one seed; "
            "--duration-s in [30 + hold, 3600] s",
            file=sys.stderr,
        )
        return 2
    make = _make_from(args)
    try:
        make()  # settings checked once, before any flight
    except (ValueError, OSError) as e:  # ConfigError, EstimatorConfigError, a missing file
        print(f"bench imu-hold: {e}", file=sys.stderr)
        return 2
    res = run(
        seeds, make, duration_s=args.duration_s, wind=args.wind, hold_s=args.hold_s,
        gust_step=args.gust_step,
    )  # fmt: skip
    if args.plot:
        plot(res, make().band, args.plot)
    return report(args, res, text=lambda r: _text(r, seeds, args.hold_s))


def _text(res: dict[str, Any], seeds: list[int], hold_s: float) -> list[str]:
    """The worst ours / off ratio per band, then the median whole-spectrum ratio per axis."""
    return [
        f"ours / off per band, worst axis over seeds {seeds} ({hold_s:g} s holds):",
        *(f"  {k:14s} {v:6.2f}" for k, v in res["worst_ratio_ours_to_off"].items()),
        "median whole-spectrum ratio N, E, D: "
        + " ".join(f"{v:.2f}" for v in res["median_ratio_ours_to_off_all"]),
    ]


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "imu-hold",
        help="IMU-only hold replayed: ours / arm-off per frequency band, seeds with drawn noise",
    )
    add_output_options(p)
    p.add_argument("--seeds", default="1,2,3", help="comma-separated seeds (1,2,3)")
    p.add_argument("--duration-s", type=float, default=90.0, help="flight per seed (90 s)")
    p.add_argument("--hold-s", type=float, default=25.0, help="one hold (25 s, the demo's)")
    p.add_argument("--wind", choices=("calm", "moderate", "strong"), default="moderate")
    p.add_argument(
        "--gust-step", action="store_true",
        help="the mean wind steps up by the demo's gust step a third into the first hold",
    )  # fmt: skip
    p.add_argument("--plot", metavar="PNG", help="also draw |H|, |1 − H| and the band ratios")
    p.add_argument("--config", help="companion config whose [pose] imu_* settings to use")
    p.add_argument("--settle-s", type=float, default=8.0, help="imu_settle_s (8 s, the demo's)")
    p.add_argument("--imu-crossover-hz", dest="imu_crossover_hz", type=float)
    p.add_argument("--imu-crossover-vertical-hz", dest="imu_crossover_vertical_hz", type=float)
    p.add_argument("--imu-gain-horizontal", dest="imu_gain_horizontal", type=float)
    p.add_argument("--imu-gain-vertical", dest="imu_gain_vertical", type=float)
    p.set_defaults(handler=_handler)
