r"""Randomised closed loops: the one engine of the reliability campaign and of the Monte Carlo.

A case is one seeded draw of a distribution: :class:`CampaignCase` (random initial states and
reference steps, this module) or :class:`cmdlib.analysis.montecarlo.MonteCarloCase` (a scenario
with drawn plant parameters and noise).  :func:`run_case` runs it (:func:`closed_loop`) and
measures it once, through :mod:`cmdlib.closedloop.metrics`, into a :class:`RunRecord`;
:func:`run_cases` maps cases through :func:`cmdlib.analysis.sweep.run_sweep`.  :func:`run_campaign`
writes its directory (:mod:`.campaign_store`) after every chunk (an interrupted campaign resumes);
figures in :mod:`cmdlib.plots.campaign`, the chapter ``notebooks/08_campaign.md``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from cmdlib import closedloop
from cmdlib.cache import code_version
from cmdlib.closedloop import FALL_THETA_P, Reference, SimulationResult, metrics, simulate
from cmdlib.controller import INPUT_LIMIT_TOL, DualModeMPC, paper_settings
from cmdlib.model import N_X, OUTPUT_NAMES, STATE_NAMES
from cmdlib.qp import BACKENDS
from cmdlib.report import to_jsonable
from cmdlib.validate import check_count, check_pos, check_seed

from . import experiment as experiment_module
from . import uncertainty
from .campaign_store import (CAMPAIGN_FILE, FORMAT, RUNS_FILE, SUMMARY_FILE, CampaignDirectoryError, holds_campaign,
                             read_directory, salvage, settings_of, write_directory)
from .executors import executor_label, make_executor
from .experiment import ExperimentController, ExperimentPlant, design_for, prototype_settings
from .sweep import SweepResult, run_sweep

__all__ = [
    "CAMPAIGN_DIR", "CORNER_DIR", "CAMPAIGN_FILE", "RUNS_FILE", "SUMMARY_FILE", "PLANTS", "DEFAULT_INITIAL",
    "MAX_RUNS", "MAX_DURATION", "INITIAL_BOUNDS", "STEP_BOUND", "CampaignDirectoryError", "RECORD_FIELDS",
    "BOOK_CAMPAIGN", "CampaignSettings", "CampaignCase", "RunDraw", "RunRecord", "Campaign", "draw_run",
    "campaign_reference", "closed_loop", "measure_run", "run_case", "run_cases", "record_columns", "run_campaign",
    "stored_settings", "load_campaign", "replay", "campaign_summary", "summary_rows", "fall_rows", "fall_rates",
    "lean_into_motion", "yaw_coupling", "agreement_rows",
]

#: The committed campaign of the book (``data/campaign`` of the repository) and its corner campaign.
CAMPAIGN_DIR = Path(__file__).resolve().parents[2] / "data" / "campaign"
CORNER_DIR = CAMPAIGN_DIR / "corner"
#: Most runs of a campaign (and largest run index + 1): a bound on the work a command may start.
MAX_RUNS = 10**6
#: Longest randomised run, s (campaign and Monte Carlo): the paper's runs last 6-25 s.
MAX_DURATION = 600.0
#: Bounds of the initial-state ranges, ``|lo|, |hi| <= bound`` (m, rad, m/s, rad/s): the steps' 10 m,
#: a heading within +-pi, speeds and rates a few times the soft limits of (38); ``theta_p`` lies
#: strictly inside the fall angle (a run starting beyond it has fallen).
INITIAL_BOUNDS = {"x": 10.0, "y": 10.0, "phi": math.pi, "v_x": 5.0, "v_y": 5.0, "phi_dot": 10.0,
                  "theta_p_dot": 10.0}
#: Bound of the step amplitudes of r_x, r_y (m) and r_phi (rad).
STEP_BOUND = 10.0
#: Plants of a campaign: the nonlinear model (11), or the experiment-like plant of Section V
#: (:func:`cmdlib.analysis.experiment.prototype_settings`, its noise seeded per run).
PLANTS = ("nonlinear", "experiment")
#: Default initial-state ranges (state, (lo, hi)); unlisted states start at 0.
DEFAULT_INITIAL = (("theta_p", (-0.3, 0.3)), ("v_x", (-1.0, 1.0)), ("v_y", (-2.0, 2.0)), ("phi_dot", (-3.0, 3.0)))
#: Runs computed between two writes of the results.
DEFAULT_CHUNK = 100
#: The small campaign the book regenerates on every build: the first runs of the committed one.
BOOK_CAMPAIGN = {"runs": 20, "seed": 0}
#: Reference axes in the order of ``r = [r_x, r_y, r_phi]``.
AXES = ("x", "y", "phi")


def _range(name: str, value: Any) -> tuple[float, float]:
    """``value`` as a finite ``(lo, hi)`` with ``lo <= hi``, else a ValueError naming ``name``."""
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a range (lo, hi) of two numbers, got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if lo > hi:
        raise ValueError(f"{name} must have lo <= hi, got {value!r}")
    return lo, hi


def _initial(value: Any) -> tuple:
    """The ``initial`` setting as ((state, (lo, hi)), ...) in the order of STATE_NAMES."""
    try:
        pairs = [(name, rng) for name, rng in (value.items() if isinstance(value, Mapping) else value)]
    except (TypeError, ValueError):
        raise ValueError(f"initial must map state names to (lo, hi) ranges, got {value!r}") from None
    names = [n for n, _ in pairs]
    for name in names:
        if name not in STATE_NAMES:
            raise ValueError(f"initial: unknown state {name!r}, expected one of {STATE_NAMES}")
    if len(set(names)) != len(names):
        raise ValueError(f"initial names a state twice: {names}")
    ranges = {n: _range(f"initial[{n!r}]", r) for n, r in pairs}
    return tuple((n, ranges[n]) for n in STATE_NAMES if n in ranges)


@dataclass(frozen=True)
class CampaignSettings:
    """The campaign's distribution and the loop it runs (frozen, JSON-able).

    Every run starts at the origin pose with the states of ``initial`` uniform in their ranges
    (unlisted ones 0) and, independently per axis of ``r = (r_x, r_y, r_phi)`` with probability
    ``step_probability``, one step to an amplitude uniform in ``step_amplitude`` (m, m, rad) at
    a time uniform in ``step_window`` (s).  A run lasts ``duration`` s with the paper's
    controller at horizon ``n_c = n_r`` on ``plant`` (:data:`PLANTS`) and the QP ``backend``, and
    stops as a fall when ``|theta_p|`` reaches ``fall_angle`` (rad).

    Raises
    ------
    ValueError
        Naming the field: a bad range or state, a range beyond its bound (the initial states
        :data:`INITIAL_BOUNDS`, ``theta_p`` strictly inside ``fall_angle``; the steps
        :data:`STEP_BOUND`; ``duration`` :data:`MAX_DURATION`; ``fall_angle`` pi/2, the body
        horizontal), a probability outside [0, 1], a step window outside the run, an unknown
        plant or backend.
    """

    initial: Any = DEFAULT_INITIAL
    step_amplitude: tuple = (-1.0, 1.0)
    step_probability: float = 1.0
    step_window: tuple = (0.0, 3.0)
    duration: float = 8.0
    n_c: int = 10
    plant: str = "nonlinear"
    backend: str = "daqp"
    fall_angle: float = FALL_THETA_P

    def __post_init__(self):
        setv = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        setv("initial", _initial(self.initial))
        setv("step_amplitude", _range("step_amplitude", self.step_amplitude))
        if max(map(abs, self.step_amplitude)) > STEP_BOUND:
            raise ValueError(f"step_amplitude must lie in [-{STEP_BOUND:g}, {STEP_BOUND:g}], got {self.step_amplitude}")
        p = self.step_probability
        if isinstance(p, bool) or not isinstance(p, (int, float, np.number)) or not 0.0 <= float(p) <= 1.0:
            raise ValueError(f"step_probability must be a number in [0, 1], got {p!r}")
        setv("step_probability", float(p))
        setv("duration", check_pos("duration", self.duration))
        if self.duration > MAX_DURATION:
            raise ValueError(f"duration must be <= MAX_DURATION = {MAX_DURATION:g} s, got {self.duration:g}")
        window = _range("step_window", self.step_window)
        if window[0] < 0 or window[1] > self.duration:
            raise ValueError(f"step_window must lie in [0, duration = {self.duration:g}] s, got {self.step_window!r}")
        setv("step_window", window)
        setv("n_c", check_count("n_c", self.n_c, 1))
        if self.plant not in PLANTS:
            raise ValueError(f"plant must be one of {PLANTS}, got {self.plant!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        setv("fall_angle", check_pos("fall_angle", self.fall_angle))
        if self.fall_angle > math.pi / 2:
            raise ValueError(f"fall_angle must be <= pi/2 rad (the body horizontal), got {self.fall_angle:g}")
        for name, (lo, hi) in self.initial:
            fall, bound = name == "theta_p", self.fall_angle if name == "theta_p" else INITIAL_BOUNDS[name]
            if not (-bound < lo <= hi < bound if fall else -bound <= lo <= hi <= bound):
                raise ValueError(f"initial[{name!r}] must lie in {'(' if fall else '['}-{bound:.4g}, {bound:.4g}"
                                 f"{')' if fall else ']'} ({'inside the fall angle' if fall else 'INITIAL_BOUNDS'}), "
                                 f"got ({lo:g}, {hi:g})")
        self.controller_settings()  # validates n_c against the controller's own limits

    def controller_settings(self):
        """The controller's :class:`~cmdlib.controller.ControllerSettings` (paper settings at ``n_c``)."""
        base = paper_settings()
        return dataclasses.replace(base, n_c=self.n_c, n_i=tuple(min(v, self.n_c) for v in base.n_i))

    def initial_box(self) -> np.ndarray:
        """(8, 2) ndarray: ``[lo, hi]`` of every state (zeros for an unlisted state)."""
        box = np.zeros((N_X, 2))
        for name, (lo, hi) in self.initial:
            box[STATE_NAMES.index(name)] = lo, hi
        return box

    def rows(self) -> list[dict]:
        """The distribution as table rows ``{"quantity", "distribution"}`` (for :func:`markdown_table`)."""
        rows = [{"quantity": f"initial {n}", "distribution": f"uniform [{lo:g}, {hi:g}]"}
                for n, (lo, hi) in self.initial]
        listed = {n for n, _ in self.initial}
        rows.append({"quantity": "other initial states",
                     "distribution": ", ".join(n for n in STATE_NAMES if n not in listed) + " = 0"})
        a, w = self.step_amplitude, self.step_window
        return rows + [
            {"quantity": "steps of r_x, r_y, r_phi", "distribution":
                f"each with probability {self.step_probability:g}: amplitude uniform [{a[0]:g}, {a[1]:g}] "
                f"(m, m, rad) at a time uniform [{w[0]:g}, {w[1]:g}] s"},
            {"quantity": "run", "distribution": f"{self.duration:g} s, n_c = n_r = {self.n_c}, plant {self.plant}, "
                                                f"QP {self.backend}, fall at |theta_p| >= {self.fall_angle:.3g} rad"},
        ]

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> CampaignSettings:
        """Settings from their JSON form (``to_jsonable(settings)``); ValueError naming a bad field."""
        if not isinstance(data, Mapping):
            raise ValueError(f"campaign settings must be a JSON object, got {type(data).__name__}")
        unknown = sorted(set(data) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise ValueError(f"campaign settings: unknown fields {unknown}")
        return cls(**dict(data))


@dataclass(frozen=True, eq=False)
class RunDraw:
    """What run ``i`` drew: initial state, steps, noise seed (see :func:`draw_run`)."""

    x0: np.ndarray
    step_time: np.ndarray       # (3,) s, NaN where the axis does not step
    step_amplitude: np.ndarray  # (3,) m, m, rad; 0 where the axis does not step
    noise_seed: int


def draw_run(settings: CampaignSettings, seed: int, index: int) -> RunDraw:
    """The random draw of run ``index`` of the campaign ``(settings, seed)``: a :class:`RunDraw`.

    From ``default_rng(SeedSequence(seed, spawn_key=(index,)))``, always in this order: eight
    uniforms for the initial state (in the order of ``STATE_NAMES``; a state without a range
    consumes its draw too), per axis (x, y, phi) the step's occurrence, time and amplitude, the
    noise seed of the experiment-like plant.  A run depends on ``(settings, seed, index)`` only.
    """
    seed, index = check_seed("seed", seed), check_count("index", index)
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index,)))
    box = settings.initial_box()
    x0 = box[:, 0] + (box[:, 1] - box[:, 0]) * rng.random(N_X)
    u = rng.random((len(AXES), 3))  # per axis: steps?, time, amplitude
    steps = u[:, 0] < settings.step_probability
    (t0, t1), (a0, a1) = settings.step_window, settings.step_amplitude
    t = np.where(steps, t0 + (t1 - t0) * u[:, 1], np.nan)
    a = np.where(steps, a0 + (a1 - a0) * u[:, 2], 0.0)
    return RunDraw(x0=x0, step_time=t, step_amplitude=a, noise_seed=int(rng.integers(2**31)))


