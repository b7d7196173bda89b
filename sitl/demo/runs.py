"""One demo run: a world, a companion on its endpoints and a ground-station script (the
scenario's MAVLink commands); the logs it leaves for :mod:`sitl.demo.score`."""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.config import MOCAP_DEFAULT_RATES_HZ, PoseConfig

from ..harness import (
    WORK_POINT_BASE_M,
    GcsClient,
    HarnessError,
    Session,
    companion_config,
    session,
    stop,
    world_args,
    world_status,
)

# Injected calibration errors (the companion believes these; the world is the thesis robot):
# homing offsets of ≈ +1.0°, −0.8°, +0.6° and lower links cut 2 mm long.
CALIB_OFFSET_TICKS = (11.0, -9.0, 7.0)
CALIB_GEOMETRY = {"L_m": 0.1558, "l_m": 0.2450, "R_m": 0.0844, "r_m": 0.038}
MOCAP_PLATE_NOISE_M = 0.0003
# The companion's own default (companion.config.PoseConfig; the band filter and its trade:
# docs/estimators.md, "IMU only: the band an IMU can give").
IMU_CROSSOVER_HZ = float(
    os.environ.get("DELTA_DEMO_IMU_CROSSOVER_HZ", str(PoseConfig().imu_crossover_hz))
)
IMU_FILTER_SETTLE_S = 8.0  # the companion's own gate (``[pose] imu_settle_s``)
OFF_POSE_SOURCE = "autopilot"  # "off" ignores the pose; its one run uses the default source

ALL_SCENARIOS = (
    "tracking",
    "fk_vs_truth",
    "hold_world",
    "hold_world_autopilot",
    "hold_world_imu_only",
    "hold_world_gust_step",
)
DEFAULT_SCENARIOS = ("hold_world",)  # three runs (off, thesis, ours); --all for the rest
# on request only (--scenarios touch): three runs of about 70 s each (``sitl.demo.touch``)
TOUCH_SCENARIOS = ("touch",)
SCENARIOS = ALL_SCENARIOS + TOUCH_SCENARIOS
TOUCH_EXTRA_S = 75.0  # the touch script beyond its press: holds, approaches, four faults
GUST_STEP_M_S = 5.0  # the gust step: the mean wind's speed up by this, a third into the hold


class DemoError(HarnessError):
    pass


@dataclass(frozen=True, slots=True)
class RunSpec:
    scenario: str  # tracking | hold | gust | touch
    controller: str  # off | thesis | ours
    pose_source: str  # mocap | autopilot | imu
    duration_s: float
    seed: int
    wind: str
    flavor: str
    calib_error: bool = False
    settle_s: float = 2.5
    touch_wall_m: float = 0.04  # touch: the wall north of the held plate (sitl.demo.touch)
    servo_draw: int | None = None  # the world's servos drawn from this seed (None: datasheet)
    gains: str = "factory"  # factory | tuned (then ``tuned_config``: the config's tables)
    tuned_config: str = ""  # JSON of the tuned gains' config tables (``tuning.config_extra``)

    @property
    def key(self) -> str:
        """``scenario-source-controller`` (``-tuned`` at tuned gains): the run's folder."""
        k = f"{self.scenario}-{self.pose_source}-{self.controller}"
        return k + ("-tuned" if self.gains == "tuned" else "")


@dataclass(frozen=True, slots=True)
class RunResult:
    spec: RunSpec
    folder: Path
    tick_log: Path
    truth_log: Path
    t_score: tuple[float, float]  # monotonic window scored
    companion_summary: dict[str, Any]
    acks: dict[str, int]
    t_hold: float | None = None  # when HOLD_CURRENT was acknowledged (monotonic s)
    world_status: dict[str, Any] | None = None  # the world's exit line (pace error)
    t_step: float | None = None  # gust step: when the wind stepped (monotonic s)
    touch: dict[str, Any] | None = None  # the touch script's marks (sitl.demo.touch)


# ------------------------------------------------------------------------------ one run


def _why(folder: Path, run: Session) -> str:
    """The last lines of whichever process died, for the error message."""
    parts = []
    for name, proc in (("world", run.world), ("companion", run.companion)):
        if proc is not None and proc.poll() is not None:
            try:
                tail = (folder / f"{name}.err").read_text().strip().splitlines()[-3:]
            except OSError:
                tail = []
            parts.append(f"; {name} exited ({proc.returncode}): " + " | ".join(tail))
    return "".join(parts)


