"""The design problem as data (thesis §4.1): the wanted volume W, the bounds of (L, l, R̄, H),
the penalty, and the design found; their TOML form (pure: strings and mappings in and out,
:func:`load_problem` the one reader of a file). The synthesis itself is :mod:`kinematics.design`.

Units: metres; the base frame B of the thesis (origin at the base centre, z up).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from kinematics.geometry import Geometry, GeometryError, read_toml

__all__ = [
    "DesignError",
    "ProblemError",
    "InfeasibleProblemError",
    "WantedVolume",
    "DesignBounds",
    "DesignProblem",
    "Design",
    "THESIS_DESIGN",
    "DEFAULT_PENALTY_M4",
    "thesis_problem",
    "problem_to_mapping",
    "problem_from_mapping",
    "problem_to_toml",
    "load_problem",
    "DepthReference",
    "FloatArray",
    "PARAMS",
]


FloatArray = NDArray[np.float64]
DepthReference = Literal["centre", "upper_face"]

DEFAULT_PENALTY_M4 = 1000.0
PARAMS = ("L_m", "l_m", "Rbar_m", "H_m")


class DesignError(ValueError):
    """Base of the design tool's errors."""


class ProblemError(DesignError):
    """A malformed synthesis problem; the message names the field and the allowed range."""


class InfeasibleProblemError(DesignError):
    """No design within the bounds was found whose workspace contains W.

    ``outside`` lists, for the least-violating design found, each vertex outside as
    (index, (x, y, z) in B in metres, legs (1-based) whose torus it leaves, max h in m⁴).
    """

    def __init__(
        self,
        message: str,
        *,
        design: Design,
        outside: tuple[tuple[int, tuple[float, float, float], tuple[int, ...], float], ...],
    ) -> None:
        super().__init__(message)
        self.design = design
        self.outside = outside


# --------------------------------------------------------------------------- problem as data


def _point3(value: Any, where: str) -> tuple[float, float, float]:
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) != 3:
        raise ProblemError(f"{where} must be a point [x, y, z] in metres, got {value!r}")
    out = []
    for c in value:
        if isinstance(c, bool) or not isinstance(c, int | float) or not math.isfinite(c):
            raise ProblemError(f"{where} must hold finite numbers (metres), got {value!r}")
        out.append(float(c))
    return (out[0], out[1], out[2])


