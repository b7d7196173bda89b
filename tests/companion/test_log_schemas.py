"""Every message of a real run's MCAP log against the schemas it names: Foxglove's own
(extracted unedited from @foxglove/schemas, checked against its manifest) and the delta.*
ones, in a run through every mode; the schema each channel carries is the published one."""

from __future__ import annotations

import hashlib
import json
from collections import Counter
from importlib import resources
from pathlib import Path

import pytest

from companion.cli import main
from companion.logs import schemas
from tests.companion._all_modes import MODES

ROOT = Path(__file__).resolve().parents[2]


def test_the_foxglove_schemas_are_the_published_files_unedited():
    folder = resources.files(schemas).joinpath("foxglove")
    manifest = json.loads(folder.joinpath("manifest.json").read_text())
    assert manifest["package"] == "@foxglove/schemas"
    for name, sha in manifest["files"].items():
        assert hashlib.sha256(folder.joinpath(name).read_bytes()).hexdigest() == sha, name
    for name in schemas.SCHEMA_NAMES:
        s = schemas.schema(name)
        assert s["title"] == name and s["type"] == "object"
    # what the current schema demands of a log line, so a message without them is caught
    assert {"file", "line", "level"} <= set(schemas.schema("foxglove.Log")["required"])


def validate_log(path):
    """(per-schema counts {name: [valid, total]}, first errors, the schemas carried)."""
    import jsonschema_rs  # the JSON-Schema test suite's Rust validator: ~20x jsonschema's speed
    from mcap.reader import make_reader

    validators = {n: jsonschema_rs.validator_for(schemas.schema(n)) for n in schemas.SCHEMA_NAMES}
    counts: dict[str, list[int]] = {}
    errors: list[str] = []
    carried: dict[str, bytes] = {}
    modes: Counter[str] = Counter()
    levels: Counter[tuple[int, str]] = Counter()
    with open(path, "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            assert schema is not None and schema.encoding == "jsonschema"
            assert channel.message_encoding == "json"
            carried[schema.name] = schema.data
            obj = json.loads(message.data)
            c = counts.setdefault(schema.name, [0, 0])
            c[1] += 1
            v = validators[schema.name]
            if not v.is_valid(obj):
                errs = list(v.iter_errors(obj))
                if len(errors) < 8:
                    e = errs[0]
                    errors.append(f"{channel.topic}: {list(e.instance_path)}: {e.message}")
            else:
                c[0] += 1
            if channel.topic == "/arm/state":
                modes[obj["mode"]] += 1
            elif channel.topic == "/events":
                levels[(obj.get("level"), obj["message"].split(":")[0].split(" ")[0])] += 1
    return counts, errors, carried, modes, levels


@pytest.mark.slow
def test_every_message_of_a_run_through_every_mode_is_valid(all_modes_run, tmp_path, capsys):
    out = tmp_path / "with_truth.mcap"
    rc = main(["export", str(all_modes_run.log), str(out), "--truth", str(all_modes_run.truth)])
    capsys.readouterr()
    assert rc == 0
    counts, errors, carried, modes, levels = validate_log(out)
    print(json.dumps({"valid_total": counts}))  # the figure (pytest -s)
    assert set(modes) == set(MODES), modes
    assert not errors, (errors, counts)
    assert set(counts) == set(schemas.SCHEMA_NAMES)  # every schema, the arm's scene included
    for name, data in carried.items():
        assert json.loads(data) == schemas.schema(name), name  # the published schema itself
    # log levels mean something: the fault is an ERROR, a mode change INFO
    assert any(lv == 4 and what == "FAULT" for lv, what in levels), levels
    assert all(lv == 2 for lv, what in levels if what == "mode"), levels


def _series(prefix, obj, out):
    """Numeric series names as PlotJuggler's JSON parser makes them (topic/field/…, [i])."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            _series(f"{prefix}/{k}", v, out)
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            _series(f"{prefix}[{i}]", v, out)
    elif isinstance(obj, int | float) and not isinstance(obj, bool):
        out.add(prefix)


@pytest.mark.slow
def test_the_plotjuggler_layout_plots_series_a_real_log_has(all_modes_run):
    import xml.etree.ElementTree as ET

    from mcap.reader import make_reader

    root = ET.parse(ROOT / "docs" / "plotjuggler-layout.xml").getroot()
    curves = {c.get("name") for c in root.iter("curve")}
    have: set[str] = set()
    with open(all_modes_run.log, "rb") as fh:
        for _s, ch, m in make_reader(fh).iter_messages():
            _series(ch.topic, json.loads(m.data), have)
    assert len(curves) >= 12 and curves <= have, sorted(curves - have)


def _typed(schema, value):
    """``value`` (a JSON message or a part of it) built as foxglove-sdk's own typed message,
    guided by the JSON schema's titles: an unknown field or a wrong type raises."""
    import foxglove.messages as fm

    if value is None:
        return None
    title = schema.get("title", "")
    if "oneOf" in schema and all("const" in o for o in schema["oneOf"]):  # an enum
        cls = {"foxglove.LineType": fm.LinePrimitiveLineType}.get(title) or getattr(
            fm, title.split(".")[-1]
        )
        members = {getattr(cls, n).value: getattr(cls, n) for n in dir(cls) if n[:1].isupper()}
        return members[value]
    if schema.get("type") == "object":
        props = schema["properties"]
        assert set(value) <= set(props), (title, set(value) - set(props))
        kw = {k: _typed(props[k], v) for k, v in value.items()}
        cls = {"time": fm.Timestamp, "duration": fm.Duration}.get(title) or getattr(
            fm, title.split(".")[-1]
        )
        return cls(**kw)
    if schema.get("type") == "array":
        return [_typed(schema["items"], v) for v in value]
    return value


@pytest.mark.slow
def test_every_foxglove_message_builds_as_the_sdks_typed_message(all_modes_run):
    """The JSON schemas the log carries and foxglove-sdk (the registry's current release,
    protobuf inside) describe the same messages: each one of a real run builds as the SDK's
    typed message and encodes."""
    from mcap.reader import make_reader

    n: Counter[str] = Counter()
    with open(all_modes_run.log, "rb") as fh:
        for schema, _ch, m in make_reader(fh).iter_messages():
            if schema.name.startswith("foxglove."):
                msg = _typed(schemas.schema(schema.name), json.loads(m.data))
                assert type(msg).__name__ == schema.name.split(".")[1]
                assert msg.encode()
                n[schema.name] += 1
    assert set(n) == {s for s in schemas.SCHEMA_NAMES if s.startswith("foxglove.")}, n


def _leaves(node):
    if isinstance(node, str):
        yield node
    else:
        yield from _leaves(node["first"])
        yield from _leaves(node["second"])


@pytest.mark.slow
def test_the_foxglove_layout_shows_what_a_real_log_has(all_modes_run):
    """docs/foxglove-layout.json: every panel placed, every message path ('/topic.a.b[i]') a
    field a real run's log has, every 3D topic one of the log's."""
    import re

    from mcap.reader import make_reader

    from companion.logs.topics import TOPICS

    layout = json.loads((ROOT / "docs" / "foxglove-layout.json").read_text())
    assert set(_leaves(layout["layout"])) == set(layout["configById"])
    paths = [p["value"] for c in layout["configById"].values() for p in c.get("paths", [])]
    first: dict[str, dict] = {}
    with open(all_modes_run.log, "rb") as fh:
        for _s, ch, m in make_reader(fh).iter_messages():
            first.setdefault(ch.topic, json.loads(m.data))
    assert len(paths) >= 10
    for path in paths:
        topic, _, rest = path.partition(".")
        v = first[topic]
        for name, idx in re.findall(r"(\w+)(?:\[(\d+)\])?", rest):
            v = v[name] if idx == "" else v[name][int(idx)]
        assert isinstance(v, int | float | str), path
    assert set(layout["configById"]["3D!arm"]["topics"]) <= set(TOPICS)
    assert layout["configById"]["RosOut!events"]["topicToRender"] in TOPICS


@pytest.mark.slow
def test_no_tick_places_the_drone_anywhere_before_its_pose_arrived(all_modes_run):
    """The drone flies 3 m up: a logged pose (``/pose/used``, the world → body transform of
    ``/tf``) at the origin with an identity attitude is one made up before the first mocap
    sample (such ticks log no pose at all)."""
    from mcap.reader import make_reader

    used, bodies = [], []
    with open(all_modes_run.log, "rb") as fh:
        for _schema, channel, message in make_reader(fh).iter_messages():
            obj = json.loads(message.data)
            if channel.topic == "/pose/used":
                used.append((obj["position_ned_m"], obj["q_ned_from_frd"]))
            elif channel.topic == "/tf":
                for tr in obj["transforms"]:
                    if tr["child_frame_id"] == "body":
                        p, q = tr["translation"], tr["rotation"]
                        bodies.append(((p["x"], p["y"], p["z"]), (q["w"], q["x"], q["y"], q["z"])))
    assert len(used) > 100 and len(bodies) > 100
    for p, q in used + bodies:
        assert abs(p[2]) > 1.0, (p, q)  # never the origin: the drone is airborne
