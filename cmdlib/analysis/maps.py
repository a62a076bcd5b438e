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

in metres and radians (the controller's world frame). ``boundary`` is the outline of the free
space, or ``null`` for a map declared to have none (the free space is unbounded); a map that
omits it is refused, so a forgotten outline is not read as open space. ``robot`` (``wheel_spacing``,
``wheel_width`` and ``depth``, or ``length`` and ``depth``), ``clearance``, ``name`` and
``description`` are optional; obstacles are simple polygons and may overlap.

:func:`load_map` / :func:`parse_map` check a map before anything is planned and raise one
:class:`MapError` (a ``ValueError``) naming the field and a short excerpt of the value. A map is
bounded by what a floor plan can hold (the ``MAX_*`` limits below; the size and nesting are checked
before the JSON is decoded). The schema is checked in plain Python before numpy is imported, then
the geometry (simple polygons, free start and goal: shapely).

Free space has one definition, :meth:`NavigationMap.is_clear`, which the planner
(:mod:`cmdlib.analysis.planner`) and the check of a run's swept footprint
(:func:`cmdlib.analysis.navigation.footprint_clearance`) both use. The robot's :class:`Footprint`
is a rectangle: its length along the wheel axis (body x) spans the outer wheels of Table I plus a
wheel width, its depth lies along the balancing direction (body y); the paper gives neither
(:data:`DEFAULT_WHEEL_WIDTH`, :data:`DEFAULT_DEPTH` are assumptions).
"""

from __future__ import annotations

import json
import math
import re
import reprlib
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from itertools import accumulate
from pathlib import Path
from typing import Any

from cmdlib import lazy

# Reading a map and checking its schema needs none of them: a malformed map answers before they load.
np = lazy.module("numpy")
shapely = lazy.module("shapely")
params = lazy.module("cmdlib.params")

__all__ = ["MODES", "MapError", "Footprint", "NavigationMap", "parse_map", "load_map", "random_map", "DEFAULT_WHEEL_WIDTH",
           "DEFAULT_DEPTH", "DEFAULT_CLEARANCE", "CLEARANCE_RTOL", "MAP_KEYS", "MAX_FILE_BYTES", "MAX_NESTING",
           "MAX_OBSTACLES", "MAX_VERTICES", "MAX_TOTAL_VERTICES", "MAX_LENGTH", "MAX_HEADING", "MAX_NAME",
           "MAX_DESCRIPTION"]

#: Width of one Mecanum wheel, m (not in the paper: an assumption of this workbench).
DEFAULT_WHEEL_WIDTH = 0.03
#: Depth of the body along the balancing direction, lean included, m (an assumption).
DEFAULT_DEPTH = 0.10
#: Default planning clearance kept between the footprint and every obstacle, m.
DEFAULT_CLEARANCE = 0.04
#: Relative rounding allowance of the clearance test (:meth:`NavigationMap.is_clear`).
CLEARANCE_RTOL = 1e-9
#: Axes a robot may translate along, per planning mode (:mod:`cmdlib.analysis.planner`).
MODES = {"cmd": ("sideways", "forward"), "twip": ("forward",)}
#: The keys a map file may have.
MAP_KEYS = ("name", "description", "boundary", "obstacles", "start", "goal", "robot", "clearance")
_ROBOT_KEYS = ("wheel_spacing", "wheel_width", "length", "depth")

#: Largest map file, bytes (a 10,000-obstacle floor plan is about 1 MB).
MAX_FILE_BYTES = 16 * 2**20
#: Deepest nesting of ``[`` and ``{``: the format's own (map, obstacles, obstacle, polygon, point).
MAX_NESTING = 5
#: Most obstacles in one map.
MAX_OBSTACLES = 20_000
#: Most vertices of one polygon (an obstacle or the boundary).
MAX_VERTICES = 10_000
#: Most vertices of all polygons together.
MAX_TOTAL_VERTICES = 100_000
#: Largest magnitude of a coordinate, a robot dimension or the clearance, m (10 km: beyond any building).
MAX_LENGTH = 1e4
#: Largest magnitude of a start or goal heading, rad (one turn either way).
MAX_HEADING = 2.0 * math.pi
#: Longest map or obstacle name, characters.
MAX_NAME = 200
#: Longest description, characters.
MAX_DESCRIPTION = 10_000


class MapError(ValueError):
    """A map that cannot be used: the message names the field and what is wrong."""


_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxlist, _REPR.maxdict, _REPR.maxtuple = 2, 4, 3, 4
_REPR.maxstring, _REPR.maxother, _REPR.maxlong = 30, 30, 30


def _excerpt(value: Any, limit: int = 60) -> str:
    """A short ``repr`` of ``value`` (never the whole of a large list or string)."""
    text = _REPR.repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


@dataclass(frozen=True)
class Footprint:
    """The rectangle the robot covers on the ground, centred on ``(x, y)``, m."""

    length: float        # along the body x axis (the wheel axis)
    depth: float         # along the body y axis (the balancing direction)

    @classmethod
    def from_robot(cls, wheel_spacing: float | None = None, wheel_width: float = DEFAULT_WHEEL_WIDTH,
                   depth: float = DEFAULT_DEPTH) -> Footprint:
        """The footprint of wheels ``wheel_spacing`` apart (default Table I: ``2 max|l_i|``) plus one wheel width."""
        if wheel_spacing is None:
            wheel_spacing = 2.0 * max(abs(v) for v in params.TABLE_I.l)
        return cls(length=float(wheel_spacing) + float(wheel_width), depth=float(depth))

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
        return shapely.polygons(self.corners(poses))

    def swept(self, poses_a: Any, poses_b: Any) -> np.ndarray:
        """Convex hull of the footprints at ``poses_a[i]`` and ``poses_b[i]``, shape (n,): exactly the area
        swept by a translation at a constant heading, and for nearby poses up to the bulge of a rotation."""
        pts = np.concatenate([self.corners(poses_a), self.corners(poses_b)], axis=1)
        return shapely.convex_hull(shapely.linestrings(pts))     # the hull of the eight corners


@dataclass(frozen=True, eq=False)
class NavigationMap:
    """A checked map (build it with :func:`parse_map` or :func:`load_map`)."""

    name: str
    description: str
    boundary: np.ndarray | None     # (m, 2) outline of the free space; None: declared unbounded
    obstacles: tuple                # (name, (m, 2) ring) per obstacle
    start: np.ndarray               # (3,) pose (x, y, phi)
    goal: np.ndarray
    footprint: Footprint
    clearance: float                # kept by the planner between footprint and obstacles, m

    def obstacle_shapes(self) -> list:
        """``(name, shapely geometry)`` of every obstacle; the outside of the boundary is ``"outside"``."""
        return list(zip(self._names, self._geoms))

    @cached_property
    def _names(self) -> tuple:
        return tuple(name for name, _ in self.obstacles) + (() if self.boundary is None else ("outside",))

    @cached_property
    def _geoms(self) -> np.ndarray:
        shapes = [shapely.Polygon(ring) for _, ring in self.obstacles]
        if self.boundary is not None:
            inner = shapely.Polygon(self.boundary)
            xmin, ymin, xmax, ymax = inner.bounds
            pad = max(xmax - xmin, ymax - ymin) + 1.0
            shapes.append(shapely.box(xmin - pad, ymin - pad, xmax + pad, ymax + pad).difference(inner))
        return np.array(shapes, dtype=object)

    @cached_property
    def obstacle_index(self):
        """A shapely ``STRtree`` of the geometries of :meth:`obstacle_shapes`, in their order."""
        return shapely.STRtree(self._geoms)

    def is_clear(self, geoms: Any, clearance: float) -> np.ndarray:
        """(n,) bool: whether each shapely geometry of ``geoms`` (n,) keeps ``clearance`` (m) from every
        obstacle (and the outside of the boundary), the one definition of free space:
        ``obstacle_distance(geoms) > clearance * (1 - CLEARANCE_RTOL)``, so a shape touching an obstacle
        is never clear, not even with zero clearance (one ``dwithin`` query of :attr:`obstacle_index`)."""
        geoms = np.atleast_1d(np.asarray(geoms, dtype=object))
        clear = np.ones(len(geoms), dtype=bool)
        if len(self._geoms) and len(geoms):
            hit = self.obstacle_index.query(geoms, predicate="dwithin", distance=clearance * (1.0 - CLEARANCE_RTOL))
            clear[hit[0]] = False
        return clear

    def obstacle_distance(self, geoms: Any) -> np.ndarray:
        """Distance (m) from each shapely geometry of ``geoms`` (n,) to the nearest obstacle (or the
        outside of the boundary); 0 where it touches or overlaps one, ``inf`` on a map without any."""
        geoms = np.atleast_1d(np.asarray(geoms, dtype=object))
        out = np.full(len(geoms), np.inf)
        if len(self._geoms) and len(geoms):
            idx, dist = self.obstacle_index.query_nearest(geoms, return_distance=True, all_matches=False)
            out[idx[0]] = dist
        return out

    def bounds(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` of the boundary (or of the obstacles, start and goal)."""
        pts = self.boundary if self.boundary is not None else \
            np.vstack([r for _, r in self.obstacles] + [self.start[None, :2], self.goal[None, :2]])
        return (float(pts[:, 0].min()), float(pts[:, 1].min()), float(pts[:, 0].max()), float(pts[:, 1].max()))

    def to_dict(self) -> dict:
        """The map as the plain data of its file."""
        return {"name": self.name, "description": self.description,
                "boundary": None if self.boundary is None else self.boundary.tolist(),
                "obstacles": [{"name": n, "polygon": r.tolist()} for n, r in self.obstacles],
                "start": self.start.tolist(), "goal": self.goal.tolist(),
                "robot": {"length": self.footprint.length, "depth": self.footprint.depth},
                "clearance": self.clearance}


# --------------------------------------------------------------------------- the schema (plain Python)
def _number(field: str, value: Any, bound: float = MAX_LENGTH) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MapError(f"{field} must be a number, got {_excerpt(value)}")
    if not -bound <= value <= bound:          # also NaN, and integers too large for a float
        raise MapError(f"{field} must be a finite number within +-{bound:g}, got {_excerpt(value)}")
    return float(value)


def _text(field: str, value: Any, limit: int) -> str:
    if not isinstance(value, str):
        raise MapError(f"{field} must be a string, got {_excerpt(value)}")
    if len(value) > limit:
        raise MapError(f"{field} has {len(value)} characters, more than {limit}: {_excerpt(value)}")
    return value


def _list(field: str, value: Any, what: str) -> list:
    if not isinstance(value, (list, tuple)):
        raise MapError(f"{field} must be a list of {what}, got {_excerpt(value)}")
    return value


def _ring(field: str, value: Any) -> list:
    """A polygon ring as a list of (x, y) tuples: bounded, finite, at least three distinct points."""
    value = _list(field, value, "[x, y] points")
    if len(value) > MAX_VERTICES:
        raise MapError(f"{field} has {len(value)} points, more than {MAX_VERTICES}")
    pts = []
    for i, p in enumerate(value):
        if not isinstance(p, (list, tuple)) or len(p) != 2:
            raise MapError(f"{field}[{i}] must be a point [x, y], got {_excerpt(p)}")
        pts.append((_number(f"{field}[{i}][0]", p[0]), _number(f"{field}[{i}][1]", p[1])))
    if len(pts) > 1 and pts[0] == pts[-1]:
        pts = pts[:-1]
    if len(set(pts)) < 3:
        raise MapError(f"{field} needs at least 3 distinct points, got {len(set(pts))}")
    return pts


def _pose(field: str, value: Any) -> tuple:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise MapError(f"{field} must be a pose [x, y, phi], got {_excerpt(value)}")
    return (_number(f"{field}[0]", value[0]), _number(f"{field}[1]", value[1]),
            _number(f"{field}[2]", value[2], MAX_HEADING))


def _footprint(value: Any) -> Footprint:
    if value is None:
        return Footprint.from_robot()
    if not isinstance(value, Mapping):
        raise MapError(f"robot must be an object with {', '.join(_ROBOT_KEYS)}, got {_excerpt(value)}")
    unknown = sorted(set(value) - set(_ROBOT_KEYS))
    if unknown:
        raise MapError(f"robot has unknown keys {_excerpt(unknown)}; allowed: {', '.join(_ROBOT_KEYS)}")
    kw = {k: _number(f"robot.{k}", value[k]) for k in _ROBOT_KEYS if k in value}
    for k, v in kw.items():
        if v <= 0:
            raise MapError(f"robot.{k} must be > 0, got {v!r}")
    if "length" in kw:
        if {"wheel_spacing", "wheel_width"} & set(kw):
            raise MapError("robot: give either length or wheel_spacing and wheel_width, not both")
        return Footprint(length=kw["length"], depth=kw.get("depth", DEFAULT_DEPTH))
    return Footprint.from_robot(**kw)


def _schema(data: Any) -> dict:
    """The map's fields checked and converted to plain Python values (no geometry yet)."""
    if not isinstance(data, Mapping):
        raise MapError(f"a map must be a JSON object, got {type(data).__name__}")
    unknown = sorted(set(data) - set(MAP_KEYS))
    if unknown:
        raise MapError(f"unknown map keys {_excerpt(unknown)}; allowed: {', '.join(MAP_KEYS)}")
    for key in ("obstacles", "start", "goal"):
        if key not in data:
            raise MapError(f"the map has no {key!r}")
    if "boundary" not in data:
        raise MapError("the map has no 'boundary': give the outline of the free space, or \"boundary\": null "
                       "for a map without one")
    obstacles = _list("obstacles", data["obstacles"], "{'name', 'polygon'} objects")
    if len(obstacles) > MAX_OBSTACLES:
        raise MapError(f"obstacles has {len(obstacles)} entries, more than {MAX_OBSTACLES}")
    rings, total = [], 0
    for i, ob in enumerate(obstacles):
        if not isinstance(ob, Mapping) or "polygon" not in ob or set(ob) - {"name", "polygon"}:
            raise MapError(f"obstacles[{i}] must be an object with 'polygon' (and optionally 'name'), "
                           f"got {_excerpt(ob)}")
        name = _text(f"obstacles[{i}].name", ob.get("name", f"obstacle {i}"), MAX_NAME)
        rings.append((name, _ring(f"obstacle {_excerpt(name)} (obstacles[{i}].polygon)", ob["polygon"])))
        total += len(rings[-1][1])
        if total > MAX_TOTAL_VERTICES:
            raise MapError(f"the obstacles have more than {MAX_TOTAL_VERTICES} vertices in all "
                           f"(reached at obstacles[{i}])")
    clearance = _number("clearance", data.get("clearance", DEFAULT_CLEARANCE))
    if clearance < 0:
        raise MapError(f"clearance must be >= 0, got {clearance!r}")
    return {"name": _text("name", data.get("name", "map"), MAX_NAME),
            "description": _text("description", data.get("description", ""), MAX_DESCRIPTION),
            "boundary": None if data["boundary"] is None else _ring("boundary", data["boundary"]),
            "obstacles": rings, "start": _pose("start", data["start"]), "goal": _pose("goal", data["goal"]),
            "footprint": _footprint(data.get("robot")), "clearance": clearance}


# --------------------------------------------------------------------------- the geometry (shapely)
def _check_polygons(fields: dict) -> None:
    """Every ring is a simple polygon of positive area."""
    labels = [f"obstacle {_excerpt(name)} (obstacles[{i}].polygon)" for i, (name, _) in enumerate(fields["obstacles"])]
    rings = [ring for _, ring in fields["obstacles"]]
    if fields["boundary"] is not None:
        labels.append("boundary")
        rings.append(fields["boundary"])
    polys = np.array([shapely.Polygon(r) for r in rings], dtype=object)
    bad = np.nonzero(~shapely.is_valid(polys) | ~(shapely.area(polys) > 0))[0] if len(polys) else []
    if len(bad):
        k = int(bad[0])
        if not polys[k].is_valid:
            raise MapError(f"{labels[k]} is not a simple polygon: {shapely.is_valid_reason(polys[k])[:100]}")
        raise MapError(f"{labels[k]} has zero area")


def _check_pose_free(nav: NavigationMap, which: str) -> None:
    """The pose's point and its footprint must lie in free space."""
    pose = getattr(nav, which)
    names, geoms = nav._names, nav._geoms
    if not len(geoms):
        return
    covers = shapely.covers(geoms, shapely.Point(pose[:2]))
    overlaps = shapely.intersects(geoms, nav.footprint.polygons(pose)[0])
    bad = np.nonzero(covers | overlaps)[0]
    if len(bad):
        k = int(bad[0])
        outside = k == len(nav.obstacles)          # the last geometry, when there is a boundary
        if covers[k]:
            where = "outside the boundary" if outside else f"inside obstacle {_excerpt(names[k])}"
            raise MapError(f"{which} ({pose[0]:g}, {pose[1]:g}) lies {where}")
        raise MapError(f"the robot's footprint at the {which} pose ({pose[0]:g}, {pose[1]:g}, {pose[2]:g}) "
                       f"overlaps {'the boundary' if outside else f'obstacle {_excerpt(names[k])}'}")


def parse_map(data: Mapping) -> NavigationMap:
    """Check a map given as plain data (the decoded JSON object of the module docstring's format).

    Raises
    ------
    MapError
        Naming the field: an unknown or missing key (``boundary`` included), a value beyond the
        ``MAX_*`` limits, a malformed or self-intersecting polygon, a non-finite number, a start or
        goal (or the footprint there) not in free space, a negative clearance.
    """
    fields = _schema(data)
    _check_polygons(fields)
    nav = NavigationMap(
        name=fields["name"], description=fields["description"],
        boundary=None if fields["boundary"] is None else np.array(fields["boundary"]),
        obstacles=tuple((name, np.array(ring)) for name, ring in fields["obstacles"]),
        start=np.array(fields["start"]), goal=np.array(fields["goal"]), footprint=fields["footprint"],
        clearance=fields["clearance"])
    _check_pose_free(nav, "start")
    _check_pose_free(nav, "goal")
    return nav


_JSON_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"', re.DOTALL)
_NOT_BRACKET = bytes(sorted(set(range(256)) - set(b"[]{}")))
_DEPTH_STEP = [1 if c in b"[{" else -1 if c in b"]}" else 0 for c in range(256)]


def _nesting_depth(raw: bytes) -> int:
    """Deepest nesting of ``[`` and ``{`` outside JSON strings (a linear scan, no recursion)."""
    brackets = _JSON_STRING.sub(b"", raw).translate(None, _NOT_BRACKET)
    return max(accumulate(map(_DEPTH_STEP.__getitem__, brackets)), default=0)


def load_map(path: str | Path) -> NavigationMap:
    """Read and check a map file (JSON, the module docstring's format).

    Raises
    ------
    MapError
        For a file larger than :data:`MAX_FILE_BYTES`, nested deeper than :data:`MAX_NESTING` (both
        checked before decoding), not UTF-8 or not JSON (with the line and column), or any error of
        :func:`parse_map`; the message starts with the file name.
    OSError
        For a file that cannot be read.
    """
    path = Path(path)
    with open(path, "rb") as f:
        raw = f.read(MAX_FILE_BYTES + 1)
    try:
        if len(raw) > MAX_FILE_BYTES:
            raise MapError(f"the file is larger than {MAX_FILE_BYTES} bytes")
        depth = _nesting_depth(raw)
        if depth > MAX_NESTING:
            raise MapError(f"nesting {depth} levels deep, more than the {MAX_NESTING} of the map format "
                           "(map, obstacles, obstacle, polygon, point)")
        try:
            data = json.loads(raw.decode("utf-8"))
        except UnicodeDecodeError as exc:
            raise MapError(f"not UTF-8 text (byte {exc.start})") from None
        except json.JSONDecodeError as exc:
            raise MapError(f"not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
        except ValueError as exc:          # e.g. an integer literal longer than Python converts
            raise MapError(f"not a usable JSON document: {str(exc).split(':')[0][:80]}") from None
        return parse_map(data)
    except MapError as exc:
        raise MapError(f"{path.name}: {exc}") from None


def random_map(n_obstacles: int, *, seed: int = 0, spacing: float = 2.0) -> NavigationMap:
    """A seeded random floor: ``n_obstacles`` (MapError outside ``[0, MAX_OBSTACLES]``) rectangles of
    0.2-0.8 m sides at random headings, one per ``spacing**2`` m^2 of a square room, the start and goal
    in opposite corners (for :func:`cmdlib.analysis.planner.planning_benchmark`)."""
    if not 0 <= n_obstacles <= MAX_OBSTACLES:
        raise MapError(f"n_obstacles must be in [0, {MAX_OBSTACLES}], got {n_obstacles!r}")
    rng = np.random.default_rng(seed)
    side = round(spacing * math.sqrt(n_obstacles) + 2.0, 3)
    start, goal = np.array([0.5, 0.5]), np.array([side - 0.5, side - 0.5])
    obstacles = []
    while len(obstacles) < n_obstacles:
        c = rng.uniform(0.0, side, 2)
        half = rng.uniform(0.1, 0.4, 2)
        t = rng.uniform(0.0, math.pi)
        if min(np.hypot(*(c - start)), np.hypot(*(c - goal))) < 1.0 + np.hypot(*half):
            continue
        R = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
        ring = c + (np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * half) @ R.T
        obstacles.append({"name": f"box {len(obstacles)}", "polygon": np.round(ring, 3).tolist()})
    return parse_map({"name": f"random {n_obstacles} (seed {seed})",
                      "description": f"{n_obstacles} random rectangles, seed {seed}",
                      "boundary": [[0.0, 0.0], [side, 0.0], [side, side], [0.0, side]], "obstacles": obstacles,
                      "start": [*start, 0.0], "goal": [*goal, 0.0]})
