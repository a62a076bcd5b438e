"""The reproduction scoreboard: every numeric claim of the paper beside cmdlib's value.

:func:`compute_scoreboard` recomputes each claim listed at the end of
``REFERENCE_SETTINGS.md`` from the library (designs, set computations, closed
loops on the nonlinear plant) and returns one :class:`Claim` per line with the
paper's value, the measured value, the tolerance used and a verdict:

``reproduced``
    the measured value is within the stated tolerance of the paper's;
``differs``
    it is not; the ``note`` says by how much and the most likely reason;
``improved``
    an execution-time claim that cmdlib beats (the paper's solver and machine
    are not ours, so only the ratio is meaningful).

A claim that does not reproduce is reported as such, never hidden. Nothing is
cached here except what the called functions cache themselves (MAS, coverage
probes), so the scoreboard is regenerated on every book build.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

__all__ = ["Claim", "VERDICTS", "compute_scoreboard", "scoreboard_rows", "scoreboard_markdown", "write_json"]

#: Possible verdicts, see the module docstring.
VERDICTS = ("reproduced", "differs", "improved")


@dataclass(frozen=True)
class Claim:
    """One numeric claim of the paper and what cmdlib measures.

    Attributes
    ----------
    key : str
        Stable identifier.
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
        Settings used and, for a difference, its most likely reason.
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

    def __post_init__(self):
        if self.verdict not in VERDICTS:
            raise ValueError(f"verdict must be one of {VERDICTS}, got {self.verdict!r}")


def _rel_verdict(paper: float, measured: float, rtol: float) -> str:
    return "reproduced" if abs(measured - paper) <= rtol * abs(paper) else "differs"


def _peak_step_time(name: str, n_c: int, repeats: int) -> tuple[float, float, float]:
    """Per-instant minimum over repeats of the whole control-step time (s): (peak, time of peak, median).

    The minimum over repeated identical runs removes scheduler pre-emption (the runs are
    deterministic, so the same instant does the same work each time); the first instant is
    excluded (it is a cold solve from an empty working set). The garbage collector is
    paused during the runs, as in :mod:`cmdlib.bench`.
    """
    import gc

    from cmdlib.scenarios import run_scenario

    enabled = gc.isenabled()
    gc.collect()
    gc.disable()  # a real-time loop would not collect garbage mid-step either
    try:
        runs = [run_scenario(name, n_c=n_c) for _ in range(repeats)]
    finally:
        if enabled:
            gc.enable()
    st = np.min(np.stack([r.step_time for r in runs]), axis=0)
    k = 1 + int(np.argmax(st[1:]))
    return float(st[k]), float(runs[0].t[k]), float(np.median(st))


