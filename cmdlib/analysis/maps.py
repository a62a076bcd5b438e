"""Known environments for navigation (Section VI): polygon maps as plain JSON, and the robot's footprint.

A map file is one JSON object::

    {
      "name": "doorway",
      "description": "two rooms joined by a doorway narrower than the robot",
      "boundary": [[0, 0], [5, 0], [5, 3], [0, 3]],
      "obstacles": [{"name": "wall south", "polygon": [[2.45, 0], [2.55, 0], [2.55, 1.4], [2.45, 1.4]]}, ...],
      "start": [0.6, 0.6, 0.0],
      "goal": [4.4, 0.6, 0.0],
      "robot": {"wheel_spacing": 0.21, "wheel_width": 0.03, "depth": 0.10},
      "clearance": 0.04
    }

in metres and radians (the controller's world frame); ``boundary`` (the outline of the free
space), ``robot`` (``wheel_spacing``, ``wheel_width`` and ``depth``, or ``length`` and ``depth``)
and ``clearance`` are optional; obstacles are simple polygons. :func:`load_map` /
:func:`parse_map` raise :class:`MapError` (a ``ValueError``) naming the field for anything else.
The robot's :class:`Footprint` is a rectangle: its length along the wheel axis (body x) spans
the outer wheels of Table I plus a wheel width, its depth lies along the balancing direction
(body y); the paper gives neither the wheel width nor the depth (:data:`DEFAULT_WHEEL_WIDTH`,
:data:`DEFAULT_DEPTH` are assumptions).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cmdlib.params import TABLE_I

__all__ = ["MapError", "Footprint", "NavigationMap", "parse_map", "load_map", "DEFAULT_WHEEL_WIDTH",
           "DEFAULT_DEPTH", "DEFAULT_CLEARANCE", "MAP_KEYS"]

#: Width of one Mecanum wheel, m (not in the paper: an assumption of this workbench).
DEFAULT_WHEEL_WIDTH = 0.03
#: Depth of the body along the balancing direction, lean included, m (an assumption).
DEFAULT_DEPTH = 0.10
#: Default planning clearance kept between the footprint and every obstacle, m.
DEFAULT_CLEARANCE = 0.04
#: The keys a map file may have.
MAP_KEYS = ("name", "description", "boundary", "obstacles", "start", "goal", "robot", "clearance")
_ROBOT_KEYS = ("wheel_spacing", "wheel_width", "length", "depth")


class MapError(ValueError):
    """A map that cannot be used: the message names the field and what is wrong."""


@dataclass(frozen=True)
class Footprint:
    """The rectangle the robot covers on the ground, centred on ``(x, y)``, m."""

    length: float        # along the body x axis (the wheel axis)
    depth: float         # along the body y axis (the balancing direction)

    @classmethod
    def from_robot(cls, wheel_spacing: float | None = None, wheel_width: float = DEFAULT_WHEEL_WIDTH,
                   depth: float = DEFAULT_DEPTH) -> Footprint:
        """The footprint of wheels ``wheel_spacing`` apart (default Table I: ``2 max|l_i|``) plus one wheel width."""
        spacing = 2.0 * max(abs(v) for v in TABLE_I.l) if wheel_spacing is None else wheel_spacing
        return cls(length=float(spacing) + float(wheel_width), depth=float(depth))

    @property
    def circumradius(self) -> float:
        """Half the diagonal: the clearance needed to turn on the spot, m."""
        return 0.5 * math.hypot(self.length, self.depth)

    def corners(self, poses: Any) -> np.ndarray:
        """The four corners (n, 4, 2), counter-clockwise, of the footprint at each pose ``(x, y, phi)``
        of ``poses`` (n, 3) or (3,)."""
        P = np.atleast_2d(np.asarray(poses, dtype=float))
        a, b = 0.5 * self.length, 0.5 * self.depth
        local = np.array([[a, b], [-a, b], [-a, -b], [a, -b]])
        c, s = np.cos(P[:, 2]), np.sin(P[:, 2])
        wx = c[:, None] * local[None, :, 0] - s[:, None] * local[None, :, 1]
        wy = s[:, None] * local[None, :, 0] + c[:, None] * local[None, :, 1]
        return np.stack([P[:, :1] + wx, P[:, 1:2] + wy], axis=-1)

    def polygons(self, poses: Any) -> np.ndarray:
        """The footprint at each pose as shapely polygons, shape (n,)."""
        import shapely

        return shapely.polygons(self.corners(poses))

    def swept(self, poses_a: Any, poses_b: Any) -> np.ndarray:
        """Convex hull of the footprints at ``poses_a[i]`` and ``poses_b[i]``, shape (n,): exactly the area
        swept by a translation at a constant heading, and for nearby poses up to the bulge of a rotation."""
        import shapely

        pts = np.concatenate([self.corners(poses_a), self.corners(poses_b)], axis=1)
        return shapely.convex_hull(shapely.multipoints(pts))


@dataclass(frozen=True, eq=False)
class NavigationMap:
    """A checked map (build it with :func:`parse_map` or :func:`load_map`)."""

    name: str
    description: str
    boundary: np.ndarray | None     # (m, 2) outline of the free space
    obstacles: tuple                # (name, (m, 2) ring) per obstacle
    start: np.ndarray               # (3,) pose (x, y, phi)
    goal: np.ndarray
    footprint: Footprint
    clearance: float                # kept by the planner between footprint and obstacles, m

    def obstacle_shapes(self) -> list:
        """``(name, shapely geometry)`` of every obstacle; the outside of the boundary is ``"outside"``."""
        import shapely

        shapes = [(name, shapely.Polygon(ring)) for name, ring in self.obstacles]
        if self.boundary is not None:
            inner = shapely.Polygon(self.boundary)
            xmin, ymin, xmax, ymax = inner.bounds
            pad = max(xmax - xmin, ymax - ymin) + 1.0
            shapes.append(("outside", shapely.box(xmin - pad, ymin - pad, xmax + pad, ymax + pad).difference(inner)))
        return shapes

    def obstacle_union(self):
        """All obstacles (and the outside of the boundary) as one prepared shapely geometry."""
        import shapely

        union = shapely.unary_union([g for _, g in self.obstacle_shapes()])
        shapely.prepare(union)
        return union

    def bounds(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` of the boundary (or of the obstacles, start and goal)."""
        if self.boundary is not None:
            pts = self.boundary
        else:
            pts = np.vstack([r for _, r in self.obstacles] + [self.start[None, :2], self.goal[None, :2]])
        return (float(pts[:, 0].min()), float(pts[:, 1].min()), float(pts[:, 0].max()), float(pts[:, 1].max()))

    def to_dict(self) -> dict:
        """The map as the plain data of its file."""
        out = {"name": self.name, "description": self.description}
        if self.boundary is not None:
            out["boundary"] = self.boundary.tolist()
        out["obstacles"] = [{"name": n, "polygon": r.tolist()} for n, r in self.obstacles]
        out.update(start=self.start.tolist(), goal=self.goal.tolist(),
                   robot={"length": self.footprint.length, "depth": self.footprint.depth}, clearance=self.clearance)
        return out


