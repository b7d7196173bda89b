"""The decode table: one decoder per message id, message fields → sample.

Each row of :data:`DECODE_TABLE` names a message's fields and one decoder for it,
``(fields, rx_t_s) → sample or None``, per source: the autopilot (the latched
system/component) and anyone else (mocap). Both paths use that one decoder:
:meth:`AutopilotLink.handle_message` hands it the fields of a message object
(``operator.attrgetter``); :meth:`MessageReader.read_samples` hands it the fields unpacked
straight from the frame (one ``struct.unpack_from`` of ``core``, the leading wire fields
that hold them, then ``from_wire`` where their order or grouping differs), for the rows with
a ``core`` format — the autopilot's high-rate streams and the mocap relay's pose — so they
need no message object.

Decoders are closures over what they use (:class:`DecodeContext`): no attribute look-ups of
the link on the way (the pose path runs cold, right after a wake-up). An autopilot decoder
first counts the arrival for the rate tracker, then validates (a drop is counted with
``ctx.on_drop``). Finite checks: ``(a + b + …) * 0.0 == 0.0`` holds iff all are finite
(float32 fields cannot overflow a double sum; inf − inf and NaN give NaN). Samples are
never dated after their arrival: ``t_s = min(TIMESYNC-mapped stamp, rx_t_s)``, ``rx_t_s``
until the first exchange and for sources with no usable stamp.
"""

from __future__ import annotations

import dataclasses
import math
import operator
import struct
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from drivers.mavlink import ids
from drivers.mavlink.timesync import TimesyncEstimator
from drivers.samples import (
    AttitudeSample,
    HeartbeatSample,
    ImuSample,
    LandedState,
    LandedStateSample,
    OdometrySample,
    PositionSample,
)
from kinematics.transforms import from_euler_zyx, rotate

__all__ = ["Sample", "DecodeContext", "MessageDecoder", "DECODE_TABLE", "build_decoders"]

Sample = (
    AttitudeSample
    | PositionSample
    | OdometrySample
    | ImuSample
    | LandedStateSample
    | HeartbeatSample
)
# (the message's fields, as the row lists them; rx_t_s) → sample, or None (dropped/ignored)
Decode = Callable[[tuple[Any, ...], float], Any]

_G_M_S2 = 9.80665
_G_M_S2e3 = _G_M_S2 * 1e-3


@dataclass(frozen=True, slots=True)
class DecodeContext:
    """What the decoders use: the TIMESYNC estimator, per message id the arrivals deque of
    its rate tracker (ids not listed are not counted), a drop counter, and the autopilot's
    flavour ("ardupilot", "px4", "other" or None) at decode time, and the wall clock (Unix
    epoch s) read beside the rx stamps' clock, which maps a mocap's epoch stamps."""

    timesync: TimesyncEstimator
    arrivals: Mapping[int, Any]  # id → deque[float] of rx stamps
    on_drop: Callable[[], None]
    autopilot: Callable[[], str | None]
    wall_clock: Callable[[], float] = time.time


@dataclass(frozen=True, slots=True)
class MessageDecoder:
    """One row: ``fields`` (the decoders' argument, in this order); ``core``: the struct
    format of the message's leading wire fields that hold them (pad bytes for those skipped),
    to decode straight from the frame, else None; ``from_wire``: that unpacked tuple → the
    fields in the row's order (None: it is already); ``make(ctx)`` → (decoder for the
    autopilot's message, for anyone else's); None where that source's message is not a
    sample (it goes on to ``other_sink``)."""

    name: str
    fields: tuple[str, ...]
    core: str | None
    make: Callable[[DecodeContext], tuple[Decode | None, Decode | None]]
    from_wire: Callable[[tuple[Any, ...]], tuple[Any, ...]] | None = None

    def getter(self) -> Callable[[Any], tuple[Any, ...]]:
        """Message object → the decoder's field tuple."""
        get = operator.attrgetter(*self.fields)
        if len(self.fields) == 1:
            return lambda m: (get(m),)
        return get


def _local_s(ts: TimesyncEstimator) -> Callable[[float, float], float]:
    def local_s(remote_us: float, rx: float) -> float:
        """Local monotonic time of an autopilot boot-time stamp (µs); rx if unknown."""
        est = ts.estimate
        if est is None:
            return rx
        t: float = (remote_us * 1000.0 * est.k + est.b_ns) * 1e-9
        return t if t <= rx else rx

    return local_s


def _counter(ctx: DecodeContext, msg_id: int) -> Callable[[float], None]:
    a = ctx.arrivals.get(msg_id)
    return (lambda _rx: None) if a is None else a.append