def campaign_reference(draw: RunDraw, Ts: float) -> Reference:
    """The :class:`Reference` of a run: axis ``a`` steps at sample ``ceil(t_a / Ts)`` (as ``step_reference``)."""
    k = [int(math.ceil(t / Ts - 1e-9)) if math.isfinite(t) else None for t in draw.step_time]
    values = np.zeros((max([kk for kk in k if kk is not None], default=0) + 1, len(AXES)))
    for j, kk in enumerate(k):
        if kk is not None:
            values[kk:, j] = draw.step_amplitude[j]
    return Reference(values, Ts=Ts, name="campaign steps")


@dataclass(frozen=True)
class CampaignCase:
    """Run ``index`` of the campaign ``(settings, seed)``: an argument of :func:`run_case`."""

    settings: CampaignSettings
    seed: int
    index: int

    def __post_init__(self):
        if not isinstance(self.settings, CampaignSettings):
            raise ValueError(f"settings must be a CampaignSettings, got {type(self.settings).__name__}")
        object.__setattr__(self, "seed", check_seed("seed", self.seed))
        object.__setattr__(self, "index", check_count("index", self.index))

    def simulate(self, *, progress: bool = False) -> SimulationResult:
        """The closed loop of this run (named ``"campaign run <index> (seed <seed>)"``)."""
        s, draw = self.settings, draw_run(self.settings, self.seed, self.index)
        cs = s.controller_settings()
        exp = prototype_settings(seed=draw.noise_seed) if s.plant == "experiment" else None
        return closed_loop(cs, s.backend, draw.x0, campaign_reference(draw, cs.Ts), s.duration, experiment=exp,
                           fall_angle=s.fall_angle, name=f"campaign run {self.index} (seed {self.seed})",
                           progress=progress)


