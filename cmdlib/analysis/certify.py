r"""Worst-case solve time of the controller's QP, certified over its feasible set (Section IV timing).

The timing benchmark (:mod:`cmdlib.analysis.timing`) reports the worst step along the paper's
scenarios only.  Here the DAQP iteration count and the step time of the *real* control step
(:class:`cmdlib.controller.DualModeMPC` with the ``"daqp"`` backend, the same QP rows and the
same solver settings) are bounded over every state and reference preview where the QP (36)
is feasible, by sampling, an adversarial search and the scenario approach.

The set
-------
The QP is feasible at :math:`(x, \underline r)` iff some :math:`w` has
:math:`F_w w \le t - F_x x - F_r \underline r`.  The slacks are free (and enter their rows
with coefficient -1 only), so the softened output rows never bind: the feasible set is the
projection onto :math:`z = (x, \underline r)` of the lifted polytope
:math:`\{(z, v) : F_x x + F_r \underline r + F_v v \le t\}` over the hard (input) rows, with
:math:`v = (\hat{\underline c}, c_\infty)` (the MCAS of Section III-D with the preview).
It is unbounded along a common translation of positions and references, and (with
:math:`c_\infty`) along the position error, so it is intersected with a documented box
(:func:`state_box`): every pose and reference component within :data:`POSE_BOX` (m, rad for
the heading), ``theta_p`` and ``v_y`` within the expected violation set
(:data:`cmdlib.paper.EXPECTED_VIOLATION`), ``v_x`` and ``phi_dot`` within the same multiple
of their limits as ``v_y`` (3 times), ``theta_p_dot`` within
:data:`cmdlib.paper.SECTION_THROUGH_THETA_P_DOT`, the velocity and angle half-widths times
``box_scale``.

Sampling
--------
Hit-and-run (:func:`cmdlib.analysis.hit_and_run.hit_and_run`) on the lifted polytope
(with the box rows), projected onto :math:`z`.  The stationary law is uniform on the lifted
polytope, so the law of :math:`z` is the projection of it: its density is proportional to the
volume of the set of feasible :math:`v` at :math:`z` (denser in the middle of the feasible
set, thinner near its boundary).  The scenario statement below is about this law; the
adversarial search (:func:`adversarial_search`) explores the boundary that it under-samples.

Cold and warm start
-------------------
*Cold*: the controller is reset (empty working set, factorisation kept) and stepped at the
sample.  *Warm*: after that cold step the nominal prediction model is stepped one sample with
the applied input (:math:`x^+ = A x + B u`, the preview shifted with its last block held, (18))
and the controller is stepped again without a reset, so DAQP starts from the previous
working set, as at every step of a closed loop.  By recursive feasibility that second QP is
feasible.  A step whose QP-free test finds the state in the MAS solves no QP (0 iterations),
as the controller does.

Scenario bound
--------------
With :math:`N` independent samples and the worst observed count :math:`k`,
:math:`P(\text{a new sample needs more than } k) \le \epsilon` with confidence
:math:`1 - \beta` when :math:`N \ge \ln(1/\beta)/\epsilon` (the scenario approach for the
maximum: :math:`(1 - \epsilon)^N \le e^{-\epsilon N} \le \beta`).  Points of one chain are
correlated (``thin`` steps apart); the lag-1 autocorrelation of the iteration counts along
the chains is reported so the reader can judge the independence assumption, and
:func:`effective_epsilon` restates the bound with the AR(1) effective sample size.

Time
----
Iterations are turned into time by the per-iteration cost measured on this machine: the
fastest of ``repeats`` step times (the step's own cost, without the preemptions of a shared
machine) of calibration samples spanning the iteration counts, the worst ones included,
regressed on iterations (:func:`per_iteration_cost`).  The bound in ms is the larger of the
regression at the worst count and the slowest measured calibration time of that start; the
adversarial bound uses the adversarial count.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cmdlib.analysis.hit_and_run import ChainSamples, hit_and_run, lag_autocorrelation
from cmdlib.analysis.benchmark import TARGET_STEP_S
from cmdlib.analysis.start_tables import campaign_start_table
from cmdlib.analysis.machine import machine_info
from cmdlib.controller import ControllerDesign, DualModeMPC, design_controller, paper_settings
from cmdlib.model import N_X, N_Y, REFERENCE_NAMES, STATE_NAMES
from cmdlib.paper import EXPECTED_VIOLATION, SECTION_THROUGH_THETA_P_DOT, TIMING
from cmdlib.sets import Polytope

__all__ = ["CERTIFY_DIR", "load_certificate", "comparison_rows", "POSE_BOX", "DEFAULT_BETA", "certificate_settings", "state_box", "FeasibleSet", "feasible_set",
           "scenario_epsilon", "scenario_sample_size", "effective_sample_size", "effective_epsilon", "StepProbe",
           "StepCounts", "evaluate", "adversarial_search", "per_iteration_cost", "certify", "summary_rows"]

#: Half-width of the box of every pose and reference component (m; rad for phi, r_phi).
POSE_BOX = 2.0
#: Confidence parameter of the committed statements: P(violation) <= eps with prob. 1 - beta.
DEFAULT_BETA = 1e-6
#: Pose states (the translation directions of the set).
_POSE = ("x", "y", "phi")
#: Per-point arrays of :func:`per_iteration_cost` (the report's ``calibration``).
_CALIBRATION_KEYS = ("iterations", "min_ms", "median_ms", "start")
#: Worst samples kept in the report (for the plots), per start.
_KEEP_WORST = 300


def certificate_settings(n_c: int):
    """The controller certified: :func:`paper_settings` with ``n_c = n_r = n_c`` (``n_i`` clipped).

    The same settings as the timing benchmark's at that horizon
    (:func:`cmdlib.closedloop.scenario_settings` of the step scenarios).
    """
    base = paper_settings()
    return dataclasses.replace(base, n_c=n_c, n_r=n_c, n_i=tuple(min(v, n_c) for v in base.n_i))


def state_box(box_scale: float = 1.0, limits=None) -> dict[str, float]:
    """Half-widths of the box of each state (module docstring), keyed by state name.

    Parameters
    ----------
    box_scale : float
        Factor on the velocity and angle half-widths (not on the pose ones).
    limits : Limits, optional
        Output limits (default those of :func:`paper_settings`).

    Returns
    -------
    dict
        ``{state: half-width}`` for every name of :data:`cmdlib.model.STATE_NAMES`.
    """
    if not (isinstance(box_scale, (int, float)) and math.isfinite(box_scale) and box_scale > 0):
        raise ValueError(f"box_scale must be a finite number > 0, got {box_scale!r}")
    limits = paper_settings().limits if limits is None else limits
    ratio = EXPECTED_VIOLATION["v_y"] / limits.v_y
    half = {"theta_p": EXPECTED_VIOLATION["theta_p"], "v_y": EXPECTED_VIOLATION["v_y"],
            "v_x": ratio * limits.v_x, "phi_dot": ratio * limits.phi_dot,
            "theta_p_dot": SECTION_THROUGH_THETA_P_DOT}
    return {name: POSE_BOX if name in _POSE else float(box_scale) * half[name] for name in STATE_NAMES}


@dataclass(frozen=True, eq=False)
class FeasibleSet:
    """The lifted feasible polytope of a design, boxed (module docstring).

    Attributes
    ----------
    design : ControllerDesign
    poly : Polytope
        ``{y = (x, r, v) : hard rows, box}`` with ``r`` the flattened preview (18) and
        ``v = (c_hat, c_inf)``.
    box : dict
        Half-width per state (:func:`state_box`); references within :data:`POSE_BOX`.
    z_lower, z_upper : (n_z,) ndarray
        The box of ``z = (x, r)``.
    n_hard : int
        Hard (input) rows of the QP.
    """

    design: ControllerDesign
    poly: Polytope
    box: dict
    z_lower: np.ndarray
    z_upper: np.ndarray
    n_hard: int

    @property
    def n_z(self) -> int:
        """Dimension of ``z = (x, r)``."""
        return self.z_lower.size

    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(x, r_preview)`` of one ``z`` (the preview as ``(n_r + 1, 3)``)."""
        return z[:N_X], z[N_X:self.n_z].reshape(-1, N_Y)

    def z_names(self) -> list[str]:
        """Names of the coordinates of ``z``: the states, then ``r_x[1]``, ... per preview block."""
        blocks = (self.n_z - N_X) // N_Y
        return list(STATE_NAMES) + [f"{n}[{k + 1}]" for k in range(blocks) for n in REFERENCE_NAMES]


