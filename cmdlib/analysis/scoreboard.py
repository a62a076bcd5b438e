"""The reproduction scoreboard: every numeric claim of the paper measured by one evaluator.

:func:`evaluate` measures claim ``key`` of :data:`cmdlib.paper.CLAIMS` (designs, exact set
computations, closed loops on the nonlinear plant) under a :class:`Variant` of the
configuration (model, velocity limits, settings changes, counting convention) and judges it
(:func:`verdict`): ``reproduced`` within the claim's tolerance, ``differs``, or ``improved``
(an execution time cmdlib beats; the paper's solver and machine are not ours). :data:`BASELINE`
(Table I, the paper's settings) is the scoreboard, :func:`compute_scoreboard`; the attribution
study (:mod:`cmdlib.analysis.attribution`) evaluates the same claims under its factors and gives
each claim that differs its ``cause`` (computed, never typed). Results are cached on disk by
claim, configuration and code version; the execution times are measured afresh.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from cmdlib import closedloop
from cmdlib.cache import cached, code_version
from cmdlib.closedloop import (SCENARIOS, cross_coupling_peak, input_violation, mas_entry_time, output_violation,
                               run_scenario, scenario_settings, stopping_distance_and_time)
from cmdlib.controller import ControllerSettings, fig5_settings, fig6_settings, paper_settings
from cmdlib.controller.design import MAS_SETTING_FIELDS
from cmdlib.model import N_U, OUTPUT_NAMES, Model
from cmdlib.paper import AUTHOR_VELOCITY_OCTAGON, CLAIMS, SCENARIO, TIMING, PaperClaim
from cmdlib.sets import Polytope
from cmdlib.validate import check_count

from .feasibility import VELOCITY_LIMITS, design_of, max_step_translation, smallest_covering_n_c
from .timing import time_runs

__all__ = ["VERDICTS", "verdict", "Claim", "Variant", "BASELINE", "variant_design", "COUNTING", "RUN_CLAIMS",
           "BASELINE_ONLY", "evaluate", "steady_state_rows", "with_causes", "compute_scoreboard", "scoreboard_rows",
           "table_rows", "verdict_counts", "scoreboard_report"]

#: Possible verdicts, see the module docstring.
VERDICTS = ("reproduced", "differs", "improved")
_NAMESPACE = "scoreboard"
_N_OUT = len(OUTPUT_NAMES)
_N_C_MAX = 24  # largest horizon the covering search tries


def _version() -> str:
    return code_version(sys.modules[__name__], closedloop)


def verdict(claim: PaperClaim, measured: float | None) -> str:
    """``claim.agrees(measured)`` in words: "improved"/"differs" for an execution time, else "reproduced"/"differs"."""
    if claim.tolerance == "below":
        return "improved" if claim.agrees(measured) else "differs"
    return "reproduced" if claim.agrees(measured) else "differs"


@dataclass(frozen=True)
class Claim:
    """One claim of :data:`cmdlib.paper.CLAIMS` (``key``) beside cmdlib's measurement.

    ``claim``, ``paper`` and ``tolerance`` are the paper's side in words; ``measured`` is cmdlib's
    value as text and ``measured_value`` the number compared (None for a statement); ``note`` says
    how it was measured and ``cause`` what reproduces a differing claim (the attribution study).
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
        """The claim ``CLAIMS[key]`` with a measurement (``verdict_``: of a statement, else :func:`verdict`)."""
        pc = CLAIMS[key]
        return cls(key, f"{pc.text} ({pc.section})", pc.shown, measured, pc.value, measured_value,
                   pc.describe_tolerance(), verdict(pc, measured_value) if verdict_ is None else verdict_, note)