@lru_cache(maxsize=4)
def _controller(controller_settings, backend: str) -> DualModeMPC:
    """One controller per process and settings (``simulate`` resets it before every run)."""
    return DualModeMPC(design_for(controller_settings), backend=backend)


def closed_loop(controller_settings, backend: str, x0, reference, duration: float, *, fall_angle: float,
                experiment=None, name: str | None = None, progress: bool = False) -> SimulationResult:
    """The closed loop of every randomised run: :func:`cmdlib.closedloop.simulate` of the dual-mode MPC
    of ``controller_settings`` (designed once per process) from ``x0`` (8,) with ``reference`` (at the
    design's ``T_s``), stopped as a fall at ``|theta_p| >= fall_angle``; on the nonlinear plant (11), or
    with ``experiment`` (ExperimentSettings) on the experiment-like plant."""
    mpc = _controller(controller_settings, backend)
    kw = {"name": name, "fall_angle": fall_angle, "progress": progress}
    if experiment is None:
        return simulate(mpc, x0, reference, duration, **kw)
    params, Ts = experiment.plant_params(), controller_settings.Ts
    controller = ExperimentController(mpc, noise=experiment.noise, delay_samples=experiment.delay_samples)
    return simulate(controller, x0, reference, duration, plant=ExperimentPlant(params, experiment.friction),
                    params=params, Ts=Ts if experiment.update_period is None else experiment.update_period,
                    reference_Ts=Ts, **kw)


