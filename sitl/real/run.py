"""One flight against a real SITL: ``python -m sitl.real --autopilot ardupilot-sitl|px4-sitl``.

Inside a private network namespace (it re-executes itself under ``unshare -n`` when not in
one): start the SITL in a scratch folder, the simulated XM430 chain (loaded by the arm) on a
pty in its own process (``sitl.real.servos``), the companion (``delta-companion run``) on the
SITL's companion link with the autopilot's estimate as its pose; then, as a ground station
on the SITL's GCS link: arm and take off to 5 m (ArduPilot: in 5 ± 1 m/s wind re-drawn
every 1–2 s), the arm to its work point (HOLD_BODY), HOLD_CURRENT (hold-world) for
``--hold`` s; with ``--touch S`` (ArduPilot) then a press against a wall simulated beside the
servo chain in the SITL's live truth (``sitl.real.press``); stow, land. Then the hold is
scored against the SITL's own truth (``sitl.real.score``), the FC clock mapped on the host's
through this ground station's TIMESYNC exchanges. A table (or with ``--json`` one JSON
line) on stdout; bad options: one line on stderr, exit 2; a failed flight: exit 1.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..harness import (
    ARM_COMPID,
    MOUNT_FRD_M,
    Q_FRD_FROM_BASE,
    WORK_POINT_BASE_M,
    companion_config,
    default_out_dir,
    write_config,
)
from . import autopilots as ap
from .netns import NetnsError, in_private_netns, netns_argv

__all__ = ["main", "fly", "build_parser"]

TAKEOFF_ALT_M = 5.0
# the touch: a wall this far beyond the held plate, of the simulated demo wall's make
WALL_AHEAD_M = 0.025
WALL = {"stiffness_n_m": 3000.0, "damping_n_s_m": 20.0, "friction": 0.6}
POSE_STALE_FLAG = 32


class RunError(RuntimeError):
    pass


def _companion_config(url: str, folder: Path, servo_port: str, controller: str) -> dict[str, Any]:
    return companion_config(
        servo_port=servo_port,
        autopilot_url=url,
        folder=folder,
        pose_source="autopilot",
        servo_timeout_s=0.02,  # the simulated chain on a shared machine may answer late
        extra={
            "autopilot": {"link_timeout_s": 3.0},
            "autopilot.rates_hz": {
                "ATTITUDE_QUATERNION": 100,
                "LOCAL_POSITION_NED": 50,
                "HIGHRES_IMU": 100,
                "EXTENDED_SYS_STATE": 2,
            },
            "control": {"controller": controller},
            "safety": {
                "auto_stow_on_landed": True,
                "auto_stow_on_disarmed": False,
                "stow_after_stale_s": 5.0,
            },
            "log": {"tlog": True},
        },
    )


def read_estimate_tlog(path: Path, sysid: int) -> dict[str, Any]:
    """The autopilot's LOCAL_POSITION_NED and ATTITUDE_QUATERNION as the companion received
    them (its .tlog): FC times (s) and values, plus each message's achieved rate (Hz)."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), notimestamps=False)
    tp: list[float] = []
    pos: list[tuple[float, float, float]] = []
    ta: list[float] = []
    att: list[tuple[float, float, float, float]] = []
    while True:
        m = log.recv_match(type=["LOCAL_POSITION_NED", "ATTITUDE_QUATERNION"])
        if m is None:
            break
        if m.get_srcSystem() != sysid or m.get_srcComponent() != 1:
            continue
        if m.get_type() == "LOCAL_POSITION_NED":
            tp.append(m.time_boot_ms * 1e-3)
            pos.append((m.x, m.y, m.z))
        else:
            ta.append(m.time_boot_ms * 1e-3)
            att.append((m.q1, m.q2, m.q3, m.q4))

    def uniq(t: list[float], v: list[Any]) -> tuple[np.ndarray, np.ndarray]:
        ta_, va = np.array(t), np.array(v, dtype=float)
        order = np.argsort(ta_, kind="stable")
        ta_, va = ta_[order], va[order]
        keep = np.concatenate([[True], np.diff(ta_) > 0]) if len(ta_) else np.zeros(0, bool)
        return ta_[keep], va[keep]

    p = uniq(tp, pos)
    a = uniq(ta, att)
    if len(p[0]) < 2 or len(a[0]) < 2:
        raise RunError(f"{path}: the companion received no LOCAL_POSITION_NED/ATTITUDE_QUATERNION")

    def rate(t: np.ndarray) -> float:
        return float((len(t) - 1) / (t[-1] - t[0])) if len(t) > 1 and t[-1] > t[0] else 0.0

    return {"pos": p, "att": a, "rates_hz": {"LOCAL_POSITION_NED": rate(p[0]),
                                             "ATTITUDE_QUATERNION": rate(a[0])}}  # fmt: skip


