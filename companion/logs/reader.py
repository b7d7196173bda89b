"""Reading a tick log back, in either format: MCAP (:mod:`companion.logs.mcap_writer`) or
JSONL (:mod:`companion.logs.ticklog`), as the same :class:`LogContents`.

A file cut short by a crash reads up to its last complete chunk (MCAP) or line (JSONL) and
says so (``truncated``); a file that is neither format, or of another ``log_version``, raises
:class:`LogFormatError` with one line for the user.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.logs import topics
from companion.logs.mcap_file import MAGIC

__all__ = ["LogFormatError", "LogContents", "read_log", "read_mcap", "read_jsonl"]


class LogFormatError(ValueError):
    """Not a tick log this version reads; the message is one line for the user."""


@dataclass
class LogContents:
    """A tick log read back: the header (config, started_monotonic_s,
    wall_minus_monotonic_s), ticks as JSONL-style dicts (keys as in ``companion.logs.ticklog``),
    events ``{"t", "event"}``, and whether the file ended early (a crash)."""

    header: dict[str, Any]
    ticks: list[dict[str, Any]]
    events: list[dict[str, Any]] = field(default_factory=list)
    truth: list[dict[str, Any]] = field(default_factory=list)
    truncated: bool = False
    fmt: str = "mcap"

    def timeline(self, truth: list[dict[str, Any]]) -> list[tuple[float, int, dict[str, Any]]]:
        """What an export writes, in time order: ``(t, kind, record)`` with kind 0 an event,
        1 a tick, 2 a row of ``truth`` (the log's own, or another's); at one time, in that
        order."""
        rows = [(e["t"], 0, e) for e in self.events]
        rows += [(tk["t"], 1, tk) for tk in self.ticks]
        rows += [(tr["t"], 2, tr) for tr in truth]
        rows.sort(key=lambda r: (r[0], r[1]))
        return rows

    def summary(self, src: Path, dst: Path, truth: list[dict[str, Any]]) -> dict[str, Any]:
        """An export's report: input and output, the input's format, what was written of it
        (ticks, events, ``truth`` rows), and whether the input ended early."""
        return {
            "input": str(src),
            "input_format": self.fmt,
            "output": str(dst),
            "ticks": len(self.ticks),
            "events": len(self.events),
            "truth": len(truth),
            "truncated": self.truncated,
        }


def _v3(d: dict[str, Any]) -> list[float]:
    return [d["x"], d["y"], d["z"]]


def _iter_records(fh: Any) -> Iterator[Any]:
    from mcap.stream_reader import StreamReader

    yield from StreamReader(fh, skip_magic=False, emit_chunks=False, validate_crcs=True).records


def read_mcap(path: str | Path) -> LogContents:
    from mcap.records import Channel, DataEnd, Message, Metadata

    p = Path(path)
    header: dict[str, Any] | None = None
    topic_of: dict[int, str] = {}
    ticks: list[dict[str, Any]] = []
    events: list[dict[str, Any]] = []
    truth: list[dict[str, Any]] = []
    cur: dict[str, Any] | None = None
    cur_ns = -1
    offset = 0  # Unix − monotonic ns (log version 2)
    truncated = True
    with p.open("rb") as fh:
        if fh.read(len(MAGIC)) != MAGIC:
            raise LogFormatError(f"{p}: not a tick log (neither JSONL nor MCAP)")
        fh.seek(0)
        try:
            for rec in _iter_records(fh):
                if isinstance(rec, Metadata) and rec.name == "delta-companion":
                    header = _check_metadata(p, rec.metadata)
                    if rec.metadata.get("log_version") != "1":  # 1: monotonic log times
                        offset = topics.wall_offset_ns(header)
                elif isinstance(rec, Channel):
                    topic_of[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    topic = topic_of.get(rec.channel_id, "")
                    obj = json.loads(rec.data)
                    if topic == "/events":
                        events.append(
                            {"t": (rec.log_time - offset) / 1e9, "event": obj.get("message", "")}
                        )
                        continue
                    if topic == "/sim/truth":
                        truth.append({**obj, "t": (rec.log_time - offset) / 1e9})
                        continue
                    if topic.startswith("/sim/truth/"):
                        continue  # the same rows, as poses for Foxglove
                    if cur is None or rec.log_time != cur_ns:
                        cur_ns = rec.log_time
                        cur = _empty_tick((rec.log_time - offset) / 1e9)
                        ticks.append(cur)
                    _merge(cur, topic, obj)
                elif isinstance(rec, DataEnd):
                    truncated = False
                    break  # the summary section follows: nothing more to read
        except LogFormatError:
            raise
        except Exception:  # noqa: BLE001 - a torn record at the end: keep what came before
            truncated = True
    if header is None:
        raise LogFormatError(f"{p}: an MCAP file, but not a delta-companion tick log")
    ticks = [tk for tk in ticks if "mode" in tk]  # a tick torn between chunks is dropped
    return LogContents(header, ticks, events, truth, truncated, "mcap")


def _check_metadata(p: Path, md: dict[str, str]) -> dict[str, Any]:
    v = md.get("log_version", "")
    if v not in {str(n) for n in topics.READS_VERSIONS}:
        raise LogFormatError(
            f"{p}: tick log format version {v or '?'}; this delta-companion reads version "
            f"{' or '.join(map(str, topics.READS_VERSIONS))} (convert it with the version that "
            "wrote it)"
        )
    try:
        header = json.loads(md.get("header", "{}"))
    except json.JSONDecodeError as e:
        raise LogFormatError(f"{p}: corrupt log header ({e})") from None
    if not isinstance(header, dict):
        raise LogFormatError(f"{p}: corrupt log header")
    return header


def _empty_tick(t: float) -> dict[str, Any]:
    return {
        "t": t,
        "th_meas": None,
        "fk_b": None,
        "tm": None,
        "pose_t": None,
        "pos": None,
        "q": None,
        "goal_w": None,
        "ee_w": None,
        "tch": 0,
        "f_tch": None,
    }


def _merge(tk: dict[str, Any], topic: str, o: dict[str, Any]) -> None:
    if topic == "/arm/joints/measured":
        tk["th_meas"] = o["theta_rad"]
        tk["tm"] = o.get("t_read_s")
    elif topic == "/arm/joints/commanded":
        tk["th_cmd"] = o["theta_rad"]
    elif topic == "/arm/goal/base":
        tk["goal_b"], tk["lim_b"] = o["requested_m"], o["limited_m"]
    elif topic == "/arm/plate/base":
        tk["fk_b"] = _v3(o["pose"]["position"])
    elif topic == "/arm/plate/world":
        tk["ee_w"] = _v3(o["pose"]["position"])
    elif topic == "/goal/world":
        tk["goal_w"] = _v3(o["pose"]["position"])
    elif topic == "/pose/used":
        tk["pose_t"], tk["pos"], tk["q"] = o["t_valid_s"], o["position_ned_m"], o["q_ned_from_frd"]
    elif topic == "/arm/state":
        tk["mode"], tk["flags"], tk["ctl"] = o["mode"], o["flags"], o.get("controller")
    elif topic == "/loop/timing":
        tk["dt"], tk["late"], tk["ovr"] = o["dt_s"], o["late_s"], o["overruns"]
    elif topic == "/arm/touch":
        tk["tch"], tk["f_tch"] = o["phase"], o["force_n"]


def read_jsonl(path: str | Path) -> LogContents:
    from companion.logs.ticklog import read_header

    p = Path(path)
    header: dict[str, Any] = {}
    ticks: list[dict[str, Any]] = []
    events: list[dict[str, Any]] = []
    truth: list[dict[str, Any]] = []
    lines = bad = 0
    truncated = False
    with p.open("rb") as fh:
        data = fh.read()
    text = data.decode("utf-8", errors="replace")
    all_lines = text.splitlines()
    for i, line in enumerate(all_lines):
        if not line.strip():
            continue
        lines += 1
        try:
            obj = json.loads(line)
        except json.JSONDecodeError:
            bad += 1
            if i == len(all_lines) - 1:
                truncated = True  # a torn last line: a crash mid-write
            continue
        if not isinstance(obj, dict):
            bad += 1
            continue
        if "header" in obj:
            header = read_header(p)
        elif "event" in obj and "t" in obj:
            events.append(obj)
        elif "truth" in obj and "t" in obj and isinstance(obj["truth"], dict):
            truth.append({**obj["truth"], "t": obj["t"]})  # export's truth rows
        elif "t" in obj and "mode" in obj and "th_cmd" in obj:
            ticks.append(obj)
        else:
            bad += 1
    if not ticks and not header:
        raise LogFormatError(f"{p}: not a tick log (neither JSONL nor MCAP)")
    return LogContents(header, ticks, events, truth, truncated, "jsonl")


def read_log(path: str | Path) -> LogContents:
    """A tick log in either format (MCAP by its magic bytes, else JSONL). Raises
    :class:`LogFormatError` (one line) for a file that is neither or of another version,
    ``OSError`` for one that cannot be read."""
    p = Path(path)
    with p.open("rb") as fh:
        head = fh.read(len(MAGIC))
    if head == MAGIC:
        return read_mcap(p)
    if head[:1] not in (b"{", b"\n", b" ", b"\r") and head:
        raise LogFormatError(f"{p}: not a tick log (neither JSONL nor MCAP)")
    return read_jsonl(p)
