"""Companion config files for tests, written from dicts (the TOML a user writes)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import tomli_w


def write_companion_toml(path: Path, **sections: dict[str, Any]) -> Path:
    """``path`` with one TOML table per keyword (``servos={"port": …}``, ``log={…}``)."""
    path.write_text(tomli_w.dumps(sections))
    return path