def compute_scoreboard(*, repeats: int = 3, progress: bool = False) -> list[Claim]:
    """Recompute every numeric claim of the paper (``REFERENCE_SETTINGS.md``, last section).

    Parameters
    ----------
    repeats : int
        Repeated closed loops for the execution-time claims (per-instant minimum).
    progress : bool
        Show a progress bar over the claims.

    Returns
    -------
    list of Claim
    """
    from cmdlib import feasibility, simulate
    from cmdlib.controller import design_controller, paper_settings
    from cmdlib.scenarios import SCENARIOS, run_scenario

    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats!r}")
    steps: list[tuple[str, Callable[[], list[Claim]]]] = []
    base = paper_settings()
    design = design_controller(base)
    summ = design.summary()

    def mas_claims():
        rows = summ["mas_output_rows"]
        dof = design.dof_by_scheme()
        n_c = base.n_c
        return [
            Claim("mas_output_rows", "MAS output constraints, n_c = 10 (III-G)", "about 90", f"{rows}",
                  90.0, float(rows), "within 20 %", _rel_verdict(90.0, rows, 0.2),
                  f"{summ['mas_rows']} MAS rows in all ({summ['mas_input_rows']} input rows), determinedness "
                  f"{summ['mas_determinedness']}, eps = {summ['mas_eps']:g}. The count is insensitive to the "
                  "settings (R = 0.1 or 0.2, with or without the theta_p_dot weight); the author's 16-sided "
                  "(v_x, v_y) polygon and different prototype model are the likely cause."),
            Claim("dof_without_slack", "QP degrees of freedom without per-constraint slack (III-G)", "52",
                  f"{dof['none']} (no slack), {dof['shared']} (shared slack)", 52.0, float(dof["none"]),
                  "exact", "reproduced" if dof["none"] == 52 else "differs",
                  f"4 n_c + 4 = {4 * n_c + 4} counts c_hat and c_inf. The paper's 52 equals "
                  f"4 n_c + n_s = {4 * n_c} + 12: c_inf not counted and the shared slacks counted."),
            Claim("dof_individual_slack", "QP degrees of freedom with one slack per constraint (III-G)", "142",
                  f"{dof['individual']}", 142.0, float(dof["individual"]), "exact",
                  "reproduced" if dof["individual"] == 142 else "differs",
                  f"4 n_c + 4 + one slack per MAS output row ({rows}); the paper's 142 = 52 + 90 adds its "
                  "~90 output rows to its 52, so its two counts do not come from one convention."),
            Claim("n_s", "number of slack variables with sharing, n_i = (3, 1, 3, 1) (III-G)", "12",
                  f"{design.n_s}", 12.0, float(design.n_s), "exact",
                  "reproduced" if design.n_s == 12 else "differs",
                  "individual slacks for the first n_i steps, one shared per state: sum(n_i + 1)."),
        ]

    def cinf_claims():
        no_cinf = design_controller(dataclasses.replace(base, use_c_inf=False))
        free = {ax: feasibility.max_step_translation(no_cinf, ax).value for ax in ("y", "x")}
        hard = {ax: feasibility.max_step_translation(no_cinf, ax, slack="zero").value for ax in ("y", "x")}
        with_cinf = feasibility.max_step_translation(design, "y")
        v = min(hard.values())
        return [
            Claim("step_without_cinf", "largest feasible step translation without c_inf, n_c = 10 (III-D)",
                  "about 0.1 m",
                  f"{hard['y']:.2f} m (y), {hard['x']:.2f} m (x) with hard output rows; "
                  f"{free['y']:.2f} / {free['x']:.2f} m with free slacks",
                  0.1, v, "within a factor 2", "reproduced" if 0.05 <= v <= 0.2 else "differs",
                  "exact LP over the step size from rest (simulation settings, R = 0.2 I). Whether the step "
                  "enters the preview gradually or at once makes no difference: intermediate references "
                  "act through B like a perturbation c, which is free. With Table I the LQR law is gentle "
                  "enough that a position error of this size already lies inside the MAS; the paper's "
                  "0.1 m comes from its own (stiffer) prototype model."),
            Claim("step_with_cinf", "with c_inf every reference step is feasible (III-D)", "all steps",
                  "unbounded" if with_cinf.unbounded else f"{with_cinf.value:.3g} m", None, None,
                  "LP unbounded", "reproduced" if with_cinf.unbounded else "differs",
                  "same LP with the c_inf columns."),
        ]

    def section_claims():
        n5 = feasibility.smallest_covering_n_c("fig5")
        n6 = feasibility.smallest_covering_n_c("fig6")
        return [
            Claim("fig5_min_nc", "Fig 5: smallest n_c whose MCAS covers |v_y| <= 3, |theta_p| <= 0.4",
                  "8", f"{n5}", 8.0, None if n5 is None else float(n5), "exact",
                  "reproduced" if n5 == 8 else "differs",
                  "Q = diag(1,1,1,0,0,0,0,0), R = 0.1 I, section through the origin, slacks free; "
                  "four corner LPs per n_c (the section is convex)."),
            Claim("fig6_small_nc", "Fig 6: with theta_p_dot weighted 0.01 a small n_c covers the same set",
                  "small n_c", f"{n6}", None, None if n6 is None else float(n6), "smaller than Fig 5's",
                  "reproduced" if (n6 is not None and n5 is not None and n6 < n5) else "differs",
                  f"Q = diag(1,1,1,0,0,0,0,0.01), R = 0.2 I (Fig 5 needs {n5})."),
        ]

    def regulation_claims():
        r = run_scenario("regulation-vy1")
        stop = simulate.stopping_distance_and_time(r)
        t_mas = simulate.mas_entry_time(r)
        return [
            Claim("stopping_distance", "regulation from v_y = 1 m/s: stopping distance (IV-C)", "0.53 m",
                  f"{stop.stopping_distance:.3f} m", 0.53, stop.stopping_distance, "within 10 %",
                  _rel_verdict(0.53, stop.stopping_distance, 0.1),
                  f"distance travelled until v_y first reaches 0 (after {stop.stopping_time:.3f} s); "
                  "nonlinear plant, simulation settings. The paper's robot model and weights differ "
                  "from Table I in the author's code."),
            Claim("mas_entry_time", "regulation from v_y = 1 m/s: time to enter the MAS (IV-C)", "0.56 s",
                  "never" if t_mas is None else f"{t_mas:.3f} s", 0.56, t_mas, "within 10 %",
                  "differs" if t_mas is None else _rel_verdict(0.56, t_mas, 0.1),
                  "first instant after which the state stays in the MAS (the unconstrained law is feasible)."),
        ]

    def figure8_claims():
        r = run_scenario("figure8")
        peak = simulate.cross_coupling_peak(r)
        return [Claim("cross_coupling", "Fig 11: v_x-phi cross-coupling peak on the figure-of-8", "2e-2 rad",
                      f"{peak:.2e} rad", 2e-2, peak, "within a factor 2",
                      "reproduced" if 1e-2 <= peak <= 4e-2 else "differs",
                      "max |phi - r_phi| on the nonlinear plant, n_c = 10. Smaller here: the exact model "
                      "(Table I) and the projected Coriolis term; the paper's prototype model differs.")]

    def input_claims():
        worst, where = -math.inf, ""
        for name in SCENARIOS:
            r = run_scenario(name)
            v = simulate.input_violation(r)
            if v > worst:
                worst, where = v, name
        return [Claim("input_limit", "hard torque limit |tau| <= 0.1 N m never exceeded (IV)", "no violation",
                      f"max excess {max(worst, 0.0):.1e} N m ({where})", 0.0, max(worst, 0.0), "<= 1e-9 N m",
                      "reproduced" if worst <= 1e-9 else "differs",
                      f"every named scenario ({', '.join(SCENARIOS)}) on the nonlinear plant.")]

    def fig9_claims():
        r = run_scenario("disturbance-vy")
        stop = simulate.stopping_distance_and_time(r)
        over = stop.return_overshoot
        return [Claim("fig9_overshoot", "Fig 9: return to the origin after v_y = 2 m/s with no overshoot",
                      "no overshoot", f"{over * 100:.1f} cm past the origin", 0.0, over, "<= 5 mm",
                      "reproduced" if over <= 5e-3 else "differs",
                      "overshoot past y = 0 on the return; theta_p rides about 0.01-0.02 rad above its limit "
                      "because the shared theta_p slack, once non-zero, relaxes every later step.")]

    def timing_claims():
        p10, t10, m10 = _peak_step_time("step-y", 10, repeats)
        p28, _, m28 = _peak_step_time("figure8-nc28", 28, repeats)
        t_step = 2.0
        return [
            Claim("exec_peak_nc10", "Fig 7: execution time peaks at the reference step (3 ms, qpOASES)",
                  "3 ms", f"{p10 * 1e3:.2f} ms at t = {t10:.2f} s (median {m10 * 1e3:.2f} ms)", 3e-3, p10,
                  "faster than the paper", "improved" if p10 < 3e-3 else "differs",
                  f"whole control step, warm DAQP, per-instant minimum of {repeats} runs. The peak comes "
                  f"when the step enters the preview window (t = {t_step - base.n_c * base.Ts:.2f} s), "
                  "not at the step itself: the preview makes the controller act early."),
            Claim("exec_worst_nc28", "n_c = 28: worst-case execution time 6.4 ms, too slow for a 10 ms loop",
                  "6.4 ms", f"{p28 * 1e3:.2f} ms (median {m28 * 1e3:.2f} ms)", 6.4e-3, p28,
                  "faster than the paper", "improved" if p28 < 6.4e-3 else "differs",
                  "figure-of-8, first (cold) instant excluded; see the timing chapter for all backends."),
        ]

    steps = [("MAS and DoF", mas_claims), ("c_inf", cinf_claims), ("MCAS sections", section_claims),
             ("regulation", regulation_claims), ("figure-of-8", figure8_claims), ("input limits", input_claims),
             ("Fig 9", fig9_claims), ("timing", timing_claims)]
    claims: list[Claim] = []
    iterator: Any = steps
    if progress:
        from tqdm.auto import tqdm

        iterator = tqdm(steps, desc="scoreboard")
    for _, fn in iterator:
        claims.extend(fn())
    return claims