@dataclass(frozen=True, eq=False)
class RunRecord:
    """What one run measured, the same for every distribution (vectors as tuples of float); equal
    when their cases and every figure but ``wall_s`` are equal, NaN equal to NaN."""

    case: Any                      # the CampaignCase or MonteCarloCase that was run
    n_steps: int                   # controller steps computed
    max_abs_tau: float             # largest applied (clipped) torque, N m
    tau_excess: float              # max_abs_tau - limit, N m: <= 0 by the clip
    n_clipped: int                 # steps whose input needed the safety clip
    input_violation: float         # largest excess over the limit before the clip, N m
    fell: bool
    fall_time: float               # s, NaN without a fall
    started_feasible: bool         # the first QP was feasible: x0 and its preview in the MCAS
    n_qp_failures: int
    n_safe_actions: int
    longest_safe_action_run: int
    ended_in_safe_action: bool
    time_in_mas: float             # s
    mas_entry_time: float          # s, NaN if the run ends outside the MAS
    ended_in_mas: bool
    final_error: tuple             # (3,) C x - r at the last instant (m, m, rad); NaN after a fall
    soft_excess: tuple             # (4,) max |x_i| - limit per soft output (theta_p, v_x, v_y, phi_dot)
    soft_time: tuple               # (4,) s beyond each soft limit
    max_abs_theta_p: float         # rad
    rms_position_error: float      # RMS over the run of |(x - r_x, y - r_y)|, m; NaN after a fall
    final_position_error: float    # mean of |(x - r_x, y - r_y)| over the last 0.5 s, m; NaN after a fall
    wall_s: float = math.nan       # wall-clock time of the run (not compared)

    def __eq__(self, other):
        if not isinstance(other, RunRecord):
            return NotImplemented
        return self.case == other.case and all(np.array_equal(getattr(self, f), getattr(other, f), equal_nan=True)
                                               for f in MEASURES if f != "wall_s")

    __hash__ = None


_DTYPES = {"int": np.int64, "float": np.float64, "bool": np.bool_, "tuple": np.float64}
_WIDTHS = {"final_error": 3, "soft_excess": 4, "soft_time": 4}
#: The measured columns of a run: name -> (dtype, width; 0 for a scalar).
MEASURES = {f.name: (_DTYPES[f.type], _WIDTHS.get(f.name, 0)) for f in dataclasses.fields(RunRecord)
            if f.name != "case"}
#: Columns of a campaign's ``runs.npz``: the draw (run index, initial state, steps), then :data:`MEASURES`.
RECORD_FIELDS = {"index": (np.int64, 0), "x0": (np.float64, N_X), "step_time": (np.float64, 3),
                 "step_amplitude": (np.float64, 3), **MEASURES}


def measure_run(case: Any, result: SimulationResult) -> RunRecord:
    """The :class:`RunRecord` of ``case`` from its time series (limits through :mod:`cmdlib.closedloop.metrics`)."""
    h, Ts, x = result.health, result.Ts, result.x
    limits = result.settings["output_limits"]
    max_tau = metrics.max_abs_input(result)
    entry = None if h.fell else metrics.mas_entry_time(result)
    if h.fell:
        final, rms, tail = np.full(3, np.nan), math.nan, math.nan
    else:
        final, e = metrics.final_tracking_error(result), np.hypot(*metrics.tracking_error(result)[:, :2].T)
        rms, tail = float(np.sqrt(np.mean(e**2))), float(np.mean(e[result.t >= result.t[-1] - 0.5 - 1e-12]))
    return RunRecord(
        case=case, n_steps=h.n_control_steps, max_abs_tau=max_tau,
        tau_excess=max_tau - float(result.settings["torque_limit"]), n_clipped=int(np.sum(result.clipped)),
        input_violation=metrics.input_violation(result), fell=h.fell,
        fall_time=math.nan if h.fall_time is None else float(h.fall_time),
        started_feasible=bool(result.success[0]) if h.n_control_steps else False,
        n_qp_failures=h.n_qp_failures, n_safe_actions=int(np.sum(result.safe_action)),
        longest_safe_action_run=h.longest_safe_action_run, ended_in_safe_action=h.ended_in_safe_action,
        time_in_mas=float(np.sum(result.in_mas)) * Ts, mas_entry_time=math.nan if entry is None else float(entry),
        ended_in_mas=h.ended_in_mas, final_error=tuple(float(v) for v in final),
        soft_excess=tuple(metrics.output_violation(result).values()),
        soft_time=tuple(float(np.sum(np.abs(x[:, i]) > limits[n])) * Ts
                        for n, i in metrics.CONSTRAINED_STATES.items()),
        max_abs_theta_p=float(np.max(np.abs(x[:, STATE_NAMES.index("theta_p")]))), rms_position_error=rms,
        final_position_error=tail, wall_s=float(result.timing.get("total_s", math.nan)),
    )