@dataclass(frozen=True)
class Variant:
    """One change of the reproduction's configuration (:data:`BASELINE`: none), named ``label``.

    ``family``: "baseline", "model", "limits", "weights", "convention", "counting" or
    "combination". ``model`` is the design model and the plant (None: Table I, or a scenario's
    own). ``changes`` are applied in order by :meth:`apply`: a :class:`ControllerSettings` field and
    its value, ``("torque", tau)``, ``("slack_order", p)`` (output ``i`` takes the slack weights at
    position ``p[i]``) or ``("preview", "authors")`` (their ``n_r`` blocks: ``n_r = n_c - 1``).
    ``counting`` is a convention of :data:`COUNTING` (None: cmdlib's).
    """

    label: str
    family: str
    model: Model | None = None
    velocity: str = "box"
    changes: tuple = ()
    counting: str | None = None

    def __post_init__(self):
        if self.velocity not in VELOCITY_LIMITS:
            raise ValueError(f"velocity must be one of {VELOCITY_LIMITS}, got {self.velocity!r}")
        if self.model is not None and not isinstance(self.model, Model):
            raise TypeError(f"model must be a cmdlib.model.Model, got {type(self.model).__name__}")
        object.__setattr__(self, "changes", tuple((str(k), v) for k, v in self.changes))

    def apply(self, settings: ControllerSettings) -> ControllerSettings:
        """``settings`` with the changes applied."""
        s = settings
        for name, value in self.changes:
            if name == "torque":
                s = dataclasses.replace(s, limits=dataclasses.replace(s.limits, torque=value))
            elif name == "slack_order":
                s = dataclasses.replace(s, slack_weights_initial=tuple(s.slack_weights_initial[i] for i in value),
                                        slack_weights_shared=tuple(s.slack_weights_shared[i] for i in value))
            elif name == "preview":
                s = dataclasses.replace(s, n_r=s.n_c - 1)
            else:
                s = dataclasses.replace(s, **{name: value})
        return s

    def with_torque(self, tau: float) -> "Variant":
        """This variant with the torque limit ``tau`` (N m) added to its changes."""
        return dataclasses.replace(self, label=f"{self.label}, tau_bar = {tau:.4g} N m",
                                   changes=self.changes + (("torque", float(tau)),))

    @property
    def changes_mas(self) -> bool:
        """Whether the variant can change the MAS (38): its model, velocity limits or a MAS setting."""
        fields = set(MAS_SETTING_FIELDS) | {"torque", "preview", "n_r"}
        return self.model is not None or self.velocity != "box" or any(n in fields for n, _ in self.changes)


#: The reproduction's configuration: Table I, the paper's box limits, the settings of cmdlib.paper.
BASELINE = Variant("cmdlib (Table I, paper settings)", "baseline")


def variant_design(variant: Variant, settings: ControllerSettings):
    """The design of ``variant.apply(settings)`` on the variant's model and velocity limits (memoised)."""
    return design_of(variant.apply(settings), variant.model, variant.velocity)


def _output_pairs(design) -> int:
    row, step = np.asarray(design.mas.row), np.asarray(design.mas.step)
    out = row >= 2 * N_U
    return int(len({(int((r - 2 * N_U) % _N_OUT), int(s)) for r, s in zip(row[out], step[out])}))


def _base(design) -> int:
    return N_U * design.n_c + design.layout.n_cinf


#: Counting conventions of the counting claims: label -> count from a design. The first is cmdlib's.
COUNTING: Mapping[str, Mapping[str, Callable]] = {
    "mas_output_rows": {
        "output rows": lambda d: d.n_output_rows,
        "input rows": lambda d: int(np.count_nonzero(np.asarray(d.mas.row) < 2 * N_U)),
        "(output, step) pairs (upper and lower bound once)": _output_pairs,
        "output rows before the steady-state rows": lambda d: int(np.count_nonzero(
            (np.asarray(d.mas.row) >= 2 * N_U) & (np.asarray(d.mas.step) >= 0))),
    },
    "dof_without_slack": {
        "4 n_c + 4 (c_hat, c_inf)": lambda d: d.dof_by_scheme()["none"],
        "4 n_c (c_hat only)": lambda d: N_U * d.n_c,
        "4 n_c + n_s (c_hat and the shared slacks, no c_inf)": lambda d: N_U * d.n_c + d.n_s,
        "4 n_c + 4 + n_s (every variable of the shared scheme)": lambda d: _base(d) + d.n_s,
        "4 (n_c + 1) + 4 (the n_c + 1 blocks printed in (19))": lambda d: N_U * (d.n_c + 1) + d.layout.n_cinf,
    },
    "dof_individual_slack": {
        "4 n_c + 4 + one slack per output row": lambda d: d.dof_by_scheme()["individual"],
        "4 n_c + one slack per output row (no c_inf)": lambda d: N_U * d.n_c + d.n_output_rows,
        "4 n_c + n_s + one slack per output row (the 52 plus the rows)":
            lambda d: N_U * d.n_c + d.n_s + d.n_output_rows,
        "4 n_c + 4 + one slack per (output, step) pair": lambda d: _base(d) + _output_pairs(d),
    },
}


