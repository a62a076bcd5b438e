"""The first QP of a run with and without the stored working sets, timed in the same run.

:func:`first_step_comparison` runs each scenario's closed loop once and replays its states the
benchmark's way (:func:`cmdlib.analysis.timing.replay`: the minimum over ``repeats`` replays from a
reset controller, the garbage collector paused) twice with the default backend: from the empty
working set, and with the campaign's start table
(:func:`cmdlib.analysis.start_tables.campaign_start_table`).  Both replays give the same inputs
(checked: :data:`INPUT_AGREEMENT` N m); only the iterations and times of the first QP (and of
any QP after steps in the MAS) differ, and through the working set it leaves, those of the few
steps after it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from cmdlib.closedloop import run_scenario, scenario_settings
from cmdlib.controller import design_controller

from .start_tables import campaign_start_table
from .timing import DEFAULT_BACKEND, PAPER_SCENARIOS, replay, scenario_previews

__all__ = ["INPUT_AGREEMENT", "first_step_comparison"]

#: Largest difference of the applied torques between the two replays, N m (else an error).
INPUT_AGREEMENT = 1e-9


def first_step_comparison(n_c: Sequence[int] = (10, 28), scenarios: Sequence[str] = PAPER_SCENARIOS, *,
                          repeats: int = 5) -> list[dict[str, Any]]:
    """The first QP and the worst step of each scenario, from the empty set and from the start table.

    Parameters
    ----------
    n_c : sequence of int
        Horizons (``n_r = n_c``, :func:`cmdlib.closedloop.scenario_settings`).
    scenarios : sequence of str
        Scenario names.
    repeats : int
        Replays per variant (the per-step minimum is kept).

    Returns
    -------
    list of dict
        One row per (scenario, n_c): the step of the first QP (the first step outside the MAS),
        its iterations and time, and the worst step's time, for both variants (``empty`` /
        ``table``), and the ratio of the worst steps.

    Raises
    ------
    RuntimeError
        If the two replays apply torques differing by more than :data:`INPUT_AGREEMENT`.
    """
    rows = []
    for nc in n_c:
        table = campaign_start_table(nc)
        for name in scenarios:
            design = design_controller(scenario_settings(name, n_c=nc))
            closed = run_scenario(name, n_c=nc, design=design, backend=DEFAULT_BACKEND)
            steps = np.arange(closed.n_samples)
            X, previews = np.asarray(closed.x), scenario_previews(name, design, closed.n_samples)
            runs = {label: replay(design, DEFAULT_BACKEND, X, previews, steps, repeats, every_step=True,
                                  start_table=tab)
                    for label, tab in (("empty", None), ("table", table))}
            gap = float(np.abs(runs["empty"].u - runs["table"].u).max())
            if not gap <= INPUT_AGREEMENT:
                raise RuntimeError(f"{name} n_c={nc}: the start table changed the input by {gap:.3g} N m")
            first = int(np.flatnonzero(runs["empty"].qp_solved)[0]) if runs["empty"].qp_solved.any() else 0
            row: dict[str, Any] = {"scenario": name, "n_c": nc, "first QP at": first}
            for label, t in runs.items():
                per = t.per_step
                row[f"first QP it. ({label})"] = int(t.iterations[first])
                row[f"first QP ms ({label})"] = 1e3 * float(per[first])
                row[f"worst ms ({label})"] = 1e3 * float(per.max())
            row["worst ratio"] = row["worst ms (empty)"] / row["worst ms (table)"]
            rows.append(row)
    return rows