def scoreboard_rows(claims: list[Claim]) -> list[dict]:
    """Claims as plain dictionaries (JSON-ready).

    Parameters
    ----------
    claims : list of Claim

    Returns
    -------
    list of dict
    """
    return [dataclasses.asdict(c) for c in claims]


def scoreboard_markdown(claims: list[Claim]) -> str:
    """The scoreboard as a Markdown table (verdicts in bold where they differ).

    Parameters
    ----------
    claims : list of Claim

    Returns
    -------
    str
    """
    head = "| claim | paper | cmdlib | tolerance | verdict | note |\n|---|---|---|---|---|---|"
    lines = [head]
    for c in claims:
        verdict = f"**{c.verdict}**" if c.verdict == "differs" else c.verdict
        cells = [c.claim, c.paper, c.measured, c.tolerance, verdict, c.note]
        lines.append("| " + " | ".join(s.replace("|", "\\|") for s in cells) + " |")
    return "\n".join(lines)


def write_json(claims: list[Claim], path) -> Path:
    """Write the scoreboard as JSON: ``{"claims": [...], "counts": {verdict: n}}``.

    Parameters
    ----------
    claims : list of Claim
    path : str or Path

    Returns
    -------
    Path
    """
    path = Path(path)
    counts = {v: sum(c.verdict == v for c in claims) for v in VERDICTS}
    if path.parent != Path(""):
        path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"claims": scoreboard_rows(claims), "counts": counts}, indent=2) + "\n")
    return path