@dataclass(frozen=True, slots=True)
class WantedVolume:
    """The wanted volume W, by its vertices (frame B, metres).

    ``box_size_m`` (x, y, z edge lengths, before the margin) gives a box centred at
    (box_centre_xy_m, −H) (``depth_reference="centre"``) or hanging with its upper face at
    depth H (``"upper_face"``), grown by ``margin_m`` on every side. ``vertices_m`` are more
    vertices relative to W's reference point (0, 0, −H); with no box they are the whole W
    (an explicit vertex list). ``extra_points_m`` are fixed points in B, taken as given.

    ``grid_per_edge`` = n ≥ 2 replaces the box's 8 corners by an n × n × n grid of it (faces
    and interior, corners included). The thesis (eq. 4.5) checks the corners only, arguing
    that W is convex; but the *workspace* is not convex (each spindle torus has a hollow
    near its axis, just under the base), so corners inside do not guarantee the box inside:
    both the thesis design and the corner-optimal one leave a small patch of the cube's
    upper face near the z-axis outside. 0 (the default) is the thesis's corners-only W.
    """

    box_size_m: tuple[float, float, float] | None = None
    margin_m: float = 0.0
    box_centre_xy_m: tuple[float, float] = (0.0, 0.0)
    depth_reference: DepthReference = "centre"
    vertices_m: tuple[tuple[float, float, float], ...] = ()
    extra_points_m: tuple[tuple[float, float, float], ...] = ()
    grid_per_edge: int = 0

    def __post_init__(self) -> None:
        if self.box_size_m is not None:
            size = _point3(self.box_size_m, "volume.box_size_m")
            if min(size) < 0.0:
                raise ProblemError(f"volume.box_size_m must be >= 0 m, got {size}")
            object.__setattr__(self, "box_size_m", size)
        m = self.margin_m
        if isinstance(m, bool) or not isinstance(m, int | float) or not math.isfinite(m) or m < 0:
            raise ProblemError(f"volume.margin_m must be a finite number >= 0 m, got {m!r}")
        object.__setattr__(self, "margin_m", float(m))
        cxy = self.box_centre_xy_m
        if not isinstance(cxy, Sequence) or len(cxy) != 2:
            raise ProblemError(f"volume.box_centre_xy_m must be [x, y] in metres, got {cxy!r}")
        cx, cy, _ = _point3((*cxy, 0.0), "volume.box_centre_xy_m")
        object.__setattr__(self, "box_centre_xy_m", (cx, cy))
        if self.depth_reference not in ("centre", "upper_face"):
            raise ProblemError(
                "volume.depth_reference must be 'centre' or 'upper_face', "
                f"got {self.depth_reference!r}"
            )
        verts = tuple(_point3(v, f"volume.vertices_m[{k}]") for k, v in enumerate(self.vertices_m))
        extra = tuple(
            _point3(v, f"volume.extra_points_m[{k}]") for k, v in enumerate(self.extra_points_m)
        )
        object.__setattr__(self, "vertices_m", verts)
        object.__setattr__(self, "extra_points_m", extra)
        n = self.grid_per_edge
        if isinstance(n, bool) or not isinstance(n, int) or n < 0 or n == 1 or n > 50:
            raise ProblemError(f"volume.grid_per_edge must be 0 or an integer 2..50, got {n!r}")
        if self.box_size_m is None and not verts and not extra:
            raise ProblemError("volume: give box_size_m, vertices_m or extra_points_m (none given)")

    def moving_vertices_m(self) -> FloatArray:
        """(K_move, 3) vertices relative to (0, 0, −H): they move down with H."""
        rows: list[tuple[float, float, float]] = []
        if self.box_size_m is not None:
            hx, hy, hz = (0.5 * s + self.margin_m for s in self.box_size_m)
            cx, cy = self.box_centre_xy_m
            cz = -hz if self.depth_reference == "upper_face" else 0.0
            steps = (
                (1.0, -1.0) if self.grid_per_edge == 0 else np.linspace(1, -1, self.grid_per_edge)
            )
            for sz in steps:
                for sy in steps[::-1]:
                    for sx in steps[::-1]:
                        rows.append((cx + sx * hx, cy + sy * hy, cz + sz * hz))
        rows.extend(self.vertices_m)
        return np.asarray(rows, dtype=np.float64).reshape(-1, 3)

    def fixed_points_m(self) -> FloatArray:
        """(K_fix, 3) points in B that do not move with H."""
        return np.asarray(self.extra_points_m, dtype=np.float64).reshape(-1, 3)

    @property
    def n_vertices(self) -> int:
        return int(self.moving_vertices_m().shape[0] + len(self.extra_points_m))


def _interval(value: Any, where: str) -> tuple[float, float]:
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) != 2:
        raise ProblemError(f"{where} must be [low, high] in metres, got {value!r}")
    lo, hi = value
    for c in (lo, hi):
        if isinstance(c, bool) or not isinstance(c, int | float) or not math.isfinite(c):
            raise ProblemError(f"{where} must hold finite numbers (metres), got {value!r}")
    if not 0.0 < lo <= hi:
        raise ProblemError(f"{where} must satisfy 0 < low <= high (metres), got {value!r}")
    return (float(lo), float(hi))


@dataclass(frozen=True, slots=True)
class DesignBounds:
    """Bounds (low, high) in metres of the design variables; thesis Table 4.2 by default."""

    L_m: tuple[float, float] = (0.05, 0.2)
    l_m: tuple[float, float] = (0.05, 0.3)
    Rbar_m: tuple[float, float] = (0.03, 0.05)
    H_m: tuple[float, float] = (0.19, 0.29)

    def __post_init__(self) -> None:
        for name in PARAMS:
            object.__setattr__(self, name, _interval(getattr(self, name), f"bounds.{name}"))
        if self.l_m[1] <= self.L_m[0]:
            raise ProblemError(
                f"bounds: L < l is impossible with L_m {self.L_m} and l_m {self.l_m}"
            )

    def as_list(self) -> list[tuple[float, float]]:
        return [self.L_m, self.l_m, self.Rbar_m, self.H_m]