def feasible_set(design: ControllerDesign, box_scale: float = 1.0) -> FeasibleSet:
    """The boxed lifted polytope of the QP's feasible set for ``design`` (module docstring).

    Parameters
    ----------
    design : ControllerDesign
    box_scale : float
        See :func:`state_box`.

    Returns
    -------
    FeasibleSet
    """
    box = state_box(box_scale, design.settings.limits)
    hard = ~design.slack_map.any(axis=1) if design.n_s else np.ones(design.t.size, dtype=bool)
    n_v = design.w_s.start
    F = np.hstack([design.F_x, design.F_r, design.F_w[:, :n_v]])[hard]
    n_z = N_X + design.F_r.shape[1]
    half = np.concatenate([[box[n] for n in STATE_NAMES], np.full(n_z - N_X, POSE_BOX)])
    eye = np.eye(n_z, F.shape[1])
    A = np.vstack([F, eye, -eye])
    b = np.concatenate([design.t[hard], half, half])
    return FeasibleSet(design=design, poly=Polytope(A, b), box=box, z_lower=-half, z_upper=half,
                       n_hard=int(hard.sum()))


def scenario_epsilon(n_samples: int, beta: float = DEFAULT_BETA) -> float:
    """Violation level of the scenario bound for the maximum: ``ln(1/beta) / N``.

    With ``N`` independent samples and the worst observed value ``k``,
    ``P(a new sample exceeds k) <= epsilon`` with confidence ``1 - beta``.
    """
    if not (isinstance(n_samples, (int, np.integer)) and n_samples >= 1):
        raise ValueError(f"n_samples must be an integer >= 1, got {n_samples!r}")
    if not (0 < beta < 1):
        raise ValueError(f"beta must be in (0, 1), got {beta!r}")
    return math.log(1.0 / beta) / n_samples


