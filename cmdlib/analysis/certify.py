r"""Worst-case iterations and step time of the controller's QP, certified over its feasible set (Section IV).

:func:`certify` bounds the DAQP iterations and the real control step's time over every state and
preview where the QP (36) is feasible: :func:`hit_and_run` samples of the boxed lifted feasible
polytope (:func:`feasible_set`), the cold and warm step at each (:class:`StepProbe`), an
adversarial search, the scenario bound :math:`\epsilon = \ln(1/\beta)/N` for the maximum, and the
cost per iteration timed by :func:`cmdlib.analysis.timing.replay`.  Method: ``data/certify/README.md``.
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

from cmdlib.analysis.benchmark import TARGET_STEP_S
from cmdlib.analysis.machine import machine_info
from cmdlib.analysis.start_tables import campaign_start_table
from cmdlib.analysis.timing import replay
from cmdlib.controller import ControllerDesign, DualModeMPC, design_controller, paper_settings
from cmdlib.model import N_X, N_Y, STATE_NAMES
from cmdlib.paper import EXPECTED_VIOLATION, SECTION_THROUGH_THETA_P_DOT, TIMING
from cmdlib.sets import Polytope

__all__ = ["CERTIFY_DIR", "POSE_BOX", "DEFAULT_BETA", "ChainSamples", "chord", "hit_and_run", "lag_autocorrelation",
           "certificate_settings", "state_box", "FeasibleSet", "feasible_set", "scenario_epsilon",
           "scenario_sample_size", "effective_sample_size", "effective_epsilon", "STARTS", "StepProbe", "StepCounts",
           "evaluate", "adversarial_search", "per_iteration_cost", "certify", "summary_rows", "load_certificate",
           "comparison_rows"]

#: Half-width of the box of every pose and reference component (m; rad for phi, r_phi).
POSE_BOX = 2.0
#: Confidence parameter of the committed statements: P(violation) <= eps with prob. 1 - beta.
DEFAULT_BETA = 1e-6
#: The committed certificates (``python -m cmdlib certify ... --json data/certify/nc<N>.json``).
CERTIFY_DIR = Path(__file__).resolve().parent.parent.parent / "data" / "certify"
#: Pose states (the translation directions of the set).
_POSE = ("x", "y", "phi")
#: Per-point arrays of :func:`per_iteration_cost` (the report's ``calibration``).
_CALIBRATION_KEYS = ("iterations", "min_ms", "median_ms", "start")
#: Worst samples kept in the report (for the plots), per start.
_KEEP_WORST = 300
#: Hit-and-run: slacks recomputed every this many steps (drift); ridges (relative to the diagonal) of
#: the burn-in covariance and of the first rounding (from only ``chains`` vertices, of low rank).
_REFRESH, _RIDGE, _FIRST_RIDGE = 64, 1e-6, 0.05


@dataclass(frozen=True, eq=False)
class ChainSamples:
    """Points recorded by :func:`hit_and_run`."""

    points: np.ndarray         # (n_samples, n), in the order (step, chain): row k is chain k % chains
    chain: np.ndarray          # (n_samples,) chain of each point
    chains: int
    thin: int
    burn_in: int
    steps: int                 # hit-and-run steps per chain, burn-in included
    max_violation: float       # largest max(A y - b) over the points (0 up to rounding)


def chord(slack: np.ndarray, Ad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ends ``lo <= 0 <= hi``, (k,) each, of the chords ``{y + lambda d}`` inside ``A y <= b`` (ratio test).

    ``slack`` is ``b - A y`` of ``k`` points, ``Ad`` is ``A d`` of their directions, (k, m) each;
    an end no row bounds is infinite.
    """
    slack = np.maximum(slack, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = slack / Ad
    hi = np.where(Ad > 0, ratio, np.inf).min(axis=1)
    lo = np.where(Ad < 0, ratio, -np.inf).max(axis=1)
    return lo, hi


def _step(A, b, Y, S, L, rng):
    """One hit-and-run step of every chain (rows of Y) in place; returns the new slacks."""
    D = rng.standard_normal(Y.shape) @ L.T
    AD = D @ A.T
    lo, hi = chord(S, AD)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError("hit_and_run: the polytope is unbounded along a sampled direction")
    lam = lo + (hi - lo) * rng.random(Y.shape[0])
    Y += lam[:, None] * D
    S -= lam[:, None] * AD
    return S


def _frozen_rounding(points: np.ndarray, L0: np.ndarray | None, ridge: float = _RIDGE) -> np.ndarray:
    """Cholesky factor of the covariance of ``points`` plus ``ridge`` times its diagonal; ``L0`` (None: the
    diagonal of the spread) for fewer than two points, a constant coordinate or a failed factorisation."""
    fallback = np.diag(np.maximum(np.ptp(points, axis=0), 1e-12)) if L0 is None else L0
    if points.shape[0] < 2:
        return fallback
    cov = np.atleast_2d(np.cov(points, rowvar=False))
    diag = np.diag(cov)
    if not np.all(diag > 0):
        return fallback
    try:
        return np.linalg.cholesky(cov + ridge * np.diag(diag))
    except np.linalg.LinAlgError:
        return fallback


def hit_and_run(poly: Polytope, n_samples: int, *, seed: int = 0, chains: int = 64, thin: int = 20,
                burn_in: int | None = None, rounds: int = 10,
                progress: Callable[[int], None] | None = None) -> ChainSamples:
    """Sample a bounded polytope by hit-and-run with rounding; the uniform law is stationary.

    A step moves to a uniform point of the chord (:func:`chord`) along ``d = L g``, ``g ~ N(0,
    I)``.  Chain ``k`` starts between the Chebyshev centre and the maximiser ``v_k`` of a random
    objective; ``L`` is the Cholesky factor of the covariance of the ``v_k``, re-estimated after
    each burn-in round, then frozen for the recorded part (a fixed, valid kernel).

    ``poly`` is bounded with interior; ``n_samples`` points are recorded (``ceil(n_samples /
    chains)`` per chain, the surplus dropped), the same for the same seed and parameters;
    ``chains`` run side by side, ``thin`` steps between records, ``burn_in`` before the first
    (default ``20 * dim``) in ``rounds`` rounds of the rounding; ``progress(recorded so far)``.
    ``ValueError`` for bad parameters or an empty, flat or unbounded polytope.
    """
    for name, value in (("n_samples", n_samples), ("chains", chains), ("thin", thin), ("rounds", rounds)):
        if not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    A, b = np.asarray(poly.A, dtype=float), np.asarray(poly.b, dtype=float)
    n = poly.dim
    burn_in = 20 * n if burn_in is None else int(burn_in)
    if burn_in < 0:
        raise ValueError(f"burn_in must be >= 0, got {burn_in}")
    y0, radius = poly.chebyshev_centre()
    if y0 is None or not radius > 0:
        raise ValueError(f"polytope has no interior (Chebyshev radius {radius})")
    y0, rng = np.asarray(y0, dtype=float), np.random.default_rng(seed)
    vertices = np.empty((chains, n))                   # spread starts and a first rounding
    for k in range(chains):
        res = poly.maximise(rng.standard_normal(n))
        if not res.success:
            raise ValueError(f"polytope: a random objective is {res.status}, expected bounded")
        vertices[k] = res.argmax
    L = _frozen_rounding(vertices, None, ridge=_FIRST_RIDGE)
    Y = np.tile(y0, (chains, 1)) + rng.uniform(0.2, 0.9, size=(chains, 1)) * (vertices - y0)
    S = b - Y @ A.T
    per_round = -(-burn_in // rounds) if burn_in else 0
    keep = []
    for k in range(burn_in):
        S = _step(A, b, Y, S, L, rng)
        if k % per_round >= per_round // 2:
            keep.append(Y.copy())
        if (k + 1) % per_round == 0 or k + 1 == burn_in:   # end of a round: new rounding
            L = _frozen_rounding(np.concatenate(keep), L)
            keep = []
        if (k + 1) % _REFRESH == 0:
            S = b - Y @ A.T
    per_chain = -(-int(n_samples) // chains)
    out = np.empty((per_chain * chains, n))
    S = b - Y @ A.T
    for j in range(per_chain):
        for k in range(thin):
            S = _step(A, b, Y, S, L, rng)
            if (j * thin + k + 1) % _REFRESH == 0:
                S = b - Y @ A.T
        out[j * chains:(j + 1) * chains] = Y
        if progress is not None:
            progress(min((j + 1) * chains, int(n_samples)))
    out = out[:n_samples]
    return ChainSamples(points=out, chain=np.arange(out.shape[0]) % chains, chains=int(chains), thin=int(thin),
                        burn_in=burn_in, steps=burn_in + per_chain * thin, max_violation=float(np.max(out @ A.T - b)))


def lag_autocorrelation(values: np.ndarray, chain: np.ndarray, lag: int = 1) -> float:
    """Correlation of ``values`` (one per point of :func:`hit_and_run`) with themselves ``lag`` records later
    on the same ``chain`` (:attr:`ChainSamples.chain`); NaN for too few pairs or constant values."""
    values, chain = np.asarray(values, dtype=float), np.asarray(chain)
    a, c = [], []
    for k in np.unique(chain):
        v = values[chain == k]
        if v.size > lag:
            a.append(v[:-lag])
            c.append(v[lag:])
    if not a:
        return float("nan")
    a, c = np.concatenate(a), np.concatenate(c)
    if a.size < 3 or np.std(a) == 0 or np.std(c) == 0:
        return float("nan")
    return float(np.corrcoef(a, c)[0, 1])


def certificate_settings(n_c: int):
    """The controller certified: :func:`paper_settings` with ``n_c = n_r = n_c`` (``n_i`` clipped), as the bench's."""
    base = paper_settings()
    return dataclasses.replace(base, n_c=n_c, n_r=n_c, n_i=tuple(min(v, n_c) for v in base.n_i))


def state_box(box_scale: float = 1.0, limits=None) -> dict[str, float]:
    """``{state: half-width}`` of the sampled box; ``limits`` default those of :func:`paper_settings`.

    Pose states :data:`POSE_BOX`; ``theta_p`` and ``v_y`` the expected violation set
    (:data:`cmdlib.paper.EXPECTED_VIOLATION`); ``v_x`` and ``phi_dot`` the same multiple of their
    limits as ``v_y``; ``theta_p_dot`` :data:`cmdlib.paper.SECTION_THROUGH_THETA_P_DOT`; all but
    the pose times ``box_scale``.
    """
    if not (isinstance(box_scale, (int, float)) and math.isfinite(box_scale) and box_scale > 0):
        raise ValueError(f"box_scale must be a finite number > 0, got {box_scale!r}")
    limits = paper_settings().limits if limits is None else limits
    ratio = EXPECTED_VIOLATION["v_y"] / limits.v_y
    half = {"theta_p": EXPECTED_VIOLATION["theta_p"], "v_y": EXPECTED_VIOLATION["v_y"],
            "v_x": ratio * limits.v_x, "phi_dot": ratio * limits.phi_dot, "theta_p_dot": SECTION_THROUGH_THETA_P_DOT}
    return {name: POSE_BOX if name in _POSE else float(box_scale) * half[name] for name in STATE_NAMES}


@dataclass(frozen=True, eq=False)
class FeasibleSet:
    """The lifted feasible polytope of a design, boxed (:func:`feasible_set`)."""

    design: ControllerDesign
    poly: Polytope             # {y = (x, r, v) : hard rows, box}, r the flattened preview, v = (c_hat, c_inf)
    box: dict                  # half-width per state (state_box); references within POSE_BOX
    z_lower: np.ndarray        # (n_z,) the box of z = (x, r)
    z_upper: np.ndarray
    n_hard: int                # hard (input) rows of the QP

    @property
    def n_z(self) -> int:
        """Dimension of ``z = (x, r)``."""
        return self.z_lower.size

    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(x, r_preview)`` of one ``z`` (the preview as ``(n_r + 1, 3)``)."""
        return z[:N_X], z[N_X:self.n_z].reshape(-1, N_Y)


def feasible_set(design: ControllerDesign, box_scale: float = 1.0) -> FeasibleSet:
    r"""The boxed lifted polytope of the QP's feasible set for ``design``.

    The QP (36) is feasible at :math:`z = (x, \underline r)` iff the hard (input) rows admit a
    :math:`v = (\hat{\underline c}, c_\infty)` (the slacks are free): the projection on
    :math:`z` of :math:`\{(z, v) : F_x x + F_r \underline r + F_v v \le t\}`, unbounded along a
    common translation of poses and references, so intersected with :func:`state_box`.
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
    return FeasibleSet(design=design, poly=Polytope(A, b), box=box, z_lower=-half, z_upper=half, n_hard=int(hard.sum()))


def _unit_interval(name: str, value: float) -> float:
    if not (0 < value < 1):
        raise ValueError(f"{name} must be in (0, 1), got {value!r}")
    return value


def scenario_epsilon(n_samples: int, beta: float = DEFAULT_BETA) -> float:
    """Violation level of the scenario bound for the maximum: ``ln(1/beta) / N``.

    With ``N`` independent samples and the worst observed ``k``, ``P(a new sample exceeds k) <=
    epsilon`` with confidence ``1 - beta``, since ``(1 - eps)^N <= exp(-eps N) <= beta``.
    """
    if not (isinstance(n_samples, (int, np.integer)) and n_samples >= 1):
        raise ValueError(f"n_samples must be an integer >= 1, got {n_samples!r}")
    return math.log(1.0 / _unit_interval("beta", beta)) / n_samples


def scenario_sample_size(epsilon: float, beta: float = DEFAULT_BETA) -> int:
    """Samples needed for the scenario bound of the maximum: ``N = ceil(ln(1/beta) / epsilon)``."""
    epsilon = _unit_interval("epsilon", epsilon)
    return math.ceil(math.log(1.0 / _unit_interval("beta", beta)) / epsilon)


def effective_sample_size(n_samples: int, rho: float) -> float:
    """Effective number of independent samples of ``n`` chain samples of lag-1 correlation ``rho``.

    The AR(1) approximation ``n (1 - rho) / (1 + rho)`` (``n`` for ``rho <= 0`` or NaN).
    """
    if not (isinstance(rho, (int, float)) and rho > 0):
        return float(n_samples)
    if rho >= 1:
        return 1.0
    return max(1.0, n_samples * (1.0 - rho) / (1.0 + rho))


def effective_epsilon(report) -> float:
    """Scenario epsilon of a report with :func:`effective_sample_size` (the larger lag-1 correlation) for ``N``."""
    rho = max((report[k].get("lag1_autocorrelation") or 0.0) for k in ("cold", "warm"))
    ess = effective_sample_size(report["sampling"]["n_samples"], rho)
    return math.log(1.0 / report["scenario"]["beta"]) / ess


class StepProbe:
    """The real control step at a point ``z = (x, r)``, cold and warm.

    *Cold*: a reset controller (empty working set) stepped at ``z``.  *Warm*: then the nominal
    model stepped with the applied input (``x+ = A x + B u``, the preview shifted with its last
    block held, (18)) and the controller stepped again from the previous working set.
    ``backend`` and ``start_table`` are the :class:`DualModeMPC`'s.
    """

    def __init__(self, fs: FeasibleSet, backend: str = "daqp", start_table=None) -> None:
        self.fs, self.backend, self.start_table = fs, backend, start_table
        self.mpc = DualModeMPC(fs.design, backend=backend, start_table=start_table)

    def cold(self, z: np.ndarray):
        """StepResult of a reset controller stepped at ``z``."""
        x, r = self.fs.split(z)
        self.mpc.reset()
        return self.mpc.step(x, r)

    def successor(self, z: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The warm step's point after the input ``u`` at ``z``: ``(A x + B u, shifted preview)``."""
        x, r = self.fs.split(z)
        return self.fs.design.A @ x + self.fs.design.B @ u, np.vstack([r[1:], r[-1:]])

    def pair(self, z: np.ndarray):
        """(cold, warm) StepResults: the cold step, then a step from the predicted next state."""
        first = self.cold(z)
        return first, self.mpc.step(*self.successor(z, first.u))


#: The two starts of :class:`StepProbe`, the rows of :class:`StepCounts`.
STARTS = ("cold", "warm")


@dataclass(frozen=True, eq=False)
class StepCounts:
    """The cold (row 0) and warm (row 1) step at each sample (:func:`evaluate`)."""

    iterations: np.ndarray     # (2, n) int
    ms: np.ndarray             # (2, n) the single step time, ms
    ok: np.ndarray             # (2, n) bool: success
    in_mas: np.ndarray         # (2, n) bool


def evaluate(probe: StepProbe, Z: np.ndarray, progress: Callable[[int], None] | None = None) -> StepCounts:
    """Cold and warm step at every row of ``Z`` (:meth:`StepProbe.pair`); ``progress(done)`` every 100 rows."""
    n = Z.shape[0]
    it, ms = np.zeros((2, n), dtype=int), np.zeros((2, n))
    ok, mas = np.zeros((2, n), dtype=bool), np.zeros((2, n), dtype=bool)
    for k in range(n):
        for j, res in enumerate(probe.pair(Z[k])):
            it[j, k], ms[j, k], ok[j, k], mas[j, k] = res.iterations, 1e3 * res.step_time_s, res.success, res.in_mas
        if progress is not None and ((k + 1) % 100 == 0 or k + 1 == n):
            progress(k + 1)
    return StepCounts(it, ms, ok, mas)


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

    A Gaussian perturbation (``sigma * scale``, of all coordinates or of one, clipped to the box)
    is kept when the QP stays solvable and the count does not drop; ``sigma`` then grows by 1.5
    (on a rejection it shrinks by 0.7).  ``starts`` (k, n_z) are the starting points (e.g. the
    worst samples), ``start`` ("cold" or "warm") the count maximised, ``steps`` the perturbations
    per start, ``scale`` (n_z,) the coordinate scale (default half the box width).  Returns
    ``start_worst``, ``found_worst`` (>= it), ``z`` (reaching it), ``per_start``, ``evaluations``.
    """
    if start not in ("cold", "warm"):
        raise ValueError(f"start must be 'cold' or 'warm', got {start!r}")
    lo, hi = probe.fs.z_lower, probe.fs.z_upper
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
    """Step time against iterations, the cold and warm steps at ``Z`` timed by :func:`~cmdlib.analysis.timing.replay`.

    A reset before each cold step; a step's time is the fastest of ``repeats`` (its own cost,
    without the preemptions of a shared machine), the median kept for reference.

    Returns ``intercept_ms``, ``per_iteration_ms`` (the least-squares line of the QP steps, cold
    and warm pooled), ``r2``, ``n_points``, ``repeats``, ``max_time_ms_<start>`` (the slowest)
    with ``max_time_iterations_<start>``, and per point ``iterations``, ``min_ms``, ``median_ms``, ``start``.
    """
    X, previews = [], []
    for z in Z:
        x, r = probe.fs.split(z)
        x_next, r_next = probe.successor(z, probe.cold(z).u)      # untimed: the warm step's point
        X += [x, x_next]
        previews += [r, r_next]
    tm = replay(probe.fs.design, np.array(X), previews, backend=probe.backend, repeats=repeats, run_length=2,
                start_table=probe.start_table)
    solved = tm.success & tm.qp_solved
    iters, kind = tm.iterations[solved].astype(float), (np.arange(tm.steps.size) % 2)[solved]
    best, med = 1e3 * tm.per_step[solved], 1e3 * np.median(tm.step_time, axis=0)[solved]
    if iters.size < 2 or np.ptp(iters) == 0:
        raise ValueError("per_iteration_cost: need QP steps with at least two distinct iteration counts")
    slope, intercept = np.polyfit(iters, best, 1)
    resid = best - (intercept + slope * iters)
    r2 = 1.0 - float(resid @ resid) / float(((best - best.mean()) ** 2).sum())
    out = {"intercept_ms": float(intercept), "per_iteration_ms": float(slope), "r2": r2,
           "n_points": int(iters.size), "repeats": int(repeats)}
    for j, start in enumerate(STARTS):
        mine = np.flatnonzero(kind == j)
        top = mine[np.argmax(best[mine])] if mine.size else None
        out[f"max_time_ms_{start}"] = float(best[top]) if top is not None else 0.0
        out[f"max_time_iterations_{start}"] = int(iters[top]) if top is not None else 0
    out.update(iterations=iters.astype(int), min_ms=best, median_ms=med, start=np.array(STARTS)[kind])
    return out


def _worst_rows(fs: FeasibleSet, Z: np.ndarray, counts: StepCounts) -> list[dict[str, Any]]:
    """The worst samples by cold and by warm count (union), with the coordinates the plots use."""
    it = counts.iterations
    rows = []
    for k in np.unique(np.argsort(-it, axis=1, kind="stable")[:, :_KEEP_WORST]):
        x, r = fs.split(Z[k])
        rows.append({"sample": int(k), "cold_iterations": int(it[0, k]), "warm_iterations": int(it[1, k]), "x": x,
                     "r_next": r[0], "r_last": r[-1]})
    return rows


def _start_stats(counts: StepCounts, j: int) -> dict[str, Any]:
    it, ms, ok, in_mas = counts.iterations[j], counts.ms[j], counts.ok[j], counts.in_mas[j]
    values, freq = np.unique(it, return_counts=True)
    return {"worst_iterations": int(it.max()), "worst_sample": int(np.argmax(it)), "mean_iterations": float(it.mean()),
            "p99_iterations": float(np.percentile(it, 99)), "p999_iterations": float(np.percentile(it, 99.9)),
            "in_mas_fraction": float(in_mas.mean()), "n_failed": int((~ok).sum()),
            "max_step_ms_single_shot": float(ms.max()), "histogram": {int(v): int(c) for v, c in zip(values, freq)}}


def _calibration_points(Z: np.ndarray, counts: StepCounts, n_points: int, rng) -> np.ndarray:
    """Calibration samples: the 20 worst cold and warm ones and random QP-solving ones."""
    worst = np.argsort(-counts.iterations, axis=1, kind="stable")[:, :20].ravel()
    solving = np.flatnonzero(~counts.in_mas[0] & counts.ok[0])
    extra = rng.choice(solving, size=min(n_points, solving.size), replace=False) if solving.size else []
    return Z[np.unique(np.concatenate([worst, np.asarray(extra, dtype=int)]))]


def certify(n_c: int, n_samples: int, *, seed: int = 0, beta: float = DEFAULT_BETA, box_scale: float = 1.0,
            chains: int = 64, thin: int = 100, burn_in: int | None = None, adversarial_starts: int = 10,
            adversarial_steps: int = 100, calibration_points: int = 200, repeats: int = 5,
            design: ControllerDesign | None = None, start_table: bool = False,
            progress: Callable[[str, int, int], None] | None = None) -> dict[str, Any]:
    """Certificate of the worst-case iterations and step time at horizon ``n_c`` (module docstring).

    The time bound of a start is the larger of the per-iteration line at the worst count and the
    slowest calibration time; the adversarial bound uses the adversarial count.

    ``n_r = n_c`` (:func:`certificate_settings`); ``n_samples`` hit-and-run samples (>= 1e5 for the
    committed results); same seed, same counts; ``beta`` the scenario statement's confidence
    parameter; ``box_scale``, ``chains``, ``thin``, ``burn_in`` as in :func:`state_box` and
    :func:`hit_and_run`; the search starts from the ``adversarial_starts`` worst samples with
    ``adversarial_steps`` perturbations each; ``calibration_points`` random QP-solving samples are
    timed besides the 40 worst, ``repeats`` times; ``design`` defaults to
    ``design_controller(certificate_settings(n_c))``; ``start_table``: the cold step starts from
    :func:`cmdlib.analysis.start_tables.campaign_start_table`; ``progress(stage, done, total)``, stage
    ``"sample"``, ``"solve"``, ``"search"`` or ``"time"``.  Returns the report (JSON-ready via
    :func:`cmdlib.report.to_jsonable`), keys as in ``data/certify/``.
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
    counts = evaluate(probe, Z, lambda done: report("solve", done, n_samples))
    adversarial = {}
    scale = np.minimum(3.0 * Z.std(axis=0) + 1e-9, 0.5 * (fs.z_upper - fs.z_lower))    # 3 sigma, capped by the box
    for j, kind in enumerate(STARTS):
        starts = Z[np.argsort(-counts.iterations[j], kind="stable")[:adversarial_starts]]
        adversarial[kind] = adversarial_search(probe, starts, kind, steps=adversarial_steps, seed=seed + 1 + j,
                                               scale=scale)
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
    stats = {kind: {**_start_stats(counts, j), "lag1_autocorrelation": lag_autocorrelation(counts.iterations[j],
                                                                                            samples.chain)}
             for j, kind in enumerate(STARTS)}
    a, b = timing["intercept_ms"], timing["per_iteration_ms"]
    bound = {}
    for kind in STARTS:
        k, k_adv = stats[kind]["worst_iterations"], adversarial[kind]["found_worst"]
        ms = max(a + b * k, timing[f"max_time_ms_{kind}"])
        bound[kind] = {"iterations": k, "ms": ms, "adversarial_iterations": k_adv,
                       "adversarial_ms": max(ms, a + b * k_adv)}
    worst_z = {kind: {"sampled": Z[counts.iterations[j].argmax()], "adversarial": adversarial[kind]["z"]}
               for j, kind in enumerate(STARTS)}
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
        "cold": stats["cold"], "warm": stats["warm"],
        "scenario": {"beta": beta, "epsilon": eps, "epsilon_exact": 1.0 - beta ** (1.0 / n),
                     "n_required_for_epsilon": scenario_sample_size(eps, beta),
                     "statement": f"with confidence 1 - {beta:g}, a state drawn from the sampling law needs more "
                                  f"than the worst observed iterations with probability <= {eps:.3g}"},
        "adversarial": {k: {kk: vv for kk, vv in v.items() if kk != "z"} for k, v in adversarial.items()},
        "timing": {k: v for k, v in timing.items() if k not in _CALIBRATION_KEYS},
        "calibration": {k: timing[k] for k in _CALIBRATION_KEYS},
        "bound": bound, "worst_points": _worst_rows(fs, Z, counts), "worst_z": worst_z, "machine": machine_info(),
        "wall_time_s": wall, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


def summary_rows(reports) -> list[dict[str, Any]]:
    """One table row per certificate report: samples, worst counts, epsilon, per-iteration cost, bounds."""
    return [{"n_c": r["n_c"], "samples": r["sampling"]["n_samples"],
             "worst cold it": r["cold"]["worst_iterations"], "worst warm it": r["warm"]["worst_iterations"],
             "adv cold it": r["adversarial"]["cold"]["found_worst"],
             "adv warm it": r["adversarial"]["warm"]["found_worst"],
             "epsilon": r["scenario"]["epsilon"], "epsilon (ESS)": effective_epsilon(r), "beta": r["scenario"]["beta"],
             "ms/iteration": r["timing"]["per_iteration_ms"], "cold bound ms": r["bound"]["cold"]["ms"],
             "warm bound ms": r["bound"]["warm"]["ms"]} for r in reports]


def load_certificate(n_c: int, directory: str | Path | None = None) -> dict:
    """The committed certificate for ``n_c`` (``data/certify/nc<n_c>.json``; ``ValueError`` if it is not one)."""
    path = Path(CERTIFY_DIR if directory is None else directory) / f"nc{int(n_c)}.json"
    report = json.loads(path.read_text())
    if not isinstance(report, dict) or report.get("n_c") != int(n_c) or "bound" not in report:
        raise ValueError(f"{path} is not a certificate for n_c = {n_c}")
    return report


def comparison_rows(reports, records, backend: str = "daqp") -> list[dict[str, Any]]:
    """Per certificate of ``reports``: its bounds beside the worst scenario step of the benchmark ``records``
    of ``backend`` (``scenario``, ``nc``, ``backend``, ``max_ms``), the target and the paper's figure."""
    rows = []
    for r in reports:
        n_c = int(r["n_c"])
        worst = max((rec for rec in records if rec["nc"] == n_c and rec["backend"] == backend),
                    key=lambda rec: rec["max_ms"], default={"max_ms": None, "scenario": None})
        peak, target, warm = TIMING["peak_s"].get(n_c), TARGET_STEP_S.get(n_c), r["bound"]["warm"]["ms"]
        rows.append({"n_c": n_c, "scenario max ms": worst["max_ms"], "worst scenario": worst["scenario"],
                     "certified warm ms": warm, "certified cold ms": r["bound"]["cold"]["ms"],
                     "warm / scenario": None if worst["max_ms"] is None else warm / worst["max_ms"],
                     "target ms": None if target is None else 1e3 * target,
                     "paper ms": None if peak is None else 1e3 * peak})
    return rows