def _stop_proc(proc: subprocess.Popen[str] | None, timeout_s: float = 15.0) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5)


def _wait_arm(gcs: Any, timeout_s: float) -> None:
    gcs.wait("the arm's heartbeat (component 25) through the autopilot",
             lambda: gcs.state.arm_heard_s > 0, timeout_s)  # fmt: skip


def fly(
    autopilot: str,
    out: Path,
    *,
    hold_s: float,
    seed: int,
    wind: bool,
    controller: str = "ours",
    progress: Any = None,
    touch_s: float = 0.0,
    touch_force_n: float = 2.0,
) -> dict[str, Any]:
    """One flight (see the module docstring); the summary dict."""
    from .clock import fit_clock
    from .flight import Gcs, WindSchedule
    from .score import score_hold, tick_stats
    from .truth import read_truth

    def say(msg: str) -> None:
        if progress:
            progress(msg)

    spec = ap.spec_from_env(autopilot)
    if spec is None:
        var = "DELTA_ARDUPILOT_BIN" if autopilot == "ardupilot-sitl" else "DELTA_PX4_DIR"
        raise RunError(f"{var} must name a {autopilot} build")
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("ticks-*.jsonl"):
        old.unlink()
    for old in out.glob("mav-*.tlog"):
        old.unlink()
    summary: dict[str, Any] = {"autopilot": autopilot, "hold_s": hold_s, "seed": seed,
                               "controller": controller, "wind": wind}  # fmt: skip
    t_start = time.monotonic()
    sitl = ap.SitlProcess(spec, out / "sitl")
    servos: subprocess.Popen[str] | None = None
    theta_csv = out / "theta.csv"
    comp: subprocess.Popen[str] | None = None
    gcs: Gcs | None = None
    wind_schedule: WindSchedule | None = None
    comp_summary: dict[str, Any] = {}
    try:
        say(f"starting {autopilot} …")
        sitl.start()
        env = dict(os.environ, MAVLINK20="1")
        truth_url = ["--truth-url", sitl.truth_url] if touch_s > 0 else []
        servos = subprocess.Popen(
            [sys.executable, "-m", "sitl.real.servos", str(theta_csv), *truth_url],
            stdout=subprocess.PIPE, stdin=subprocess.PIPE if truth_url else subprocess.DEVNULL,
            stderr=(out / "servos.err").open("w"), text=True, env=env, start_new_session=True,
        )  # fmt: skip
        assert servos.stdout is not None
        servo_port = json.loads(servos.stdout.readline() or "{}").get("port")
        if not servo_port:
            raise RunError(f"the servo chain did not start (see {out / 'servos.err'})")
        gcs = Gcs(sitl.gcs_url)
        gcs.wait("the autopilot's heartbeat", lambda: gcs.state.heard_s > 0, 60.0)
        cfg = write_config(
            out / "companion.toml",
            _companion_config(sitl.companion_url, out, servo_port, controller),
            "by python -m sitl.real",
        )
        comp = subprocess.Popen(
            [sys.executable, "-m", "companion", "run", "--config", str(cfg)],
            stdout=subprocess.PIPE, stderr=(out / "companion.err").open("w"), text=True,
            env=env, start_new_session=True,
        )  # fmt: skip
        _wait_arm(gcs, 60.0)
        slow = autopilot == "ardupilot-sitl"
        say("arming and taking off" + (" (~40 s until its EKF lets it arm)" if slow else "") + " …")
        summary["takeoff_s"] = gcs.arm_and_take_off(autopilot, TAKEOFF_ALT_M)
        if wind and autopilot == "ardupilot-sitl":
            wind_schedule = gcs.wind = WindSchedule(seed)
        gcs.pump(8.0)  # the hover settles, the wind starts
        from companion.control.arm_api import ArmCommand, ArmMode, GoalFrame

        say("arm: work point, HOLD_BODY, HOLD_CURRENT …")
        gcs.command(ARM_COMPID, ArmCommand.SET_GOAL, [float(GoalFrame.BASE), 0, 0, 0,
                                                      *WORK_POINT_BASE_M])  # fmt: skip
        gcs.command(ARM_COMPID, ArmCommand.SET_MODE, [float(ArmMode.HOLD_BODY)])
        gcs.pump(3.0)
        end = time.monotonic() + 20.0
        while True:  # TEMPORARILY_REJECTED while the pose is stale
            r = gcs.command(ARM_COMPID, ArmCommand.HOLD_CURRENT, [])
            if r.result != 1 or time.monotonic() > end:
                break
            gcs.pump(0.5)
        summary["hold_current_result"] = r.result
        summary["hold_current_tries"] = sum(
            1 for c in gcs.commands if c.command == ArmCommand.HOLD_CURRENT
        )
        if r.result != 0:
            raise RunError(f"HOLD_CURRENT was not accepted (MAV_RESULT {r.result})")
        t_hold = time.monotonic()
        say(f"holding the world point for {hold_s:.0f} s …")
        gcs.pump(hold_s + 1.0)
        t_end = time.monotonic()
        if touch_s > 0:
            from .press import press

            say(f"touch: {touch_force_n:g} N against a wall {WALL_AHEAD_M * 100:g} cm ahead "
                f"for {touch_s:g} s …")  # fmt: skip
            try:  # a failed touch is reported beside the hold's figures, not instead of them
                summary["touch"] = press(
                    gcs, servos, force_n=touch_force_n, seconds=touch_s, ahead_m=WALL_AHEAD_M,
                    wall=dict(WALL), arm_compid=ARM_COMPID,
                )  # fmt: skip
            except Exception as e:  # noqa: BLE001
                summary["touch"] = {"error": f"{type(e).__name__}: {e}"}
        gcs.wind = None
        gcs.command(ARM_COMPID, ArmCommand.SET_MODE, [float(ArmMode.STOWED)])
        gcs.pump(2.0)
        say("landing …")
        gcs.land()
        gcs.pump(1.0)
    finally:
        if gcs is not None:
            summary["commands"] = [
                {"comp": c.target_component, "cmd": int(c.command), "result": c.result,
                 "latency_ms": c.latency_s * 1e3, "sends": c.sends}
                for c in gcs.commands
            ]  # fmt: skip
            summary["statustext"] = [t for _, _, t in gcs.state.statustext[-20:]]
            summary["wind_changes"] = len(wind_schedule.changes) if wind_schedule else 0
        _stop_proc(comp)
        if comp is not None and comp.stdout is not None:
            lines = [ln for ln in comp.stdout.read().splitlines() if ln.startswith("{")]
            if lines:
                comp_summary = json.loads(lines[-1])
        if gcs is not None:
            gcs.close()
        sitl.stop()
        _stop_proc(servos)
    assert gcs is not None
    from .servos import read_theta

    theta = read_theta(theta_csv)
    summary["companion"] = {k: comp_summary.get(k) for k in ("overruns", "servo_errors")}
    ts = np.array(gcs.timesync, dtype=float).reshape(-1, 3)
    np.savetxt(out / "timesync.csv", ts, delimiter=",", header="send_s,recv_s,fc_s", fmt="%.9f")
    clock = fit_clock(ts[:, 0], ts[:, 1], ts[:, 2], knot_s=2.0)
    summary["clock"] = clock.to_dict()
    truth_file = sitl.truth_path()
    if truth_file is None:
        raise RunError(f"{autopilot} wrote no truth log in {sitl.folder}")
    truth = read_truth(autopilot, truth_file)
    from companion.logs.ticklog import read_ticks

    tick_files = sorted(out.glob("ticks-*.jsonl"))
    tlogs = sorted(out.glob("mav-*.tlog"))
    if not tick_files or not tlogs:
        raise RunError(f"the companion wrote no tick log / tlog in {out} (see companion.err)")
    ticks = list(read_ticks(tick_files[-1]))
    t_capture = next(
        (float(k["t"]) for k in ticks if k.get("mode") == "HOLD_WORLD" and k["t"] >= t_hold - 1.0),
        None,
    )
    if t_capture is None:
        raise RunError("no HOLD_WORLD tick after HOLD_CURRENT")
    est = read_estimate_tlog(tlogs[-1], gcs.target_system)
    window = (t_hold + 1.0, t_end)  # after the blend into the compensated target
    summary["estimate_rates_hz"] = est["rates_hz"]
    summary["hold"] = score_hold(
        truth=truth, clock=clock, theta_t_s=theta[0], theta_rad=theta[1],
        est_pos=est["pos"], est_att=est["att"], t_capture_s=t_capture, window_s=window,
        mount_frd_m=MOUNT_FRD_M, q_frd_from_base=Q_FRD_FROM_BASE,
    )  # fmt: skip
    summary["ticks"] = tick_stats(ticks, window)
    arm_cmds = [c for c in summary["commands"] if c["comp"] == ARM_COMPID]
    lat = [c["latency_ms"] for c in arm_cmds]
    summary["arm_commands"] = {
        "n": len(arm_cmds),
        "acked": sum(1 for c in arm_cmds if c["result"] >= 0),
        "latency_max_ms": max(lat) if lat else None,
        "latency_median_ms": float(np.median(lat)) if lat else None,
        "within_50ms": all(v <= 50.0 for v in lat),
    }
    summary["truth"] = {"file": str(truth_file), "source": truth.source}
    if "wall" in summary.get("touch", {}):
        summary["touch"].update(_score_touch(summary["touch"], theta_csv, tick_files[-1],
                                             truth, clock, touch_force_n))  # fmt: skip
    summary["elapsed_s"] = time.monotonic() - t_start
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def _score_touch(
    touch: dict[str, Any], theta_csv: Path, tick_file: Path, truth: Any, clock: Any,
    force_n: float,
) -> dict[str, Any]:  # fmt: skip
    """The press's figures (``sitl.real.press``) and how far the live truth the wall was
    placed in strayed from the dataflash log's (SIM2), over the touch, about its mean."""
    from .press import read_events, score_press
    from .servos import read_contact

    c = read_contact(theta_csv)
    res = score_press(c, force_n, touch["wall"]["direction_ned"], read_events(tick_file))
    live = np.isfinite(c["drone_n"]) & (c["t_s"] >= touch["t_sent_s"])
    if live.sum() > 10:
        p_sim2, _ = truth.at(clock.to_fc(c["t_s"][live]))
        p_live = np.stack([c["drone_n"], c["drone_e"], c["drone_d"]], axis=1)[live]
        diff = p_live - p_sim2
        diff -= diff.mean(axis=0)
        res["live_truth_rmse_m"] = [float(v) for v in np.sqrt(np.mean(diff * diff, axis=0))]
    return res


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sitl.real",
        description="fly a real autopilot SITL with the simulated arm and the companion; "
        "score the hold against the SITL's ground truth",
    )
    p.add_argument("--autopilot", required=True, choices=ap.AUTOPILOTS)
    p.add_argument("--hold", type=float, default=30.0, help="seconds of hold-world (5–900)")
    p.add_argument("--seed", type=int, default=1, help="seed of the wind schedule")
    p.add_argument("--no-wind", action="store_true", help="ArduPilot: no 5 ± 1 m/s wind")
    p.add_argument("--controller", default="ours", choices=("ours", "thesis", "off"))
    p.add_argument(
        "--out",
        help="folder for the logs and summary.json (default: a new folder "
        "$XDG_STATE_HOME/delta-companion/real-<time>, ~/.local/state unless set; printed)",
    )
    p.add_argument("--touch", type=float, default=0.0, metavar="S",
                   help="ArduPilot: after the hold, press a wall simulated in the SITL's live "
                   "truth for S s (0: no touch; 1–120)")  # fmt: skip
    p.add_argument("--touch-force", type=float, default=2.0, help="set force (N) of --touch")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.add_argument("--json", action="store_true", help="print the JSON summary only")
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    if args.out is None:  # chosen once: the run in the network namespace writes there too
        args.out = str(default_out_dir(kind="real"))
        argv += ["--out", args.out]
    if not 5.0 <= args.hold <= 900.0:
        print("sitl.real: --hold must be in [5, 900] s", file=sys.stderr)
        return 2
    if args.touch and not (1.0 <= args.touch <= 120.0 and args.autopilot == "ardupilot-sitl"):
        print("sitl.real: --touch must be in [1, 120] s, on ardupilot-sitl (its SIM_STATE "
              "truth places the wall)", file=sys.stderr)  # fmt: skip
        return 2
    if not 0.5 <= args.touch_force <= 5.0:
        print("sitl.real: --touch-force must be in [0.5, 5] N", file=sys.stderr)
        return 2
    spec = ap.spec_from_env(args.autopilot)
    var = "DELTA_ARDUPILOT_BIN" if args.autopilot == "ardupilot-sitl" else "DELTA_PX4_DIR"
    if spec is None:
        print(f"sitl.real: set {var} to a {args.autopilot} build", file=sys.stderr)
        return 2
    why = ap.check(spec)
    if why:
        print(f"sitl.real: {why}", file=sys.stderr)
        return 2
    if not in_private_netns():
        try:
            cmd = netns_argv([sys.executable, "-m", "sitl.real", *argv])
        except NetnsError as e:
            print(f"sitl.real: {e}", file=sys.stderr)
            return 2
        return subprocess.call(cmd)

    def progress(msg: str) -> None:
        if not args.quiet:
            print(msg, file=sys.stderr, flush=True)

    try:
        s = fly(
            args.autopilot, Path(args.out).resolve(), hold_s=args.hold, seed=args.seed,
            wind=not args.no_wind, controller=args.controller, progress=progress,
            touch_s=args.touch, touch_force_n=args.touch_force,
        )  # fmt: skip
    except Exception as e:  # noqa: BLE001 - one line, the logs say the rest
        print(f"sitl.real: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(s))
    else:
        print_table(s)
        print(f"\nlogs and summary.json in {args.out}/")
    return 0


def _mm(v: list[float]) -> str:
    return " ".join(f"{x * 1e3:8.2f}" for x in v)


def _x(v: list[float]) -> str:
    return " ".join(f"{x:8.2f}" for x in v)


def print_table(s: dict[str, Any]) -> None:
    h, t, c, a = s["hold"], s["ticks"], s["clock"], s["arm_commands"]
    print(
        f"delta-companion on {s['autopilot']}: hold-world {h['window_s']:.0f} s scored, "
        f"controller {s['controller']}, wind {'5 ± 1 m/s' if s['wind_changes'] else 'none'}"
    )
    print("RMSE per axis in mm (N E D) of the true plate about where it was at the capture")
    print(f"   ours                 {_mm(h['ours_rmse_m'])}")
    print(
        f"   estimate at plate    {_mm(h['estimate_carried_rmse_m'])}  (the autopilot's "
        "estimate error carried to the plate: a perfect hold on it)"
    )
    print(f"   off                  {_mm(h['off_rmse_m'])}  (joints frozen at the capture)")
    print(f"   ours / estimate      {_x(h['ratio_ours_to_estimate'])}")
    print(f"   ours / off           {_x(h['ratio_ours_to_off'])}")
    print(f"ticks {t['ticks']}, stale {t['stale_ticks']}, clamped {t['clamped_fraction']:.1%}; "
          f"arm commands {a['acked']}/{a['n']} acked, max {a['latency_max_ms']:.1f} ms; "
          f"FC clock {c['rate_error_ppm']:+.0f} ppm vs host")  # fmt: skip
    if "touch" in s:
        tc = s["touch"]
        if "error" in tc or "force_rmse_n" not in tc:
            print(f"touch: {tc.get('error') or tc.get('end_text') or 'no press scored'}")
        else:
            print(f"touch {tc['set_force_n']:g} N: contact detected after "
                  f"{tc['detect_latency_ms'] or float('nan'):.0f} ms, force RMS error "
                  f"{tc['force_rmse_n']:.2f} N, peak {tc['force_peak_n']:.2f} N over "
                  f"{tc['press_s']:.1f} s, slip {tc['slip_rmse_m'] * 1e3:.1f} mm RMS")  # fmt: skip
