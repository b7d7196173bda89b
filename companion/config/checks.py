"""Validation of the configuration's values: :class:`ConfigError` (every problem, one line
each, naming the field and the allowed range) and the checker that collects them."""

from __future__ import annotations

import math
from typing import Any

from kinematics.transforms import Quat


class ConfigError(ValueError):
    """An invalid configuration; ``problems`` lists every problem, one line each."""

    def __init__(self, problems: list[str], source: str = "config") -> None:
        self.problems = list(problems)
        self.source = source
        lines = "\n".join(f"  - {p}" for p in self.problems)
        super().__init__(f"{source}: {len(self.problems)} problem(s):\n{lines}")


class Checker:
    def __init__(self) -> None:
        self.problems: list[str] = []

    def add(self, msg: str) -> None:
        self.problems.append(msg)

    def table(self, data: dict[str, Any], name: str) -> dict[str, Any]:
        t = data.get(name, {})
        if not isinstance(t, dict):
            self.add(f"[{name}] must be a table, got {type(t).__name__}")
            return {}
        return t

    def unknown(self, t: dict[str, Any], section: str, allowed: set[str]) -> None:
        for k in sorted(set(t) - allowed):
            self.add(f"{section}.{k}: unknown key (allowed: {', '.join(sorted(allowed))})")

    def number(
        self,
        t: dict[str, Any],
        section: str,
        key: str,
        default: float,
        lo: float | None = None,
        hi: float | None = None,
        *,
        lo_open: bool = False,
    ) -> float:
        if key not in t:
            return default
        v = t[key]
        fname = f"{section}.{key}"
        if isinstance(v, bool) or not isinstance(v, int | float):
            self.add(f"{fname}: must be a number{_range(lo, hi, lo_open)}, got {v!r}")
            return default
        v = float(v)
        bad = not math.isfinite(v)
        if lo is not None and (v < lo or (lo_open and v <= lo)):
            bad = True
        if hi is not None and v > hi:
            bad = True
        if bad:
            self.add(f"{fname}: must be{_range(lo, hi, lo_open)}, got {v!r}")
            return default
        return v

    def per_servo(
        self, t: dict[str, Any], section: str, key: str, default: tuple[int, int, int], hi: int
    ) -> tuple[int, int, int]:
        """One integer in [0, hi] for every servo, or a list of three (id order)."""
        if key not in t:
            return default
        v = t[key]
        vals = v if isinstance(v, list) else [v, v, v]
        if len(vals) != 3 or any(
            isinstance(x, bool) or not isinstance(x, int) or not 0 <= x <= hi for x in vals
        ):
            self.add(
                f"{section}.{key}: must be an integer in [0, {hi}] or a list of 3 of them, "
                f"got {v!r}"
            )
            return default
        return int(vals[0]), int(vals[1]), int(vals[2])

    def integer(
        self, t: dict[str, Any], section: str, key: str, default: int, lo: int, hi: int
    ) -> int:
        if key not in t:
            return default
        v = t[key]
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            self.add(f"{section}.{key}: must be an integer in [{lo}, {hi}], got {v!r}")
            return default
        return int(v)

    def whole(
        self, t: dict[str, Any], section: str, key: str, default: float, lo: int, hi: int
    ) -> float:
        """A whole number in [lo, hi] (10 or 10.0, not 10.5), as a float: for rates that a
        MAVLink parameter shows (it must never show a rounded value)."""
        if key not in t:
            return default
        v = t[key]
        ok = not isinstance(v, bool) and isinstance(v, int | float)
        if ok:
            f = float(v)
            ok = math.isfinite(f) and f == math.floor(f) and lo <= f <= hi
        if not ok:
            self.add(f"{section}.{key}: must be a whole number in [{lo}, {hi}], got {v!r}")
            return default
        return float(v)

    def boolean(self, t: dict[str, Any], section: str, key: str, default: bool) -> bool:
        if key not in t:
            return default
        v = t[key]
        if not isinstance(v, bool):
            self.add(f"{section}.{key}: must be true or false, got {v!r}")
            return default
        return v

    def string(
        self,
        t: dict[str, Any],
        section: str,
        key: str,
        default: str,
        choices: tuple[str, ...] | None = None,
        *,
        nonempty: bool = False,
    ) -> str:
        if key not in t:
            return default
        v = t[key]
        if not isinstance(v, str):
            self.add(f"{section}.{key}: must be a string, got {v!r}")
            return default
        if choices is not None and v not in choices:
            self.add(f"{section}.{key}: must be one of {', '.join(choices)}, got {v!r}")
            return default
        if nonempty and not v:
            self.add(f"{section}.{key}: must not be empty")
            return default
        return v

    def vector(
        self,
        t: dict[str, Any],
        section: str,
        key: str,
        default: tuple[float, ...],
        n: int,
        lo: float | None = None,
        hi: float | None = None,
    ) -> tuple[float, ...]:
        if key not in t:
            return default
        v = t[key]
        fname = f"{section}.{key}"
        if (
            not isinstance(v, list)
            or len(v) != n
            or any(isinstance(c, bool) or not isinstance(c, int | float) for c in v)
        ):
            self.add(f"{fname}: must be a list of {n} numbers{_range(lo, hi)}, got {v!r}")
            return default
        out = tuple(float(c) for c in v)
        if any(
            not math.isfinite(c) or (lo is not None and c < lo) or (hi is not None and c > hi)
            for c in out
        ):
            self.add(f"{fname}: every element must be{_range(lo, hi)}, got {v!r}")
            return default
        return out

    def quaternion(self, t: dict[str, Any], section: str, key: str, default: Quat) -> Quat:
        q = self.vector(t, section, key, default, 4)
        n = math.sqrt(sum(c * c for c in q))
        if abs(n - 1.0) > 1e-3:
            self.add(
                f"{section}.{key}: must be a unit quaternion (w, x, y, z), |q| = 1 ± 0.001, "
                f"got |q| = {n:.6g}"
            )
            return default
        return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def _range(lo: float | None, hi: float | None, lo_open: bool = False) -> str:
    if lo is None and hi is None:
        return " (finite)"
    if hi is None:
        return f" {'>' if lo_open else '>='} {lo:g}"
    if lo is None:
        return f" <= {hi:g}"
    return f" in {'(' if lo_open else '['}{lo:g}, {hi:g}]"
