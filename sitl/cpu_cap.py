"""A process's CPU capped to a fraction of one core: the companion as a slower board runs it.

:class:`CpuCap` caps the processes given to :meth:`CpuCap.add` (their threads, and the
children they start afterwards), one of two ways, whichever the machine allows
(``CpuCap.how`` says which, in words):

- ``quota``: a cgroup of its own (v2 ``cpu.max``, v1 ``cpu.cfs_quota_us``) lets them run at
  most ``fraction`` of every period (``period_s``, lengthened until the quota is the kernel's
  smallest, 1 ms: 1 ms per 4 ms for a quarter), so a tick's work is spread over 1 / fraction
  times its CPU time, as on a CPU that much slower. The group has the default weight (a
  nice 0 process's: raised, it would take its CPU from the simulated world beside it, which
  plays an autopilot on hardware of its own). ``throttled()`` counts the periods in which
  the quota stopped them;
- ``share``: where no cgroup can be made (no root, no delegated cgroup), each process is
  pinned to the last core beside ``round(1 / fraction) − 1`` busy processes pinned there:
  the scheduler's fair share, ``fraction`` of that core while all of them want it. Looser
  than a quota: a process that slept is favoured for a while when it wakes.

Needs Linux. ``close()`` (or the ``with`` block's end) moves the processes back, removes
the cgroup and stops the busy processes.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

__all__ = ["CpuCap", "CpuCapError"]

_V2 = Path("/sys/fs/cgroup")
_V1 = Path("/sys/fs/cgroup/cpu")
_BUSY = "import os\nos.sched_setaffinity(0, {%d})\nwhile True:\n    pass\n"


class CpuCapError(RuntimeError):
    """Neither a cgroup nor pinning is possible here."""


class CpuCap:
    """``fraction`` (0, 1] of one core for the processes added; ``period_s`` the quota's
    period (1 ms … 1 s; longer where ``fraction × period_s`` is under the 1 ms minimum)."""

    def __init__(self, fraction: float, *, period_s: float = 0.001, name: str = "") -> None:
        if not 0.0 < fraction <= 1.0:
            raise ValueError(f"fraction: must be in (0, 1], got {fraction!r}")
        if not 0.001 <= period_s <= 1.0:
            raise ValueError(f"period_s: must be in [0.001, 1], got {period_s!r}")
        self.fraction = fraction
        self.period_us = int(round(period_s * 1e6))
        self.name = name or f"delta-cpu-cap-{os.getpid()}"
        self.mode = ""
        self.how = ""
        self._group: Path | None = None
        self._parent: Path | None = None
        self._v2 = False
        self._busy: list[subprocess.Popen[bytes]] = []
        self._pids: list[int] = []

    # ------------------------------------------------------------------ the two ways
    def _make_group(self) -> bool:
        quota_us = max(1000, int(self.fraction * self.period_us))
        period_us = max(self.period_us, int(round(quota_us / self.fraction)))
        v2 = (_V2 / "cgroup.controllers").exists()
        parent = _V2 if v2 else _V1
        if not (parent / "cgroup.procs").exists():
            return False
        group = parent / self.name
        try:
            group.mkdir(exist_ok=True)
            if v2:
                (group / "cpu.max").write_text(f"{quota_us} {period_us}")
            else:
                (group / "cpu.cfs_period_us").write_text(str(period_us))
                (group / "cpu.cfs_quota_us").write_text(str(quota_us))
        except OSError:
            try:
                group.rmdir()
            except OSError:
                pass
            return False
        self._group, self._parent, self._v2 = group, parent, v2
        self.mode = "quota"
        self.how = (
            f"cgroup {'v2' if v2 else 'v1'} CPU quota {quota_us} µs per {period_us} µs "
            f"({quota_us / period_us:.2f} of a core)"
        )
        return True

    def _pin_beside_busy(self) -> None:
        if not hasattr(os, "sched_setaffinity"):
            raise CpuCapError("cpu cap: neither a cgroup nor CPU affinity on this system")
        core = max(os.sched_getaffinity(0))
        n = max(1, round(1.0 / self.fraction) - 1)
        for _ in range(n):
            self._busy.append(
                subprocess.Popen([sys.executable, "-c", _BUSY % core], stdin=subprocess.DEVNULL)
            )
        self._core = core
        self.mode = "share"
        self.how = (
            f"pinned to core {core} beside {n} busy processes pinned there "
            f"(a fair share of 1/{n + 1} of that core, not a quota)"
        )

    # ------------------------------------------------------------------ use
    def add(self, pid: int) -> None:
        """Cap process ``pid`` (all its threads) from now on."""
        if not self.mode and not self._make_group():
            self._pin_beside_busy()
        if self.mode == "quota":
            assert self._group is not None
            (self._group / "cgroup.procs").write_text(str(pid))
        else:
            for tid in _threads(pid):
                try:
                    os.sched_setaffinity(tid, {self._core})
                except OSError:
                    pass  # a thread that just ended
        self._pids.append(pid)

    def throttled(self) -> int | None:
        """Periods in which the quota stopped the group (None: not a quota)."""
        if self._group is None:
            return None
        for line in (self._group / "cpu.stat").read_text().splitlines():
            k, _, v = line.partition(" ")
            if k == "nr_throttled":
                return int(v)
        return None

    def close(self) -> None:
        for p in self._busy:
            p.kill()
            p.wait(5.0)
        self._busy.clear()
        if self._group is not None and self._parent is not None:
            for pid in (self._group / "cgroup.procs").read_text().split():
                try:
                    (self._parent / "cgroup.procs").write_text(pid)
                except OSError:
                    pass  # it exited
            try:
                self._group.rmdir()
            except OSError:
                pass
            self._group = None

    def __enter__(self) -> CpuCap:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def _threads(pid: int) -> list[int]:
    try:
        return [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return [pid]
