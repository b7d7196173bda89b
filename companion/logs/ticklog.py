"""Logs that survive a crash: one JSON line per control tick, and a MAVLink .tlog.

Tick log (JSONL): the first line is a header ``{"header": {...}}`` (config summary, geometry,
mount); then one object per tick. Both logs are written on their own thread
(:mod:`companion.logs.writer`) and flushed whenever the writer catches up (a crash loses the
last few milliseconds; :func:`read_ticks` skips a torn last line); a failing disk stops the
log, never the control loop. Keys (units and frames):

    t        tick time, monotonic s (same clock as the simulator's truth log)
    mode     ArmMode name             flags  controller.Flags bits (int)
    ctl      controller: ours | thesis | off
    pose_t   valid time of the pose used (s)   pos  body origin NED (m)   q  q_ned_from_frd
    goal_b   requested goal, base frame (m)    lim_b  goal after clamp + limits (m)
    goal_w   world goal NED (m) or null
    th_cmd   joint goals sent (rad)            th_meas  measured joints (rad) or null
    tm       when th_meas was read (s)
    fk_b     FK of measured joints, base (m)   ee_w  FK in NED through the pose used (m)
    dt       tick period used (s)              late  tick start lateness (s)
    ovr      overruns so far
    tch      touch phase (control.touch.TouchPhase: 0 idle, 1 tare, 2 approach, 3 press)
    f_tch    the touch's pressing force estimate along its direction (N), null when idle

.tlog: pymavlink's format: for every frame, an 8-byte big-endian timestamp in microseconds
since the Unix epoch, then the raw MAVLink frame. :class:`TlogWriter` wraps a pymavlink
connection (its ``message_hooks`` for received frames, its ``write`` for sent ones), so
`mavlogdump.py` and MAVExplorer read what the service saw and said.
"""

from __future__ import annotations

import io
import json
import math
import operator
import os
import re
import struct
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.logs.writer import LogWriter, WriterThread, rotated_path
from kinematics.transforms import Vec3

__all__ = ["TickRecord", "TickLogWriter", "read_ticks", "read_header", "TlogWriter"]


@dataclass(frozen=True, slots=True)
class TickRecord:
    t: float
    mode: str
    flags: int
    ctl: str
    goal_b: Vec3
    lim_b: Vec3
    th_cmd: Vec3
    th_meas: Vec3 | None = None
    fk_b: Vec3 | None = None
    pose_t: float | None = None
    pos: Vec3 | None = None
    q: tuple[float, float, float, float] | None = None
    goal_w: Vec3 | None = None
    ee_w: Vec3 | None = None
    dt: float = 0.0
    late: float = 0.0
    ovr: int = 0
    tm: float | None = None  # when the measured joints were read (monotonic s)
    tch: int = 0  # touch phase (TouchPhase)
    f_tch: float | None = None  # the touch's pressing force estimate (N), None when idle


def _clean(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, tuple | list):
        return [_clean(c) for c in v]
    return v


_FIELDS = TickRecord.__slots__
_VALUES = operator.attrgetter(*_FIELDS)
# a tick's values as JSON in C (NaN and ±inf written as tokens, then made null: a tick holds
# numbers and two enum names, so the tokens occur nowhere else)
_ENCODE = json.JSONEncoder(separators=(",", ":"), allow_nan=True).encode
_NONFINITE = re.compile(r"-?\b(?:NaN|Infinity)\b")


class _JsonlSink:
    """One JSONL file (writer thread only): the header line, then one object per record."""

    def __init__(self, path: Path, header: dict[str, Any] | None) -> None:
        self.path = path
        self._fh: io.TextIOWrapper | None = path.open("a", encoding="utf-8")
        if header is not None:
            self.write({"header": header})

    def write(self, record: Any) -> int:
        if isinstance(record, TickRecord):
            line = _ENCODE(dict(zip(_FIELDS, _VALUES(record), strict=True)))
            if "NaN" in line or "Infinity" in line:
                line = _NONFINITE.sub("null", line)
            line += "\n"
        else:
            line = json.dumps(record, separators=(",", ":")) + "\n"
        assert self._fh is not None
        self._fh.write(line)
        return len(line)

    def flush(self) -> None:
        if self._fh is not None:
            self._fh.flush()

    def close(self) -> None:
        fh, self._fh = self._fh, None
        if fh is None:
            return
        try:
            fh.flush()
            os.fsync(fh.fileno())
        except OSError:
            pass
        finally:
            try:
                fh.close()
            except OSError:
                pass


