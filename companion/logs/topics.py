"""The run log's topics: what each log record becomes as messages, in Foxglove's own schemas
where one fits and ``delta.*`` ones elsewhere (both from :mod:`companion.logs.schemas`).

Topics (frames: world = NED, body = FRD, base = the arm's base frame, x toward leg 1, z up;
the link frames upper_i, lower_i and plate as in :mod:`companion.logs.arm_scene`):

    /tf                    foxglove.FrameTransforms  world→body (pose used), body→base
                                                  (mount), base→plate (FK of the measured
                                                  joints) every tick; base→upper_i, lower_i
                                                  at most ``links_hz`` (50) a second; once a
                                                  second map→world (map is z-up ENU, so the
                                                  3D panel shows the drone the right way up)
    /arm/scene             foxglove.SceneUpdate  the arm and the drone as shapes fixed in
                                                  those frames, once a second
    /arm/joints/measured   delta.Joints        theta_rad [3], t_read_s (when read)
    /arm/joints/commanded  delta.Joints        theta_rad [3] sent to the servos
    /arm/goal/base         delta.BaseGoal      requested_m, limited_m (after clamp + limits)
    /arm/plate/base        foxglove.PoseInFrame  FK of the measured joints, frame base
    /arm/plate/world       foxglove.PoseInFrame  the same through the pose used, frame world
    /goal/world            foxglove.PoseInFrame  the world goal (when one is set)
    /pose/used             delta.PoseUsed      t_valid_s, age_s, position_ned_m, q_ned_from_frd
    /arm/state             delta.ArmState      mode, flags (int), flag_names, controller
    /loop/timing           delta.LoopTiming    dt_s, late_s, overruns
    /events                foxglove.Log        mode changes, faults, commands; the level from
                                               the text (:func:`event_level`)
    /sim/truth             delta.Truth         the simulator's truth row: ee_ned_m, base_ned_m,
                                               body_ned_m, q_ned_from_frd, theta_rad, pace_lag_s
    /sim/truth/plate       foxglove.PoseInFrame  the simulator's true plate, frame world
    /sim/truth/body        foxglove.PoseInFrame  the simulator's true body pose, frame world

(the /sim/truth topics come from ``delta-companion export --truth``; ``analyze`` uses them
when no --truth CSV is given). Quaternions in the delta.* messages are (w, x, y, z) lists; in
the foxglove.* ones named fields x, y, z, w. Message timestamps and log times are Unix time
in ns: the tick's monotonic time plus :func:`wall_offset_ns` (the header's
``wall_minus_monotonic_s`` in whole ns), so Foxglove's timeline shows the day of the run and
a reader gets the monotonic tick time back exactly (log time − offset); times inside the
delta.* messages (``t_valid_s``, ``t_read_s``) stay on the monotonic clock, the simulator's
truth log's. A header without a known wall clock (an old JSONL log) gives offset 0.

:class:`TopicEncoder` turns a record (a ``TickRecord`` or its JSONL dict, an event, a truth
row) into ``(topic, log_time_ns, JSON bytes)`` messages; the MCAP writer
(:mod:`companion.logs.mcap_writer`) and the live stream (:mod:`companion.logs.live`) carry
exactly those.
"""

# ruff: noqa: UP031 - %-formatting of the per-tick JSON: the fastest way CPython has

from __future__ import annotations

import json
import math
from typing import Any

from companion.control.arm_api import Flags
from companion.logs.arm_scene import link_frames, scene_entities
from kinematics.geometry import Geometry, GeometryError

__all__ = [
    "LOG_VERSION",
    "READS_VERSIONS",
    "TOPICS",
    "TopicEncoder",
    "Message",
    "json_safe",
    "event_level",
    "wall_offset_ns",
]

LOG_VERSION = 2  # 2: log times and stamps in Unix ns; 1: the monotonic clock's ns
READS_VERSIONS = (1, 2)

