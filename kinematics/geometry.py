"""The Delta arm's geometry as a frozen value (thesis §3.1, Table 4.2 result).

Lengths in metres. Base frame B: origin at the base centre, x toward leg 1, z up;
legs at α = 0, 2π/3, 4π/3 about z. Only R̄ = R − r enters the kinematics.

A TOML file holds the four lengths, either at top level or under ``[geometry]``::

    [geometry]
    L_m = 0.1558   # upper link
    l_m = 0.2430   # lower parallelogram
    R_m = 0.0844   # base radius (hip axis to centre)
    r_m = 0.038    # plate radius
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from kinematics.errors import KinematicsError

__all__ = [
    "Geometry",
    "GeometryError",
    "THESIS_GEOMETRY",
    "LEG_ANGLES_RAD",
    "LEG_COS",
    "LEG_SIN",
    "load_geometry",
    "read_toml",
]

LEG_ANGLES_RAD: tuple[float, float, float] = (0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0)
# cos and sin of LEG_ANGLES_RAD, written exactly (math.cos(2π/3) is −0.4999999999999998)
LEG_COS: tuple[float, float, float] = (1.0, -0.5, -0.5)
LEG_SIN: tuple[float, float, float] = (0.0, math.sqrt(3.0) / 2.0, -math.sqrt(3.0) / 2.0)


class GeometryError(KinematicsError):
    """An impossible or malformed geometry; the message names the field and the range."""


@dataclass(frozen=True, slots=True)
class Geometry:
    """Delta geometry (metres): upper link L, lower link l, base radius R, plate radius r."""

    L_m: float
    l_m: float
    R_m: float
    r_m: float

    def __post_init__(self) -> None:
        for name in ("L_m", "l_m", "R_m", "r_m"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise GeometryError(f"geometry {name} must be a number, got {value!r}")
            if not math.isfinite(value) or value <= 0.0:
                raise GeometryError(f"geometry {name} must be finite and > 0 m, got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.l_m <= self.L_m:
            raise GeometryError(
                f"geometry l_m must be > L_m (spindle-torus workspace), got "
                f"l_m={self.l_m} <= L_m={self.L_m}"
            )
        if self.r_m >= self.R_m:
            raise GeometryError(
                f"geometry r_m must be < R_m (R̄ = R − r > 0), got r_m={self.r_m} >= R_m={self.R_m}"
            )

    @property
    def Rbar_m(self) -> float:
        """R̄ = R − r, the only radius the kinematics needs."""
        return self.R_m - self.r_m

    def to_dict(self) -> dict[str, float]:
        return {"L_m": self.L_m, "l_m": self.l_m, "R_m": self.R_m, "r_m": self.r_m}

    @classmethod
    def from_mapping(cls, data: dict[str, Any], *, where: str = "geometry") -> Geometry:
        table = data.get("geometry", data)
        if not isinstance(table, dict):
            raise GeometryError(f"{where}: [geometry] must be a table")
        missing = [k for k in ("L_m", "l_m", "R_m", "r_m") if k not in table]
        if missing:
            raise GeometryError(f"{where}: missing {', '.join(missing)} (metres)")
        unknown = sorted(set(table) - {"L_m", "l_m", "R_m", "r_m"})
        if unknown:
            raise GeometryError(f"{where}: unknown key(s) {', '.join(unknown)}")
        return cls(L_m=table["L_m"], l_m=table["l_m"], R_m=table["R_m"], r_m=table["r_m"])


THESIS_GEOMETRY = Geometry(L_m=0.1558, l_m=0.2430, R_m=0.0844, r_m=0.038)


def load_geometry(path: str | Path | None) -> Geometry:
    """Geometry from a TOML file; the thesis robot when path is None."""
    if path is None:
        return THESIS_GEOMETRY
    data = read_toml(path, "geometry file", lambda where, why: GeometryError(f"{where}: {why}"))
    return Geometry.from_mapping(data, where=str(Path(path)))


def read_toml(
    path: str | Path, what: str, error: Callable[[str, str], Exception]
) -> dict[str, Any]:
    """The TOML file at ``path`` as a mapping, else ``error(where, why)`` raised: ``where`` the
    path, ``why`` "cannot read <what> (the OS's reason)" or "not valid TOML (the parser's)"
    (the geometry, design-problem and companion config files are all read this way)."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except OSError as exc:
        raise error(str(p), f"cannot read {what} ({exc.strerror})") from exc
    except tomllib.TOMLDecodeError as exc:
        raise error(str(p), f"not valid TOML ({exc})") from exc
