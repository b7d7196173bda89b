"""Stopping the subprocesses the tests start (every one must be gone at the test's end)."""

from __future__ import annotations

import subprocess
from typing import Any


def stop_process(proc: subprocess.Popen[Any] | None, timeout_s: float = 5.0) -> int | None:
    """SIGTERM, up to ``timeout_s`` for a clean exit, then SIGKILL; the exit status (None when
    there was no process)."""
    if proc is None:
        return None
    if proc.poll() is None:
        proc.terminate()
        try:
            return proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.wait(timeout=5)