# topic -> schema name (companion.logs.schemas)
TOPICS: dict[str, str] = {
    "/tf": "foxglove.FrameTransforms",
    "/arm/scene": "foxglove.SceneUpdate",
    "/arm/joints/measured": "delta.Joints",
    "/arm/joints/commanded": "delta.Joints",
    "/arm/goal/base": "delta.BaseGoal",
    "/arm/plate/base": "foxglove.PoseInFrame",
    "/arm/plate/world": "foxglove.PoseInFrame",
    "/goal/world": "foxglove.PoseInFrame",
    "/pose/used": "delta.PoseUsed",
    "/arm/state": "delta.ArmState",
    "/loop/timing": "delta.LoopTiming",
    "/arm/touch": "delta.Touch",
    "/events": "foxglove.Log",
    "/sim/truth": "delta.Truth",
    "/sim/truth/plate": "foxglove.PoseInFrame",
    "/sim/truth/body": "foxglove.PoseInFrame",
}

# foxglove.LogLevel of an event, by how its text begins (first match wins); else INFO (2)
_LEVELS: tuple[tuple[str, int], ...] = (
    ("FAULT", 4),  # ERROR
    ("servo alarm", 4),
    ("servo bus:", 4),
    ("servo start failed", 4),
    ("pose stale", 3),  # WARNING
    ("autopilot link lost", 3),
    ("goal out of reach", 3),
    ("hold point not", 3),
)
_LOG_WARNINGS = ("logging stopped", "records dropped")  # a log writer's trouble: WARNING


def wall_offset_ns(header: dict[str, Any] | None) -> int:
    """Unix time − monotonic time in whole ns, from the header's ``wall_minus_monotonic_s``;
    0 when it is missing or not finite."""
    wall = (header or {}).get("wall_minus_monotonic_s")
    if isinstance(wall, bool) or not isinstance(wall, int | float) or not math.isfinite(wall):
        return 0
    return round(float(wall) * 1e9)


def event_level(text: str) -> int:
    """foxglove.LogLevel of an event text: 4 ERROR (faults), 3 WARNING (stale pose, link lost,
    out of reach, a log in trouble, a hold point not refined), else 2 INFO."""
    for prefix, level in _LEVELS:
        if text.startswith(prefix):
            return level
    return 3 if any(w in text for w in _LOG_WARNINGS) else 2


# map (z-up ENU, what a 3D viewer expects) -> world (NED): q_enu_from_ned, (w, x, y, z)
_Q_MAP_FROM_NED = (0.0, math.sqrt(0.5), math.sqrt(0.5), 0.0)


Message = tuple[str, int, bytes]  # topic, log time (ns), JSON