def scenario_sample_size(epsilon: float, beta: float = DEFAULT_BETA) -> int:
    """Samples needed for the scenario bound of the maximum: ``N = ceil(ln(1/beta) / epsilon)``."""
    if not (0 < epsilon < 1):
        raise ValueError(f"epsilon must be in (0, 1), got {epsilon!r}")
    if not (0 < beta < 1):
        raise ValueError(f"beta must be in (0, 1), got {beta!r}")
    return math.ceil(math.log(1.0 / beta) / epsilon)


def effective_sample_size(n_samples: int, rho: float) -> float:
    """Effective number of independent samples of ``n`` chain samples with lag-1 correlation ``rho``.

    The AR(1) approximation ``n (1 - rho) / (1 + rho)`` (``n`` for ``rho <= 0`` or NaN): a
    rough correction of the scenario bound for correlated chain samples.
    """
    if not (isinstance(rho, (int, float)) and rho > 0):
        return float(n_samples)
    if rho >= 1:
        return 1.0
    return max(1.0, n_samples * (1.0 - rho) / (1.0 + rho))


def effective_epsilon(report) -> float:
    """Scenario epsilon of a report with :func:`effective_sample_size` in place of ``N``.

    Uses the larger lag-1 autocorrelation of the cold and warm iteration counts.
    """
    rho = max((report[k].get("lag1_autocorrelation") or 0.0) for k in ("cold", "warm"))
    ess = effective_sample_size(report["sampling"]["n_samples"], rho)
    return math.log(1.0 / report["scenario"]["beta"]) / ess