def _count(key: str, variant: Variant, design) -> float:
    table = COUNTING[key]
    label = next(iter(table)) if variant.counting is None else variant.counting
    if label not in table:
        raise ValueError(f"counting for {key!r} must be one of {list(table)}, got {label!r}")
    return float(table[label](design))


def steady_state_rows(variant: Variant = BASELINE) -> dict:
    """Whether the MAS (38) of ``variant`` without its steady-state rows is the plain Gilbert-Tan MAS (cached).

    cmdlib adds the epsilon-tightened steady-state rows (departure 9 of :mod:`cmdlib.controller`),
    the authors' ``construct_mas`` none. The other rows ``P0`` contain the plain MAS and equal it iff
    every row ``g`` of ``G Psi^j``, ``j <= j* + 1`` (``j*`` the determinedness index), holds on ``P0``:
    one LP per row not in ``P0``. Returns the MAS's ``input`` and ``output`` rows, the
    ``steady_input`` and ``steady_output`` rows among them, ``plain``, ``worst_excess`` (the largest
    ``(max g'Z - f) / |g|``; plain when at most ``settings.mas_tol``) and ``lps``.
    """
    def compute() -> dict:
        d = variant_design(variant, paper_settings())
        mas = d.mas
        row, step = np.asarray(mas.row), np.asarray(mas.step)
        inputs, keep = row < 2 * N_U, step >= 0
        P0 = Polytope(np.asarray(mas.F)[keep], np.asarray(mas.t)[keep])
        kept = set(zip(step[keep].tolist(), row[keep].tolist()))
        G, f, Psi = np.asarray(d.G), np.asarray(d.f), np.asarray(d.Psi)
        G_j, worst, lps = G.copy(), -math.inf, 0
        for j in range(int(mas.determinedness) + 2):
            for i in range(G.shape[0]):
                norm = float(np.linalg.norm(G_j[i]))
                if (j, i) not in kept and norm > 0:
                    worst, lps = max(worst, (P0.maximise(G_j[i]).value - f[i]) / norm), lps + 1
            G_j = G_j @ Psi
        return {"input": int(inputs.sum()), "output": int((~inputs).sum()),
                "steady_input": int((inputs & ~keep).sum()), "steady_output": int((~inputs & ~keep).sum()),
                "plain": bool(worst <= d.settings.mas_tol), "worst_excess": float(worst), "lps": lps}

    key = {"model": variant.model, "velocity": variant.velocity, "settings": variant.apply(paper_settings())}
    return cached(f"{_NAMESPACE}-steady-state", key, compute, version=_version())


def _steady_state_text(found: dict) -> str:
    k = found["steady_input"] + found["steady_output"]
    kind = "input" if found["steady_output"] == 0 else "input and output"
    if not found["plain"]:
        return (f" Without its {k} steady-state rows the MAS is not the plain one (a row of G Psi^j is violated "
                f"by {found['worst_excess']:.2g}).")
    return (f" Its {k} steady-state rows are {kind} rows; without them every row of G Psi^j up to j* + 1 still "
            f"holds ({found['lps']} LPs), so the other {found['input'] - found['steady_input']} input and "
            f"{found['output'] - found['steady_output']} output rows are the plain MAS that the authors' "
            "construct_mas builds.")


def _diag(values) -> str:
    return "diag(" + ", ".join(f"{v:g}" for v in values) + ")"