def run_config(
    spec: RunSpec, world: dict[str, Any], folder: Path, log_format: str = "jsonl"
) -> dict[str, Any]:
    offsets = [2048.0, 2048.0, 2048.0]
    extra: dict[str, dict[str, Any]] = {
        "autopilot": {"link_timeout_s": 3.0},
        # the mocap source's pose is the relay's: its streams as the service asks them
        "autopilot.rates_hz": dict(MOCAP_DEFAULT_RATES_HZ)
        if spec.pose_source == "mocap"
        else {
            "ATTITUDE_QUATERNION": 100,
            "LOCAL_POSITION_NED": 50,
            "HIGHRES_IMU": 200,
            "EXTENDED_SYS_STATE": 2,
        },
        "pose": {"imu_crossover_hz": IMU_CROSSOVER_HZ, "imu_settle_s": IMU_FILTER_SETTLE_S},
        "control": {"controller": spec.controller},
        "safety": {
            "auto_stow_on_landed": False,
            "auto_stow_on_disarmed": False,
            "stow_after_stale_s": 5.0,
        },
        "log": {"tlog": True, "format": log_format},
    }
    if spec.calib_error:
        extra["geometry"] = dict(CALIB_GEOMETRY)
        offsets = [2048.0 + d for d in CALIB_OFFSET_TICKS]
    # the simulated chain is a process on a shared machine: a reply can be a scheduler
    # slice late, which real XM430s never are (3 missed in a row is a FAULT)
    extra["servos"] = {"zero_offset_ticks": offsets}
    if spec.tuned_config:
        for table, keys in json.loads(spec.tuned_config).items():
            extra.setdefault(table, {}).update(keys)
    return companion_config(
        servo_port=world["servo_port"],
        autopilot_url=world["companion"],
        folder=folder,
        pose_source=spec.pose_source,
        servo_timeout_s=0.02,
        extra=extra,
    )