def json_safe(v: Any) -> Any:
    """JSON-safe: non-finite floats become null (JSON has no NaN)."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, tuple | list):
        return [json_safe(c) for c in v]
    if isinstance(v, dict):
        return {k: json_safe(c) for k, c in v.items()}
    return v


def _ok3(v: Any) -> bool:
    return (
        v is not None
        and len(v) == 3
        and all(isinstance(c, int | float) for c in v)
        and all(math.isfinite(c) for c in v)
    )


def _flag_names(flags: int) -> list[str]:
    return [f.name for f in Flags if f.value and flags & f.value and f.name]


def _as_dict(record: Any) -> dict[str, Any]:
    if isinstance(record, dict):
        return record
    slots = getattr(record, "__slots__", None)
    if slots is None:
        raise TypeError(f"cannot log a {type(record).__name__}")
    return {k: getattr(record, k) for k in slots}


def _n(v: Any) -> str:
    """A JSON number (null for None/NaN/inf)."""
    if v is None:
        return "null"
    v = float(v)
    return repr(v) if math.isfinite(v) else "null"


def _v(v: Any) -> str:
    return "[" + ",".join(_n(c) for c in v) + "]" if v is not None else "null"


# after the '{"timestamp":{...},' prefix, which each tick formats once
_POSE = (
    '"frame_id":"%s","pose":{"position":{"x":%r,"y":%r,"z":%r},'
    '"orientation":{"x":%r,"y":%r,"z":%r,"w":%r}}}'
)
_POSE_ID = (
    '"frame_id":"%s","pose":{"position":{"x":%r,"y":%r,"z":%r},'
    '"orientation":{"x":0.0,"y":0.0,"z":0.0,"w":1.0}}}'
)
_TF = (
    '"parent_frame_id":"%s","child_frame_id":"%s","translation":{"x":%r,"y":%r,"z":%r},'
    '"rotation":{"x":%r,"y":%r,"z":%r,"w":%r}}'
)
_TF_ID = (
    '"parent_frame_id":"%s","child_frame_id":"%s","translation":{"x":%r,"y":%r,"z":%r},'
    '"rotation":{"x":0.0,"y":0.0,"z":0.0,"w":1.0}}'
)
_TS = '{"timestamp":{"sec":%d,"nsec":%d},'


def _tf_body(parent: str, child: str, p: Any, q: Any) -> str:
    w, x, y, z = q
    return _TF % (parent, child, p[0], p[1], p[2], x, y, z, w)


class TopicEncoder:
    """Log records to messages (the same for a file and a live stream). ``header`` is the
    log's header; its ``config.mount`` gives the constant body→base transform. Not thread
    safe: one encoder per consumer thread."""

    def __init__(self, header: dict[str, Any] | None = None, *, links_hz: float = 50.0) -> None:
        cfg = (header or {}).get("config") or {}
        mount = cfg.get("mount") or {}
        self._mount_tf: str | None = None  # constant: formatted once
        if "base_position_frd_m" in mount and "q_frd_from_base" in mount:
            self._mount_tf = _tf_body(
                "body", "base", mount["base_position_frd_m"], mount["q_frd_from_base"]
            )
        self._map_tf = _tf_body("map", "world", (0.0, 0.0, 0.0), _Q_MAP_FROM_NED)
        self._last_map_s = -math.inf
        self._state_cache: dict[tuple[str, int, Any], bytes] = {}
        self.geometry: Geometry | None = None
        try:
            self.geometry = Geometry.from_mapping({"geometry": cfg["geometry"]})
        except (KeyError, TypeError, GeometryError):
            pass  # no arm to draw: the plate frame only
        self._scene = (
            json.dumps(scene_entities(self.geometry), separators=(",", ":"))
            if self.geometry is not None
            else None
        )
        self._links_dt_s = 1.0 / links_hz
        self.offset_ns = wall_offset_ns(header)
        self._last_links_s = -math.inf

    def encode(self, record: Any, out: list[Message]) -> None:
        """Append the messages of one record (or of a list of them: a batch) to ``out``."""
        if type(record) is list:
            for one in record:
                self.encode(one, out)
            return
        r = _as_dict(record)
        t = float(r["t"])
        ns = round(t * 1e9) + self.offset_ns
        if "event" in r:
            text = str(r["event"])
            data = (
                '{"timestamp":{"sec":%d,"nsec":%d},"level":%d,"message":%s,'
                '"name":"delta-companion","file":"","line":0}'
                % (*divmod(ns, 1_000_000_000), event_level(text), json.dumps(text))
            )
            out.append(("/events", ns, data.encode()))
        elif "truth" in r:
            self._truth(ns, r["truth"], out)
        else:
            self._tick(t, ns, r, out)

    def _tick(self, t: float, ns: int, r: dict[str, Any], out: list[Message]) -> None:
        add = out.append
        ts = _TS % divmod(ns, 1_000_000_000)
        th_meas, fk_b = r.get("th_meas"), r.get("fk_b")
        pos, q = r.get("pos"), r.get("q")
        if _ok3(th_meas):
            add(
                (
                    "/arm/joints/measured",
                    ns,
                    (
                        '{"theta_rad":[%r,%r,%r],"t_read_s":%s}' % (*th_meas, _n(r.get("tm")))
                    ).encode(),
                )
            )
        add(("/arm/joints/commanded", ns, ('{"theta_rad":%s}' % _v(r["th_cmd"])).encode()))
        add(
            (
                "/arm/goal/base",
                ns,
                ('{"requested_m":%s,"limited_m":%s}' % (_v(r["goal_b"]), _v(r["lim_b"]))).encode(),
            )
        )
        tfs = []
        once_a_second = t - self._last_map_s >= 1.0
        if once_a_second:
            self._last_map_s = t
            tfs.append(ts + self._map_tf)
        pose_ok = _ok3(pos) and q is not None and len(q) == 4
        if pose_ok:
            tfs.append(ts + _tf_body("world", "body", pos, q))
        if self._mount_tf is not None:
            tfs.append(ts + self._mount_tf)
        if _ok3(fk_b):
            tfs.append(ts + _TF_ID % ("base", "plate", *fk_b))
            add(("/arm/plate/base", ns, (ts + _POSE_ID % ("base", *fk_b)).encode()))
            if (
                self.geometry is not None
                and _ok3(th_meas)
                and t - self._last_links_s >= self._links_dt_s
            ):
                self._last_links_s = t
                for frame, p, qf in link_frames(self.geometry, th_meas, fk_b):
                    tfs.append(ts + _tf_body("base", frame, p, qf))
        if self._scene is not None and once_a_second:
            add(("/arm/scene", ns, self._scene_at(ts).encode()))
        if tfs:
            add(("/tf", ns, ('{"transforms":[%s]}' % ",".join(tfs)).encode()))
        ee_w = r.get("ee_w")
        if _ok3(ee_w):
            add(("/arm/plate/world", ns, (ts + _POSE_ID % ("world", *ee_w)).encode()))
        goal_w = r.get("goal_w")
        if _ok3(goal_w):
            add(("/goal/world", ns, (ts + _POSE_ID % ("world", *goal_w)).encode()))
        pose_t = r.get("pose_t")
        if pose_t is not None and pose_ok:
            add(
                (
                    "/pose/used",
                    ns,
                    (
                        '{"t_valid_s":%r,"age_s":%r,"position_ned_m":[%r,%r,%r],'
                        '"q_ned_from_frd":%s}' % (pose_t, t - pose_t, *pos, _v(q))
                    ).encode(),
                )
            )
        key = (r["mode"], int(r.get("flags", 0)), r.get("ctl"))
        state = self._state_cache.get(key)
        if state is None:
            state = self._state_cache[key] = json.dumps(
                {
                    "mode": key[0],
                    "flags": key[1],
                    "flag_names": _flag_names(key[1]),
                    "controller": key[2],
                },
                separators=(",", ":"),
            ).encode()
        add(("/arm/state", ns, state))
        add(
            (
                "/loop/timing",
                ns,
                (
                    '{"dt_s":%s,"late_s":%s,"overruns":%d}'
                    % (_n(r.get("dt", 0.0)), _n(r.get("late", 0.0)), int(r.get("ovr", 0)))
                ).encode(),
            )
        )
        tch, f_tch = int(r.get("tch") or 0), r.get("f_tch")
        if tch or f_tch is not None:  # only while a touch is under way
            add(("/arm/touch", ns, ('{"phase":%d,"force_n":%s}' % (tch, _n(f_tch))).encode()))

    def _scene_at(self, ts: str) -> str:
        """The SceneUpdate with every entity stamped ``ts`` (the '{"timestamp":{..},' prefix)."""
        stamp = ts[len('{"timestamp":') : -1]
        assert self._scene is not None
        return '{"deletions":[],"entities":%s}' % self._scene.replace(
            '"timestamp":null', '"timestamp":' + stamp
        )

    def _truth(self, ns: int, tr: dict[str, Any], out: list[Message]) -> None:
        ts = _TS % divmod(ns, 1_000_000_000)
        ee = tr["ee_ned_m"]
        out.append(("/sim/truth", ns, json.dumps(json_safe(tr), separators=(",", ":")).encode()))
        out.append(("/sim/truth/plate", ns, (ts + _POSE_ID % ("world", *ee)).encode()))
        body, q = tr.get("body_ned_m"), tr.get("q_ned_from_frd")
        if body is not None and q is not None:
            w, x, y, z = q
            out.append(
                ("/sim/truth/body", ns, (ts + _POSE % ("world", *body, x, y, z, w)).encode())
            )