def run_case(case: Any) -> RunRecord:
    """The :class:`RunRecord` of a case (anything with ``simulate()``); pure, ``wall_s`` aside.  The
    loop's warning per failing run is held back: falls, failures and clipped inputs are counted results."""
    log = logging.getLogger(simulate.__module__)
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        return measure_run(case, case.simulate())
    finally:
        log.setLevel(level)


def _code_version(*cases) -> str:
    """:func:`cmdlib.cache.code_version` of this engine, of the cases' modules and of what a run uses."""
    own = {sys.modules[type(c).__module__] for c in cases}
    return code_version(sys.modules[__name__], closedloop, experiment_module, uncertainty, *own)


def run_cases(cases: Sequence[Any], *, cache_namespace: str | None = None, **sweep) -> SweepResult:
    """:func:`run_case` of every case through :func:`cmdlib.analysis.sweep.run_sweep` (``sweep``: its other
    arguments); with ``cache_namespace`` every record is cached there, keyed by its case and the
    :func:`cmdlib.cache.code_version` of the modules a run depends on."""
    cases = list(cases)
    version = _code_version(*cases) if cache_namespace else None
    return run_sweep(run_case, cases, cache_namespace=cache_namespace, version=version, **sweep)


def record_columns(records: Sequence[RunRecord]) -> dict[str, np.ndarray]:
    """Records of campaign runs as the columns of :data:`RECORD_FIELDS`, draw included (row ``i`` = ``records[i]``)."""
    draws = [draw_run(r.case.settings, r.case.seed, r.case.index) for r in records]
    rows = {"index": [r.case.index for r in records], "x0": [d.x0 for d in draws],
            "step_time": [d.step_time for d in draws], "step_amplitude": [d.step_amplitude for d in draws]}
    rows.update({name: [getattr(r, name) for r in records] for name in MEASURES})
    return {name: np.array(rows[name], dtype=dtype).reshape((len(records), width) if width else (len(records),))
            for name, (dtype, width) in RECORD_FIELDS.items()}


@dataclass(frozen=True, eq=False)
class Campaign:
    """The records of a campaign as columns (:data:`RECORD_FIELDS`, row ``i`` = run ``i``).

    ``wall_time_s``, ``executor`` and ``n_computed`` describe the call that produced it (the rest
    were read from its directory); ``n_recomputed`` of the computed runs replaced runs of a damaged
    directory, and ``repairs`` says what was damaged.
    """

    settings: CampaignSettings
    seed: int
    columns: dict
    wall_time_s: float = math.nan
    executor: str = ""
    n_computed: int = 0
    n_recomputed: int = 0
    repairs: tuple = ()

    def __len__(self) -> int:
        return int(self.columns["index"].shape[0])

    def run(self, i: int) -> RunRecord:
        """The record of run ``i``."""
        if not 0 <= i < len(self):
            raise ValueError(f"index must be in [0, {len(self) - 1}], got {i!r}")
        values = {name: self.columns[name][i] for name in MEASURES}
        values = {n: tuple(float(e) for e in v) if MEASURES[n][1] else np.asarray(v).item() for n, v in values.items()}
        return RunRecord(case=CampaignCase(self.settings, self.seed, i), **values)

    def same_run(self, i: int, record: RunRecord) -> bool:
        """Whether ``record`` (e.g. of :func:`replay`) is stored run ``i``, draw included (``wall_s`` aside)."""
        row = record_columns([record])
        return all(np.array_equal(row[k][0], self.columns[k][i], equal_nan=True) for k in RECORD_FIELDS if k != "wall_s")

    @property
    def torque_limit(self) -> float:
        """The hard torque limit of (37), N m."""
        return float(self.settings.controller_settings().limits.torque)

    def state(self, name: str) -> np.ndarray:
        """Initial value of one state over the runs, ``(n,)``."""
        return self.columns["x0"][:, STATE_NAMES.index(name)]

    def arrays(self) -> dict:
        """The arrays of ``runs.npz``: the columns, ``settings_json``, ``seed`` and ``format``."""
        return {**self.columns, "settings_json": np.array(json.dumps(to_jsonable(self.settings))),
                "seed": np.array(self.seed), "format": np.array(FORMAT)}


#: What :mod:`cmdlib.analysis.campaign_store` needs to verify a directory of this module: columns, settings, summary.
_SCHEMA = {"fields": RECORD_FIELDS, "parse_settings": lambda data: CampaignSettings.from_dict(data),
           "summarise": lambda s, seed, columns: campaign_summary(Campaign(s, seed, columns))}


def _resume(out: Path | None, settings: CampaignSettings, seed: int, recompute_damaged: bool) -> tuple:
    """The columns already in ``out``, the manifest to write with new runs, the repair (``n``, note) or None."""
    header = {"format": FORMAT, "settings": settings, "seed": seed, "code_version": _code_version()}
    if out is None or not holds_campaign(out):
        return record_columns([]), header, None
    try:
        stored = read_directory(out, **_SCHEMA)
    except CampaignDirectoryError as exc:
        if not recompute_damaged:
            raise CampaignDirectoryError(f"{exc} (recompute_damaged=True, on the command line --recompute-damaged, "
                                         f"recomputes what does not verify)") from None
        kept, n, note = salvage(out, settings, seed, exc, fields=RECORD_FIELDS,
                                parse_settings=_SCHEMA["parse_settings"])
        logging.getLogger(__name__).warning("%s", note)
        return record_columns([]) if kept is None else kept, header, (n, note)
    if stored.settings != settings or stored.seed != seed:
        raise ValueError(f"out {out} holds a campaign with other settings or another seed "
                         f"(seed {stored.seed}); choose another directory")
    old = stored.manifest.get("code_version_started", stored.manifest.get("code_version"))
    if old != header["code_version"]:
        logging.getLogger(__name__).warning("%s: continuing a campaign started with other code (%s, now %s)",
                                            out, old, header["code_version"])
        header["code_version_started"] = old
    if isinstance(stored.manifest.get("repairs"), list):
        header["repairs"] = stored.manifest["repairs"]
    return stored.columns, header, None