@dataclass(frozen=True, slots=True)
class DesignProblem:
    """The synthesis problem of thesis §4.1: W, the bounds of (L, l, R̄, H) and C (m⁴)."""

    volume: WantedVolume
    bounds: DesignBounds = field(default_factory=DesignBounds)
    penalty_m4: float = DEFAULT_PENALTY_M4
    name: str = "custom"

    def __post_init__(self) -> None:
        c = self.penalty_m4
        if isinstance(c, bool) or not isinstance(c, int | float) or not math.isfinite(c) or c <= 0:
            raise ProblemError(f"penalty_m4 must be a finite number > 0 (m⁴), got {c!r}")
        object.__setattr__(self, "penalty_m4", float(c))
        if not isinstance(self.name, str):
            raise ProblemError(f"name must be a string, got {self.name!r}")


@dataclass(frozen=True, slots=True)
class Design:
    """A candidate I_H = (L, l, R̄, H), metres; H is W's depth below the base."""

    L_m: float
    l_m: float
    Rbar_m: float
    H_m: float

    def as_array(self) -> FloatArray:
        return np.array([self.L_m, self.l_m, self.Rbar_m, self.H_m], dtype=np.float64)

    def to_geometry(self, R_m: float) -> Geometry:
        """The arm for base radius R (so r = R − R̄); raises GeometryError if r <= 0."""
        r_m = R_m - self.Rbar_m
        if r_m <= 0.0:
            raise GeometryError(
                f"base radius R_m={R_m} must exceed R̄={self.Rbar_m:.5f} m (r = R − R̄ > 0)"
            )
        return Geometry(L_m=self.L_m, l_m=self.l_m, R_m=R_m, r_m=r_m)


THESIS_DESIGN = Design(L_m=0.1558, l_m=0.2430, Rbar_m=0.04637, H_m=0.1903)
"""Thesis Table 4.3 (its R̄ is printed 0.4637 there; 0.04637 m is meant, R − r)."""


def thesis_problem(depth_reference: DepthReference = "centre") -> DesignProblem:
    """Thesis §4.1: the 20 cm cube grown by 1 cm a side (22 cm) on the z-axis at depth H,
    plus the compact point (0, 0, −0.075) m; bounds of Table 4.2; C = 1000 m⁴."""
    return DesignProblem(
        volume=WantedVolume(
            box_size_m=(0.20, 0.20, 0.20),
            margin_m=0.01,
            depth_reference=depth_reference,
            extra_points_m=((0.0, 0.0, -0.075),),
        ),
        bounds=DesignBounds(),
        penalty_m4=DEFAULT_PENALTY_M4,
        name="thesis" if depth_reference == "centre" else "thesis-upper-face",
    )


# --------------------------------------------------------------------------- TOML


def problem_to_mapping(problem: DesignProblem) -> dict[str, Any]:
    """Plain mapping (the TOML layout, see ``problem_from_mapping``)."""
    v = problem.volume
    vol: dict[str, Any] = {} if v.box_size_m is None else {"box_size_m": list(v.box_size_m)}
    vol |= {
        "margin_m": v.margin_m,
        "box_centre_xy_m": list(v.box_centre_xy_m),
        "depth_reference": v.depth_reference,
        "vertices_m": [list(p) for p in v.vertices_m],
        "extra_points_m": [list(p) for p in v.extra_points_m],
        "grid_per_edge": v.grid_per_edge,
    }
    b = problem.bounds
    return {
        "name": problem.name,
        "penalty_m4": problem.penalty_m4,
        "volume": vol,
        "bounds": {name: list(getattr(b, name)) for name in PARAMS},
    }


