"""Polyhedral set computations for Sections III-F and III-H, on ``{z : A z <= b}``, robot-free.

:func:`maximise_linear` (one LP, (39), :mod:`~cmdlib.sets.lp`); :func:`remove_redundant_rows`
(:mod:`~cmdlib.sets.redundancy`); :func:`maximal_admissible_set`, the MAS of ``Z+ = Psi Z`` under
``G Psi^j Z <= f`` (Gilbert & Tan, ref. [17]: the stack (38) truncated at its determinedness
index, :class:`MASNotConverged` at the step budget unless the outer approximation is asked for)
and :func:`limit_projector` (:mod:`~cmdlib.sets.mas`, the iteration in
:mod:`~cmdlib.sets.gilbert_tan`); :func:`section_polygon` and :func:`grid_section`, exact 2-D
sections of a projection and the paper's grid method (Figs 5-6, :mod:`~cmdlib.sets.sections`);
:class:`Polytope`, the one H-representation value (:attr:`MASResult.polytope` is the MAS so).
Rows are normalised to unit norm before any test, so a tolerance is a distance in ``z``.
"""

from .lp import LPResult, maximise_linear
from .mas import DEFAULT_EPS, MASNotConverged, MASResult, limit_projector, maximal_admissible_set
from .polygon import polygon_area
from .polytope import MAX_VOLUME_DIM, Polytope
from .redundancy import remove_redundant_rows
from .sections import GridSection, Section, grid_section, section_polygon

__all__ = ["DEFAULT_EPS", "LPResult", "MASResult", "MASNotConverged", "Polytope", "MAX_VOLUME_DIM", "Section",
           "GridSection", "maximise_linear", "remove_redundant_rows", "limit_projector", "maximal_admissible_set",
           "section_polygon", "grid_section", "polygon_area"]