def _mas_rows(v: Variant) -> Claim:
    d = variant_design(v, paper_settings())
    summ = d.summary()
    value = _count("mas_output_rows", v, d)
    limits = (f"box limits on v_x and v_y (the authors' code uses a {2 * len(AUTHOR_VELOCITY_OCTAGON)}-row polygon)."
              if v.velocity == "box" else "the authors' velocity octagon.")
    note = (f"{summ['mas_rows']} MAS rows in all ({summ['mas_input_rows']} input rows), determinedness "
            f"{summ['mas_determinedness']}, eps = {summ['mas_eps']:g}; {limits}")
    return Claim.measure("mas_output_rows", f"{value:g}", value,
                         note + (_steady_state_text(steady_state_rows(v)) if v == BASELINE else ""))


def _dof(key: str, v: Variant) -> Claim:
    d = variant_design(v, paper_settings())
    dof, value, rows = d.dof_by_scheme(), _count(key, v, d), d.n_output_rows
    paper_dof, paper_rows = CLAIMS["dof_without_slack"], CLAIMS["mas_output_rows"]
    if key == "dof_without_slack":
        text = f"{dof['none']} (no slack), {dof['shared']} (shared slack)" if v.counting is None else f"{value:g}"
        return Claim.measure(key, text, value,
                             f"4 n_c + 4 = {4 * d.n_c + 4} counts c_hat and c_inf. The paper's {paper_dof.shown} "
                             f"equals 4 n_c + n_s = {4 * d.n_c} + {d.n_s}: c_inf not counted and the shared slacks "
                             "counted.")
    return Claim.measure(key, f"{value:g}", value,
                         f"4 n_c + 4 + one slack per MAS output row ({rows}); the paper's "
                         f"{CLAIMS[key].shown} = {paper_dof.shown} + {paper_rows.value:g} adds its "
                         f"~{paper_rows.value:g} output rows to its {paper_dof.shown}, so its two counts do not come "
                         "from one convention.")


def _n_s(v: Variant) -> Claim:
    d = variant_design(v, paper_settings())
    return Claim.measure("n_s", f"{d.n_s}", float(d.n_s), f"individual slacks for the first n_i = "
                         f"{d.settings.n_i} steps, one shared per state: sum(n_i + 1).")


def _step_without_cinf(v: Variant) -> Claim:
    no_cinf = variant_design(v, dataclasses.replace(paper_settings(), use_c_inf=False))
    free = {ax: max_step_translation(no_cinf, ax).value for ax in ("y", "x")}
    hard = {ax: max_step_translation(no_cinf, ax, slack="zero").value for ax in ("y", "x")}
    return Claim.measure("step_without_cinf",
                         f"{hard['y']:.2f} m (y), {hard['x']:.2f} m (x) with hard output rows; "
                         f"{free['y']:.2f} / {free['x']:.2f} m with free slacks", min(hard.values()),
                         f"exact LP over the step size from rest (simulation settings, R = "
                         f"{no_cinf.settings.R[0][0]:g} I). Whether the step enters the preview gradually or at once "
                         "makes no difference: intermediate references act through B like a perturbation c, which "
                         "is free.")


def _step_with_cinf(v: Variant) -> Claim:
    step = max_step_translation(variant_design(v, paper_settings()), "y")
    return Claim.measure("step_with_cinf", "unbounded" if step.unbounded else f"{step.value:.3g} m", None,
                         "same LP with the c_inf columns: unbounded means every step is feasible.",
                         "reproduced" if step.unbounded else "differs")


def _covering_n_c(v: Variant, figure_settings: Callable[[int], ControllerSettings]) -> int | None:
    return smallest_covering_n_c(settings_for=lambda n: v.apply(figure_settings(n)), n_c_max=_N_C_MAX,
                                 model=v.model, velocity=v.velocity)


def _fig5_min_nc(v: Variant) -> Claim:
    n5, s = _covering_n_c(v, fig5_settings), v.apply(fig5_settings(1))
    return Claim.measure("fig5_min_nc", f"{n5}", None if n5 is None else float(n5),
                         f"Q = {_diag(s.Q)}, R = {s.R[0][0]:g} I, section through the origin, slacks free; "
                         "four corner LPs per n_c (the section is convex).")


