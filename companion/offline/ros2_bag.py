"""A tick log as a ROS 2 bag (rosbag2, MCAP storage, CDR messages), written without ROS by
``rosbags``: ``ros2 bag play``, rviz and tf2 take it as any recorded robot.

Topics (the frames of :mod:`companion.logs.topics`: map z-up ENU → world NED → body FRD →
base → upper_i, lower_i, plate; :mod:`companion.logs.arm_scene` for the links):

    /tf_static             tf2_msgs/msg/TFMessage        map→world, body→base (mount); once,
                                                         transient local (as tf2 latches it)
    /tf                    tf2_msgs/msg/TFMessage        world→body (pose used), base→plate
                                                         (FK of the measured joints) every
                                                         tick; the six link frames at 50 Hz
    /arm/joints/measured   sensor_msgs/msg/JointState    joint_1..3, position rad
    /arm/joints/commanded  sensor_msgs/msg/JointState    the same, sent to the servos
    /arm/plate/base        geometry_msgs/msg/PoseStamped FK of the measured joints, frame base
    /arm/plate/world       geometry_msgs/msg/PoseStamped the same through the pose used, world
    /goal/world            geometry_msgs/msg/PoseStamped the world goal, when one is set
    /sim/truth/plate, /sim/truth/body  PoseStamped       the simulator's truth, when the log
                                                         (or ``--truth``) has it
    /arm/markers           visualization_msgs/msg/MarkerArray  the arm and the drone as
                                                         shapes in those frames (the log's
                                                         /arm/scene), once a second
    /rosout                rcl_interfaces/msg/Log        the log's events; level ERROR for
                                                         faults, WARN for warnings, else INFO

Time: header stamps and bag times are Unix time in ns, as in the MCAP log: the monotonic
tick time plus ``companion.logs.topics.wall_offset_ns`` (so tick time = stamp − that offset,
exactly); a log without a known wall clock (an old JSONL) keeps the monotonic time. A
joint that was not read (or not commanded) is NaN. The bag's metadata is rosbag2 version 8
(ROS 2 Iron and later read it; rosbags, Foxglove and the ``mcap`` tools read it anywhere).
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Any

from companion.logs.arm_scene import link_frames, scene_entities
from companion.logs.reader import LogFormatError, read_log
from companion.logs.topics import event_level, wall_offset_ns
from kinematics.geometry import Geometry, GeometryError

__all__ = ["export_ros2", "ROS_LEVELS", "JOINT_NAMES"]

JOINT_NAMES = ["joint_1", "joint_2", "joint_3"]  # the hips of legs 1, 2, 3
# foxglove.LogLevel (event_level) → rcl_interfaces/msg/Log level
ROS_LEVELS = {1: 10, 2: 20, 3: 30, 4: 40, 5: 50}
_Q_MAP_FROM_NED = (0.0, math.sqrt(0.5), math.sqrt(0.5), 0.0)  # (w, x, y, z)
_LINKS_DT_S = 1.0 / 50.0


class _Msgs:
    """The ROS 2 message classes of one typestore, and their CDR serialiser."""

    def __init__(self) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.store = get_typestore(Stores.ROS2_HUMBLE)
        t = self.store.types
        self.Time = t["builtin_interfaces/msg/Time"]
        self.Header = t["std_msgs/msg/Header"]
        self.Vector3 = t["geometry_msgs/msg/Vector3"]
        self.Point = t["geometry_msgs/msg/Point"]
        self.Quaternion = t["geometry_msgs/msg/Quaternion"]
        self.Transform = t["geometry_msgs/msg/Transform"]
        self.TransformStamped = t["geometry_msgs/msg/TransformStamped"]
        self.TFMessage = t["tf2_msgs/msg/TFMessage"]
        self.Pose = t["geometry_msgs/msg/Pose"]
        self.PoseStamped = t["geometry_msgs/msg/PoseStamped"]
        self.JointState = t["sensor_msgs/msg/JointState"]
        self.Log = t["rcl_interfaces/msg/Log"]
        self.Marker = t["visualization_msgs/msg/Marker"]
        self.MarkerArray = t["visualization_msgs/msg/MarkerArray"]
        self.ColorRGBA = t["std_msgs/msg/ColorRGBA"]
        self.Duration = t["builtin_interfaces/msg/Duration"]
        self.CompressedImage = t["sensor_msgs/msg/CompressedImage"]
        self.MeshFile = t["visualization_msgs/msg/MeshFile"]

    def stamp(self, ns: int) -> Any:
        return self.Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def header(self, ns: int, frame: str) -> Any:
        return self.Header(stamp=self.stamp(ns), frame_id=frame)

    def tf(self, ns: int, parent: str, child: str, p: Any, q: Any) -> Any:
        w, x, y, z = (float(c) for c in q)
        return self.TransformStamped(
            header=self.header(ns, parent),
            child_frame_id=child,
            transform=self.Transform(
                translation=self.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                rotation=self.Quaternion(x=x, y=y, z=z, w=w),
            ),
        )

    def pose(self, ns: int, frame: str, p: Any, q: Any = (1.0, 0.0, 0.0, 0.0)) -> Any:
        w, x, y, z = (float(c) for c in q)
        return self.PoseStamped(
            header=self.header(ns, frame),
            pose=self.Pose(
                position=self.Point(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                orientation=self.Quaternion(x=x, y=y, z=z, w=w),
            ),
        )

    def joints(self, ns: int, theta: Any) -> Any:
        import numpy as np

        pos = [float(c) if c is not None else math.nan for c in theta]
        return self.JointState(
            header=self.header(ns, "base"),
            name=list(JOINT_NAMES),
            position=np.array(pos, dtype=np.float64),
            velocity=np.array([], dtype=np.float64),
            effort=np.array([], dtype=np.float64),
        )

    def markers(self, ns: int, entities: list[dict[str, Any]]) -> Any:
        """The scene's entities (``companion.logs.arm_scene``) as rviz markers: each line
        primitive a LINE_LIST, each cube a CUBE, fixed in its frame (``frame_locked``)."""
        import numpy as np

        out = []
        for e in entities:
            shapes = [(5, ln) for ln in e["lines"]] + [(1, c) for c in e["cubes"]]
            for kind, prim in shapes:
                c = prim["color"]
                pts: list[Any] = []
                scale = (0.0, 0.0, 0.0)
                if kind == 5:
                    p = [(q["x"], q["y"], q["z"]) for q in prim["points"]]
                    if prim["type"] == 0:  # strip
                        pairs = list(zip(p, p[1:], strict=False))
                    elif prim["type"] == 1:  # loop
                        pairs = list(zip(p, p[1:] + p[:1], strict=True))
                    else:  # list
                        pairs = list(zip(p[::2], p[1::2], strict=True))
                    pts = [self.Point(x=a[0], y=a[1], z=a[2]) for pair in pairs for a in pair]
                    scale = (prim["thickness"], 0.0, 0.0)
                else:
                    sz = prim["size"]
                    scale = (sz["x"], sz["y"], sz["z"])
                out.append(
                    self.Marker(
                        header=self.header(ns, e["frame_id"]),
                        ns="delta_arm",
                        id=len(out),
                        type=kind,
                        action=0,
                        pose=self.pose(ns, "", (0.0, 0.0, 0.0)).pose,
                        scale=self.Vector3(x=scale[0], y=scale[1], z=scale[2]),
                        color=self.ColorRGBA(r=c["r"], g=c["g"], b=c["b"], a=c["a"]),
                        lifetime=self.Duration(sec=0, nanosec=0),  # forever
                        frame_locked=True,
                        points=pts,
                        colors=[],
                        texture_resource="",
                        texture=self.CompressedImage(
                            header=self.header(0, ""), format="", data=np.array([], dtype=np.uint8)
                        ),
                        uv_coordinates=[],
                        text="",
                        mesh_resource="",
                        mesh_file=self.MeshFile(filename="", data=np.array([], dtype=np.uint8)),
                        mesh_use_embedded_materials=False,
                    )
                )
        return self.MarkerArray(markers=out)

    def cdr(self, msg: Any) -> bytes:
        return bytes(self.store.serialize_cdr(msg, msg.__msgtype__))


def _ok3(v: Any) -> bool:
    return v is not None and len(v) == 3 and all(c is not None and math.isfinite(c) for c in v)


def _latched() -> Any:
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    forever = QosTime(sec=2147483647, nsec=4294967295)
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=1,
        reliability=QosReliability.RELIABLE,
        durability=QosDurability.TRANSIENT_LOCAL,
        deadline=forever,
        lifespan=forever,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=forever,
        avoid_ros_namespace_conventions=False,
    )


def export_ros2(
    src: str | Path, dst: str | Path, truth_rows: list[dict[str, Any]] | None = None
) -> dict[str, Any]:
    """Write the tick log ``src`` as the ROS 2 bag folder ``dst`` (which must not exist);
    ``truth_rows`` (``export --truth``) stand in for the log's own truth. Raises
    :class:`LogFormatError` (one line) for bad input; nothing is left behind on failure."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    src, dst = Path(src), Path(dst)
    if dst.exists():
        raise LogFormatError(f"{dst}: the ROS 2 bag folder must not exist yet")
    c = read_log(src)
    wall_ns = wall_offset_ns(c.header)
    cfg = c.header.get("config") or {}
    try:
        geometry: Geometry | None = Geometry.from_mapping({"geometry": cfg["geometry"]})
    except (KeyError, TypeError, GeometryError):
        geometry = None
    mount = cfg.get("mount") or {}
    truth = truth_rows if truth_rows is not None else c.truth
    m = _Msgs()
    counts: dict[str, int] = {}

    def ns_of(t_s: float) -> int:
        return round(t_s * 1e9) + wall_ns

    try:
        with Writer(dst, version=8, storage_plugin=StoragePlugin.MCAP) as w:
            conns: dict[str, Any] = {}

            def put(topic: str, ns: int, msg: Any, qos: Any = None) -> None:
                if topic not in conns:
                    conns[topic] = w.add_connection(
                        topic,
                        msg.__msgtype__,
                        typestore=m.store,
                        offered_qos_profiles=[qos] if qos is not None else (),
                    )
                w.write(conns[topic], ns, m.cdr(msg))
                counts[topic] = counts.get(topic, 0) + 1

            rows = c.timeline(truth)
            if rows:
                ns0 = ns_of(rows[0][0])
                static = [m.tf(ns0, "map", "world", (0.0, 0.0, 0.0), _Q_MAP_FROM_NED)]
                if "base_position_frd_m" in mount and "q_frd_from_base" in mount:
                    static.append(
                        m.tf(ns0, "body", "base", mount["base_position_frd_m"],
                             mount["q_frd_from_base"])
                    )  # fmt: skip
                put("/tf_static", ns0, m.TFMessage(transforms=static), _latched())
            last_links_s = last_scene_s = -math.inf
            entities = scene_entities(geometry) if geometry is not None else None
            for t, kind, r in rows:
                ns = ns_of(t)
                if entities is not None and kind == 1 and t - last_scene_s >= 1.0:
                    last_scene_s = t
                    put("/arm/markers", ns, m.markers(ns, entities))
                if kind == 0:
                    text = str(r["event"])
                    put("/rosout", ns, m.Log(stamp=m.stamp(ns), level=ROS_LEVELS[event_level(text)],
                                             name="delta_companion", msg=text, file="",
                                             function="", line=0))  # fmt: skip
                elif kind == 2:
                    put("/sim/truth/plate", ns, m.pose(ns, "world", r["ee_ned_m"]))
                    if r.get("body_ned_m") is not None and r.get("q_ned_from_frd") is not None:
                        put("/sim/truth/body", ns,
                            m.pose(ns, "world", r["body_ned_m"], r["q_ned_from_frd"]))  # fmt: skip
                else:
                    last_links_s = _tick(m, put, ns, t, r, geometry, last_links_s)
    except BaseException:
        shutil.rmtree(dst, ignore_errors=True)  # nothing half-written
        raise
    return {
        **c.summary(src, dst, truth),
        "unix_time": wall_ns != 0,
        "messages": dict(sorted(counts.items())),
    }


