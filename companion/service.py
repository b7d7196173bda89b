"""The companion service's composition root: everything is built and wired here.

:func:`build_service` turns a :class:`~companion.config.Config` into running parts —
the servo bus and arm (``drivers.dynamixel``), the autopilot link and the arm's MAVLink
component sharing one connection (``drivers.mavlink``, ``companion.mavlink.component``),
the pose estimator (``estimators``, :func:`companion.control.pose_source.make_estimator`), the
parameters (``companion.mavlink.params``), the logs; :func:`build_loop` the loop's own parts
(controller settings, mode machine, pose keeper) and its command handler — and hands them to
:class:`~companion.control.loop.ControlLoop`, which owns nothing it did not receive (a test
passes a simulated servo chain or a fake link), and the handler to the MAVLink component.
:func:`run_service` is ``delta-companion run``: build, run until SIGINT/SIGTERM, stow, torque
off.

Where each job lives:

- ``companion.control.loop``: the scheduler and the tick (its numbered steps are there);
- ``companion.control.pose_source``: sample routing and the estimator;
- ``companion.control.arm_commands``: the ARM_* commands (``loop.commands``);
- ``companion.control.servo_faults``: when servo errors are a FAULT (``svc.faults``);
- ``companion.mavlink.params``: the ARM_* parameters, one table.
"""

from __future__ import annotations

import collections
import errno
import json
import logging
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

from companion.config import Config, config_to_dict, working_pose_of
from companion.control.arm_api import ArmMode
from companion.control.arm_commands import ArmCommands
from companion.control.controller import ControllerSettings
from companion.control.loop import ControlLoop, LoopStats, ServoPort
from companion.control.modes import ModeMachine, ModeSettings
from companion.control.pose_source import PoseKeeper, make_estimator
from companion.control.servo_ff import servo_model_ff
from companion.control.touch import (
    CONTACT_FORCE_N,
    DATASHEET_STALL_CURRENT_A,
    TouchSession,
    TouchSettings,
)
from companion.logs.ticklog import TickLogWriter, TlogWriter
from companion.logs.writer import WriterThread
from companion.mavlink.component import WANTED_IDS, ArmComponent
from companion.mavlink.link_policy import log_link_policy
from companion.mavlink.params import ParamStore, TomlParamFile, default_param_defs
from companion.mavlink.params import param_apply as _param_apply
from companion.mavlink.params import param_values as _param_values
from estimators.pose_smoother import SMOOTH_HALF_WINDOW_S
from kinematics import transforms as tf
from kinematics.transforms import Vec3

__all__ = [
    "ServoPort",
    "PoseKeeper",
    "LoopStats",
    "ControlLoop",
    "build_loop",
    "build_service",
    "servos_from_config",
    "attach_component",
    "run_service",
    "ServiceError",
    "LogFolderError",
    "check_log_folder",
    "make_estimator",
]

log = logging.getLogger(__name__)


class ServiceError(RuntimeError):
    """The service cannot be built from this config (device missing, wrong servo model…)."""


class LogFolderError(ServiceError):
    """The log folder cannot be created or written (checked before any port is opened)."""


def _stream_report(link: Any) -> dict[str, dict[str, Any]] | None:
    """Per configured autopilot stream: what was asked, what arrives (the achieved rate) and
    its state (``AutopilotLink.rate_status``), for the run summary."""
    if link is None or not hasattr(link, "rate_status"):
        return None
    return {
        r.name: {
            "message": r.message,
            "asked_hz": r.asked_hz,
            "measured_hz": round(r.measured_hz, 1),
            "state": r.state,
        }
        for r in link.rate_status()
    }


# ------------------------------------------------------------------------------ composition