def _fig6_small_nc(v: Variant) -> Claim:
    n6, n5, s = _covering_n_c(v, fig6_settings), evaluate("fig5_min_nc", v).measured_value, v.apply(fig6_settings(1))
    return Claim.measure("fig6_small_nc", f"{n6}", None if n6 is None else float(n6),
                         f"Q = {_diag(s.Q)}, R = {s.R[0][0]:g} I; reproduced when smaller than Fig 5's "
                         f"(which needs {None if n5 is None else int(n5)}).",
                         "reproduced" if (n6 is not None and n5 is not None and n6 < n5) else "differs")


#: Claims measured on closed-loop runs: claim -> scenario.
RUN_CLAIMS = {"stopping_distance": "regulation-vy1", "mas_entry_time": "regulation-vy1", "cross_coupling": "figure8",
              "fig9_overshoot": "disturbance-vy"}


def _run(scenario: str, variant: Variant) -> dict:
    """What the claims read from one closed loop of ``scenario`` under ``variant`` (model as plant), cached."""
    def compute() -> dict:
        sc = SCENARIOS[scenario]
        model = sc.model if variant.model is None else variant.model
        design = design_of(variant.apply(scenario_settings(scenario)), model, variant.velocity)
        res = run_scenario(scenario, settings=variant.apply(sc.base_settings()), params=model, design=design)
        out = {"fell": res.fall_time is not None, "fall_time": res.fall_time, "input_violation": input_violation(res),
               "n_clipped": int(np.sum(res.clipped)), "n_steps": int(np.asarray(res.clipped).size)}
        if out["fell"]:
            return out
        if scenario in ("regulation-vy1", "disturbance-vy"):
            stop = stopping_distance_and_time(res)
            out |= {"stopping_distance": stop.stopping_distance, "stopping_time": stop.stopping_time,
                    "return_overshoot": stop.return_overshoot, "mas_entry_time": mas_entry_time(res),
                    "theta_p_violation": output_violation(res)["theta_p"]}
        if scenario == "figure8":
            out["cross_coupling"] = cross_coupling_peak(res)
        return out

    key = {"scenario": scenario, "model": variant.model, "velocity": variant.velocity,
           "settings": variant.apply(scenario_settings(scenario))}
    return cached(f"{_NAMESPACE}-run", key, compute, version=_version())


def _run_claim(key: str, v: Variant) -> Claim:
    r = _run(RUN_CLAIMS[key], v)
    if r["fell"]:
        return Claim.measure(key, "fell", None, f"the robot fell at t = {r['fall_time']:.3f} s.")
    if key == "stopping_distance":
        return Claim.measure(key, f"{r['stopping_distance']:.3f} m", r["stopping_distance"],
                             f"distance travelled until v_y first reaches 0 (after {r['stopping_time']:.3f} s); "
                             "nonlinear plant, simulation settings.")
    if key == "mas_entry_time":
        t = r["mas_entry_time"]
        return Claim.measure(key, "never" if t is None else f"{t:.3f} s", t,
                             "first instant after which the state stays in the MAS (the unconstrained law is feasible).")
    if key == "cross_coupling":
        n_c = variant_design(v, scenario_settings("figure8")).n_c
        return Claim.measure(key, f"{r['cross_coupling']:.2e} rad", r["cross_coupling"],
                             f"max |phi - r_phi| on the nonlinear plant (projected Coriolis term), n_c = {n_c}.")
    over = r["return_overshoot"]
    return Claim.measure(key, f"{over * 100:.1f} cm past the origin", over,
                         f"overshoot past y = 0 on the return; theta_p rides up to {r['theta_p_violation']:.3f} rad "
                         "above its limit because the shared theta_p slack, once non-zero, relaxes every later step.")


