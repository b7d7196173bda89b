"""Stopping the subprocesses the tests start (every one must be gone at the test's end)."""

from __future__ import annotations

import subprocess
from typing import Any

from sitl.harness import stop


def stop_process(proc: subprocess.Popen[Any] | None, timeout_s: float = 5.0) -> int | None:
    """:func:`sitl.harness.stop` (SIGTERM, up to ``timeout_s`` for a clean exit, then
    SIGKILL; the exit status, None when there was no process) with the tests' 5 s."""
    return stop(proc, timeout_s)