class StepProbe:
    """The real control step at a point ``z = (x, r)``, cold and warm (module docstring).

    Parameters
    ----------
    fs : FeasibleSet
    backend : str
        QP backend of :class:`DualModeMPC` (the controller's default ``"daqp"``).
    start_table : StartTable, optional
        Passed to :class:`DualModeMPC`: the cold step starts from the stored working set nearest
        its point (:mod:`cmdlib.controller.start_table`).
    """

    def __init__(self, fs: FeasibleSet, backend: str = "daqp", start_table=None) -> None:
        self.fs = fs
        self.mpc = DualModeMPC(fs.design, backend=backend, start_table=start_table)
        self._A, self._B = fs.design.A, fs.design.B

    def cold(self, z: np.ndarray):
        """StepResult of a reset controller stepped at ``z``."""
        x, r = self.fs.split(z)
        self.mpc.reset()
        return self.mpc.step(x, r)

    def pair(self, z: np.ndarray):
        """(cold, warm) StepResults: the cold step, then a step from the predicted next state."""
        x, r = self.fs.split(z)
        self.mpc.reset()
        first = self.mpc.step(x, r)
        x_next = self._A @ x + self._B @ first.u
        r_next = np.vstack([r[1:], r[-1:]])
        return first, self.mpc.step(x_next, r_next)


@dataclass(frozen=True, eq=False)
class StepCounts:
    """Iterations, step times and flags of the cold and warm steps at each sample (:func:`evaluate`)."""

    cold_iterations: np.ndarray
    warm_iterations: np.ndarray
    cold_ms: np.ndarray
    warm_ms: np.ndarray
    cold_ok: np.ndarray
    warm_ok: np.ndarray
    cold_in_mas: np.ndarray
    warm_in_mas: np.ndarray


def evaluate(probe: StepProbe, Z: np.ndarray, progress: Callable[[int], None] | None = None) -> StepCounts:
    """Cold and warm step at every row of ``Z`` (:meth:`StepProbe.pair`)."""
    n = Z.shape[0]
    it = np.zeros((2, n), dtype=int)
    ms = np.zeros((2, n))
    ok = np.zeros((2, n), dtype=bool)
    mas = np.zeros((2, n), dtype=bool)
    for k in range(n):
        for j, res in enumerate(probe.pair(Z[k])):
            it[j, k], ms[j, k] = res.iterations, 1e3 * res.step_time_s
            ok[j, k], mas[j, k] = res.success, res.in_mas
        if progress is not None and (k + 1) % 100 == 0:
            progress(100)
    if progress is not None:
        progress(n % 100)
    return StepCounts(it[0], it[1], ms[0], ms[1], ok[0], ok[1], mas[0], mas[1])


def _objective(probe: StepProbe, z: np.ndarray, start: str) -> int | None:
    """Iterations of the ``start`` ("cold"/"warm") step at z; None if a QP is not solved."""
    if start == "cold":
        res = probe.cold(z)
        return int(res.iterations) if res.success else None
    first, second = probe.pair(z)
    return int(second.iterations) if first.success and second.success else None


def adversarial_search(probe: StepProbe, starts: np.ndarray, start: str = "cold", *, steps: int = 100,
                       seed: int = 0, sigma: float = 0.2, scale: np.ndarray | None = None) -> dict[str, Any]:
    """Hill climbing on the iteration count from the given points (never lowers the worst).

    From each start a random perturbation (all coordinates, or one coordinate, with equal
    probability; Gaussian with standard deviation ``sigma * scale``, clipped to the box) is
    accepted when the QP stays solvable and the count does not decrease; ``sigma`` grows by
    1.5 on an improvement and shrinks by 0.7 on a rejection (reset when below 1e-3).

    Parameters
    ----------
    probe : StepProbe
    starts : (k, n_z) ndarray
        Starting points (e.g. the worst samples).
    start : {"cold", "warm"}
        The count maximised (:meth:`StepProbe.cold` or the warm step of :meth:`StepProbe.pair`).
    steps : int
        Perturbations tried from each start.
    seed : int
    sigma : float
        Initial relative step.
    scale : (n_z,) ndarray, optional
        Coordinate scale (default half the box width).

    Returns
    -------
    dict
        ``start_worst`` (best count among the starts), ``found_worst`` (>= it), ``z`` (the point
        reaching it), ``per_start`` (count before and after per start), ``evaluations``.
    """
    if start not in ("cold", "warm"):
        raise ValueError(f"start must be 'cold' or 'warm', got {start!r}")
    fs = probe.fs
    lo, hi = fs.z_lower, fs.z_upper
    scale = 0.5 * (hi - lo) if scale is None else np.asarray(scale, dtype=float)
    rng = np.random.default_rng(seed)
    best_z, best_f, start_best, per_start, evals = None, -1, -1, [], 0
    for z0 in np.atleast_2d(starts):
        z, f = np.array(z0, dtype=float), _objective(probe, z0, start)
        evals += 1
        if f is None:
            continue
        f0, s = f, sigma
        start_best = max(start_best, f0)
        for _ in range(steps):
            step = s * scale * rng.standard_normal(z.size)
            if rng.random() < 0.5:
                keep = np.zeros(z.size)
                keep[rng.integers(z.size)] = 1.0
                step *= keep
            cand = np.clip(z + step, lo, hi)
            fc = _objective(probe, cand, start)
            evals += 1
            if fc is not None and fc >= f:
                s = s * 1.5 if fc > f else s
                z, f = cand, fc
            else:
                s = s * 0.7 if s > 1e-3 else sigma
        per_start.append({"start": f0, "found": f})
        if f > best_f:
            best_z, best_f = z, f
    return {"start": start, "start_worst": start_best, "found_worst": max(best_f, start_best),
            "z": best_z, "per_start": per_start, "evaluations": evals, "steps": steps}


