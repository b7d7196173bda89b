"""The JSON Schemas of the run log's topics, loaded from the files beside this module.

``foxglove/``: Foxglove's own schemas, extracted unedited from its ``@foxglove/schemas``
package by ``scripts/update_foxglove_schemas.py`` (``manifest.json`` names the version and
each file's sha256). ``delta/``: this project's ``delta.*`` messages, nullable wherever a
value can be absent. :func:`schema_json` is what a log or a live stream carries as the
channel's schema (encoding ``jsonschema``, messages ``json``).
"""

from __future__ import annotations

import json
from functools import cache
from importlib import resources
from typing import Any

__all__ = ["SCHEMA_NAMES", "schema", "schema_json", "official_version"]

SCHEMA_NAMES = (
    "foxglove.FrameTransforms",
    "foxglove.PoseInFrame",
    "foxglove.Log",
    "foxglove.SceneUpdate",
    "delta.Joints",
    "delta.BaseGoal",
    "delta.PoseUsed",
    "delta.ArmState",
    "delta.LoopTiming",
    "delta.Touch",
    "delta.Truth",
)


def _file(name: str) -> Any:
    pkg, _, leaf = name.partition(".")
    if name not in SCHEMA_NAMES:
        raise KeyError(f"no schema {name!r}; known: {', '.join(SCHEMA_NAMES)}")
    return resources.files(__name__).joinpath(pkg, f"{leaf}.json")


@cache
def schema(name: str) -> dict[str, Any]:
    """The schema ``name`` (e.g. ``foxglove.Log``) as a dict."""
    return json.loads(_file(name).read_text(encoding="utf-8"))  # type: ignore[no-any-return]


@cache
def schema_json(name: str) -> bytes:
    """The schema as compact JSON bytes (what an MCAP Schema record or a channel carries)."""
    return json.dumps(schema(name), separators=(",", ":"), ensure_ascii=False).encode()


def official_version() -> str:
    """The ``@foxglove/schemas`` version the Foxglove schemas were taken from."""
    m = json.loads(resources.files(__name__).joinpath("foxglove", "manifest.json").read_text())
    return str(m["version"])
