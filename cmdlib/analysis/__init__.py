"""Analyses of the paper's results: computations that return values (rows, dataclasses, arrays).

Nothing here prints, parses arguments or draws: the command line (:mod:`cmdlib.cli`) and the
notebooks format the values with :mod:`cmdlib.report`, the figures come from
:mod:`cmdlib.plots`.  Import each module directly, e.g. ``from cmdlib.analysis.mcas
import mcas_section``.
"""
