"""The authors' velocity octagon in place of the paper's box: a design variant of Section III-F.

The authors' code bounds ``(v_x, v_y)`` by :data:`cmdlib.paper.AUTHOR_VELOCITY_OCTAGON`.
:func:`polygon_design` replaces the box rows of ``v_x`` and ``v_y`` in (37) by the octagon's
edges (each once), recomputes the MAS (38) (cached like every MAS) and the QP (36); an edge
shares the slacks of the axis its normal is closer to (the rows keep ``(row - 8) mod 4`` equal
to the output index that :func:`cmdlib.controller.constraints.slack_columns` reads; unused
slots repeat a ``theta_p`` or ``phi_dot`` row, which the MAS drops).
"""

from __future__ import annotations

import dataclasses
import hashlib
import inspect

import numpy as np

from cmdlib.blas import single_blas_thread
from cmdlib.controller.constraints import MASKey, qp_data, terminal_set
from cmdlib.controller.design import design_controller, mas_cache_key
from cmdlib.controller.settings import ControllerSettings
from cmdlib.model import N_U, OUTPUT_NAMES, TABLE_I_MODEL, Model
from cmdlib.paper import AUTHOR_VELOCITY_OCTAGON

__all__ = ["polygon_rows", "polygon_design"]

_N_OUT = len(OUTPUT_NAMES)


def polygon_rows(vertices, v_x: float, v_y: float) -> tuple[np.ndarray, np.ndarray]:
    """Edges ``n . (v_x, v_y) <= h`` of the polygon with vertices ``(v_x a, v_y b)``, counter-clockwise.

    Returns
    -------
    normals : (k, 2) ndarray
        Unit outward normals.
    h : (k,) ndarray
        Offsets, > 0 (the origin is inside).
    """
    V = np.asarray(vertices, dtype=float) * np.array([v_x, v_y])
    nxt = np.roll(V, -1, axis=0)
    N = np.column_stack([nxt[:, 1] - V[:, 1], V[:, 0] - nxt[:, 0]])
    N /= np.linalg.norm(N, axis=1)[:, None]
    h = np.einsum("ij,ij->i", N, V)
    if np.any(h <= 0):
        raise ValueError("the polygon must contain the origin in its interior, vertices counter-clockwise")
    return N, h


def _polygon_constraints(design, vertices):
    """G, f of (37) with the polygon's edges in place of the v_x, v_y box (module docstring)."""
    G, f, lim = np.asarray(design.G), np.asarray(design.f), design.settings.limits
    Gy = G[2 * N_U:2 * N_U + _N_OUT]
    normals, h = polygon_rows(vertices, lim.v_x, lim.v_y)
    edges = {1: [], 2: []}
    for n, hk in zip(normals, h):
        edges[1 if abs(n[0]) >= abs(n[1]) else 2].append((n[0] * Gy[1] + n[1] * Gy[2], hk))
    blocks = max(2, len(edges[1]), len(edges[2]))
    rows, rhs = [G[:2 * N_U]], [f[:2 * N_U]]
    for j in range(blocks):
        sign = -1.0 if j == 1 else 1.0
        for i in range(_N_OUT):
            if i in edges:
                g, b = edges[i][j] if j < len(edges[i]) else edges[i][0]
            else:
                g, b = sign * Gy[i], lim.output_vector[i]
            rows.append(g[None])
            rhs.append(np.array([b]))
    return np.vstack(rows), np.concatenate(rhs)


def polygon_design(settings: ControllerSettings, model: Model = TABLE_I_MODEL, vertices=AUTHOR_VELOCITY_OCTAGON):
    """The controller of ``settings`` on ``model`` with a polygon velocity limit (module docstring).

    ``vertices`` (a, b) are the unit polygon, counter-clockwise (default the authors' octagon), scaled
    by ``limits.v_x`` and ``limits.v_y``.  The design has the polygon's ``G``, ``f``, MAS and QP;
    everything else comes from the box design.
    """
    box = design_controller(settings, model)
    with single_blas_thread():          # as design_controller: the same bits whatever the BLAS threads
        return _polygon_design(box, settings, model, vertices)


def _polygon_design(box, settings: ControllerSettings, model: Model, vertices):
    """The body of :func:`polygon_design` (under one BLAS thread)."""
    G, f = _polygon_constraints(box, vertices)
    base = mas_cache_key(settings, model)
    vert = tuple(tuple(float(c) for c in v) for v in vertices)
    key = MASKey(settings={**base.settings, "velocity_polygon": vert}, version=base.version + "-" + _polygon_version())
    mas = terminal_set(np.asarray(box.Psi), G, f, settings, key=key)
    qp = qp_data(np.asarray(box.S_c), np.asarray(box.S_cinf), mas, box.layout, settings)
    return dataclasses.replace(box, G=G, f=f, mas=mas, **{fd.name: getattr(qp, fd.name) for fd in dataclasses.fields(qp)})


def _polygon_version() -> str:
    """Source of the polygon rows only (edits elsewhere in this module keep the cached MAS)."""
    src = inspect.getsource(polygon_rows) + inspect.getsource(_polygon_constraints)
    return hashlib.sha256(src.encode()).hexdigest()[:12]