def per_iteration_cost(probe: StepProbe, Z: np.ndarray, repeats: int = 5) -> dict[str, Any]:
    """Measured step time against iterations: the fastest of ``repeats`` cold and warm steps per point.

    The fastest run is the step's own cost on this machine, without the preemptions of a
    shared machine (a real-time controller runs on a core of its own); the median is kept
    for reference.

    Returns
    -------
    dict
        ``intercept_ms``, ``per_iteration_ms`` (least-squares line of the fastest times of the
        steps that solved a QP, cold and warm pooled), ``r2``, ``n_points``, ``repeats``, per
        start ``max_time_ms_<start>`` (the slowest of the fastest times) with
        ``max_time_iterations_<start>``, and the points ``iterations``, ``min_ms``,
        ``median_ms``, ``start``.
    """
    iters, best, med, kind = [], [], [], []
    for z in Z:
        times = np.empty((repeats, 2))
        counts = None
        for k in range(repeats):
            pair = probe.pair(z)
            times[k] = [1e3 * p.step_time_s for p in pair]
            counts = [(p.iterations, p.success and not p.in_mas) for p in pair]
        for j, (n_it, solved) in enumerate(counts):
            if solved:
                iters.append(n_it)
                best.append(float(times[:, j].min()))
                med.append(float(np.median(times[:, j])))
                kind.append(j)
    iters, best, kind = np.asarray(iters, dtype=float), np.asarray(best), np.asarray(kind)
    if iters.size < 2 or np.ptp(iters) == 0:
        raise ValueError("per_iteration_cost: need QP steps with at least two distinct iteration counts")
    slope, intercept = np.polyfit(iters, best, 1)
    resid = best - (intercept + slope * iters)
    r2 = 1.0 - float(resid @ resid) / float(((best - best.mean()) ** 2).sum())
    out = {"intercept_ms": float(intercept), "per_iteration_ms": float(slope), "r2": r2,
           "n_points": int(iters.size), "repeats": int(repeats)}
    for j, start in enumerate(("cold", "warm")):
        mine = np.flatnonzero(kind == j)
        top = mine[np.argmax(best[mine])] if mine.size else None
        out[f"max_time_ms_{start}"] = float(best[top]) if top is not None else 0.0
        out[f"max_time_iterations_{start}"] = int(iters[top]) if top is not None else 0
    out.update(iterations=iters.astype(int), min_ms=best, median_ms=np.asarray(med),
               start=np.where(kind == 0, "cold", "warm"))
    return out


def _worst_rows(fs: FeasibleSet, Z: np.ndarray, counts: StepCounts) -> list[dict[str, Any]]:
    """The worst samples by cold and by warm count (union), with the coordinates the plots use."""
    order = np.unique(np.concatenate([np.argsort(-counts.cold_iterations, kind="stable")[:_KEEP_WORST],
                                      np.argsort(-counts.warm_iterations, kind="stable")[:_KEEP_WORST]]))
    rows = []
    for k in order:
        x, r = fs.split(Z[k])
        rows.append({"sample": int(k), "cold_iterations": int(counts.cold_iterations[k]),
                     "warm_iterations": int(counts.warm_iterations[k]), "x": x, "r_next": r[0], "r_last": r[-1]})
    return rows