def _write(out: Path, campaign: Campaign, header: dict) -> None:
    """Write ``campaign`` into ``out``: runs, summary, and last the manifest (:func:`write_directory`)."""
    write_directory(out, campaign.arrays(), campaign_summary(campaign), header)


def run_campaign(settings: CampaignSettings | None = None, runs: int = 100, *, seed: int = 0,
                 out: str | Path | None = None, executor: Any = None, max_workers: int = 1,
                 chunk: int = DEFAULT_CHUNK, progress: bool = False, recompute_damaged: bool = False) -> Campaign:
    """Run (or continue) ``runs`` (``1 .. MAX_RUNS``) runs of a campaign: run ``i`` is :func:`run_case` of
    ``CampaignCase(settings, seed, i)``; returns the first ``runs`` (a directory holding more keeps them).

    ``out`` is rewritten atomically every ``chunk`` runs (:func:`~.campaign_store.write_directory`);
    runs of this campaign already in it are kept once it verifies, another campaign there is a
    ValueError.  A directory that does not verify is a :class:`CampaignDirectoryError` unless
    ``recompute_damaged``: then runs whose file does not verify are recomputed (they are
    deterministic), a damaged or missing manifest or summary is rewritten from the runs, and the
    result's ``n_recomputed`` and ``repairs`` (and the manifest's ``repairs``) say so.  ``executor``
    goes to :func:`~cmdlib.analysis.sweep.run_sweep` (not shut down); without it ``max_workers``
    processes (1: serially here).  ``progress``: a tqdm bar on stderr.
    """
    settings = CampaignSettings() if settings is None else settings
    if not isinstance(settings, CampaignSettings):
        raise ValueError(f"settings must be a CampaignSettings, got {type(settings).__name__}")
    runs, seed = check_count("runs", runs, 1), check_seed("seed", seed)
    if runs > MAX_RUNS:
        raise ValueError(f"runs must be <= MAX_RUNS = {MAX_RUNS}, got {runs}")
    max_workers, chunk = check_count("max_workers", max_workers, 1), check_count("chunk", chunk, 1)
    out = None if out is None else Path(out)
    t0 = time.perf_counter()
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    done, header, repair = _resume(out, settings, seed, recompute_damaged)
    if repair is not None:
        header["repairs"] = [*header.get("repairs", []), {"code_version": header["code_version"],
                                                           "runs_recomputed": min(repair[0], runs), "note": repair[1]}]
        if len(done["index"]):
            _write(out, Campaign(settings, seed, done), header)
    start = len(done["index"])
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=runs, initial=min(start, runs), desc="campaign", unit="run", file=sys.stderr)
    own = make_executor(workers=max_workers) if executor is None else contextlib.nullcontext(executor)
    try:
        with own as run_on:
            for first in range(start, runs, chunk):
                cases = [CampaignCase(settings, seed, i) for i in range(first, min(first + chunk, runs))]
                new = record_columns(run_cases(cases, executor=run_on, progress=bar if bar is not None else False))
                done = {k: np.concatenate([done[k], new[k]]) for k in done}
                if out is not None:
                    _write(out, Campaign(settings, seed, done), header)
    finally:
        if bar is not None:
            bar.close()
    return Campaign(settings, seed, {k: v[:runs] for k, v in done.items()}, wall_time_s=time.perf_counter() - t0,
                    executor=executor_label(run_on), n_computed=max(runs - start, 0),
                    n_recomputed=0 if repair is None else min(repair[0], runs),
                    repairs=() if repair is None else (repair[1],))


def stored_settings(directory: str | Path) -> tuple:
    """``(settings, seed, runs)`` of the campaign in ``directory``, even a damaged one
    (:func:`~cmdlib.analysis.campaign_store.settings_of`); CampaignDirectoryError if no file gives them."""
    return settings_of(Path(directory), **_SCHEMA)


def load_campaign(directory: str | Path = CAMPAIGN_DIR) -> Campaign:
    """The :class:`Campaign` stored in ``directory`` (default the committed one), verified whole.

    Raises
    ------
    CampaignDirectoryError
        No campaign there, or a file that does not verify, a missing ``summary.json`` included (the
        message names it; :func:`run_campaign` with ``recompute_damaged=True`` rebuilds it).
    """
    if not holds_campaign(directory):
        raise CampaignDirectoryError(f"directory {directory} holds no campaign ({RUNS_FILE} missing)")
    stored = read_directory(directory, **_SCHEMA)
    return Campaign(stored.settings, stored.seed, stored.columns)


def replay(settings: CampaignSettings, seed: int, index: int, *, progress: bool = False) -> tuple:
    """Run ``index`` of the campaign ``(settings, seed)`` alone: ``(SimulationResult, RunRecord)``,
    the record equal to the campaign's (``wall_s`` aside)."""
    case = CampaignCase(settings, seed, index)
    result = case.simulate(progress=progress)
    return result, measure_run(case, result)


