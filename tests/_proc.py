"""Stopping the subprocesses the tests start (every one must be gone at the test's end):
``stop_process(proc, timeout_s=10)`` is :func:`sitl.harness.stop` (SIGTERM, up to
``timeout_s`` for a clean exit, then SIGKILL; the exit status, None when there was no
process), the stopper of the demo and the benches."""

from __future__ import annotations

from sitl.harness import stop as stop_process

__all__ = ["stop_process"]