def servos_from_config(cfg: Config, *, bus: Any = None, **kw: Any) -> Any:
    """The arm's driver (``ArmServos``) as the config says: calibration, limits, gains. On
    ``bus`` (then no reconnect; ``kw``: the driver's clock and sleep) or on the configured
    port."""
    from drivers.dynamixel.arm import ArmServos, JointCalibration, ServoGains
    from drivers.dynamixel.bus import DynamixelBus, open_transport

    s = cfg.servos

    def make_bus() -> Any:
        return DynamixelBus(open_transport(s.port, s.baud), baudrate=s.baud, timeout_s=s.timeout_s)

    cal = [
        JointCalibration(
            servo_id=sid,
            zero_offset_ticks=z,
            direction=d,
            min_rad=s.joint_min_rad,
            max_rad=s.joint_max_rad,
        )
        for sid, z, d in zip(s.ids, s.zero_offset_ticks, s.direction, strict=True)
    ]
    gains = [
        ServoGains(
            position_p=s.position_p_gain[k],
            position_i=s.position_i_gain[k],
            position_d=s.position_d_gain[k],
            feedforward_1st=s.feedforward_1st_gain[k],
            feedforward_2nd=s.feedforward_2nd_gain[k],
            profile_velocity=s.profile_velocity[k],
            profile_acceleration=s.profile_acceleration,
            bus_watchdog_s=s.watchdog_s,
        )
        for k in range(3)
    ]
    return ArmServos(
        make_bus() if bus is None else bus,
        cal,
        gains,
        stop_policy=s.stop_policy,  # type: ignore[arg-type]
        models=s.model_numbers,
        reconnect=make_bus if bus is None else None,
        **kw,
    )


def build_loop(cfg: Config, servos: ServoPort, *, estimator: Any = None, **kw: Any) -> ControlLoop:
    """The loop with its parts built from the config — controller settings, mode machine, pose
    keeper — and its command handler (``loop.commands``, as cflib's ``cf.commander``). ``kw``:
    the loop's transports, logs and clock (:class:`~companion.control.loop.ControlLoop`)."""
    c = cfg.control
    ours = c.controller == "ours"
    ctl = ControllerSettings(
        geometry=cfg.geometry,
        base_position_frd_m=cfg.mount.base_position_frd_m,
        q_frd_from_base=cfg.mount.q_frd_from_base,
        workspace_margin_m=c.workspace_margin_m,
        max_speed_m_s=c.max_speed_m_s,
        max_accel_m_s2=c.max_accel_m_s2,
        joint_min_rad=cfg.servos.joint_min_rad,
        joint_max_rad=cfg.servos.joint_max_rad,
        feedforward=c.feedforward and ours,
        motion_limit=c.controller != "thesis",  # the thesis's way has no limiter
        **(servo_model_ff(cfg) if ours else {}),
    )
    modes = ModeMachine(
        ModeSettings(
            stow_position_m=c.stow_position_m,
            transition_speed_m_s=cfg.safety.transition_speed_m_s,
            stow_after_stale_s=cfg.safety.stow_after_stale_s,
            auto_stow_on_landed=cfg.safety.auto_stow_on_landed,
            auto_stow_on_disarmed=cfg.safety.auto_stow_on_disarmed,
            fault_policy=cfg.servos.fault_policy,
        ),
        start_mode=ArmMode[c.start_mode.upper()],
    )
    if c.goal_world_ned_m is not None:
        modes.set_goal_world(c.goal_world_ned_m)
    pose = PoseKeeper(
        cfg.pose.source,
        estimator if ours else None,
        stale_s=cfg.safety.pose_stale_s,
        imu_frame="imu" if cfg.imu.port else "frd",
        q_frd_from_imu=tf.multiply(cfg.mount.q_frd_from_base, cfg.imu.q_base_from_imu),
        # the autopilot's pose (an EKF output, smooth, its noise correlated over 0.3 s) keeps
        # the whole window for its vertical
        smooth_vertical_half_window_s=cfg.pose.mocap_capture_vertical_half_window_s
        if cfg.pose.source == "mocap"
        else SMOOTH_HALF_WINDOW_S,
    )
    loop = ControlLoop(
        cfg,
        servos,
        ctl=ctl,
        modes=modes,
        pose=pose,
        working_pose_m=working_pose_of(c, cfg.geometry),
        estimator=estimator,
        touch=TouchSession(
            modes,
            cfg.geometry,
            TouchSettings(
                kt_nm_a=_kt(cfg),
                friction_nm=(cfg.servos.friction_nm,) * 3,
                **({} if cfg.pose.source == "mocap" else {"contact_force_n": CONTACT_FORCE_N}),
            ),
        ),  # fmt: skip
        **kw,
    )
    loop.commands = ArmCommands(loop)
    return loop


