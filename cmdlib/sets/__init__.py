"""Polyhedral set computations for Sections III-F and III-H of the paper.

Generic tools on polyhedra ``{z : A z <= b}``, independent of the robot:

- :func:`maximise_linear`: one LP, ``max c'z s.t. A z <= b`` (the implied-constraint LP (39))
  -- :mod:`cmdlib.sets.lp`, the HiGHS backend.
- :func:`remove_redundant_rows`: the minimal row subset describing the same polyhedron
  -- :mod:`cmdlib.sets.redundancy`.
- :func:`maximal_admissible_set`: the maximal admissible set (MAS) of ``Z+ = Psi Z`` under
  ``G Psi^j Z <= f`` for all ``j >= 0`` (Gilbert & Tan 1991, the paper's ref. [17]), i.e. the
  constraint stack (38) truncated at its determinedness index and made minimal; it raises
  :class:`MASNotConverged` when the iteration stops at its step budget, unless asked for the
  outer approximation; :func:`limit_projector`: ``Pi = lim_j Psi^j`` -- :mod:`cmdlib.sets.mas`
  (the iteration itself: :mod:`cmdlib.sets.gilbert_tan`).
- :func:`section_polygon`, :func:`grid_section`: exact 2-D cross-sections of a projected
  polyhedron (the MCAS sections of Figs 5-6), and the paper's grid method to check them
  -- :mod:`cmdlib.sets.sections`.
- :func:`polygon_area` -- :mod:`cmdlib.sets.polygon`.
- :class:`Polytope`: one immutable H-representation with membership, projection, volume,
  Chebyshev centre and redundancy removal -- :mod:`cmdlib.sets.polytope`;
  :attr:`MASResult.polytope` is the MAS in this form.

Tolerances: rows are normalised to unit Euclidean norm before any test, so a tolerance is a
distance in the space of ``z`` (see :mod:`cmdlib.sets.redundancy`).

Performance note: these routines do many small matrix products. With OpenBLAS's default
threading on a busy 2-core machine (pytest-xdist workers, notebook kernels) each small product
can cost milliseconds; ``OPENBLAS_NUM_THREADS=1`` in the environment makes the MAS of the
paper's controller 1.5-3 times faster under load.
"""

from .lp import LPResult, maximise_linear
from .mas import DEFAULT_EPS, MASNotConverged, MASResult, limit_projector, maximal_admissible_set
from .polygon import polygon_area
from .polytope import MAX_VOLUME_DIM, Polytope
from .redundancy import remove_redundant_rows
from .sections import GridSection, Section, grid_section, section_polygon

__all__ = [
    "DEFAULT_EPS",
    "LPResult",
    "MASResult",
    "MASNotConverged",
    "Polytope",
    "MAX_VOLUME_DIM",
    "Section",
    "GridSection",
    "maximise_linear",
    "remove_redundant_rows",
    "limit_projector",
    "maximal_admissible_set",
    "section_polygon",
    "grid_section",
    "polygon_area",
]
