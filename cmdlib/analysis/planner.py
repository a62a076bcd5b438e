r"""A waypoint planner for a known map (Section VI): a few poses ``(x, y, phi)`` for the MPC.

:func:`plan_path` searches a visibility graph on a :class:`~cmdlib.analysis.maps.NavigationMap`
(nodes where the robot can turn on the spot and at each doorway, :func:`planner_nodes`) for the
fastest sequence of two primitives the MPC tracks as single-axis steps of the body frame: a
**move** along one body axis at a constant heading, *sideways* (the wheel axis, body x) or
*forward* (body y, heading = direction - pi/2), whose swept footprint keeps the clearance, and a
**turn** on the spot (:func:`turn_is_free`). A TWIP-style plan (``mode="twip"``) has forward
moves only. Headings are planned modulo pi (the footprint is symmetric under a half turn);
walls must be separate polygons for their gaps to be searched. Chapter: ``07_navigation``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from cmdlib.analysis.maps import MapError, NavigationMap
from cmdlib.controller import paper_settings

__all__ = ["MODES", "AXIS_HEADING_OFFSET", "NoPathError", "PlannerCosts", "PlanStep", "Plan", "plan_path",
           "planner_nodes", "turn_is_free"]

#: Axes a robot may translate along, per mode.
MODES = {"cmd": ("sideways", "forward"), "twip": ("forward",)}
#: heading = direction of travel + offset: sideways moves along body x, forward along body y.
AXIS_HEADING_OFFSET = {"sideways": 0.0, "forward": -0.5 * math.pi}
#: Largest angle between two footprints of a swept turn, rad.
_TURN_STEP = math.radians(2.0)
#: Doorway nodes are searched up to this far from the gap, m.
_MAX_EXTEND = 2.0
_EXTEND_STEP = 0.01


class NoPathError(MapError):
    """The planner found no collision-free path from the start to the goal."""


@dataclass(frozen=True)
class PlannerCosts:
    """Estimated time of the primitives (the planner's cost), s: a move of length L along ``axis``
    costs ``start_<axis> + L / speed_<axis>``, a turn ``|angle| / yaw_rate``. :meth:`default` uses
    the soft limits of (37); :func:`cmdlib.analysis.navigation.calibrated_costs` the controller's
    step responses.
    """

    speed_sideways: float
    speed_forward: float
    start_sideways: float
    start_forward: float
    yaw_rate: float

    def move(self, axis: str, length: float) -> float:
        """Estimated time of a move, s."""
        if axis == "sideways":
            return self.start_sideways + length / self.speed_sideways
        return self.start_forward + length / self.speed_forward

    def turn(self, angle: float) -> float:
        """Estimated time of a turn on the spot, s."""
        return abs(angle) / self.yaw_rate

    @classmethod
    def default(cls, stop_time: float = 0.5) -> PlannerCosts:
        """Costs at the soft speed limits of :func:`cmdlib.controller.paper_settings`, plus ``stop_time`` per move."""
        lim = paper_settings().limits
        return cls(speed_sideways=lim.v_x, speed_forward=lim.v_y, start_sideways=stop_time, start_forward=stop_time,
                   yaw_rate=lim.phi_dot)


@dataclass(frozen=True)
class PlanStep:
    """One primitive of a plan."""

    kind: str              # "move" or "turn"
    start: tuple           # pose (x, y, phi) before
    end: tuple             # ... and after
    axis: str | None       # "sideways" or "forward" for a move, None for a turn
    amount: float          # length of a move (m), signed angle of a turn (rad)
    time: float            # estimated time (PlannerCosts), s


@dataclass(frozen=True, eq=False)
class Plan:
    """A planned path: waypoints and the primitives between them."""

    mode: str                  # "cmd" or "twip"
    waypoints: np.ndarray      # (n, 3): the start pose, then the pose at the end of each step
    steps: tuple               # PlanStep
    estimated_time: float      # sum of the steps' times, s
    n_nodes: int               # size of the searched graph
    n_edges: int

    @property
    def length(self) -> float:
        """Total length of the moves, m."""
        return float(sum(s.amount for s in self.steps if s.kind == "move"))

    @property
    def total_turn(self) -> float:
        """Total angle turned, rad."""
        return float(sum(abs(s.amount) for s in self.steps if s.kind == "turn"))

    def rows(self) -> list[dict]:
        """The steps as table rows (for :func:`cmdlib.report.markdown_table`)."""
        return [{"step": i + 1, "primitive": s.kind if s.axis is None else f"move {s.axis}",
                 "to (x, y, phi)": f"({s.end[0]:.3f}, {s.end[1]:.3f}, {s.end[2]:.3f})",
                 "amount": round(s.amount, 4), "estimated time (s)": round(s.time, 3)}
                for i, s in enumerate(self.steps)]

    def to_dict(self) -> dict:
        """JSON-able plan (waypoints and steps)."""
        return {"mode": self.mode, "waypoints": self.waypoints.tolist(), "estimated_time": self.estimated_time,
                "length": self.length, "total_turn": self.total_turn, "n_nodes": self.n_nodes,
                "n_edges": self.n_edges,
                "steps": [{"kind": s.kind, "start": list(s.start), "end": list(s.end), "axis": s.axis,
                           "amount": s.amount, "time": s.time} for s in self.steps]}


# --------------------------------------------------------------------------- nodes
def _doorway_nodes(shapes: list, union: Any, nav: NavigationMap, r_turn: float) -> list:
    """Points on the line through each narrow gap where turning clearance is first reached."""
    import shapely

    need = nav.footprint.depth + 2.0 * nav.clearance
    out = []
    s = np.arange(_EXTEND_STEP, _MAX_EXTEND, _EXTEND_STEP)
    for i in range(len(shapes)):
        for j in range(i + 1, len(shapes)):
            gi, gj = shapes[i][1], shapes[j][1]
            if not need <= gi.distance(gj) < 2.0 * r_turn:
                continue
            p, q = np.asarray(shapely.shortest_line(gi, gj).coords)
            c, t = 0.5 * (p + q), (q - p) / np.linalg.norm(q - p)
            n = np.array([-t[1], t[0]])
            for sign in (1.0, -1.0):
                cand = c + sign * s[:, None] * n
                dist = shapely.distance(shapely.points(cand), union)
                ok = np.nonzero(dist >= r_turn)[0]
                if ok.size and np.all(dist[:ok[0]] > 0):
                    out.append(cand[ok[0]])
    return out


def planner_nodes(nav: NavigationMap) -> np.ndarray:
    """The turning nodes (n, 2) of the graph, without the start and goal: the vertices of the obstacles
    inflated (mitred) by the footprint's circumradius plus the clearance, and the two points where the
    line through each doorway (a gap narrower than that, wider than the footprint's depth) first
    reaches that distance; every node keeps it to every obstacle."""
    import shapely

    shapes = nav.obstacle_shapes()
    union = nav.obstacle_union()
    r_turn = nav.footprint.circumradius + nav.clearance
    pts = [shapely.get_coordinates(shapely.boundary(g.buffer(r_turn * (1 + 1e-6), join_style="mitre",
                                                             mitre_limit=2.0)))
           for _, g in shapes]
    pts.append(np.reshape(_doorway_nodes(shapes, union, nav, r_turn), (-1, 2)))
    P = np.unique(np.round(np.vstack(pts), 9), axis=0)
    keep = shapely.distance(shapely.points(P), union) >= r_turn * (1 - 1e-9)
    xmin, ymin, xmax, ymax = nav.bounds()
    keep &= (P[:, 0] >= xmin) & (P[:, 0] <= xmax) & (P[:, 1] >= ymin) & (P[:, 1] <= ymax)
    return P[keep]


def turn_is_free(nav: NavigationMap, xy: Any, phi_from: float, delta: float, union: Any = None) -> bool:
    """Whether turning on the spot at ``xy`` from ``phi_from`` by ``delta`` keeps the clearance.

    The footprint is swept through the turn in steps of at most 2 degrees (the hulls of
    consecutive footprints; the arcs of the corners bulge out by less than 0.1 mm between them).
    """
    import shapely

    union = nav.obstacle_union() if union is None else union
    n = max(1, int(math.ceil(abs(delta) / _TURN_STEP)))
    phis = phi_from + delta * np.linspace(0.0, 1.0, n + 1)
    poses = np.column_stack([np.full(n + 1, xy[0]), np.full(n + 1, xy[1]), phis])
    hulls = nav.footprint.swept(poses[:-1], poses[1:])
    return bool(np.min(shapely.distance(hulls, union)) >= nav.clearance * (1 - 1e-9))


# --------------------------------------------------------------------------- graph
def _heading_key(phi: float) -> float:
    return round(float(phi) % math.pi, 9) % round(math.pi, 9)


def _move_edges(nav: NavigationMap, P: np.ndarray, axes: tuple, union: Any, costs: PlannerCosts) -> list:
    """``(i, j, axis, heading key, length, cost)`` of every free move between nodes ``P``."""
    import shapely

    i, j = np.triu_indices(len(P), k=1)
    d = P[j] - P[i]
    length = np.hypot(d[:, 0], d[:, 1])
    theta = np.arctan2(d[:, 1], d[:, 0])
    edges = []
    for axis in axes:
        phi = theta + AXIS_HEADING_OFFSET[axis]
        a = np.column_stack([P[i], phi])
        b = np.column_stack([P[j], phi])
        dist = shapely.distance(nav.footprint.swept(a, b), union)
        for k in np.nonzero((dist >= nav.clearance * (1 - 1e-9)) & (length > 1e-9))[0]:
            edges.append((int(i[k]), int(j[k]), axis, _heading_key(phi[k]), float(length[k]),
                          costs.move(axis, float(length[k]))))
    return edges


def _turn_edges(nav, P, headings: dict, free_turn: np.ndarray, union, costs) -> list:
    """``(node, key_a, key_b, delta, cost)`` linking each node's headings around the circle."""
    out = []
    for u, keys in headings.items():
        ks = sorted(keys)
        if len(ks) < 2:
            continue
        pairs = list(zip(ks[:-1], ks[1:])) + [(ks[-1], ks[0])]
        for a, b in pairs:
            delta = (b - a) % math.pi
            if free_turn[u] or turn_is_free(nav, P[u], a, delta, union):
                out.append((u, a, b, delta, costs.turn(delta)))
    return out


def _graph(nav: NavigationMap, P: np.ndarray, axes: tuple, costs: PlannerCosts, union: Any):
    """The networkx graph of poses ``(node, heading key)`` (module docstring)."""
    import networkx as nx
    import shapely

    G = nx.Graph()
    headings: dict = {u: set() for u in range(len(P))}
    headings[0].add(_heading_key(nav.start[2]))
    headings[1].add(_heading_key(nav.goal[2]))
    for i, j, axis, key, length, cost in _move_edges(nav, P, axes, union, costs):
        G.add_edge((i, key), (j, key), weight=cost, kind="move", axis=axis, length=length)
        headings[i].add(key)
        headings[j].add(key)
    free_turn = shapely.distance(shapely.points(P), union) >= (nav.footprint.circumradius + nav.clearance) * (1 - 1e-9)
    for u, a, b, delta, cost in _turn_edges(nav, P, headings, free_turn, union, costs):
        old = G.get_edge_data((u, a), (u, b))
        if old is None or old["weight"] > cost:
            G.add_edge((u, a), (u, b), weight=cost, kind="turn", frm=a, delta=delta)
    return G


def _steps(nav: NavigationMap, P: np.ndarray, G, path: list) -> list:
    """The primitives along a graph path, headings unwrapped from the start heading."""
    steps = []
    phi = float(nav.start[2])
    for (u, a), (v, b) in zip(path[:-1], path[1:]):
        e = G.get_edge_data((u, a), (v, b))
        start = (float(P[u][0]), float(P[u][1]), phi)
        if e["kind"] == "turn":
            delta = e["delta"] if e["frm"] == a else -e["delta"]     # the direction that was checked
            phi += delta
            if steps and steps[-1].kind == "turn":
                prev = steps.pop()
                start, delta = prev.start, prev.amount + delta
            steps.append(PlanStep("turn", start, (start[0], start[1], phi), None, delta, 0.0))
            continue
        end = (float(P[v][0]), float(P[v][1]), phi)
        if steps and steps[-1].kind == "move" and steps[-1].axis == e["axis"] and _collinear(steps[-1], end):
            prev = steps.pop()
            start = prev.start
        length = math.hypot(end[0] - start[0], end[1] - start[1])
        steps.append(PlanStep("move", start, end, e["axis"], length, 0.0))
    return [s for s in steps if not (s.kind == "turn" and abs(s.amount) < 1e-12)]


def _collinear(prev: PlanStep, end: tuple) -> bool:
    d1 = np.subtract(prev.end[:2], prev.start[:2])
    d2 = np.subtract(end[:2], prev.end[:2])
    return abs(d1[0] * d2[1] - d1[1] * d2[0]) < 1e-9 * max(1.0, np.hypot(*d1) * np.hypot(*d2)) and d1 @ d2 > 0


def plan_path(nav: NavigationMap, *, mode: str = "cmd", costs: PlannerCosts | None = None) -> Plan:
    """Plan waypoints from the map's start to its goal (module docstring).

    ``mode`` ``"cmd"``: sideways and forward moves; ``"twip"``: forward moves only. ``costs``:
    the primitives' estimated times (default :meth:`PlannerCosts.default`).

    Raises
    ------
    NoPathError
        When no collision-free path exists for this robot and clearance.
    ValueError
        For an unknown mode.
    """
    import networkx as nx

    if mode not in MODES:
        raise ValueError(f"mode must be one of {sorted(MODES)}, got {mode!r}")
    costs = PlannerCosts.default() if costs is None else costs
    union = nav.obstacle_union()
    P = np.vstack([nav.start[:2], nav.goal[:2], planner_nodes(nav)])
    G = _graph(nav, P, MODES[mode], costs, union)
    source, target = (0, _heading_key(nav.start[2])), (1, _heading_key(nav.goal[2]))
    try:
        path = nx.dijkstra_path(G, source, target, weight="weight")
    except (nx.NetworkXNoPath, nx.NodeNotFound):
        what = "sideways or forward moves" if mode == "cmd" else "forward moves only (a TWIP)"
        fp = nav.footprint
        raise NoPathError(f"no collision-free path from the start to the goal of map {nav.name!r} with {what}: "
                          f"footprint {fp.length:g} x {fp.depth:g} m, clearance {nav.clearance:g} m") from None
    steps = [PlanStep(s.kind, s.start, s.end, s.axis, s.amount,
                      costs.turn(s.amount) if s.kind == "turn" else costs.move(s.axis, s.amount))
             for s in _steps(nav, P, G, path)]
    waypoints = np.array([nav.start.tolist()] + [list(s.end) for s in steps])
    return Plan(mode=mode, waypoints=waypoints, steps=tuple(steps), estimated_time=float(sum(s.time for s in steps)),
                n_nodes=G.number_of_nodes(), n_edges=G.number_of_edges())