def _kt(cfg: Config) -> Vec3:
    """Each servo's torque per ampere (N·m/A): the calibrated (``servos.torque_constant_nm_a``,
    ``servos calibrate-force``), else the datasheet's stall point for all three."""
    if cfg.servos.torque_constant_nm_a is not None:
        return cfg.servos.torque_constant_nm_a
    kt = cfg.servos.stall_torque_nm / DATASHEET_STALL_CURRENT_A
    return (kt, kt, kt)


def build_service(cfg: Config, *, log_dir: str | None = None) -> ControlLoop:
    """Build every part from the config (the composition root). Raises ServiceError."""
    folder = Path(log_dir or cfg.log.folder)
    if cfg.log.tick_log or cfg.log.tlog:
        check_log_folder(folder)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    log_events: collections.deque[str] = collections.deque(maxlen=64)
    lk: dict[str, Any] = {
        "max_bytes": max(1, int(cfg.log.max_file_mb * 2**20)),
        "max_files": cfg.log.max_files,
        "capacity": cfg.log.queue_records,
        "on_event": log_events.append,  # deque.append: safe from the writer thread
        "thread": WriterThread("log-writer"),  # one writer thread for every log
    }
    tick_log = None
    if cfg.log.tick_log:
        header = {
            "config": config_to_dict(cfg),
            "started_monotonic_s": time.monotonic(),
            "wall_minus_monotonic_s": time.time() - time.monotonic(),
        }
        if cfg.log.format == "mcap":
            from companion.logs.mcap_writer import open_mcap_tick_log

            tick_log = open_mcap_tick_log(  # type: ignore[assignment]
                folder / f"ticks-{stamp}-{os.getpid()}.mcap", header, **lk
            )
        else:
            tick_log = TickLogWriter(
                folder / f"ticks-{stamp}-{os.getpid()}.jsonl", header=header, **lk
            )
    try:
        servos = servos_from_config(cfg)
    except Exception as e:
        if tick_log is not None:
            tick_log.close()
        raise ServiceError(f"servos: {e}") from e
    estimator = make_estimator(cfg) if cfg.control.controller == "ours" else None

    # MAVLink: one connection shared by the autopilot link and the arm component
    from drivers.mavlink.link import AutopilotLink, open_connection

    try:
        key = cfg.signing_key()
    except ValueError as e:  # the key file changed since the config was checked
        raise ServiceError(str(e)) from e
    url = cfg.autopilot.url
    if not url.startswith(("udp", "tcp")) and "," not in url:
        url = f"{url},{cfg.autopilot.baud}"
    try:
        conn = open_connection(
            url,
            source_system=cfg.mavlink.system_id,
            source_component=cfg.mavlink.component_id,
            signing_key=key,
            accept_unsigned_telemetry=cfg.mavlink.accept_unsigned_telemetry,
            baud=cfg.autopilot.baud,
            connect_wait_s=None,  # tcp: wait for an autopilot that boots after us
        )
    except Exception as e:
        raise ServiceError(f"autopilot link: {e}") from e
    log_link_policy(cfg)
    tlog = None
    if cfg.log.tlog:
        tlog = TlogWriter(folder / f"mav-{stamp}-{os.getpid()}.tlog", **lk)

    rates = {k: v for k, v in cfg.autopilot.rates.items() if v > 0}
    holder: dict[str, Any] = {}

    def sink(msg: Any, rx: float) -> None:
        comp = holder.get("component")
        if comp is not None:
            comp.handle_message(msg, rx)

    link = AutopilotLink(
        conn,
        rates_hz=rates,
        link_timeout_s=cfg.autopilot.link_timeout_s,
        other_sink=sink,
        other_ids=WANTED_IDS,
    )
    if tlog is not None:  # every frame in and out, also those the fast path skips
        link.record_frames(tlog.record)
    imu_reader = None
    if cfg.pose.source == "imu" and cfg.imu.port:
        try:
            imu_reader = _imu_reader(cfg)
        except ServiceError:
            raise
        except Exception as e:  # noqa: BLE001 - serial errors of every kind
            raise ServiceError(f"imu: cannot open {cfg.imu.port}: {e}") from e

    lever = _imu_lever_arm(cfg) if imu_reader is not None else None

    def poll(_now: float) -> list[Any]:
        out = link.poll(0.0, until_sample=True)
        if imu_reader is not None:
            samples = imu_reader.poll()
            out.extend(samples if lever is None else [lever.apply(x) for x in samples])
        return out

    fds = [link.reader.fileno()]
    if imu_reader is not None and hasattr(imu_reader, "fileno"):
        fds.append(imu_reader.fileno())
    svc = build_loop(
        cfg,
        servos,
        poll_samples=poll,
        wait_fds=fds,
        link=link,
        estimator=estimator,
        tick_log=tick_log,
        tlog=tlog,
        log_events=log_events,
    )
    comp = attach_component(svc, cfg, conn)
    holder["component"] = comp
    return svc


