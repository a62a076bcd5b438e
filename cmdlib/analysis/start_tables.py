"""The stored working sets of the campaign's first steps: a :class:`~cmdlib.controller.StartTable` to use.

:func:`campaign_start_table` stores the optimal working sets of QPs without a useful previous
one (:mod:`cmdlib.controller.start_table`): campaign first steps (:func:`first_steps`) and as many
set-point changes from rest (:func:`set_point_changes`), of seeds nothing committed uses; cached.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np

from cmdlib.cache import cached, code_version
from cmdlib.controller import StartTable, start_table
from cmdlib.model import N_X
from cmdlib.validate import check_count, check_seed

from . import campaign as campaign_module
from .campaign import CampaignSettings, campaign_reference, draw_run
from .experiment import design_for

__all__ = ["START_TABLE_POINTS", "START_TABLE_SEED", "NAMESPACE", "first_steps", "set_point_changes",
           "campaign_start_table"]

#: Campaign draws whose first QP is stored (and as many set-point changes from rest).
START_TABLE_POINTS = 1000
#: Seed of those draws (no committed campaign, certificate or benchmark uses it).
START_TABLE_SEED = 7_000_001
#: Cache namespace of the tables.
NAMESPACE = "start-table"


def first_steps(settings: CampaignSettings, n: int, seed: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """Initial states, (n, 8), and first previews, n of (n_r + 1, 3), of the campaign draws ``0 .. n-1``."""
    check_count("n", n, 1)
    check_seed("seed", seed)
    design = design_for(settings.controller_settings())
    draws = [draw_run(settings, seed, i) for i in range(n)]
    states = np.array([d.x0 for d in draws])
    previews = [campaign_reference(d, design.settings.Ts).preview(0, design.n_r) for d in draws]
    return states, previews


def set_point_changes(settings: CampaignSettings, n: int, seed: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """A robot at rest at the origin given a new set-point: ``n`` random steps entering the preview.

    Draw ``i`` (``default_rng(SeedSequence(seed, spawn_key=(i,)))``) steps each reference axis
    with probability 1/2 (at least one) by an amplitude uniform in the campaign's
    ``step_amplitude``, in the last block of the preview only.  Returns the states, (n, 8)
    zeros, and the previews, n of (n_r + 1, 3).
    """
    check_count("n", n, 1)
    check_seed("seed", seed)
    design = design_for(settings.controller_settings())
    lo, hi = settings.step_amplitude
    previews = []
    for i in range(n):
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(i,)))
        axes = np.zeros(3, dtype=bool)
        while not axes.any():
            axes = rng.random(3) < 0.5
        preview = np.zeros((design.n_r + 1, 3))
        preview[-1] = np.where(axes, lo + (hi - lo) * rng.random(3), 0.0)
        previews.append(preview)
    return np.zeros((n, N_X)), previews


def campaign_start_table(n_c: int = 10, *, points: int = START_TABLE_POINTS, seed: int = START_TABLE_SEED,
                         settings: CampaignSettings | None = None, refresh: bool = False) -> StartTable:
    """The start table of the campaign's first steps at horizon ``n_c`` (cached; module docstring).

    ``n_c``: the benchmark's and the certificate's controller at that horizon; ``points`` draws
    (and as many set-point changes) of ``seed`` and the distribution ``settings`` (default the
    campaign's with ``n_c``); ``refresh`` recomputes even if cached.
    """
    settings = CampaignSettings(n_c=n_c) if settings is None else settings
    check_count("points", points, 1)
    check_seed("seed", seed)

    def compute():
        states, previews = first_steps(settings, points, seed)
        rest, changes = set_point_changes(settings, points, seed + 1)
        states, previews = np.vstack([states, rest]), previews + changes
        design = design_for(settings.controller_settings())
        table = start_table(design, states, previews,
                            source=f"first steps of {points} campaign draws (seed {seed}) and {points} set-point "
                                   f"changes from rest (seed {seed + 1}), n_c = {settings.n_c}")
        return {f.name: getattr(table, f.name) for f in dataclasses.fields(table)}

    def fits(fields) -> None:  # a stored table must be this design's (its rows and QP fingerprint)
        StartTable(**fields).check(design_for(settings.controller_settings()))

    key = {"campaign": settings, "points": int(points), "seed": int(seed)}
    fields = cached(NAMESPACE, key, compute, version=code_version(sys.modules[__name__], campaign_module),
                    refresh=refresh, check=fits)
    return StartTable(**fields)