def _start_stats(it: np.ndarray, ms: np.ndarray, ok: np.ndarray, in_mas: np.ndarray) -> dict[str, Any]:
    values, freq = np.unique(it, return_counts=True)
    return {"worst_iterations": int(it.max()), "worst_sample": int(np.argmax(it)), "mean_iterations": float(it.mean()),
            "p99_iterations": float(np.percentile(it, 99)), "p999_iterations": float(np.percentile(it, 99.9)),
            "in_mas_fraction": float(in_mas.mean()), "n_failed": int((~ok).sum()),
            "max_step_ms_single_shot": float(ms.max()), "histogram": {int(v): int(c) for v, c in zip(values, freq)}}


def _calibration_points(Z: np.ndarray, counts: StepCounts, n_points: int, rng) -> np.ndarray:
    """Calibration samples: the 20 worst cold and warm ones and random QP-solving ones."""
    worst = np.concatenate([np.argsort(-counts.cold_iterations, kind="stable")[:20],
                            np.argsort(-counts.warm_iterations, kind="stable")[:20]])
    solving = np.flatnonzero(~counts.cold_in_mas & counts.cold_ok)
    extra = rng.choice(solving, size=min(n_points, solving.size), replace=False) if solving.size else []
    return Z[np.unique(np.concatenate([worst, np.asarray(extra, dtype=int)]))]


def _search_scale(fs: FeasibleSet, Z: np.ndarray) -> np.ndarray:
    """Coordinate scale of the adversarial search: 3 sample standard deviations, capped by the box."""
    return np.minimum(3.0 * Z.std(axis=0) + 1e-9, 0.5 * (fs.z_upper - fs.z_lower))


def certify(n_c: int, n_samples: int, *, seed: int = 0, beta: float = DEFAULT_BETA, box_scale: float = 1.0,
            chains: int = 64, thin: int = 100, burn_in: int | None = None, adversarial_starts: int = 10,
            adversarial_steps: int = 100, calibration_points: int = 200, repeats: int = 5,
            design: ControllerDesign | None = None, start_table: bool = False,
            progress: Callable[[str, int, int], None] | None = None) -> dict[str, Any]:
    """Certificate of the worst-case iterations and step time at horizon ``n_c`` (module docstring).

    Parameters
    ----------
    n_c : int
        Horizon (``n_c = n_r``, :func:`certificate_settings`).
    n_samples : int
        Hit-and-run samples (>= 1e5 for the committed results).
    seed : int
        Seeds the sampler and the adversarial search: the same seed gives the same samples
        and the same iteration counts.
    beta : float
        Confidence parameter of the scenario statement.
    box_scale, chains, thin, burn_in
        See :func:`state_box` and :func:`cmdlib.analysis.hit_and_run.hit_and_run`.
    adversarial_starts, adversarial_steps : int
        Worst samples the search starts from (per start kind) and perturbations per start.
    calibration_points, repeats : int
        Random QP-solving samples timed (besides the 40 worst) and runs per timing.
    design : ControllerDesign, optional
        Default ``design_controller(certificate_settings(n_c))``.
    start_table : bool
        The cold step starts from the campaign's stored working sets
        (:func:`cmdlib.analysis.start_tables.campaign_start_table`) instead of the empty set.
    progress : callable, optional
        ``progress(stage, done, total)`` with stage in ``"sample"``, ``"solve"``, ``"search"``,
        ``"time"``.

    Returns
    -------
    dict
        The report (JSON-ready via :func:`cmdlib.report.to_jsonable`); keys ``n_c``, ``settings``,
        ``sampling``, ``cold``, ``warm``, ``scenario``, ``adversarial``, ``timing``, ``bound``,
        ``worst_points``, ``worst_z``, ``machine``, ``wall_time_s``, ``created``.
    """
    t_start = time.perf_counter()
    report = progress or (lambda stage, done, total: None)
    design = design_controller(certificate_settings(n_c)) if design is None else design
    fs = feasible_set(design, box_scale)
    samples = hit_and_run(fs.poly, n_samples, seed=seed, chains=chains, thin=thin, burn_in=burn_in,
                          progress=lambda k: report("sample", k, n_samples))
    Z = samples.points[:, :fs.n_z]
    table = campaign_start_table(n_c) if start_table else None
    probe = StepProbe(fs, start_table=table)
    done = [0]

    def solved(k):
        done[0] += k
        report("solve", done[0], n_samples)

    counts = evaluate(probe, Z, solved)
    adversarial = {}
    for j, kind in enumerate(("cold", "warm")):
        it = counts.cold_iterations if kind == "cold" else counts.warm_iterations
        starts = Z[np.argsort(-it, kind="stable")[:adversarial_starts]]
        adversarial[kind] = adversarial_search(probe, starts, kind, steps=adversarial_steps, seed=seed + 1 + j,
                                               scale=_search_scale(fs, Z))
        report("search", j + 1, 2)
    rng = np.random.default_rng(seed + 3)
    timing = per_iteration_cost(probe, _calibration_points(Z, counts, calibration_points, rng), repeats)
    report("time", 1, 1)
    result = _assemble(fs, samples, Z, counts, adversarial, timing, beta=beta, seed=seed, box_scale=box_scale,
                       wall=time.perf_counter() - t_start)
    result["settings"]["start_table"] = None if table is None else {
        "source": table.source, "points": table.n_points, "radius": table.radius}
    return result