def _input_limit(v: Variant) -> Claim:
    """The torque limit over every named scenario, from the controller's input before the safety clip."""
    runs = {name: _run(name, v) for name in SCENARIOS}
    where = max(runs, key=lambda name: runs[name]["input_violation"])  # the first of equal maxima
    worst = max(runs[where]["input_violation"], 0.0)
    clipped = {name: r["n_clipped"] for name, r in runs.items() if r["n_clipped"]}
    steps = sum(r["n_steps"] for r in runs.values())
    return Claim.measure("input_limit", f"max excess {worst:.1e} N m ({where})", worst,
                         f"largest excess of the controller's own input over the limit before the safety clip, every "
                         f"named scenario ({', '.join(SCENARIOS)}) on the nonlinear plant; {sum(clipped.values())} of "
                         f"{steps} steps in {len(clipped)} of {len(runs)} runs needed the clip"
                         + (f" ({', '.join(f'{n}: {k}' for n, k in clipped.items())})." if clipped else "."))


def _peak_step_time(name: str, n_c: int, repeats: int) -> tuple[float, float, float]:
    """Per-instant minimum over ``repeats`` replays of the run's states (:func:`cmdlib.analysis.timing.time_runs`)
    of the whole control-step time (s): (peak, time of peak, median); the first instant (a cold solve from
    an empty working set) is excluded."""
    run = time_runs({name: (name, n_c)}, repeats=repeats)[name]
    st = np.asarray(run.step_time)
    k = 1 + int(np.argmax(st[1:]))
    return float(st[k]), float(run.t[k]), float(np.median(st))


def _timing(key: str, repeats: int) -> Claim:
    """Peak execution times at n_c = 10 (Fig 7) and at the long horizon (Section IV-B)."""
    n_c = paper_settings().n_c
    if key == "exec_peak_nc10":
        p10, t10, m10 = _peak_step_time(TIMING["peak_scenario"][n_c], n_c, repeats)
        enters = SCENARIO["step_time"] - n_c * paper_settings().Ts
        return Claim.measure(key, f"{p10 * 1e3:.2f} ms at t = {t10:.2f} s (median {m10 * 1e3:.2f} ms)", p10,
                             f"whole control step, warm DAQP, per-instant minimum of {repeats} runs. The peak comes "
                             f"when the step enters the preview window (t = {enters:.2f} s), not at the step itself: "
                             "the preview makes the controller act early.")
    n_long = SCENARIO["figure8_long_n_c"]
    p28, _, m28 = _peak_step_time(TIMING["peak_scenario"][n_long], n_long, repeats)
    return Claim.measure(key, f"{p28 * 1e3:.2f} ms (median {m28 * 1e3:.2f} ms)", p28,
                         "figure-of-8, first (cold) instant excluded; see the timing chapter for all backends.")


_MEASURES: Mapping[str, Callable[[Variant], Claim]] = {
    "mas_output_rows": _mas_rows, "dof_without_slack": lambda v: _dof("dof_without_slack", v),
    "dof_individual_slack": lambda v: _dof("dof_individual_slack", v), "n_s": _n_s,
    "step_without_cinf": _step_without_cinf, "step_with_cinf": _step_with_cinf, "fig5_min_nc": _fig5_min_nc,
    "fig6_small_nc": _fig6_small_nc, "input_limit": _input_limit}
#: Claims measured only on the baseline: the execution times and the limit over every named scenario.
BASELINE_ONLY = ("input_limit", "exec_peak_nc10", "exec_worst_nc28")