def _norm_q(q: Any) -> tuple[float, float, float, float] | None:
    w, x, y, z = (float(c) for c in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-6:
        return None
    return (w / n, x / n, y / n, z / n)


def _finite(*v: float) -> bool:
    return all(math.isfinite(x) for x in v)


def _epoch_to_local(stamp_us: float, rx: float, wall_clock: Callable[[], float]) -> float:
    """Local time of a mocap stamp: a Unix-epoch µs stamp within 1 s of now is mapped through
    the wall clock; anything else (boot time of an unknown clock) counts as just received."""
    if stamp_us > 1e15:
        lag = wall_clock() - stamp_us * 1e-6
        if 0.0 <= lag < 1.0:
            return rx - lag
    return rx


# ---- the sample constructors of the pose path ----------------------------------------------
# The samples are frozen, slotted dataclasses: their __init__ calls object.__setattr__ per
# field. These set the slots directly (about half the cost), positional arguments in field
# order: the same object (equal, frozen, same repr; tested). Written out per class, checked
# against the class's fields when built.


def _slot_setters(cls: type, names: tuple[str, ...]) -> tuple[Callable[[Any, Any], None], ...]:
    fields = dataclasses.fields(cls)
    if tuple(f.name for f in fields) != names or "__post_init__" in vars(cls):
        raise TypeError(f"{cls.__name__}: its fields are not {names}")
    return tuple(getattr(cls, n).__set__ for n in names)


def new_attitude() -> Callable[..., AttitudeSample]:
    """``AttitudeSample(t_s, rx_t_s, q_ned_from_frd, rates_frd_rad_s, source)``, faster."""
    cls, new = AttitudeSample, object.__new__
    s0, s1, s2, s3, s4 = _slot_setters(
        cls, ("t_s", "rx_t_s", "q_ned_from_frd", "rates_frd_rad_s", "source")
    )

    def build(t_s: Any, rx_t_s: Any, q: Any, rates: Any, source: Any) -> AttitudeSample:
        o = new(cls)
        s0(o, t_s)
        s1(o, rx_t_s)
        s2(o, q)
        s3(o, rates)
        s4(o, source)
        return o

    return build


def new_position() -> Callable[..., PositionSample]:
    """``PositionSample(t_s, rx_t_s, position_ned_m, velocity_ned_m_s, source)``, faster."""
    cls, new = PositionSample, object.__new__
    s0, s1, s2, s3, s4 = _slot_setters(
        cls, ("t_s", "rx_t_s", "position_ned_m", "velocity_ned_m_s", "source")
    )

    def build(t_s: Any, rx_t_s: Any, pos: Any, vel: Any, source: Any) -> PositionSample:
        o = new(cls)
        s0(o, t_s)
        s1(o, rx_t_s)
        s2(o, pos)
        s3(o, vel)
        s4(o, source)
        return o

    return build


def new_imu() -> Callable[..., ImuSample]:
    """``ImuSample(t_s, rx_t_s, accel, gyro_rad_s, frame, source, q_orientation=None)``,
    faster."""
    cls, new = ImuSample, object.__new__
    s0, s1, s2, s3, s4, s5, s6 = _slot_setters(
        cls, ("t_s", "rx_t_s", "accel_m_s2", "gyro_rad_s", "frame", "source", "q_orientation")
    )

    def build(
        t_s: Any, rx_t_s: Any, acc: Any, gyro: Any, frame: Any, source: Any, q: Any = None
    ) -> ImuSample:
        o = new(cls)
        s0(o, t_s)
        s1(o, rx_t_s)
        s2(o, acc)
        s3(o, gyro)
        s4(o, frame)
        s5(o, source)
        s6(o, q)
        return o

    return build


def new_odometry() -> Callable[..., OdometrySample]:
    """``OdometrySample(t_s, rx_t_s, position_ned_m, q_ned_from_frd, velocity_ned_m_s,
    rates_frd_rad_s, source)``, faster (a loop over the slots: the pose rate, not the IMU's)."""
    cls, new = OdometrySample, object.__new__
    setters = _slot_setters(
        cls,
        (
            "t_s", "rx_t_s", "position_ned_m", "q_ned_from_frd", "velocity_ned_m_s",
            "rates_frd_rad_s", "source",
        ),
    )  # fmt: skip

    def build(*values: Any) -> OdometrySample:
        if len(values) != len(setters):
            raise TypeError(f"OdometrySample takes {len(setters)} fields, got {len(values)}")
        o = new(cls)
        for setter, v in zip(setters, values, strict=True):
            setter(o, v)
        return o

    return build


# ---- the decoders, one per message -----------------------------------------------------------


def _attitude_quaternion(ctx: DecodeContext) -> tuple[Decode, None]:
    arrived, drop = _counter(ctx, ids.ATTITUDE_QUATERNION), ctx.on_drop
    local_s = _local_s(ctx.timesync)
    sqrt, inf, new = math.sqrt, math.inf, new_attitude()

    def decode(f: tuple[Any, ...], rx: float) -> AttitudeSample | None:
        tb, w, x, y, z, p, q, r = f
        arrived(rx)
        n = sqrt(w * w + x * x + y * y + z * z)
        if not 1e-6 <= n < inf or (p + q + r) * 0.0 != 0.0:
            drop()
            return None
        t = local_s(tb * 1000.0, rx)
        return new(t, rx, (w / n, x / n, y / n, z / n), (p, q, r), "autopilot")

    return decode, None


def _local_position_ned(ctx: DecodeContext) -> tuple[Decode, None]:
    arrived, drop = _counter(ctx, ids.LOCAL_POSITION_NED), ctx.on_drop
    local_s = _local_s(ctx.timesync)
    new = new_position()

    def decode(f: tuple[Any, ...], rx: float) -> PositionSample | None:
        tb, x, y, z, vx, vy, vz = f
        arrived(rx)
        if (x + y + z + vx + vy + vz) * 0.0 != 0.0:
            drop()
            return None
        t = local_s(tb * 1000.0, rx)
        return new(t, rx, (x, y, z), (vx, vy, vz), "autopilot")

    return decode, None


def _attitude(ctx: DecodeContext) -> tuple[Decode, None]:
    """ATTITUDE (Euler), ArduPilot's default."""
    arrived, drop = _counter(ctx, ids.ATTITUDE), ctx.on_drop
    local_s = _local_s(ctx.timesync)
    new = new_attitude()

    def decode(f: tuple[Any, ...], rx: float) -> AttitudeSample | None:
        tb, roll, pitch, yaw, p, q, r = f
        arrived(rx)
        if (roll + pitch + yaw + p + q + r) * 0.0 != 0.0:
            drop()
            return None
        t = local_s(tb * 1000.0, rx)
        return new(t, rx, from_euler_zyx(roll, pitch, yaw), (p, q, r), "autopilot")

    return decode, None


def _highres_imu(ctx: DecodeContext) -> tuple[Decode, None]:
    """HIGHRES_IMU: m/s², rad/s."""
    arrived, drop = _counter(ctx, ids.HIGHRES_IMU), ctx.on_drop
    local_s = _local_s(ctx.timesync)
    new = new_imu()

    def decode(f: tuple[Any, ...], rx: float) -> ImuSample | None:
        tu, ax, ay, az, gx, gy, gz = f
        arrived(rx)
        if (ax + ay + az + gx + gy + gz) * 0.0 != 0.0:
            drop()
            return None
        t = local_s(tu, rx)
        return new(t, rx, (ax, ay, az), (gx, gy, gz), "frd", "autopilot")

    return decode, None


def _scaled_imu(msg_id: int, only_on: str | None) -> Callable[[DecodeContext], tuple[Decode, None]]:
    """SCALED_IMU: mG and mrad/s. ArduPilot fills RAW_IMU with the same units (``only_on``:
    the one flavour whose RAW_IMU is decoded; time_usec there, time_boot_ms in SCALED_IMU)."""
    stamp_us_per_unit = 1000.0 if msg_id == ids.SCALED_IMU else 1.0

    def make(ctx: DecodeContext) -> tuple[Decode, None]:
        arrived, local_s, autopilot = _counter(ctx, msg_id), _local_s(ctx.timesync), ctx.autopilot

        def decode(f: tuple[Any, ...], rx: float) -> ImuSample | None:
            t, ax, ay, az, gx, gy, gz = f
            arrived(rx)
            if only_on is not None and autopilot() != only_on:
                return None
            if stamp_us_per_unit != 1.0:
                t = t * stamp_us_per_unit
            return ImuSample(
                local_s(t, rx),
                rx,
                (ax * _G_M_S2e3, ay * _G_M_S2e3, az * _G_M_S2e3),
                (gx * 1e-3, gy * 1e-3, gz * 1e-3),
                "frd",
                "autopilot",
            )

        return decode, None

    return make


def _extended_sys_state(ctx: DecodeContext) -> tuple[Decode, None]:
    arrived = _counter(ctx, ids.EXTENDED_SYS_STATE)

    def decode(f: tuple[Any, ...], rx: float) -> LandedStateSample:
        arrived(rx)
        try:
            ls = LandedState(f[0])
        except ValueError:
            ls = LandedState.UNDEFINED
        return LandedStateSample(rx, rx, ls)

    return decode, None


def _odometry(ctx: DecodeContext) -> tuple[Decode, Decode]:
    """ODOMETRY: the autopilot's (stamp mapped by TIMESYNC) or mocap's (epoch stamp)."""
    arrived, drop = _counter(ctx, ids.ODOMETRY), ctx.on_drop
    local_s, wall = _local_s(ctx.timesync), ctx.wall_clock
    sqrt, inf, new = math.sqrt, math.inf, new_odometry()
    ned, frd, body_frd = ids.MAV_FRAME_LOCAL_NED, ids.MAV_FRAME_LOCAL_FRD, ids.MAV_FRAME_BODY_FRD

    def sample(f: tuple[Any, ...], rx: float, source: str, t: float) -> OdometrySample | None:
        _, frame_id, child_frame_id, x, y, z, q_wxyz, vx, vy, vz, p, q, r = f
        # LOCAL_NED (or LOCAL_FRD, accepted as NED-aligned); child BODY_FRD
        if frame_id != ned and frame_id != frd:
            drop()
            return None
        qw, qx, qy, qz = q_wxyz
        n = sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        if not 1e-6 <= n < inf or (x + y + z) * 0.0 != 0.0:
            drop()
            return None
        quat = (qw / n, qx / n, qy / n, qz / n)
        vel = None
        if (vx + vy + vz) * 0.0 == 0.0:
            # body velocity → NED
            vel = rotate(quat, (vx, vy, vz)) if child_frame_id == body_frd else (vx, vy, vz)
        rates = (p, q, r) if (p + q + r) * 0.0 == 0.0 else None
        return new(t, rx, (x, y, z), quat, vel, rates, source)

    def from_autopilot(f: tuple[Any, ...], rx: float) -> OdometrySample | None:
        arrived(rx)
        return sample(f, rx, "autopilot", local_s(f[0], rx))

    def from_mocap(f: tuple[Any, ...], rx: float) -> OdometrySample | None:
        return sample(f, rx, "mocap", _epoch_to_local(f[0], rx, wall))

    return from_autopilot, from_mocap


def _att_pos_mocap(ctx: DecodeContext) -> tuple[Decode, Decode]:
    """ATT_POS_MOCAP: q (w,x,y,z) NED←FRD, position NED; mocap from whoever sends it."""
    drop, wall = ctx.on_drop, ctx.wall_clock

    def decode(f: tuple[Any, ...], rx: float) -> OdometrySample | None:
        stamp_us, q_wxyz, x, y, z = f
        t = _epoch_to_local(stamp_us, rx, wall)
        q = _norm_q(q_wxyz)
        if q is None or not _finite(x, y, z):
            drop()
            return None
        return OdometrySample(t, rx, (x, y, z), q, None, None, "mocap")

    return decode, decode


def _vision_position_estimate(ctx: DecodeContext) -> tuple[Decode, Decode]:
    """VISION_POSITION_ESTIMATE: position NED, Euler; mocap from whoever sends it."""
    drop, wall = ctx.on_drop, ctx.wall_clock

    def decode(f: tuple[Any, ...], rx: float) -> OdometrySample | None:
        stamp_us, x, y, z, roll, pitch, yaw = f
        t = _epoch_to_local(stamp_us, rx, wall)
        if not _finite(x, y, z, roll, pitch, yaw):
            drop()
            return None
        q = from_euler_zyx(roll, pitch, yaw)
        return OdometrySample(t, rx, (x, y, z), q, None, None, "mocap")

    return decode, decode


_IMU_FIELDS = ("xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro")

DECODE_TABLE: dict[int, MessageDecoder] = {
    ids.ATTITUDE_QUATERNION: MessageDecoder(
        "ATTITUDE_QUATERNION",
        ("time_boot_ms", "q1", "q2", "q3", "q4", "rollspeed", "pitchspeed", "yawspeed"),
        "<I7f",
        _attitude_quaternion,
    ),
    ids.LOCAL_POSITION_NED: MessageDecoder(
        "LOCAL_POSITION_NED",
        ("time_boot_ms", "x", "y", "z", "vx", "vy", "vz"),
        "<I6f",
        _local_position_ned,
    ),
    ids.ATTITUDE: MessageDecoder(
        "ATTITUDE",
        ("time_boot_ms", "roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"),
        "<I6f",
        _attitude,
    ),
    ids.HIGHRES_IMU: MessageDecoder(
        "HIGHRES_IMU", ("time_usec", *_IMU_FIELDS), "<Q6f", _highres_imu
    ),
    ids.SCALED_IMU: MessageDecoder(
        "SCALED_IMU", ("time_boot_ms", *_IMU_FIELDS), None, _scaled_imu(ids.SCALED_IMU, None)
    ),
    ids.RAW_IMU: MessageDecoder(
        "RAW_IMU", ("time_usec", *_IMU_FIELDS), None, _scaled_imu(ids.RAW_IMU, "ardupilot")
    ),
    ids.EXTENDED_SYS_STATE: MessageDecoder(
        "EXTENDED_SYS_STATE", ("landed_state",), None, _extended_sys_state
    ),
    ids.ODOMETRY: MessageDecoder(
        "ODOMETRY",
        (
            "time_usec",
            "frame_id",
            "child_frame_id",
            "x",
            "y",
            "z",
            "q",
            "vx",
            "vy",
            "vz",
            "rollspeed",
            "pitchspeed",
            "yawspeed",
        ),  # fmt: skip
        # time_usec, x y z, q[4], vx vy vz, rates; the two covariances (21 floats each)
        # skipped; frame_id, child_frame_id
        "<Q3f4f3f3f168xBB",
        _odometry,
        lambda w: (w[0], w[14], w[15], w[1], w[2], w[3], w[4:8], *w[8:14]),
    ),
    ids.ATT_POS_MOCAP: MessageDecoder(
        "ATT_POS_MOCAP",
        ("time_usec", "q", "x", "y", "z"),
        "<Q4f3f",
        _att_pos_mocap,
        lambda w: (w[0], w[1:5], w[5], w[6], w[7]),
    ),
    ids.VISION_POSITION_ESTIMATE: MessageDecoder(
        "VISION_POSITION_ESTIMATE",
        ("usec", "x", "y", "z", "roll", "pitch", "yaw"),
        "<Q6f",
        _vision_position_estimate,
    ),
}

# The autopilot's messages that are samples (the rest of DECODE_TABLE is mocap's too).
AUTOPILOT_SAMPLE_IDS = frozenset(DECODE_TABLE)


@dataclass(frozen=True, slots=True)
class BoundDecoder:
    """A row's decoders made for one link: ``get(msg)`` → fields; ``autopilot``/``other``."""

    get: Callable[[Any], tuple[Any, ...]]
    autopilot: Decode | None
    other: Decode | None


def build_decoders(ctx: DecodeContext) -> dict[int, BoundDecoder]:
    """Every row of :data:`DECODE_TABLE` made for one link."""
    out = {}
    for mid, row in DECODE_TABLE.items():
        ap, other = row.make(ctx)
        out[mid] = BoundDecoder(row.getter(), ap, other)
    return out


def _tuples(v: tuple[Any, ...]) -> tuple[Any, ...]:
    return tuple(tuple(c) if isinstance(c, list | tuple) else c for c in v)


def direct_table(mavlink: Any, decoders: Mapping[int, BoundDecoder]) -> dict[int, tuple[Any, ...]]:
    """Per message id: (crc_extra byte, core Struct, core size, the autopilot's decoder,
    anyone else's, from_wire) for :meth:`MessageReader.read_samples`: the rows with a
    ``core`` format. Each is checked against pymavlink's definition of the message: a probe
    payload decoded both ways must give the same fields; an id where it does not (another
    dialect) is left out (it takes the message-object path)."""
    table: dict[int, tuple[Any, ...]] = {}
    for mid, bound in decoders.items():
        row = DECODE_TABLE[mid]
        cls = mavlink.mavlink_map.get(mid)
        if row.core is None or cls is None or (bound.autopilot is None and bound.other is None):
            continue
        core = struct.Struct(row.core)
        full = struct.Struct(cls.unpacker.format)
        if core.size > full.size:
            continue
        probe = bytes((7 * k + 1) & 0x7F for k in range(full.size))  # no NaN among its floats
        flat = full.unpack(probe)
        values: dict[str, Any] = {}
        at = 0
        for name, n in zip(cls.ordered_fieldnames, cls.lengths, strict=True):
            values[name] = flat[at] if n == 1 else flat[at : at + n]
            at += n
        if not set(row.fields) <= set(values):
            continue
        wire = core.unpack_from(probe)
        mine = wire if row.from_wire is None else row.from_wire(wire)
        if _tuples(mine) != _tuples(tuple(values[f] for f in row.fields)):
            continue
        table[mid] = (
            bytes([cls.crc_extra]), core, core.size, bound.autopilot, bound.other, row.from_wire
        )  # fmt: skip
    return table