def _assemble(fs, samples: ChainSamples, Z, counts: StepCounts, adversarial, timing, *, beta, seed, box_scale,
              wall) -> dict[str, Any]:
    """The certificate report of :func:`certify` from its parts."""
    d, n = fs.design, Z.shape[0]
    eps = scenario_epsilon(n, beta)
    cold = _start_stats(counts.cold_iterations, counts.cold_ms, counts.cold_ok, counts.cold_in_mas)
    warm = _start_stats(counts.warm_iterations, counts.warm_ms, counts.warm_ok, counts.warm_in_mas)
    for stats, it in ((cold, counts.cold_iterations), (warm, counts.warm_iterations)):
        stats["lag1_autocorrelation"] = lag_autocorrelation(it, samples.chain)
    a, b = timing["intercept_ms"], timing["per_iteration_ms"]
    bound = {}
    for kind, stats in (("cold", cold), ("warm", warm)):
        k = stats["worst_iterations"]
        k_adv = adversarial[kind]["found_worst"]
        ms = max(a + b * k, timing[f"max_time_ms_{kind}"])
        bound[kind] = {"iterations": k, "ms": ms, "adversarial_iterations": k_adv,
                       "adversarial_ms": max(ms, a + b * k_adv)}
    worst_z = {kind: {"sampled": Z[(counts.cold_iterations if kind == "cold" else counts.warm_iterations).argmax()],
                      "adversarial": adversarial[kind]["z"]} for kind in ("cold", "warm")}
    return {
        "n_c": d.settings.n_c, "n_r": d.layout.n_r,
        "settings": {"slack": d.settings.slack, "n_i": d.settings.n_i, "Ts": d.settings.Ts,
                     "backend": "daqp", "skip_qp_in_mas": True, "n_w": d.n_w, "qp_rows": int(d.t.size),
                     "hard_rows": fs.n_hard},
        "sampling": {"method": "hit-and-run on the lifted polytope (x, r, c_hat, c_inf), projected on (x, r)",
                     "n_samples": n, "seed": seed, "chains": samples.chains, "thin": samples.thin,
                     "burn_in": samples.burn_in, "steps_per_chain": samples.steps,
                     "lifted_dim": fs.poly.dim, "z_dim": fs.n_z, "box_scale": box_scale, "box": fs.box,
                     "pose_box": POSE_BOX, "max_violation": samples.max_violation,
                     "warm": "cold step, nominal model stepped with the applied u, preview shifted, "
                             "second step from the previous working set"},
        "cold": cold, "warm": warm,
        "scenario": {"beta": beta, "epsilon": eps, "epsilon_exact": 1.0 - beta ** (1.0 / n),
                     "n_required_for_epsilon": scenario_sample_size(eps, beta),
                     "statement": f"with confidence 1 - {beta:g}, a state drawn from the sampling law needs more "
                                  f"than the worst observed iterations with probability <= {eps:.3g}"},
        "adversarial": {k: {kk: vv for kk, vv in v.items() if kk != "z"} for k, v in adversarial.items()},
        "timing": {k: v for k, v in timing.items() if k not in _CALIBRATION_KEYS},
        "calibration": {k: timing[k] for k in _CALIBRATION_KEYS},
        "bound": bound,
        "worst_points": _worst_rows(fs, Z, counts),
        "worst_z": worst_z,
        "machine": machine_info(),
        "wall_time_s": wall,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def summary_rows(reports) -> list[dict[str, Any]]:
    """One table row per certificate report: samples, worst counts, epsilon, per-iteration cost, bounds."""
    rows = []
    for r in reports:
        rows.append({"n_c": r["n_c"], "samples": r["sampling"]["n_samples"],
                     "worst cold it": r["cold"]["worst_iterations"], "worst warm it": r["warm"]["worst_iterations"],
                     "adv cold it": r["adversarial"]["cold"]["found_worst"],
                     "adv warm it": r["adversarial"]["warm"]["found_worst"],
                     "epsilon": r["scenario"]["epsilon"], "epsilon (ESS)": effective_epsilon(r),
                     "beta": r["scenario"]["beta"],
                     "ms/iteration": r["timing"]["per_iteration_ms"],
                     "cold bound ms": r["bound"]["cold"]["ms"], "warm bound ms": r["bound"]["warm"]["ms"]})
    return rows


#: The committed certificates (``python -m cmdlib certify ... --json data/certify/nc<N>.json``).
CERTIFY_DIR = Path(__file__).resolve().parent.parent.parent / "data" / "certify"


def load_certificate(n_c: int, directory: str | Path | None = None) -> dict:
    """The committed certificate for ``n_c`` (``data/certify/nc<n_c>.json``).

    Raises
    ------
    ValueError
        If the file holds no certificate for that ``n_c``.
    """
    path = Path(CERTIFY_DIR if directory is None else directory) / f"nc{int(n_c)}.json"
    report = json.loads(path.read_text())
    if not isinstance(report, dict) or report.get("n_c") != int(n_c) or "bound" not in report:
        raise ValueError(f"{path} is not a certificate for n_c = {n_c}")
    return report


def comparison_rows(reports, records, backend: str = "daqp") -> list[dict[str, Any]]:
    """The certified worst step beside the scenario maxima of a benchmark and the paper's figure.

    Parameters
    ----------
    reports : sequence of dict
        Certificates (:func:`certify` / :func:`load_certificate`).
    records : sequence of dict
        Benchmark records (``cmdlib.analysis.benchmark``): ``scenario``, ``nc``, ``backend``,
        ``max_ms`` (the worst whole step of that scenario, first step included).
    backend : str
        The backend the certificate is about (DAQP).

    Returns
    -------
    list of dict
        Per n_c: the worst scenario step and its scenario, the warm and cold certified bounds,
        their ratio to the scenario maximum, the workbench's target and the paper's figure (ms).
    """
    rows = []
    for r in reports:
        n_c = int(r["n_c"])
        own = [rec for rec in records if rec["nc"] == n_c and rec["backend"] == backend]
        worst = max(own, key=lambda rec: rec["max_ms"]) if own else None
        peak = TIMING["peak_s"].get(n_c)
        target = TARGET_STEP_S.get(n_c)
        warm, cold = r["bound"]["warm"]["ms"], r["bound"]["cold"]["ms"]
        rows.append({
            "n_c": n_c,
            "scenario max ms": None if worst is None else worst["max_ms"],
            "worst scenario": None if worst is None else worst["scenario"],
            "certified warm ms": warm, "certified cold ms": cold,
            "warm / scenario": None if worst is None else warm / worst["max_ms"],
            "target ms": None if target is None else 1e3 * target,
            "paper ms": None if peak is None else 1e3 * peak,
        })
    return rows