class TickLogWriter:
    """Append-only JSONL tick log, written on its own thread (:class:`LogWriter`): the loop
    only queues records; a full queue drops them, a failing disk stops the log (one
    ``on_event`` text), never the loop. Rotated at ``max_bytes`` (``ticks.1.jsonl``, ...;
    each file starts with the header, ``"part"`` its number), ``max_files`` kept."""

    def __init__(
        self,
        path: str | Path,
        header: dict[str, Any] | None = None,
        *,
        max_bytes: int = 64 * 2**20,
        max_files: int = 5,
        capacity: int = 4096,
        on_event: Callable[[str], None] = lambda _t: None,
        thread: WriterThread | None = None,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._header = header
        self.header = header  # the log's header (config, clocks), for the live stream

        def open_sink(index: int) -> _JsonlSink:
            h = self._header
            if h is not None and index:
                h = {**h, "part": index}
            return _JsonlSink(rotated_path(self.path, index), h)

        self.writer = LogWriter(
            open_sink,
            capacity=capacity,
            max_bytes=max_bytes,
            max_files=max_files,
            on_event=on_event,
            name="tick log",
            thread=thread,
        )

    @property
    def lines(self) -> int:
        return self.writer.written

    def write(self, rec: TickRecord) -> bool:
        """Queue one tick (never blocks); False when it was dropped."""
        return self.writer.submit(rec)

    def event(self, t_s: float, text: str) -> bool:
        """A mode change, a fault, a command: kept in the same file, in time order."""
        return self.writer.submit({"t": t_s, "event": text})

    def close(self) -> None:
        self.writer.close()

    def __enter__(self) -> TickLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_header(path: str | Path) -> dict[str, Any]:
    with Path(path).open(encoding="utf-8") as fh:
        first = fh.readline()
    try:
        obj = json.loads(first)
    except json.JSONDecodeError:
        return {}
    return obj.get("header", {}) if isinstance(obj, dict) else {}


def read_ticks(path: str | Path, *, events: bool = False) -> Iterator[dict[str, Any]]:
    """Tick objects of a log in order (header and, unless asked, events skipped); a torn
    or corrupt line (a crash mid-write) is skipped."""
    with Path(path).open(encoding="utf-8", errors="replace") as fh:
        for line in fh:
            try:
                obj = json.loads(line)
            except json.JSONDecodeError:
                continue
            if not isinstance(obj, dict) or "header" in obj:
                continue
            if "event" in obj and not events:
                continue
            yield obj


class _TlogSink:
    """One .tlog file (writer thread only); records are (µs since the epoch, frame)."""

    _PACK = struct.Struct(">Q")

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fh: io.BufferedWriter | None = path.open("ab")

    def write(self, record: Any) -> int:
        usec, frame = record
        assert self._fh is not None
        self._fh.write(self._PACK.pack(usec) + frame)
        return 8 + len(frame)

    def flush(self) -> None:
        if self._fh is not None:
            self._fh.flush()

    def close(self) -> None:
        fh, self._fh = self._fh, None
        if fh is not None:
            try:
                fh.flush()
            finally:
                fh.close()


class TlogWriter:
    """Write MAVLink frames in the .tlog format (8-byte big-endian µs timestamp + frame), on
    a :class:`LogWriter` thread: the caller (the loop, through the connection's hooks) only
    queues the frame. Rotated like the tick log (``mav.1.tlog``, ...)."""

    def __init__(
        self,
        path: str | Path,
        *,
        max_bytes: int = 64 * 2**20,
        max_files: int = 5,
        capacity: int = 8192,
        on_event: Callable[[str], None] = lambda _t: None,
        thread: WriterThread | None = None,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.writer = LogWriter(
            lambda index: _TlogSink(rotated_path(self.path, index)),
            capacity=capacity,
            max_bytes=max_bytes,
            max_files=max_files,
            on_event=on_event,
            name="tlog",
            thread=thread,
        )

    @property
    def frames(self) -> int:
        return self.writer.written

    def record(self, frame: bytes, t_unix_s: float | None = None) -> None:
        if not frame:
            return
        usec = int((time.time() if t_unix_s is None else t_unix_s) * 1e6)
        self.writer.submit((usec, bytes(frame)))

    def close(self) -> None:
        self.writer.close()