def _percentiles(values: np.ndarray) -> dict | None:
    """Median, 90th and 99th percentile and maximum of the finite values (None if none)."""
    v = values[np.isfinite(values)]
    if v.size == 0:
        return None
    p50, p90, p99 = np.percentile(v, [50, 90, 99])
    return {"median": float(p50), "p90": float(p90), "p99": float(p99), "max": float(np.max(v))}


def _upper_95(k: int, n: int) -> float:
    """One-sided 95 % Clopper-Pearson upper bound of a probability seen ``k`` times in ``n``."""
    return 1.0 if k >= n else float(stats.beta.ppf(0.95, k + 1, n - k))


def campaign_summary(campaign: Campaign, *, max_listed: int = 200) -> dict:
    """The headline figures of a campaign, JSON-able (ValueError for one without runs).

    ``torque``: the applied input (``max_abs_tau``, ``max_excess`` over the ``limit``, <= 0 by the
    clip) and, before the clip, the largest excess ``input_violation``, the runs and steps that
    needed the clip (beyond :data:`~cmdlib.controller.INPUT_LIMIT_TOL`) and ``held`` (none did);
    ``falls`` with ``upper_95``, the one-sided 95 % Clopper-Pearson bound of the fall
    probability; ``started_infeasible`` (first QP infeasible); ``qp``; ``mas``; ``final_error``
    (of the runs that stayed up); ``soft_limits``; ``wall_s_per_run``.  Percentiles are
    ``{median, p90, p99, max}``; index lists hold the first ``max_listed``.
    """
    c, n = campaign.columns, len(campaign)
    if n == 0:
        raise ValueError("campaign has no runs")
    fell, infeasible, failed, clipped = c["fell"], ~c["started_feasible"], c["n_qp_failures"] > 0, c["n_clipped"] > 0
    fe = c["final_error"][~fell]
    violation = float(np.max(c["input_violation"]))
    listed = lambda mask: np.flatnonzero(mask)[:max_listed].tolist()  # noqa: E731
    return to_jsonable({
        "runs": n, "seed": campaign.seed, "settings": campaign.settings,
        "torque": {"limit": campaign.torque_limit, "max_abs_tau": float(np.max(c["max_abs_tau"])),
                   "max_excess": float(np.max(c["tau_excess"])), "input_violation": violation,
                   "n_clipped_runs": int(np.sum(clipped)), "n_clipped_steps": int(np.sum(c["n_clipped"])),
                   "held": violation <= INPUT_LIMIT_TOL, "indices": listed(clipped)},
        "falls": {"count": int(np.sum(fell)), "fraction": float(np.mean(fell)),
                  "upper_95": _upper_95(int(np.sum(fell)), n), "started_infeasible": int(np.sum(fell & infeasible)),
                  "indices": listed(fell)},
        "started_infeasible": {"count": int(np.sum(infeasible)), "indices": listed(infeasible)},
        "qp": {"runs_with_failures": int(np.sum(failed)), "failures": int(np.sum(c["n_qp_failures"])),
               "runs_ended_in_safe_action": int(np.sum(c["ended_in_safe_action"])),
               "longest_safe_action_run": int(np.max(c["longest_safe_action_run"])), "indices": listed(failed)},
        "mas": {"runs_ended_in_mas": int(np.sum(c["ended_in_mas"])), "time_in_mas_s": _percentiles(c["time_in_mas"]),
                "entry_time_s": _percentiles(c["mas_entry_time"])},
        "final_error": {"runs": int(fe.shape[0]), "position_m": _percentiles(np.hypot(fe[:, 0], fe[:, 1])),
                        "heading_rad": _percentiles(np.abs(fe[:, 2]))},
        "soft_limits": {name: {"runs_beyond": int(np.sum(c["soft_excess"][:, j] > 0)),
                               "max_excess": float(np.max(c["soft_excess"][:, j])),
                               "max_time_s": float(np.max(c["soft_time"][:, j]))}
                        for j, name in enumerate(OUTPUT_NAMES)},
        "wall_s_per_run": _percentiles(c["wall_s"]),
    })


def _pct(p: Mapping | None, unit: str, scale: float) -> str:
    return "-" if p is None else f"median {scale * p['median']:.3g}, 99 % {scale * p['p99']:.3g}, " \
                                 f"max {scale * p['max']:.3g} {unit}"


def summary_rows(summary: Mapping[str, Any]) -> list[dict]:
    """The headline figures of :func:`campaign_summary` as rows ``{"figure", "value"}``."""
    t, f, q, e, n = summary["torque"], summary["falls"], summary["qp"], summary["final_error"], summary["runs"]
    rows = [
        ("runs", f"{n} (seed {summary['seed']})"),
        ("max |tau| - limit over all runs", f"{t['max_excess']:.3g} N m applied (limit {t['limit']:g} N m)"),
        ("torque limit before the safety clip", f"{'held' if t['held'] else 'EXCEEDED'}: largest excess "
                                                f"{t['input_violation']:.3g} N m, {t['n_clipped_runs']} runs "
                                                f"({t['n_clipped_steps']} steps) needed the clip"),
        ("falls", f"{f['count']} ({f['started_infeasible']} from outside the MCAS); fall probability "
                  f"< {100 * f['upper_95']:.3g} % (95 % confidence)"),
        ("initial state outside the MCAS (first QP infeasible)", str(summary["started_infeasible"]["count"])),
        ("runs with failed QP solves", f"{q['runs_with_failures']} ({q['failures']} solves, longest safe-action "
                                       f"run {q['longest_safe_action_run']} steps, {q['runs_ended_in_safe_action']} "
                                       f"ended in it)"),
        ("runs ended in the MAS", f"{summary['mas']['runs_ended_in_mas']} of {n}"),
        ("final position error", _pct(e["position_m"], "mm", 1e3)),
        ("final heading error", _pct(e["heading_rad"], "mrad", 1e3)),
    ] + [(f"soft limit {name}: runs beyond", f"{s['runs_beyond']} (largest excess {s['max_excess']:.3g}, "
                                              f"longest {s['max_time_s']:.3g} s)")
         for name, s in summary["soft_limits"].items()]
    return [{"figure": k, "value": v} for k, v in rows]