def run_one(
    spec: RunSpec,
    out: Path,
    *,
    verbose: bool = False,
    start_gate: Any = None,
    view: str | None = None,
    foxglove: str | None = None,
    log_format: str = "jsonl",
    cancel: Any = None,
    cpu_cap: Any = None,
    cpu_cap_after_s: float | None = None,
    touch_faults: Sequence[str] | None = None,
) -> RunResult:
    """One world + one companion + the GCS script; returns the logs to score.

    ``start_gate`` (a lock shared by runs going on at the same time): held from the world's
    start until the arm's heartbeat reaches the GCS, so that two start-ups (imports, the
    servo scan) never load the CPU together while another run is being scored. ``cancel`` (a
    ``threading.Event``): once set, the run ends within 0.2 s and its processes are stopped.
    ``cpu_cap`` (a :class:`sitl.cpu_cap.CpuCap`): the companion capped by it once its arm's
    heartbeat is in (its start-up uncapped), or with ``cpu_cap_after_s`` (a hold) that many
    seconds into the scored stretch: before it, the same run's uncapped baseline.
    ``touch_faults``: the touch scenario's faults (default all, ``sitl.demo.touch.FAULTS``)."""
    from companion.control.arm_api import ArmCommand, ArmMode, GoalFrame, TrajectoryKind

    folder = out / spec.key
    folder.mkdir(parents=True, exist_ok=True)
    for old in folder.glob(f"ticks-*.{log_format}"):
        old.unlink()
    truth = folder / "truth.csv"
    env = dict(os.environ, MAVLINK20="1")
    env.setdefault("HOME", str(folder))
    total = spec.settle_s + spec.duration_s + 6.0
    touching = spec.scenario == "touch"
    if touching:
        from .touch import wall_spec

        total += TOUCH_EXTRA_S
    wargs = world_args(
        seed=spec.seed,
        duration_s=total + 20.0,
        wind=spec.wind,
        flavor=spec.flavor,
        truth_log=truth,
        mocap_hz=100 if spec.pose_source == "mocap" else None,
        surfaces=[wall_spec(spec.seed, spec.touch_wall_m)] if touching else (),
        truth_rate_hz=200.0 if touching else None,
        imu=not touching,  # the touch's pose sources use no external IMU
        servo_draw=spec.servo_draw,
    )
    t_hold: float | None = None
    t_step: float | None = None
    marks: dict[str, Any] | None = None
    acks: dict[str, int] = {}
    summary: dict[str, Any] = {}
    gate = start_gate if start_gate is not None else contextlib.nullcontext()
    with contextlib.ExitStack() as stack:
        with gate:  # the world, then the companion on the endpoints it printed; the arm up
            run = stack.enter_context(
                session(
                    wargs,
                    folder,
                    env,
                    config=lambda ready: run_config(spec, ready, folder, log_format),
                    run_args=["--duration", str(total)]
                    + (["--view", view] if view else [])
                    + (["--foxglove", foxglove] if foxglove else []),
                    comment=f"by delta-companion demo: {spec.scenario}, {spec.controller}, "
                    f"{spec.pose_source}, {spec.gains} gains",
                )
            )
            comp = run.companion
            assert comp is not None
            gcs = stack.enter_context(
                contextlib.closing(GcsClient(run.ready["gcs"], cancel=cancel))
            )
            if not gcs.wait_arm(20.0):
                raise DemoError("the arm's heartbeat never reached the GCS" + _why(folder, run))
            if cpu_cap is not None and cpu_cap_after_s is None:
                cpu_cap.add(comp.pid)
            gcs.pump(0.5)
        c = ArmCommand
        if touching:
            from .touch import touch_script

            gcs.pump(spec.settle_s)
            t0 = time.monotonic()
            kw: dict[str, Any] = {"wall_m": spec.touch_wall_m}
            if touch_faults is not None:
                kw["faults"] = touch_faults
            marks = touch_script(gcs, spec.controller, spec.pose_source, spec.duration_s, **kw)
            t_hold = marks.get("t_hold")
            t1 = time.monotonic()
        elif spec.scenario == "tracking":
            gcs.pump(spec.settle_s)  # scored over the same stretch of wind as the holds
            acks["trajectory"] = gcs.command(
                c.TRAJECTORY, [1, float(TrajectoryKind.SINUSOID), 0.0, 1.0]
            )
            t0 = time.monotonic() + 1.0  # blend-in
            gcs.pump(1.0 + spec.duration_s)
            t1 = time.monotonic()
        else:
            acks["goal_base"] = gcs.command(
                c.SET_GOAL, [float(GoalFrame.BASE), 0, 0, 0, *WORK_POINT_BASE_M]
            )
            acks["hold_body"] = gcs.command(c.SET_MODE, [float(ArmMode.HOLD_BODY)])
            gcs.pump(spec.settle_s)
            end = time.monotonic() + 15.0
            while True:  # TEMPORARILY_REJECTED until the pose is fresh (IMU filter settling)
                acks["hold_current"] = gcs.command(c.HOLD_CURRENT, [])
                if acks["hold_current"] != 1 or time.monotonic() > end:
                    break
                gcs.pump(0.5)
            t_hold = time.monotonic()
            t0 = time.monotonic() + 1.0  # the blend into the compensated target
            if spec.scenario == "gust":
                from sitl.vehicle.wind import WIND_PRESETS

                gcs.pump(1.0 + spec.duration_s / 3.0)
                speed = WIND_PRESETS[spec.wind].speed_m_s + GUST_STEP_M_S
                if not gcs.param_set("SIM_WIND_SPD", speed):
                    raise DemoError("the world did not take the gust step (SIM_WIND_SPD)")
                t_step = time.monotonic()
                gcs.pump(max(0.0, t0 + spec.duration_s - time.monotonic()))
            elif cpu_cap is not None and cpu_cap_after_s is not None:
                gcs.pump(max(0.0, t0 + cpu_cap_after_s - time.monotonic()))
                cpu_cap.add(comp.pid)
                gcs.pump(max(0.0, t0 + spec.duration_s - time.monotonic()))
            else:
                gcs.pump(1.0 + spec.duration_s)
            t1 = time.monotonic()
        stop(comp, 15.0)
        if comp.stdout is not None:
            lines = [ln for ln in comp.stdout.read().splitlines() if ln.startswith("{")]
            if lines:
                summary = json.loads(lines[-1])
    logs = sorted(folder.glob(f"ticks-*.{log_format}"))
    if not logs:
        raise DemoError(f"no tick log in {folder} (see companion.err)")
    return RunResult(
        spec,
        folder,
        logs[-1],
        truth,
        (t0, t1),
        summary,
        acks,
        t_hold,
        world_status(folder),
        t_step,
        marks,
    )