# --------------------------------------------------------------------------- parsing
def _number(field: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MapError(f"{field} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise MapError(f"{field} must be finite, got {value!r}")
    return float(value)


def _ring(field: str, value: Any) -> np.ndarray:
    """A polygon ring: at least three distinct [x, y] points, simple (no self-intersection)."""
    import shapely
    from shapely.validation import explain_validity

    if not isinstance(value, Sequence) or isinstance(value, str):
        raise MapError(f"{field} must be a list of [x, y] points, got {value!r}")
    pts = []
    for i, p in enumerate(value):
        if not isinstance(p, Sequence) or isinstance(p, str) or len(p) != 2:
            raise MapError(f"{field}[{i}] must be a point [x, y], got {p!r}")
        pts.append((_number(f"{field}[{i}][0]", p[0]), _number(f"{field}[{i}][1]", p[1])))
    if len(pts) > 1 and pts[0] == pts[-1]:
        pts = pts[:-1]
    if len(set(pts)) < 3:
        raise MapError(f"{field} needs at least 3 distinct points, got {len(set(pts))}")
    poly = shapely.Polygon(pts)
    if not poly.is_valid:
        raise MapError(f"{field} is not a simple polygon: {explain_validity(poly)}")
    if poly.area <= 0:
        raise MapError(f"{field} has zero area")
    return np.array(pts)


def _pose(field: str, value: Any) -> np.ndarray:
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) != 3:
        raise MapError(f"{field} must be a pose [x, y, phi], got {value!r}")
    return np.array([_number(f"{field}[{i}]", v) for i, v in enumerate(value)])


def _footprint(value: Any) -> Footprint:
    if value is None:
        return Footprint.from_robot()
    if not isinstance(value, Mapping):
        raise MapError(f"robot must be an object with {', '.join(_ROBOT_KEYS)}, got {value!r}")
    unknown = sorted(set(value) - set(_ROBOT_KEYS))
    if unknown:
        raise MapError(f"robot has unknown keys {unknown}; allowed: {', '.join(_ROBOT_KEYS)}")
    kw = {k: _number(f"robot.{k}", value[k]) for k in _ROBOT_KEYS if k in value}
    for k, v in kw.items():
        if v <= 0:
            raise MapError(f"robot.{k} must be > 0, got {v!r}")
    if "length" in kw:
        if {"wheel_spacing", "wheel_width"} & set(kw):
            raise MapError("robot: give either length or wheel_spacing and wheel_width, not both")
        return Footprint(length=kw["length"], depth=kw.get("depth", DEFAULT_DEPTH))
    return Footprint.from_robot(**kw)


def _check_pose_free(nav: NavigationMap, which: str) -> None:
    """The pose's point and its footprint must lie in free space."""
    import shapely

    pose = getattr(nav, which)
    point = shapely.Point(pose[:2])
    foot = nav.footprint.polygons(pose)[0]
    for name, geom in nav.obstacle_shapes():
        where = "outside the boundary" if name == "outside" else f"inside obstacle {name!r}"
        if geom.covers(point):
            raise MapError(f"{which} ({pose[0]:g}, {pose[1]:g}) lies {where}")
        if geom.intersects(foot):
            raise MapError(f"the robot's footprint at the {which} pose ({pose[0]:g}, {pose[1]:g}, {pose[2]:g}) "
                           f"overlaps {'the boundary' if name == 'outside' else f'obstacle {name!r}'}")


def parse_map(data: Mapping) -> NavigationMap:
    """Check a map given as plain data (the decoded JSON object of the module docstring's format).

    Raises
    ------
    MapError
        Naming the field: an unknown or missing key, a malformed or self-intersecting polygon,
        a non-finite number, a start or goal inside an obstacle or outside the boundary, a
        footprint there that overlaps an obstacle, a negative clearance.
    """
    if not isinstance(data, Mapping):
        raise MapError(f"a map must be a JSON object, got {type(data).__name__}")
    unknown = sorted(set(data) - set(MAP_KEYS))
    if unknown:
        raise MapError(f"unknown map keys {unknown}; allowed: {', '.join(MAP_KEYS)}")
    for key in ("obstacles", "start", "goal"):
        if key not in data:
            raise MapError(f"the map has no {key!r}")
    obstacles = data["obstacles"]
    if not isinstance(obstacles, Sequence) or isinstance(obstacles, str):
        raise MapError(f"obstacles must be a list of {{'name', 'polygon'}} objects, got {obstacles!r}")
    rings = []
    for i, ob in enumerate(obstacles):
        if not isinstance(ob, Mapping) or "polygon" not in ob or set(ob) - {"name", "polygon"}:
            raise MapError(f"obstacles[{i}] must be an object with 'polygon' (and optionally 'name'), got {ob!r}")
        name = str(ob.get("name", f"obstacle {i}"))
        rings.append((name, _ring(f"obstacle {name!r} (obstacles[{i}].polygon)", ob["polygon"])))
    clearance = _number("clearance", data.get("clearance", DEFAULT_CLEARANCE))
    if clearance < 0:
        raise MapError(f"clearance must be >= 0, got {clearance!r}")
    nav = NavigationMap(
        name=str(data.get("name", "map")), description=str(data.get("description", "")),
        boundary=None if data.get("boundary") is None else _ring("boundary", data["boundary"]),
        obstacles=tuple(rings), start=_pose("start", data["start"]), goal=_pose("goal", data["goal"]),
        footprint=_footprint(data.get("robot")), clearance=clearance)
    _check_pose_free(nav, "start")
    _check_pose_free(nav, "goal")
    return nav


def load_map(path: str | Path) -> NavigationMap:
    """Read and check a map file (JSON, the module docstring's format).

    Raises
    ------
    MapError
        For a file that is not JSON (with the line and column) or any error of :func:`parse_map`.
    OSError
        For a file that cannot be read.
    """
    path = Path(path)
    text = path.read_text()
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MapError(f"{path} is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    try:
        return parse_map(data)
    except MapError as exc:
        raise MapError(f"{path.name}: {exc}") from None