def problem_from_mapping(data: Mapping[str, Any], *, where: str = "problem") -> DesignProblem:
    """Problem from a mapping laid out as the TOML file::

    name = "my-arm"
    penalty_m4 = 1000.0            # C, optional
    [volume]
    box_size_m = [0.2, 0.2, 0.2]   # optional if vertices_m / extra_points_m given
    margin_m = 0.01
    box_centre_xy_m = [0.0, 0.0]
    depth_reference = "centre"     # or "upper_face": what H measures
    vertices_m = []                # relative to (0, 0, -H)
    extra_points_m = [[0.0, 0.0, -0.075]]   # fixed, base frame
        grid_per_edge = 0              # n >= 2: an n*n*n grid of the box instead of corners
    [bounds]                       # optional; thesis Table 4.2 by default
    L_m = [0.05, 0.2]
    l_m = [0.05, 0.3]
    Rbar_m = [0.03, 0.05]
    H_m = [0.19, 0.29]
    """
    try:
        unknown = sorted(set(data) - {"name", "penalty_m4", "volume", "bounds"})
        if unknown:
            raise ProblemError(f"unknown key(s) {', '.join(unknown)}")
        vol = data.get("volume")
        if not isinstance(vol, Mapping):
            raise ProblemError("[volume] table missing")
        vkeys = {
            "box_size_m",
            "margin_m",
            "box_centre_xy_m",
            "depth_reference",
            "vertices_m",
            "extra_points_m",
            "grid_per_edge",
        }
        unknown = sorted(set(vol) - vkeys)
        if unknown:
            raise ProblemError(f"[volume]: unknown key(s) {', '.join(unknown)}")
        volume = WantedVolume(
            box_size_m=vol.get("box_size_m"),
            margin_m=vol.get("margin_m", 0.0),
            box_centre_xy_m=tuple(vol.get("box_centre_xy_m", (0.0, 0.0))),
            depth_reference=vol.get("depth_reference", "centre"),
            vertices_m=tuple(vol.get("vertices_m", ())),
            extra_points_m=tuple(vol.get("extra_points_m", ())),
            grid_per_edge=vol.get("grid_per_edge", 0),
        )
        bnd = data.get("bounds", {})
        if not isinstance(bnd, Mapping):
            raise ProblemError("[bounds] must be a table")
        unknown = sorted(set(bnd) - set(PARAMS))
        if unknown:
            raise ProblemError(f"[bounds]: unknown key(s) {', '.join(unknown)}")
        bounds = DesignBounds(**{k: bnd[k] for k in PARAMS if k in bnd})
        return DesignProblem(
            volume=volume,
            bounds=bounds,
            penalty_m4=data.get("penalty_m4", DEFAULT_PENALTY_M4),
            name=data.get("name", "custom"),
        )
    except ProblemError as exc:
        raise ProblemError(f"{where}: {exc}") from exc
    except TypeError as exc:  # e.g. a number where a list was expected
        raise ProblemError(f"{where}: malformed value ({exc})") from exc


def _toml_value(v: Any) -> str:
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # a JSON string is a TOML basic string
    if isinstance(v, float | int) and not isinstance(v, bool):
        return repr(v)  # shortest text that reads back to the same float
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(e) for e in v) + "]"
    raise ProblemError(f"cannot write {v!r} to TOML")


def problem_to_toml(problem: DesignProblem) -> str:
    """TOML text that ``load_problem`` reads back to an equal problem."""
    m = problem_to_mapping(problem)
    lines = [f"name = {_toml_value(m['name'])}", f"penalty_m4 = {_toml_value(m['penalty_m4'])}"]
    for table in ("volume", "bounds"):
        lines += ["", f"[{table}]"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in m[table].items()]
    return "\n".join(lines) + "\n"


def load_problem(path: str | Path) -> DesignProblem:
    """Problem from a TOML file (layout in ``problem_from_mapping``)."""
    data = read_toml(path, "problem file", lambda where, why: ProblemError(f"{where}: {why}"))
    return problem_from_mapping(data, where=str(Path(path)))
