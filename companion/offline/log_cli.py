"""`delta-companion export IN OUT` (tick log JSONL ⇄ MCAP, or ``--ros2`` a ROS 2 bag:
``companion.offline.ros2_bag``) and `delta-companion view`
(the live view of a tick log, JSONL or MCAP: followed while it grows, a finished MCAP played
back).

Bad input (not a log, another version, a missing file) is one line on stderr and exit 2; a
log cut short by a crash converts up to its last complete chunk/line, with a note.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

__all__ = ["register", "export_log", "follow_jsonl", "follow_mcap"]


def export_log(src: str | Path, dst: str | Path, truth: str | Path | None = None) -> dict[str, Any]:
    """Convert a tick log; the output format follows dst's suffix (.mcap or .jsonl). The
    simulator's truth (the input's, or a ``sitl world --truth-log`` CSV) goes along: the
    /sim/truth topics in MCAP, ``{"t", "truth": {...}}`` lines in JSONL."""
    from companion.logs.reader import LogFormatError, read_log

    src, dst = Path(src), Path(dst)
    if dst.suffix not in (".mcap", ".jsonl"):
        raise LogFormatError(f"{dst}: the output must end in .mcap or .jsonl")
    if dst.exists() and dst.resolve() == src.resolve():
        raise LogFormatError(f"{dst}: the output must not be the input")
    if not dst.parent.is_dir():  # no folders made on the way: a typo stays visible
        raise LogFormatError(f"{dst}: no folder {dst.parent} to write it in")
    if dst.is_dir():
        raise LogFormatError(f"{dst}: is a folder; name the output file")
    c = read_log(src)
    truth_rows = _truth_rows(truth) if truth is not None else c.truth
    rows = c.timeline([{"t": tr["t"], "truth": _without_t(tr)} for tr in truth_rows])
    try:
        _write(dst, c.header, rows)
    except BaseException:
        dst.unlink(missing_ok=True)  # no half-written output left behind
        raise
    return c.summary(src, dst, truth_rows)


def _write(
    dst: Path, header: dict[str, Any], rows: list[tuple[float, int, dict[str, Any]]]
) -> None:
    from companion.logs.mcap_writer import McapSink

    if dst.suffix == ".mcap":
        wall = header.get("wall_minus_monotonic_s", math.nan)  # nan: not known
        sink = McapSink(dst, header, wall_minus_monotonic_s=wall)
        try:
            for _t, _k, rec in rows:
                sink.write(rec)
        finally:
            sink.close()
        return
    with dst.open("w", encoding="utf-8") as fh:
        fh.write(json.dumps({"header": header}, separators=(",", ":")) + "\n")
        for _t, _kind, rec in rows:  # truth rows as {"t", "truth": {...}} lines
            fh.write(json.dumps(rec, separators=(",", ":")) + "\n")


def _without_t(row: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in row.items() if k != "t"}


def _truth_rows(path: str | Path) -> list[dict[str, Any]]:
    from companion.logs.reader import LogFormatError
    from companion.offline.truth import TruthLogError, read_truth

    try:
        cols = read_truth(path)
    except TruthLogError as e:
        raise LogFormatError(str(e)) from None
    out = []
    for i in range(len(cols["t_s"])):
        out.append(
            {
                "t": float(cols["t_s"][i]),
                "ee_ned_m": [float(cols[k][i]) for k in ("ee_n", "ee_e", "ee_d")],
                "body_ned_m": [float(cols[k][i]) for k in ("pos_n", "pos_e", "pos_d")],
                "q_ned_from_frd": [float(cols[k][i]) for k in ("q_w", "q_x", "q_y", "q_z")],
                "base_ned_m": [float(cols[k][i]) for k in ("base_n", "base_e", "base_d")],
                "theta_rad": [float(cols[k][i]) for k in ("theta1", "theta2", "theta3")],
                "pace_lag_s": float(cols["pace_lag_s"][i]) if "pace_lag_s" in cols else 0.0,
            }
        )
    return out


def _export(args: argparse.Namespace) -> int:
    from companion.logs.reader import LogFormatError

    try:
        if args.ros2:
            res = _export_ros2(args)
            if res is None:
                return 2
        else:
            res = export_log(args.input, args.output, args.truth)
    except LogFormatError as e:
        print(f"delta-companion export: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"delta-companion export: {e.filename or args.input}: {e.strerror}", file=sys.stderr)
        return 2
    if res["truncated"]:
        print(
            f"delta-companion export: note: {args.input} ends early (its writer was killed?): "
            f"converted {res['ticks']} ticks",
            file=sys.stderr,
        )
    print(json.dumps(res))
    return 0


def _export_ros2(args: argparse.Namespace) -> dict[str, Any] | None:
    import importlib.util

    if importlib.util.find_spec("rosbags") is None:
        print(
            "delta-companion export: --ros2 needs rosbags (pip install 'delta-companion[ros2]')",
            file=sys.stderr,
        )
        return None
    from companion.offline.ros2_bag import export_ros2

    truth = _truth_rows(args.truth) if args.truth is not None else None
    return export_ros2(args.input, args.output, truth)


# ------------------------------------------------------------------------------ view


def newest_tick_log(path: Path) -> Path | None:
    """``path`` itself when it is a file, else the newest tick log (JSONL or MCAP) in it."""
    if path.is_file():
        return path
    logs = [*path.glob("ticks-*.jsonl"), *path.glob("ticks-*.mcap")]
    return max(logs, key=lambda p: p.stat().st_mtime) if logs else None


def follow_mcap(path: Path, feed: Any, stop: Any, contents: Any, poll_s: float = 0.5) -> None:
    """Publish an MCAP tick log's ticks to ``feed``. A finished log (its DataEnd record read:
    ``contents.truncated`` False) is played back at its own pace from its first tick, and its
    last tick stays on the page; one still being written (no DataEnd yet) is followed from its
    last tick on, re-read each time it grows (a chunk reaches the file as it is closed)."""
    from companion.logs.reader import LogFormatError, read_log

    ticks = contents.ticks
    if not ticks:
        return
    if not contents.truncated:
        t0_log, t0 = ticks[0]["t"], time.monotonic()
        for tk in ticks:
            wait_s = (tk["t"] - t0_log) - (time.monotonic() - t0)
            if wait_s > 0.0 and stop.wait(wait_s):
                return
            feed.publish(tk)
        stop.wait()
        return
    feed.publish(ticks[-1])
    last_t, size = ticks[-1]["t"], path.stat().st_size
    while not stop.wait(poll_s):
        grown = path.stat().st_size
        if grown == size:
            continue
        size = grown
        try:
            c = read_log(path)
        except (LogFormatError, OSError):
            continue  # mid-write: the next poll reads it
        for tk in c.ticks:
            if tk["t"] > last_t:
                feed.publish(tk)
                last_t = tk["t"]


def follow_jsonl(path: Path, feed: Any, stop: Any, start_offset: int, poll_s: float = 0.05) -> None:
    """Publish every complete tick line of a growing JSONL tick log from ``start_offset`` on
    to ``feed`` (the last tick before it first, so the page has something to draw)."""

    def publish(line: bytes) -> bool:
        try:
            obj = json.loads(line)
        except ValueError:
            return False
        if isinstance(obj, dict) and "mode" in obj and "th_cmd" in obj:
            feed.publish(obj)
            return True
        return False

    with path.open("rb") as fh:
        fh.seek(max(0, start_offset - 65536))
        for line in reversed(fh.read(start_offset - fh.tell()).split(b"\n")[1:]):
            if publish(line):
                break
        fh.seek(start_offset)
        buf = b""
        while not stop.is_set():
            chunk = fh.read()
            if not chunk:
                time.sleep(poll_s)
                continue
            buf += chunk
            *lines, buf = buf.split(b"\n")
            for line in lines:
                publish(line)


def _is_mcap(path: Path) -> bool:
    from companion.logs.mcap_file import MAGIC

    with path.open("rb") as fh:
        return fh.read(len(MAGIC)) == MAGIC


def _view(args: argparse.Namespace) -> int:
    import threading

    from companion.logs.reader import LogFormatError, read_log
    from companion.logs.ticklog import read_header
    from companion.view import ViewFeed, ViewServer, parse_addr
    from companion.view.server import ViewAddressError

    try:
        host, port = parse_addr(args.addr, allow_remote=args.remote)
    except ViewAddressError as e:
        print(f"delta-companion view: {e}", file=sys.stderr)
        return 2
    src = Path(args.log)
    log_path = newest_tick_log(src) if src.exists() else None
    if log_path is None:
        print(
            f"delta-companion view: {src}: no tick log there (a JSONL or MCAP file, or a "
            "folder with ticks-*.jsonl / ticks-*.mcap)",
            file=sys.stderr,
        )
        return 2
    try:
        contents = read_log(log_path) if _is_mcap(log_path) else None
        cfg = (contents.header if contents else read_header(log_path)).get("config", {})
    except LogFormatError as e:
        print(f"delta-companion view: {e}", file=sys.stderr)
        return 2
    except UnicodeDecodeError:
        cfg = {}
    except OSError as e:
        print(f"delta-companion view: {log_path}: {e.strerror}", file=sys.stderr)
        return 2
    geometry = cfg.get("geometry")
    mount = cfg.get("mount")
    if not geometry or not mount:
        print(
            f"delta-companion view: {log_path}: no config header (not a tick log?)", file=sys.stderr
        )
        return 2
    feed = ViewFeed(geometry, mount)
    try:
        server = ViewServer(feed, host, port).start()
    except OSError as e:
        print(f"delta-companion view: cannot serve on {host}:{port}: {e.strerror}", file=sys.stderr)
        return 2
    stop = threading.Event()
    start = log_path.stat().st_size  # lines from here on are followed, none missed
    print(json.dumps({"view": server.url, "following": str(log_path)}), flush=True)
    try:
        if contents is not None:
            follow_mcap(log_path, feed, stop, contents)
        else:
            follow_jsonl(log_path, feed, stop, start)
    except KeyboardInterrupt:
        pass
    finally:
        stop.set()
        server.close()
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    e = subparsers.add_parser(
        "export", help="convert a tick log between JSONL and MCAP, or into a ROS 2 bag"
    )
    e.add_argument("input", help="tick log, JSONL or MCAP")
    e.add_argument("output", help="output file: .mcap or .jsonl; with --ros2 a new bag folder")
    e.add_argument("--truth", default=None, help="add a `sitl world` truth CSV (to any output)")
    e.add_argument(
        "--ros2",
        action="store_true",
        help="write a ROS 2 bag (MCAP storage, CDR: tf, JointState, PoseStamped, Log)",
    )
    e.set_defaults(handler=_export)

    v = subparsers.add_parser(
        "view", help="live 3D view in the browser of drone, arm and goal (read-only)"
    )
    v.add_argument(
        "log",
        help="a tick log, JSONL or MCAP (a finished MCAP is played back), or a log folder "
        "(its newest log is followed)",
    )
    v.add_argument(
        "--addr", default="127.0.0.1:8765", help="[HOST:]PORT to serve on (default 127.0.0.1:8765)"
    )
    v.add_argument(
        "--remote",
        action="store_true",
        help="allow a non-loopback HOST (anyone there sees the arm)",
    )
    v.set_defaults(handler=_view)