def check_log_folder(folder: Path) -> None:
    """Create the log folder and write a probe file there; LogFolderError (one line) when
    that fails (a path in /proc, a path that is a file, a read-only or full filesystem)."""
    probe = folder / f".write-probe-{os.getpid()}"
    try:
        if folder.exists() and not folder.is_dir():
            raise NotADirectoryError(errno.ENOTDIR, "it is not a directory")
        folder.mkdir(parents=True, exist_ok=True)
        with probe.open("wb") as fh:
            fh.write(b"probe\n")
            fh.flush()
            os.fsync(fh.fileno())
    except OSError as e:
        why = e.strerror or str(e)
        raise LogFolderError(f"log folder {str(folder)!r} cannot be written: {why}") from e
    finally:
        try:
            probe.unlink()
        except OSError:
            pass


def attach_component(svc: ControlLoop, cfg: Config, conn: Any) -> Any:
    """The arm's MAVLink component on ``conn`` with its parameters wired to ``svc``
    (``svc.component`` is set). Parameter values: the config's, overridden by accepted
    sets saved in ``params.toml`` beside the config file (writable parameters only: a
    read-only one always shows what the service runs with). Stored values are applied
    through the same functions a PARAM_SET uses, once the component exists."""
    persist = None
    stored: dict[str, float] = {}
    values = _param_values(cfg)
    if cfg.source_path:
        # accepted PARAM_SETs persist beside the config (params.toml), loaded at start-up
        persist = TomlParamFile(Path(cfg.source_path).with_name("params.toml"))
        try:
            stored = persist.load()
        except Exception as e:  # noqa: BLE001
            log.warning("ignoring stored parameters: %s", e)
            stored = {}
        defs = {d.name: d for d in default_param_defs()}
        for k, v in list(stored.items()):
            d = defs.get(k)
            why = "unknown" if d is None else ("read-only" if d.read_only else d.check(v))
            if why:
                log.warning("%s: ignoring stored %s = %g: %s", persist.path, k, v, why)
                del stored[k]
        values.update(stored)
    apply = _param_apply(svc)
    params = ParamStore(default_param_defs(apply), values=values, persist=persist)
    comp = ArmComponent(
        conn,
        system_id=cfg.mavlink.system_id,
        component_id=cfg.mavlink.component_id,
        handler=svc.commands,
        params=params,
        allowed_system_ids=cfg.mavlink.allowed_system_ids or None,
        state_rate_hz=params.get("ARM_STATE_HZ"),
    )
    svc.component = comp
    for name in stored:
        if name in apply:
            try:
                apply[name](params.get(name))  # a stored set overrides the config
            except Exception as e:  # noqa: BLE001 - e.g. a mount the IMU filter cannot take
                log.warning("stored parameter %s not applied: %s", name, e)
    return comp


