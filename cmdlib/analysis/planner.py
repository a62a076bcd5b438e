r"""A waypoint planner for a known map (Section VI): a few poses ``(x, y, phi)`` for the MPC.

:func:`plan_path` searches a visibility graph on a :class:`~cmdlib.analysis.maps.NavigationMap`
(nodes where the robot can turn on the spot and at each doorway, :func:`planner_nodes`) for the
fastest sequence of two primitives the MPC tracks as single-axis steps of the body frame: a
**move** along one body axis at a constant heading, *sideways* (the wheel axis, body x) or
*forward* (body y, heading = direction - pi/2), whose swept footprint keeps the clearance, and a
**turn** on the spot (:func:`turn_is_free`). A TWIP-style plan (``mode="twip"``) has forward
moves only. Headings are planned modulo pi (the footprint is symmetric under a half turn);
walls must be separate polygons for their gaps to be searched.

Free space is :meth:`NavigationMap.is_clear <cmdlib.analysis.maps.NavigationMap.is_clear>`. Each
node is tested for a move against its :data:`NEIGHBOURS` nearest nodes and its Delaunay neighbours
(:func:`_candidate_pairs`), so the work grows about linearly with the obstacles; the search is
Dijkstra's on the graph of poses ``(node, heading)`` (scipy's csgraph). :func:`planning_benchmark`
times it against the obstacle count. Chapter: ``07_navigation``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import Delaunay, KDTree, QhullError

from cmdlib.analysis.maps import MODES, MapError, NavigationMap, parse_map, random_map
from cmdlib.controller import paper_settings

__all__ = ["MODES", "AXIS_HEADING_OFFSET", "NEIGHBOURS", "NoPathError", "PlannerCosts", "PlanStep", "Plan",
           "plan_path", "planner_nodes", "turn_is_free", "planning_benchmark"]

#: heading = direction of travel + offset: sideways moves along body x, forward along body y.
AXIS_HEADING_OFFSET = {"sideways": 0.0, "forward": -0.5 * math.pi}
#: Largest angle between two footprints of a swept turn, rad.
_TURN_STEP = math.radians(2.0)
#: Doorway nodes are searched up to this far from the gap, m.
_MAX_EXTEND = 2.0
_EXTEND_STEP = 0.01
_EXTEND_CHUNK = 25
#: Nearest nodes each node is tested against for a move.
NEIGHBOURS = 48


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

    def move(self, axis: str, length: float | np.ndarray) -> float | np.ndarray:
        """Estimated time of a move (or of moves of ``length`` (n,) along one axis), s."""
        if axis == "sideways":
            return self.start_sideways + length / self.speed_sideways
        return self.start_forward + length / self.speed_forward

    def turn(self, angle: float | np.ndarray) -> float | np.ndarray:
        """Estimated time of a turn on the spot (or of turns ``angle`` (n,)), s."""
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
def _first_free_along(nav: NavigationMap, origin: np.ndarray, normal: np.ndarray, turn: float) -> list:
    """For each ray ``origin[k] + s normal[k]`` (s = 1 cm, 2 cm, ... up to :data:`_MAX_EXTEND`): the first
    point where the robot can turn (clear by ``turn``), if no point before it touches an obstacle."""
    s = np.arange(_EXTEND_STEP, _MAX_EXTEND, _EXTEND_STEP)
    out = [None] * len(origin)
    todo = np.arange(len(origin))
    for lo in range(0, len(s), _EXTEND_CHUNK):        # most rays end within the first chunk
        if not todo.size:
            break
        cand = origin[todo, None, :] + s[None, lo:lo + _EXTEND_CHUNK, None] * normal[todo, None, :]
        pts = shapely.points(cand.reshape(-1, 2))
        turn_ok = nav.is_clear(pts, turn).reshape(cand.shape[:2])
        touch = ~nav.is_clear(pts, 0.0).reshape(cand.shape[:2])
        first_ok = np.where(turn_ok.any(axis=1), turn_ok.argmax(axis=1), cand.shape[1])
        first_touch = np.where(touch.any(axis=1), touch.argmax(axis=1), cand.shape[1])
        for row, k in enumerate(todo):
            if first_ok[row] < first_touch[row]:
                out[k] = cand[row, first_ok[row]]
        todo = todo[(first_ok == cand.shape[1]) & (first_touch == cand.shape[1])]
    return [p for p in out if p is not None]


def _doorway_nodes(nav: NavigationMap, turn: float) -> list:
    """Points on the line through each narrow gap where turning clearance is first reached."""
    geoms = nav._geoms
    need = nav.footprint.depth + 2.0 * nav.clearance
    near = nav.obstacle_index.query(geoms, predicate="dwithin", distance=2.0 * turn)
    code = np.unique(near[0][near[0] < near[1]].astype(np.int64) * len(geoms) + near[1][near[0] < near[1]])
    if not len(code):
        return []
    pairs = np.column_stack([code // len(geoms), code % len(geoms)])
    gap = shapely.distance(geoms[pairs[:, 0]], geoms[pairs[:, 1]])
    pairs = pairs[(need <= gap) & (gap < 2.0 * turn)]
    lines = shapely.get_coordinates(shapely.shortest_line(geoms[pairs[:, 0]], geoms[pairs[:, 1]])).reshape(-1, 2, 2)
    p, q = lines[:, 0], lines[:, 1]
    c, t = 0.5 * (p + q), (q - p) / np.linalg.norm(q - p, axis=1, keepdims=True)
    n = np.column_stack([-t[:, 1], t[:, 0]])
    rays = np.stack([n, -n], axis=1).reshape(-1, 2)              # (pair, side) in the order of the pairs
    return _first_free_along(nav, np.repeat(c, 2, axis=0), rays, turn)


def _turn_radius(nav: NavigationMap) -> float:
    """Clearance a node keeps so the footprint turns on the spot there: circumradius plus clearance, m."""
    return nav.footprint.circumradius + nav.clearance


def planner_nodes(nav: NavigationMap) -> np.ndarray:
    """The turning nodes (n, 2) of the graph, without the start and goal: the vertices of the obstacles
    inflated (mitred) by the footprint's circumradius plus the clearance, and the two points where the
    line through each doorway (a gap narrower than that, wider than the footprint's depth) first
    reaches that distance; every node keeps it to every obstacle (:meth:`NavigationMap.is_clear`)."""
    turn = _turn_radius(nav)
    inflated = shapely.buffer(nav._geoms, turn * (1 + 1e-6), join_style="mitre", mitre_limit=2.0)
    pts = [shapely.get_coordinates(shapely.boundary(inflated)), np.reshape(_doorway_nodes(nav, turn), (-1, 2))]
    P = np.unique(np.round(np.vstack(pts), 9), axis=0)
    keep = nav.is_clear(shapely.points(P), turn)
    xmin, ymin, xmax, ymax = nav.bounds()
    keep &= (P[:, 0] >= xmin) & (P[:, 0] <= xmax) & (P[:, 1] >= ymin) & (P[:, 1] <= ymax)
    return P[keep]


def turn_is_free(nav: NavigationMap, xy: Any, phi_from: float, delta: float) -> bool:
    """Whether turning on the spot at ``xy`` from ``phi_from`` by ``delta`` keeps the clearance.

    The footprint is swept through the turn in steps of at most 2 degrees (the hulls of
    consecutive footprints; the arcs of the corners bulge out by less than 0.1 mm between them).
    """
    n = max(1, int(math.ceil(abs(delta) / _TURN_STEP)))
    phis = phi_from + delta * np.linspace(0.0, 1.0, n + 1)
    poses = np.column_stack([np.full(n + 1, xy[0]), np.full(n + 1, xy[1]), phis])
    return bool(np.all(nav.is_clear(nav.footprint.swept(poses[:-1], poses[1:]), nav.clearance)))


# --------------------------------------------------------------------------- graph
def _heading_keys(phi: Any) -> np.ndarray:
    """Headings modulo pi rounded to 1e-9 rad (the footprint is symmetric under a half turn): the key of a
    pose of the graph, ``round(phi % pi, 9) % round(pi, 9)`` with Python's correctly rounded ``round``."""
    x = np.mod(np.asarray(phi, dtype=float), math.pi)
    scaled = x * 1e9
    keys = np.round(scaled) / 1e9                     # the correctly rounded quotient, as round() gives ...
    tie = np.abs(scaled - np.floor(scaled) - 0.5) < 1e-6
    keys[tie] = [round(float(v), 9) for v in x[tie]]  # ... except where x * 1e9 rounds near a half
    return np.mod(keys, round(math.pi, 9))


def _candidate_pairs(P: np.ndarray, neighbours: int = NEIGHBOURS) -> tuple[np.ndarray, np.ndarray]:
    """Node pairs ``(i, j)``, ``i < j`` in lexicographic order, that the planner tests for a move: each node
    with its ``neighbours`` nearest and with its Delaunay neighbours (which join clusters across open
    space); every pair when there are at most ``neighbours + 1`` nodes."""
    n = len(P)
    if n <= neighbours + 1:
        return np.triu_indices(n, k=1)
    _, nb = KDTree(P).query(P, k=neighbours + 1)
    pairs = [np.column_stack([np.repeat(np.arange(n), neighbours + 1), nb.ravel()])]
    try:
        simplices = Delaunay(P).simplices
        pairs += [simplices[:, [a, b]] for a, b in ((0, 1), (1, 2), (0, 2))]
    except QhullError:                       # all nodes on one line: the nearest neighbours suffice
        pass
    pairs = np.sort(np.vstack(pairs), axis=1).astype(np.int64)
    code = np.sort(pairs[pairs[:, 0] < pairs[:, 1]] @ np.array([n, 1]))   # lexicographic in (i, j)
    code = code[np.r_[True, np.diff(code) != 0]]
    return code // n, code % n


def _move_edges(nav: NavigationMap, P: np.ndarray, axes: tuple, costs: PlannerCosts) -> dict:
    """Every free move between the :func:`_candidate_pairs` of ``P``: arrays ``i``, ``j`` (nodes), ``axis``
    (index into ``axes``), ``key`` (heading key), ``cost``, in the order of the pairs, axis by axis.

    A move's swept footprint holds the disc of the footprint's inscribed radius around the segment, so a
    segment nearer an obstacle than that radius plus the clearance (less a margin far above rounding)
    is blocked without building the footprint.
    """
    i, j = _candidate_pairs(P)
    d = P[j] - P[i]
    length = np.hypot(d[:, 0], d[:, 1])
    inscribed = 0.5 * min(nav.footprint.length, nav.footprint.depth)
    segments = shapely.linestrings(np.stack([P[i], P[j]], axis=1))
    maybe = np.nonzero(nav.is_clear(segments, (inscribed + nav.clearance) * (1 - 1e-6)) & (length > 1e-9))[0]
    theta = np.arctan2(d[maybe, 1], d[maybe, 0])
    parts = []
    for n_axis, axis in enumerate(axes):
        phi = theta + AXIS_HEADING_OFFSET[axis]
        a, b = np.column_stack([P[i[maybe]], phi]), np.column_stack([P[j[maybe]], phi])
        free = np.nonzero(nav.is_clear(nav.footprint.swept(a, b), nav.clearance))[0]
        k = maybe[free]
        parts.append((i[k], j[k], np.full(len(k), n_axis), _heading_keys(phi[free]), costs.move(axis, length[k])))
    return {name: np.concatenate(v) for name, v in zip(("i", "j", "axis", "key", "cost"), zip(*parts))}


@dataclass(frozen=True, eq=False)
class _Graph:
    """The poses ``(node, heading key)`` of the search and the move and turn edges between them."""

    state_node: np.ndarray      # (S,) node of each pose, poses sorted by node then key
    state_key: np.ndarray       # (S,) heading key of each pose, rad in [0, pi)
    a: np.ndarray               # (E,) first pose of each edge
    b: np.ndarray               # (E,) second pose
    weight: np.ndarray          # (E,) estimated time, s
    axis: np.ndarray            # (E,) index into the mode's axes for a move, -1 for a turn
    delta: np.ndarray           # (E,) angle of a turn from pose a to pose b, rad (nan for a move)

    def state(self, node: int, key: float) -> int:
        """Index of the pose ``(node, key)``."""
        lo = np.searchsorted(self.state_node, node, side="left")
        hi = np.searchsorted(self.state_node, node, side="right")
        hit = np.nonzero(self.state_key[lo:hi] == key)[0]
        return int(lo + hit[0])

    def shortest_path(self, source: int, target: int) -> list | None:
        """Edge indices of a shortest path (Dijkstra, scipy's csgraph), or None if there is none."""
        S = len(self.state_node)
        M = coo_matrix((self.weight, (self.a, self.b)), shape=(S, S)).tocsr()
        dist, pred = dijkstra(M, directed=False, indices=source, return_predecessors=True)
        if not np.isfinite(dist[target]):
            return None
        path = [target]
        while path[-1] != source:
            path.append(int(pred[path[-1]]))
        path.reverse()
        code = np.minimum(self.a, self.b) * S + np.maximum(self.a, self.b)
        order = np.argsort(code)
        want = [min(u, v) * S + max(u, v) for u, v in zip(path[:-1], path[1:])]
        return [(int(order[np.searchsorted(code, w, sorter=order)]), u) for w, u in zip(want, path[:-1])]


def _turn_edges(nav: NavigationMap, P: np.ndarray, node: np.ndarray, key: np.ndarray, costs: PlannerCosts):
    """The turns linking each node's headings around the circle: ``(a, b, delta, cost)`` arrays over the
    poses ``(node, key)`` (sorted), the shorter of the two ways when a node has only two headings."""
    same = node[1:] == node[:-1]
    a, b = np.nonzero(same)[0], np.nonzero(same)[0] + 1
    first = np.nonzero(np.r_[True, ~same])[0]
    last = np.r_[first[1:] - 1, len(node) - 1]
    wrap = last > first
    a, b = np.r_[a, last[wrap]], np.r_[b, first[wrap]]
    delta = np.mod(key[b] - key[a], math.pi)
    cost = costs.turn(delta)
    free_turn = nav.is_clear(shapely.points(P), _turn_radius(nav))
    ok = free_turn[node[a]]
    for e in np.nonzero(~ok)[0]:
        ok[e] = turn_is_free(nav, P[node[a[e]]], key[a[e]], delta[e])
    a, b, delta, cost = a[ok], b[ok], delta[ok], cost[ok]
    # a node with two headings has two turns between them: keep the cheaper (the first on a tie)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    order = np.lexsort((np.arange(len(a)), cost, hi, lo))
    keep = order[np.r_[True, (lo[order][1:] != lo[order][:-1]) | (hi[order][1:] != hi[order][:-1])]]
    keep.sort()
    return a[keep], b[keep], delta[keep], cost[keep]


def _graph(nav: NavigationMap, P: np.ndarray, axes: tuple, costs: PlannerCosts) -> _Graph:
    """The poses and edges of the search (module docstring)."""
    moves = _move_edges(nav, P, axes, costs)
    m = len(moves["i"])
    nodes = np.concatenate([[0, 1], moves["i"], moves["j"]])
    keys = np.concatenate([_heading_keys([nav.start[2], nav.goal[2]]), moves["key"], moves["key"]])
    order = np.lexsort((keys, nodes))
    new = np.r_[True, (np.diff(nodes[order]) != 0) | (np.diff(keys[order]) != 0)]
    inverse = np.empty(len(order), dtype=np.int64)
    inverse[order] = np.cumsum(new) - 1
    node, key = nodes[order][new], keys[order][new]
    ta, tb, tdelta, tcost = _turn_edges(nav, P, node, key, costs)
    return _Graph(state_node=node, state_key=key, a=np.r_[inverse[2:2 + m], ta], b=np.r_[inverse[2 + m:], tb],
                  weight=np.r_[moves["cost"], tcost], axis=np.r_[moves["axis"], np.full(len(ta), -1)],
                  delta=np.r_[np.full(m, np.nan), tdelta])


def _steps(nav: NavigationMap, P: np.ndarray, G: _Graph, axes: tuple, path: list) -> list:
    """The primitives along a path of ``(edge, pose it leaves)``, headings unwrapped from the start heading."""
    steps = []
    phi = float(nav.start[2])
    for e, s in path:
        t = int(G.b[e]) if G.a[e] == s else int(G.a[e])
        u, v = int(G.state_node[s]), int(G.state_node[t])
        start = (float(P[u][0]), float(P[u][1]), phi)
        if G.axis[e] < 0:
            delta = float(G.delta[e]) if G.a[e] == s else -float(G.delta[e])     # the direction that was checked
            phi += delta
            if steps and steps[-1].kind == "turn":
                prev = steps.pop()
                start, delta = prev.start, prev.amount + delta
            steps.append(PlanStep("turn", start, (start[0], start[1], phi), None, delta, 0.0))
            continue
        axis = axes[int(G.axis[e])]
        end = (float(P[v][0]), float(P[v][1]), phi)
        if steps and steps[-1].kind == "move" and steps[-1].axis == axis and _collinear(steps[-1], end):
            prev = steps.pop()
            start = prev.start
        length = math.hypot(end[0] - start[0], end[1] - start[1])
        steps.append(PlanStep("move", start, end, axis, length, 0.0))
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
    if mode not in MODES:
        raise ValueError(f"mode must be one of {sorted(MODES)}, got {mode!r}")
    costs = PlannerCosts.default() if costs is None else costs
    axes = MODES[mode]
    P = np.vstack([nav.start[:2], nav.goal[:2], planner_nodes(nav)])
    G = _graph(nav, P, axes, costs)
    start_key, goal_key = _heading_keys([nav.start[2], nav.goal[2]])
    path = G.shortest_path(G.state(0, start_key), G.state(1, goal_key))
    if path is None:
        what = "sideways or forward moves" if mode == "cmd" else "forward moves only (a TWIP)"
        fp = nav.footprint
        raise NoPathError(f"no collision-free path from the start to the goal of map {nav.name!r} with {what}: "
                          f"footprint {fp.length:g} x {fp.depth:g} m, clearance {nav.clearance:g} m")
    steps = [PlanStep(s.kind, s.start, s.end, s.axis, s.amount,
                      costs.turn(s.amount) if s.kind == "turn" else costs.move(s.axis, s.amount))
             for s in _steps(nav, P, G, axes, path)]
    waypoints = np.array([nav.start.tolist()] + [list(s.end) for s in steps])
    return Plan(mode=mode, waypoints=waypoints, steps=tuple(steps), estimated_time=float(sum(s.time for s in steps)),
                n_nodes=int(np.count_nonzero(np.bincount(np.r_[G.a, G.b], minlength=1))), n_edges=len(G.a))


def planning_benchmark(sizes: Sequence[int] = (40, 400, 2000), *, seed: int = 0, mode: str = "cmd") -> list[dict]:
    """Planning time against obstacle count: :func:`plan_path` (default costs) on the seeded
    :func:`~cmdlib.analysis.maps.random_map` of each size, timed by the wall clock after one plan of an
    empty map (imports).  One row per size: ``obstacles``, ``nodes`` (turning nodes, start and goal),
    ``graph poses``, ``graph edges``, ``map check (s)`` (:func:`~cmdlib.analysis.maps.parse_map` of the
    map's data), ``planning time (s)``, ``waypoints`` and ``estimated time (s)`` (``None``: no path).
    """
    plan_path(random_map(0, seed=seed), mode=mode)
    rows = []
    for n in sizes:
        data = random_map(n, seed=seed).to_dict()
        tic = time.perf_counter()
        nav = parse_map(data)
        checked = time.perf_counter() - tic
        tic = time.perf_counter()
        try:
            plan = plan_path(nav, mode=mode)
        except NoPathError:
            plan = None
        elapsed = time.perf_counter() - tic
        rows.append({"obstacles": int(n), "nodes": 2 + len(planner_nodes(nav)),
                     "graph poses": None if plan is None else plan.n_nodes,
                     "graph edges": None if plan is None else plan.n_edges, "map check (s)": checked,
                     "planning time (s)": elapsed, "waypoints": None if plan is None else len(plan.steps),
                     "estimated time (s)": None if plan is None else plan.estimated_time})
    return rows
