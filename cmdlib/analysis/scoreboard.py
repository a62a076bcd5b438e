"""The reproduction scoreboard: every numeric claim of the paper beside cmdlib's value.

The claims, with the paper's value, its wording, section and tolerance, are
:data:`cmdlib.paper.CLAIMS`.  :func:`compute_scoreboard` recomputes each from the library
(designs, set computations, closed loops on the nonlinear plant) and returns one
:class:`Claim` per claim with the measured value, a note and a verdict:

``reproduced``
    the measured value is within the claim's tolerance (:meth:`cmdlib.paper.PaperClaim.agrees`);
``differs``
    it is not; the ``note`` says how it was measured, the ``cause`` what reproduces it;
``improved``
    an execution-time claim that cmdlib beats (the paper's solver and machine
    are not ours, so only the ratio is meaningful).

Every claim that differs also gets a ``cause``: what it takes to reproduce the printed value,
computed by the attribution study (:func:`cmdlib.analysis.attribution.claim_causes`: the first
factor that reproduces it and the value it needs, or "not reproduced by any tested factor");
it is never typed by hand.

A claim that does not reproduce is reported as such, never hidden. Nothing is
cached here except what the called functions cache themselves (MAS, coverage
probes), so the scoreboard is regenerated on every book build.  :func:`scoreboard_rows`
gives the JSON records, :func:`table_rows` the rows :func:`cmdlib.report.markdown_table` shows.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass
from typing import Any

import numpy as np

from cmdlib.closedloop import (SCENARIOS, cross_coupling_peak, input_violation, mas_entry_time, output_violation,
                               run_scenario, stopping_distance_and_time)
from cmdlib.controller import design_controller, paper_settings
from cmdlib.paper import AUTHOR_VELOCITY_OCTAGON, CLAIMS, FIG5, FIG6, SCENARIO, SIMULATION, TIMING, PaperClaim

from . import attribution
from cmdlib.validate import check_count
from .feasibility import max_step_translation, smallest_covering_n_c
from .timing import time_runs

__all__ = ["Claim", "VERDICTS", "verdict", "with_causes", "compute_scoreboard", "scoreboard_rows", "table_rows",
           "verdict_counts", "scoreboard_report"]

#: Possible verdicts, see the module docstring.
VERDICTS = ("reproduced", "differs", "improved")


def verdict(claim: PaperClaim, measured: float | None) -> str:
    """The verdict on a measured value: ``claim.agrees(measured)`` in words.

    Parameters
    ----------
    claim : PaperClaim
    measured : float or None

    Returns
    -------
    str
        "improved" or "differs" for a ``below`` (execution-time) claim, else "reproduced"
        or "differs".
    """
    if claim.tolerance == "below":
        return "improved" if claim.agrees(measured) else "differs"
    return "reproduced" if claim.agrees(measured) else "differs"


@dataclass(frozen=True)
class Claim:
    """One numeric claim of the paper and what cmdlib measures.

    Attributes
    ----------
    key : str
        Key of :data:`cmdlib.paper.CLAIMS`.
    claim : str
        The claim in words, with the paper's section or figure.
    paper : str
        The paper's value as text (e.g. "0.53 m").
    measured : str
        cmdlib's value as text.
    paper_value, measured_value : float or None
        The numbers compared (None where the claim is not a single number).
    tolerance : str
        How the two were compared.
    verdict : str
        One of :data:`VERDICTS`.
    note : str
        Settings used and how the value was measured.
    cause : str
        For a claim that differs: what reproduces the printed value, from the attribution study
        (:func:`cmdlib.analysis.attribution.claim_causes`); empty otherwise.
    """

    key: str
    claim: str
    paper: str
    measured: str
    paper_value: float | None
    measured_value: float | None
    tolerance: str
    verdict: str
    note: str = ""
    cause: str = ""

    def __post_init__(self):
        if self.verdict not in VERDICTS:
            raise ValueError(f"verdict must be one of {VERDICTS}, got {self.verdict!r}")

    @classmethod
    def measure(cls, key: str, measured: str, measured_value: float | None, note: str,
                verdict_: str | None = None) -> "Claim":
        """The claim ``CLAIMS[key]`` with a measurement.

        Parameters
        ----------
        key : str
            Key of :data:`cmdlib.paper.CLAIMS`.
        measured : str
            The measured value as text.
        measured_value : float or None
            The number compared.
        note : str
        verdict_ : str, optional
            The verdict of a ``statement`` claim (no number to compare); default
            :func:`verdict` of ``measured_value``.

        Returns
        -------
        Claim
        """
        pc = CLAIMS[key]
        return cls(key, f"{pc.text} ({pc.section})", pc.shown, measured, pc.value, measured_value,
                   pc.describe_tolerance(), verdict(pc, measured_value) if verdict_ is None else verdict_, note)


def _diag(values) -> str:
    return "diag(" + ", ".join(f"{v:g}" for v in values) + ")"


def _peak_step_time(name: str, n_c: int, repeats: int) -> tuple[float, float, float]:
    """Per-instant minimum over repeats of the whole control-step time (s): (peak, time of peak, median).

    Timed by :func:`cmdlib.analysis.timing.time_runs` (the run's states replayed ``repeats``
    times, the minimum per instant); the first instant is excluded (a cold solve from an empty
    working set).
    """
    run = time_runs({name: (name, n_c)}, repeats=repeats)[name]
    st = np.asarray(run.step_time)
    k = 1 + int(np.argmax(st[1:]))
    return float(st[k]), float(run.t[k]), float(np.median(st))


def _mas_claims(base, design) -> list[Claim]:
    """MAS output rows, degrees of freedom and slack count (Section III-G)."""
    summ = design.summary()
    rows = summ["mas_output_rows"]
    dof = design.dof_by_scheme()
    n_c = base.n_c
    paper_dof, paper_rows = CLAIMS["dof_without_slack"], CLAIMS["mas_output_rows"]
    return [
        Claim.measure("mas_output_rows", f"{rows}", float(rows),
                      f"{summ['mas_rows']} MAS rows in all ({summ['mas_input_rows']} input rows), determinedness "
                      f"{summ['mas_determinedness']}, eps = {summ['mas_eps']:g}; box limits on v_x and v_y (the "
                      f"authors' code uses a {2 * len(AUTHOR_VELOCITY_OCTAGON)}-row polygon)."),
        Claim.measure("dof_without_slack", f"{dof['none']} (no slack), {dof['shared']} (shared slack)",
                      float(dof["none"]),
                      f"4 n_c + 4 = {4 * n_c + 4} counts c_hat and c_inf. The paper's {paper_dof.shown} equals "
                      f"4 n_c + n_s = {4 * n_c} + {design.n_s}: c_inf not counted and the shared slacks counted."),
        Claim.measure("dof_individual_slack", f"{dof['individual']}", float(dof["individual"]),
                      f"4 n_c + 4 + one slack per MAS output row ({rows}); the paper's "
                      f"{CLAIMS['dof_individual_slack'].shown} = {paper_dof.shown} + {paper_rows.value:g} adds its "
                      f"~{paper_rows.value:g} output rows to its {paper_dof.shown}, so its two counts do not come "
                      "from one convention."),
        Claim.measure("n_s", f"{design.n_s}", float(design.n_s),
                      f"individual slacks for the first n_i = {base.n_i} steps, one shared per state: sum(n_i + 1)."),
    ]


def _cinf_claims(base, design) -> list[Claim]:
    """The largest feasible step without c_inf, and every step with it (Section III-D)."""
    no_cinf = design_controller(dataclasses.replace(base, use_c_inf=False))
    free = {ax: max_step_translation(no_cinf, ax).value for ax in ("y", "x")}
    hard = {ax: max_step_translation(no_cinf, ax, slack="zero").value for ax in ("y", "x")}
    with_cinf = max_step_translation(design, "y")
    return [
        Claim.measure("step_without_cinf",
                      f"{hard['y']:.2f} m (y), {hard['x']:.2f} m (x) with hard output rows; "
                      f"{free['y']:.2f} / {free['x']:.2f} m with free slacks", min(hard.values()),
                      f"exact LP over the step size from rest (simulation settings, R = {SIMULATION['R']:g} I). Whether the "
                      "step enters the preview gradually or at once makes no difference: intermediate references "
                      "act through B like a perturbation c, which is free."),
        Claim.measure("step_with_cinf", "unbounded" if with_cinf.unbounded else f"{with_cinf.value:.3g} m", None,
                      "same LP with the c_inf columns: unbounded means every step is feasible.",
                      "reproduced" if with_cinf.unbounded else "differs"),
    ]


def _section_claims() -> list[Claim]:
    """The smallest covering n_c of Figs 5 and 6 (Sections III-E, III-H)."""
    n5 = smallest_covering_n_c("fig5")
    n6 = smallest_covering_n_c("fig6")
    return [
        Claim.measure("fig5_min_nc", f"{n5}", None if n5 is None else float(n5),
                      f"Q = {_diag(FIG5['Q'])}, R = {FIG5['R']:g} I, section through the origin, slacks free; "
                      "four corner LPs per n_c (the section is convex)."),
        Claim.measure("fig6_small_nc", f"{n6}", None if n6 is None else float(n6),
                      f"Q = {_diag(FIG6['Q'])}, R = {FIG6['R']:g} I; reproduced when smaller than Fig 5's "
                      f"(which needs {n5}).",
                      "reproduced" if (n6 is not None and n5 is not None and n6 < n5) else "differs"),
    ]


def _regulation_claims() -> list[Claim]:
    """Stopping distance and MAS entry time of the regulation from v_y = 1 m/s (Section IV-C)."""
    r = run_scenario("regulation-vy1")
    stop = stopping_distance_and_time(r)
    t_mas = mas_entry_time(r)
    return [
        Claim.measure("stopping_distance", f"{stop.stopping_distance:.3f} m", stop.stopping_distance,
                      f"distance travelled until v_y first reaches 0 (after {stop.stopping_time:.3f} s); "
                      "nonlinear plant, simulation settings."),
        Claim.measure("mas_entry_time", "never" if t_mas is None else f"{t_mas:.3f} s", t_mas,
                      "first instant after which the state stays in the MAS (the unconstrained law is feasible)."),
    ]


def _figure8_claims(base) -> list[Claim]:
    """The v_x-phi cross-coupling peak on the figure-of-8 (Fig 11)."""
    peak = cross_coupling_peak(run_scenario("figure8"))
    return [Claim.measure("cross_coupling", f"{peak:.2e} rad", peak,
                          f"max |phi - r_phi| on the nonlinear plant (projected Coriolis term), n_c = {base.n_c}.")]


def _input_claims() -> list[Claim]:
    """The hard torque limit over every named scenario (Section IV)."""
    worst, where = -math.inf, ""
    for name in SCENARIOS:
        v = input_violation(run_scenario(name))
        if v > worst:
            worst, where = v, name
    return [Claim.measure("input_limit", f"max excess {max(worst, 0.0):.1e} N m ({where})", max(worst, 0.0),
                          f"every named scenario ({', '.join(SCENARIOS)}) on the nonlinear plant.")]


def _fig9_claims() -> list[Claim]:
    """No overshoot on the return after the initial v_y of Fig 9."""
    r = run_scenario("disturbance-vy")
    over = stopping_distance_and_time(r).return_overshoot
    lean = output_violation(r)["theta_p"]
    return [Claim.measure("fig9_overshoot", f"{over * 100:.1f} cm past the origin", over,
                          f"overshoot past y = 0 on the return; theta_p rides up to {lean:.3f} rad above its limit "
                          "because the shared theta_p slack, once non-zero, relaxes every later step.")]


def _timing_claims(base, repeats: int) -> list[Claim]:
    """Peak execution times at n_c = 10 (Fig 7) and at the long horizon (Section IV-B)."""
    n_long = SCENARIO["figure8_long_n_c"]
    p10, t10, m10 = _peak_step_time(TIMING["peak_scenario"][base.n_c], base.n_c, repeats)
    p28, _, m28 = _peak_step_time(TIMING["peak_scenario"][n_long], n_long, repeats)
    enters = SCENARIO["step_time"] - base.n_c * base.Ts
    return [
        Claim.measure("exec_peak_nc10", f"{p10 * 1e3:.2f} ms at t = {t10:.2f} s (median {m10 * 1e3:.2f} ms)", p10,
                      f"whole control step, warm DAQP, per-instant minimum of {repeats} runs. The peak comes "
                      f"when the step enters the preview window (t = {enters:.2f} s), not at the step itself: "
                      "the preview makes the controller act early."),
        Claim.measure("exec_worst_nc28", f"{p28 * 1e3:.2f} ms (median {m28 * 1e3:.2f} ms)", p28,
                      "figure-of-8, first (cold) instant excluded; see the timing chapter for all backends."),
    ]


def with_causes(claims: list[Claim], causes: dict) -> list[Claim]:
    """``claims`` with the ``cause`` of every claim that differs taken from ``causes`` (key -> text).

    A differing claim that ``causes`` does not cover gets "not attributed (no evaluator in the
    attribution study)".
    """
    return [dataclasses.replace(c, cause=causes.get(c.key, "not attributed (no evaluator in the attribution study)"))
            if c.verdict == "differs" else c for c in claims]


def compute_scoreboard(*, repeats: int = 3, progress: bool = False, causes: bool = True) -> list[Claim]:
    """Recompute every claim of :data:`cmdlib.paper.CLAIMS`, in its order.

    Parameters
    ----------
    repeats : int
        Repeated closed loops for the execution-time claims (per-instant minimum), >= 1.
    progress : bool
        Show a progress bar (tqdm, on stderr) over the groups of claims.
    causes : bool
        Fill the ``cause`` of the differing claims from the attribution study
        (:func:`cmdlib.analysis.attribution.claim_causes`; cached on disk, several minutes on an
        empty cache: ``python -m cmdlib cache rebuild`` precomputes it).

    Returns
    -------
    list of Claim
    """
    repeats = check_count("repeats", repeats, 1)
    base = paper_settings()
    design = design_controller(base)
    steps = [lambda: _mas_claims(base, design), lambda: _cinf_claims(base, design), _section_claims,
             _regulation_claims, lambda: _figure8_claims(base), _input_claims, _fig9_claims,
             lambda: _timing_claims(base, repeats)]
    iterator: Any = steps
    if progress:
        from tqdm import tqdm

        iterator = tqdm(steps, desc="scoreboard", file=sys.stderr)
    claims = [c for step in iterator for c in step()]
    return with_causes(claims, attribution.claim_causes()) if causes else claims


def scoreboard_rows(claims: list[Claim]) -> list[dict]:
    """Claims as plain dictionaries (the JSON records).

    Parameters
    ----------
    claims : list of Claim

    Returns
    -------
    list of dict
        The fields of :class:`Claim`.
    """
    return [dataclasses.asdict(c) for c in claims]


def table_rows(claims: list[Claim]) -> list[dict]:
    """The rows of the scoreboard table, a verdict in bold where it differs.

    Parameters
    ----------
    claims : list of Claim

    Returns
    -------
    list of dict
        Keys ``claim``, ``paper``, ``cmdlib``, ``tolerance``, ``verdict``, ``cause``, ``note`` (for
        :func:`cmdlib.report.markdown_table`).
    """
    return [{"claim": c.claim, "paper": c.paper, "cmdlib": c.measured, "tolerance": c.tolerance,
             "verdict": f"**{c.verdict}**" if c.verdict == "differs" else c.verdict, "cause": c.cause,
             "note": c.note} for c in claims]


def verdict_counts(claims: list[Claim]) -> dict:
    """How many claims got each verdict.

    Parameters
    ----------
    claims : list of Claim

    Returns
    -------
    dict
        ``{verdict: count}`` for every one of :data:`VERDICTS`, in that order.
    """
    return {v: sum(c.verdict == v for c in claims) for v in VERDICTS}


def scoreboard_report(claims: list[Claim]) -> dict:
    """The scoreboard as JSON data: ``{"claims": [...], "counts": {verdict: n}}``.

    Parameters
    ----------
    claims : list of Claim

    Returns
    -------
    dict
        For :func:`cmdlib.report.write_json`.
    """
    return {"claims": scoreboard_rows(claims), "counts": verdict_counts(claims)}