def _tick(
    m: _Msgs,
    put: Any,
    ns: int,
    t: float,
    r: dict[str, Any],
    geometry: Geometry | None,
    last_links_s: float,
) -> float:
    """One tick's messages; returns when the link frames were last sent."""
    th_meas, fk_b, pos, q = r.get("th_meas"), r.get("fk_b"), r.get("pos"), r.get("q")
    if _ok3(th_meas):
        put("/arm/joints/measured", ns, m.joints(ns, th_meas))
    if r.get("th_cmd") is not None:
        put("/arm/joints/commanded", ns, m.joints(ns, r["th_cmd"]))
    tfs = []
    if _ok3(pos) and q is not None and len(q) == 4:
        tfs.append(m.tf(ns, "world", "body", pos, q))
    if _ok3(fk_b):
        tfs.append(m.tf(ns, "base", "plate", fk_b, (1.0, 0.0, 0.0, 0.0)))
        put("/arm/plate/base", ns, m.pose(ns, "base", fk_b))
        if geometry is not None and _ok3(th_meas) and t - last_links_s >= _LINKS_DT_S:
            last_links_s = t
            for frame, p, qf in link_frames(geometry, th_meas, fk_b):
                tfs.append(m.tf(ns, "base", frame, p, qf))
    if tfs:
        put("/tf", ns, m.TFMessage(transforms=tfs))
    if _ok3(r.get("ee_w")):
        put("/arm/plate/world", ns, m.pose(ns, "world", r["ee_w"]))
    if _ok3(r.get("goal_w")):
        put("/goal/world", ns, m.pose(ns, "world", r["goal_w"]))
    return last_links_s