def lean_into_motion(campaign: Campaign) -> np.ndarray:
    """(n,) bool: the run starts leaning into its lateral motion, ``v_y theta_p < 0`` (the paper's
    "large v_y and theta_p of the same sign": a robot moving with ``v_y > 0`` leans back with ``theta_p > 0``)."""
    return campaign.state("v_y") * campaign.state("theta_p") < 0


def yaw_coupling(campaign: Campaign) -> np.ndarray:
    """(n,) ndarray: ``v_x v_y phi_dot`` of every initial state (m^2/s^2 rad/s), the yaw coupling of (11)
    that the linear model (12) does not have; its sign is invariant under the rotation by pi."""
    return campaign.state("v_x") * campaign.state("v_y") * campaign.state("phi_dot")


def fall_rows(campaign: Campaign, *, limit: int = 50) -> list[dict]:
    """One row per fall (the first ``limit``): ``run``, the initial ``theta_p, v_x, v_y, phi_dot``,
    ``into motion`` (:func:`lean_into_motion`), ``v_x v_y phi_dot``, ``first QP feasible``,
    ``QP failures``, ``fall time`` (s)."""
    c = campaign.columns
    into, coupling = lean_into_motion(campaign), yaw_coupling(campaign)
    return [{"run": int(i), **{n: float(c["x0"][i, STATE_NAMES.index(n)]) for n in ("theta_p", "v_x", "v_y", "phi_dot")},
             "into motion": bool(into[i]), "v_x v_y phi_dot": float(coupling[i]),
             "first QP feasible": bool(c["started_feasible"][i]), "QP failures": int(c["n_qp_failures"][i]),
             "fall time": float(c["fall_time"][i])} for i in np.flatnonzero(c["fell"])[:limit]]


def fall_rates(campaign: Campaign, state: str, edges: Sequence[float], *, mask: Any = None,
               absolute: bool = True) -> list[dict]:
    """Fall rate of the runs (``mask``, e.g. :func:`lean_into_motion`) binned by the initial value
    (``absolute``: its absolute value) of one state at increasing ``edges`` (the last bin closed).
    Rows: the bin (``|state|`` or ``state``), ``runs``, ``falls``, ``rate``, ``upper_95`` (one-sided
    Clopper-Pearson; None for an empty bin)."""
    if state not in STATE_NAMES:
        raise ValueError(f"state must be one of {STATE_NAMES}, got {state!r}")
    e = np.asarray(edges, dtype=float)
    if e.ndim != 1 or e.size < 2 or np.any(np.diff(e) <= 0):
        raise ValueError(f"edges must be at least two increasing numbers, got {edges!r}")
    keep = np.ones(len(campaign), dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    v = np.abs(campaign.state(state)) if absolute else campaign.state(state)
    v, fell, label = v[keep], campaign.columns["fell"][keep], f"|{state}|" if absolute else state
    rows = []
    for j, (lo, hi) in enumerate(zip(e[:-1], e[1:])):
        last = j == e.size - 2
        inside = (v >= lo) & ((v <= hi) if last else (v < hi))
        n, k = int(np.sum(inside)), int(np.sum(fell & inside))
        rows.append({label: f"[{lo:g}, {hi:g}{']' if last else ')'}", "runs": n, "falls": k,
                     "rate": k / n if n else None, "upper_95": _upper_95(k, n) if n else None})
    return rows


def agreement_rows(campaign: Campaign, reference: Campaign) -> list[dict]:
    """How far the records of ``campaign`` are from those of ``reference`` (same settings and seed,
    else ValueError) over their common runs: rows ``field``, ``runs``, ``max |difference|`` (for
    flags the number of runs that differ), every column but ``index`` and ``wall_s``."""
    if campaign.settings != reference.settings or campaign.seed != reference.seed:
        raise ValueError("campaign and reference must have the same settings and seed")
    n = min(len(campaign), len(reference))
    rows = []
    for name, a in campaign.columns.items():
        if name in ("index", "wall_s"):
            continue
        a, b = a[:n], reference.columns[name][:n]
        if a.dtype == bool:
            diff = int(np.sum(a != b))
        else:
            both_nan = np.isnan(a) & np.isnan(b) if a.dtype.kind == "f" else np.zeros(a.shape, dtype=bool)
            d = np.where(both_nan, 0.0, np.abs(a.astype(float) - b.astype(float)))
            diff = float(np.max(d)) if d.size else 0.0
        rows.append({"field": name, "runs": n, "max |difference|": diff})
    return rows