def _imu_reader(cfg: Config) -> Any:
    """The external IMU (drivers.imu): an object with poll() -> [ImuSample] and fileno(),
    its output configured (or verified, ``[imu] configure = false``) before the servos
    are started; a device that does not answer or differs raises ServiceError."""
    from drivers.imu import open_imu
    from drivers.imu.mti import start_device
    from drivers.imu.xbus import XbusError

    reader = open_imu(cfg.imu.port, baud=cfg.imu.baud, q_base_from_imu=cfg.imu.q_base_from_imu)
    try:
        line = start_device(
            reader.transport,
            rate_hz=cfg.imu.rate_hz,
            configure=cfg.imu.configure,
            baud=cfg.imu.baud,
        )
        log.info("imu: %s", line)
    except XbusError as e:
        reader.close()
        raise ServiceError(f"imu: {cfg.imu.port}: {e}") from e
    return reader


def _imu_lever_arm(cfg: Config) -> Any:
    """The lever-arm correction for the external IMU's samples (frame "imu"), or None.

    r (from the drone's FRD origin to the IMU) = mount position + R_frd←base · [imu]
    position_base_m, expressed in the IMU frame; the corrected specific force is the FRD
    origin's, the point whose pose the service uses."""
    if cfg.imu.position_base_m is None:
        return None
    from drivers.imu.convert import LeverArm

    r_frd = tuple(
        a + b
        for a, b in zip(
            cfg.mount.base_position_frd_m,
            tf.rotate(cfg.mount.q_frd_from_base, cfg.imu.position_base_m),
            strict=True,
        )
    )
    q_frd_from_imu = tf.multiply(cfg.mount.q_frd_from_base, cfg.imu.q_base_from_imu)
    return LeverArm(tf.rotate(tf.conjugate(q_frd_from_imu), r_frd))


def run_service(
    cfg: Config,
    *,
    duration_s: float | None = None,
    log_dir: str | None = None,
    view: tuple[str, int] | None = None,
    foxglove: tuple[str, int] | None = None,
) -> int:
    """`delta-companion run`: build, run until SIGINT/SIGTERM (or duration), stow, torque off;
    with ``view`` = (host, port) also serve the live view (companion.view), with ``foxglove``
    the log's topics live to the Foxglove app (companion.logs.live)."""
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    try:
        svc = build_service(cfg, log_dir=log_dir)
    except ServiceError as e:
        print(f"delta-companion run: {e}", file=sys.stderr)
        return 2 if isinstance(e, LogFolderError) else 1
    if foxglove is not None:
        from companion.logs.live import FoxgloveLive, LiveTickLog

        try:
            header = getattr(svc.tick_log, "header", None) or {  # the log's clocks, if a log
                "config": config_to_dict(cfg),
                "wall_minus_monotonic_s": time.time() - time.monotonic(),
            }
            live = FoxgloveLive(header, *foxglove).start()
        except OSError as e:
            print(f"delta-companion run: --foxglove: {e}", file=sys.stderr)
            svc.close()
            return 1
        svc.tick_log = LiveTickLog(svc.tick_log, live)

    if view is not None:
        from companion.view.attach import attach_view

        try:
            attach_view(svc, cfg, *view)
        except OSError as e:
            print(f"delta-companion run: view: cannot serve on {view}: {e}", file=sys.stderr)
            svc.close()
            return 1

    def on_signal(signum: int, _frame: Any) -> None:
        log.info("signal %d: stowing, then torque off", signum)
        svc.request_stop()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            svc.start()
        except Exception as e:  # noqa: BLE001
            print(f"delta-companion run: servo start-up failed: {e}", file=sys.stderr)
            svc.close()
            return 1
        try:
            rc = svc.run(duration_s)
        except Exception as e:  # noqa: BLE001 - run() has already torqued the servos off
            print(f"delta-companion run: control loop failed: {e!r} (torque off)", file=sys.stderr)
            rc = 1
    finally:
        svc.close()
        for s, h in old.items():
            signal.signal(s, h)
    st = svc.stats
    cs = sorted(st.compute_s)
    summary = {
        "ticks": st.ticks,
        "overruns": st.overruns,
        "servo_errors": st.servo_errors,
        "compute_ms_p50": 1e3 * cs[len(cs) // 2] if cs else None,
        "tick_cost": svc.tick_cost.as_dict() if svc.tick_cost else None,
        "tick_log": str(svc.tick_log.path) if svc.tick_log and svc.tick_log.path else None,
        "streams": _stream_report(svc.link),
    }
    print(json.dumps(summary), flush=True)
    return rc