def evaluate(key: str, variant: Variant = BASELINE, *, repeats: int = 3) -> Claim:
    """Measure claim ``key`` of :data:`cmdlib.paper.CLAIMS` under ``variant``: the one claim evaluator.

    ``variant``: :data:`BASELINE` (the scoreboard's value) is the only one the claims of
    :data:`BASELINE_ONLY` take; ``repeats``: closed loops of an execution-time claim (per-instant
    minimum), >= 1. The :class:`Claim`'s ``measured_value`` is None for a statement or where the
    quantity does not exist (the run fell, no MAS entry, no covering n_c up to 24).
    """
    if key not in CLAIMS:
        raise ValueError(f"key must be one of {tuple(CLAIMS)}, got {key!r}")
    if key in BASELINE_ONLY and variant != BASELINE:
        raise ValueError(f"claim {key!r} is measured on the baseline only, got variant {variant.label!r}")
    if variant.counting is not None and key not in COUNTING:
        raise ValueError(f"counting {variant.counting!r} applies to {tuple(COUNTING)}, not to {key!r}")
    if key.startswith("exec_"):
        return _timing(key, check_count("repeats", repeats, 1))
    if key in RUN_CLAIMS:
        return _run_claim(key, variant)
    if key == "input_limit":
        return _input_limit(variant)
    base = {"step_without_cinf": dataclasses.replace(paper_settings(), use_c_inf=False),
            "fig5_min_nc": fig5_settings(1), "fig6_small_nc": fig6_settings(1)}.get(key, paper_settings())
    config = {"claim": key, "counting": variant.counting, "model": variant.model, "velocity": variant.velocity,
              "settings": variant.apply(base)}
    return cached(f"{_NAMESPACE}-claim", config, lambda: _MEASURES[key](variant), version=_version())


def with_causes(claims: list[Claim], causes: Mapping[str, str]) -> list[Claim]:
    """``claims`` with the ``cause`` of every claim that differs from ``causes`` (key -> text; else "not attributed")."""
    return [dataclasses.replace(c, cause=causes.get(c.key, "not attributed (no evaluator in the attribution study)"))
            if c.verdict == "differs" else c for c in claims]


def compute_scoreboard(*, repeats: int = 3, progress: bool = False, causes: Mapping[str, str] | None = None,
                       keys=None) -> list[Claim]:
    """:func:`evaluate` every claim of :data:`cmdlib.paper.CLAIMS` (or ``keys``) on the baseline, in order.

    ``repeats`` as in :func:`evaluate`; ``progress``: a tqdm bar (stderr); ``causes``: claim -> cause
    (:func:`cmdlib.analysis.attribution.claim_causes`, see :func:`with_causes`). Returns a list of :class:`Claim`.
    """
    repeats = check_count("repeats", repeats, 1)
    iterator: Any = list(CLAIMS if keys is None else keys)
    if progress:
        from tqdm import tqdm
        iterator = tqdm(iterator, desc="scoreboard", file=sys.stderr)
    claims = [evaluate(key, repeats=repeats) for key in iterator]
    return claims if causes is None else with_causes(claims, causes)


def scoreboard_rows(claims: list[Claim]) -> list[dict]:
    """Claims as plain dictionaries of their fields (the JSON records)."""
    return [dataclasses.asdict(c) for c in claims]


def table_rows(claims: list[Claim], *, compact: bool = False) -> list[dict]:
    """Rows for :func:`cmdlib.report.markdown_table`: ``claim``, ``paper``, ``cmdlib``, ``tolerance``, ``verdict``
    (in bold where it differs), ``cause`` (when some claim has one) and ``note``.

    ``compact`` folds the cause and the note of each row into one toggle (an HTML ``<details>`` in a
    last column ``details``), so that the table fits a 1280 px screen without scrolling sideways.
    """
    with_cause = any(c.cause for c in claims)
    rows = []
    for c in claims:
        row = {"claim": c.claim, "paper": c.paper, "cmdlib": c.measured, "tolerance": c.tolerance,
               "verdict": f"**{c.verdict}**" if c.verdict == "differs" else c.verdict}
        if compact:
            summary, text = ("cause, note", f"*Cause*: {c.cause}. *Note*: {c.note}") if c.cause else ("note", c.note)
            row["details"] = f"<details><summary>{summary}</summary>{text}</details>"
        else:
            row |= ({"cause": c.cause} if with_cause else {}) | {"note": c.note}
        rows.append(row)
    return rows


def verdict_counts(claims: list[Claim]) -> dict:
    """``{verdict: count}`` for every one of :data:`VERDICTS`, in that order."""
    return {v: sum(c.verdict == v for c in claims) for v in VERDICTS}


def scoreboard_report(claims: list[Claim]) -> dict:
    """The scoreboard as JSON data: ``{"claims": [...], "counts": {verdict: n}}``."""
    return {"claims": scoreboard_rows(claims), "counts": verdict_counts(claims)}
