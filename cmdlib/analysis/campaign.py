r"""The reliability campaign: many randomised closed loops, seeded, resumable, each run reproducible alone.

A campaign runs the dual-mode MPC of Section III on the nonlinear plant (11) (or on the
experiment-like plant of :mod:`cmdlib.analysis.experiment`) from random initial states with
random reference steps, and records for every run what decides whether the controller can be
trusted: the largest torque against the hard limit (37), falls, failed QP solves and the
safe action that replaced them, time in the MAS, final tracking errors and soft-limit
excursions.  ``python -m cmdlib campaign`` runs it from the command line.

The distribution (:class:`CampaignSettings`, the defaults)
-----------------------------------------------------------
Every run starts at the origin pose with ``theta_p`` uniform in [-0.3, 0.3] rad (the soft lean
limit of (37)), ``v_x`` uniform in [-1, 1] m/s, ``v_y`` uniform in [-2, 2] m/s (twice its soft
limit), ``phi_dot`` uniform in [-3, 3] rad/s and the other states at 0 (``initial`` may give
any state a range).  Independently for each reference axis ``r_x, r_y, r_phi``, with
probability ``step_probability`` (default 1), one step from 0 to an amplitude uniform in
``step_amplitude`` = [-1, 1] (m, m, rad) at a time uniform in ``step_window`` = [0, 3] s (the
first sample at or after it, as :func:`cmdlib.closedloop.step_reference`).  A run lasts
``duration`` = 8 s (at least 5 s after the last step) at the paper's ``T_s = 35`` ms and
``n_c = n_r = 10``.

Seeds
-----
Run ``i`` of the campaign with seed ``S`` draws from ``numpy.random.default_rng(
SeedSequence(S, spawn_key=(i,)))`` (the ``i``-th child of ``SeedSequence(S)``), always in
the same order: eight uniforms for the initial state (in the order of
:data:`cmdlib.model.STATE_NAMES`, a state without a range consumes its draw too), then per
axis (x, y, phi) the step's occurrence, time and amplitude, then the noise seed of the
experiment-like plant.  A run therefore depends on ``(settings, S, i)`` only:
:func:`run_case` of one :class:`CampaignCase` gives the same :class:`CampaignRun`, bit for
bit, whether it runs alone or inside a campaign, in any process, in any order, and
:func:`simulate_run` gives its whole time series.

Files (``out`` of :func:`run_campaign`)
----------------------------------------
``campaign.json`` (settings, seed, code version), ``runs.npz`` (one row per run, the columns
of :data:`RECORD_FIELDS`, plus ``settings_json`` and ``seed``) and ``summary.json``
(:func:`campaign_summary`).  Runs are computed in chunks; after each chunk ``runs.npz`` and
``summary.json`` are rewritten atomically (:func:`cmdlib.report.atomic_write`), so an
interrupted campaign keeps every finished chunk, and running it again with the same settings
and seed continues where it stopped.  The summary and the tables of a campaign (falls, fall
rates, agreement of two campaigns) are in :mod:`cmdlib.analysis.campaign_summary`, re-exported
here; the figures in :mod:`cmdlib.plots.campaign`.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from cmdlib import closedloop
from cmdlib.closedloop import FALL_THETA_P, Reference, SimulationResult, simulate
from cmdlib.controller import DualModeMPC, paper_settings
from cmdlib.model import N_X, OUTPUT_NAMES, OUTPUT_STATE_INDICES, STATE_NAMES
from cmdlib.qp import BACKENDS
from cmdlib.report import atomic_write, to_jsonable, write_json

from . import experiment, uncertainty
from cmdlib.validate import check_count, check_pos, check_seed
from .campaign_summary import (agreement_rows, campaign_summary, fall_rates, fall_rows, lean_into_motion, summary_rows,
                               yaw_coupling)
from .executors import ProcessPool, executor_label
from .experiment import ExperimentController, ExperimentPlant, design_for, prototype_settings
from cmdlib.cache import code_version
from .sweep import run_sweep

__all__ = [
    "CAMPAIGN_DIR", "CAMPAIGN_FILE", "RUNS_FILE", "SUMMARY_FILE", "PLANTS", "DEFAULT_INITIAL", "RECORD_FIELDS",
    "CampaignSettings", "CampaignCase", "RunDraw", "CampaignRun", "Campaign", "draw_run", "campaign_reference",
    "simulate_run", "measure_run", "run_case", "run_campaign", "load_campaign", "campaign_summary",
    "summary_rows", "fall_rows", "fall_rates", "lean_into_motion", "yaw_coupling", "agreement_rows", "replay",
    "BOOK_CAMPAIGN", "CORNER_DIR",
]

logger = logging.getLogger(__name__)

#: The committed campaign of the book (``data/campaign`` of the repository).
CAMPAIGN_DIR = Path(__file__).resolve().parents[2] / "data" / "campaign"
#: The committed corner campaign (the corner of the default box where the falls start).
CORNER_DIR = CAMPAIGN_DIR / "corner"
#: File names of a campaign directory.
CAMPAIGN_FILE, RUNS_FILE, SUMMARY_FILE = "campaign.json", "runs.npz", "summary.json"
#: Version of the file layout.
FORMAT = 1
#: Plants a campaign can run on: the nonlinear model (11) (about 0.2 s per 8 s run), or the
#: experiment-like plant of Section V (:func:`cmdlib.analysis.experiment.prototype_settings`:
#: friction, noise seeded per run, one sample of delay, 10 ms updates; about 2 s per run).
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
    items = value.items() if isinstance(value, Mapping) else value
    try:
        pairs = [(name, rng) for name, rng in items]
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
    """The distribution of a campaign and the loop it runs (frozen, picklable, JSON-able).

    Parameters
    ----------
    initial : mapping or sequence of (state, (lo, hi))
        Uniform ranges of the initial state; unlisted states start at 0 (default
        :data:`DEFAULT_INITIAL`). Stored as a tuple in the order of ``STATE_NAMES``.
    step_amplitude : (lo, hi)
        Range of the step amplitude of each reference axis (m for x, y; rad for phi).
    step_probability : float
        Probability that an axis steps at all, in [0, 1].
    step_window : (lo, hi)
        Range of the step times, s, within ``[0, duration]``.
    duration : float
        Length of a run, s.
    n_c : int
        Control horizon (``n_r = n_c``; ``n_i`` capped at ``n_c``), other settings those of
        :func:`cmdlib.controller.paper_settings`.
    plant : {"nonlinear", "experiment"}
        See :data:`PLANTS`.
    backend : str
        QP backend (:data:`cmdlib.qp.BACKENDS`).
    fall_angle : float
        ``|theta_p|`` at which a run counts as a fall and stops, rad (default
        :data:`cmdlib.closedloop.FALL_THETA_P`, the body on the ground).

    Raises
    ------
    ValueError
        One message naming the field: a range with ``lo > hi`` or a non-finite bound, an
        unknown state, a probability outside [0, 1], a step window outside the run, ...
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
        p = self.step_probability
        if isinstance(p, bool) or not isinstance(p, (int, float, np.number)) or not 0.0 <= float(p) <= 1.0:
            raise ValueError(f"step_probability must be a number in [0, 1], got {p!r}")
        setv("step_probability", float(p))
        setv("duration", check_pos("duration", self.duration))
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
        self.controller_settings()  # validates n_c against the controller's own limits

    def controller_settings(self):
        """The controller's settings: :func:`cmdlib.controller.paper_settings` at ``n_c``.

        Returns
        -------
        ControllerSettings
        """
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
        rows += [
            {"quantity": "steps of r_x, r_y, r_phi", "distribution":
                f"each with probability {self.step_probability:g}: amplitude uniform [{a[0]:g}, {a[1]:g}] "
                f"(m, m, rad) at a time uniform [{w[0]:g}, {w[1]:g}] s"},
            {"quantity": "run", "distribution": f"{self.duration:g} s, n_c = n_r = {self.n_c}, plant {self.plant}, "
                                                f"QP {self.backend}, fall at |theta_p| >= {self.fall_angle:.3g} rad"},
        ]
        return rows

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> CampaignSettings:
        """Settings from their JSON form (``to_jsonable(settings)``)."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"campaign settings: unknown fields {unknown}")
        return cls(**dict(data))


@dataclass(frozen=True)
class CampaignCase:
    """Run ``index`` of the campaign ``(settings, seed)``: the argument of :func:`run_case`."""

    settings: CampaignSettings
    seed: int
    index: int

    def __post_init__(self):
        if not isinstance(self.settings, CampaignSettings):
            raise ValueError(f"settings must be a CampaignSettings, got {type(self.settings).__name__}")
        object.__setattr__(self, "seed", check_seed("seed", self.seed))
        object.__setattr__(self, "index", check_count("index", self.index))


@dataclass(frozen=True, eq=False)
class RunDraw:
    """What run ``i`` drew: initial state, steps, noise seed (see the module docstring)."""

    x0: np.ndarray
    step_time: np.ndarray       # (3,) s, NaN where the axis does not step
    step_amplitude: np.ndarray  # (3,) m, m, rad; 0 where the axis does not step
    noise_seed: int


def draw_run(settings: CampaignSettings, seed: int, index: int) -> RunDraw:
    """The random draw of run ``index`` of the campaign ``(settings, seed)``.

    Returns
    -------
    RunDraw
    """
    case = CampaignCase(settings, seed, index)
    rng = np.random.default_rng(np.random.SeedSequence(case.seed, spawn_key=(case.index,)))
    box = settings.initial_box()
    x0 = box[:, 0] + (box[:, 1] - box[:, 0]) * rng.random(N_X)
    u = rng.random((len(AXES), 3))  # per axis: steps?, time, amplitude
    steps = u[:, 0] < settings.step_probability
    (t0, t1), (a0, a1) = settings.step_window, settings.step_amplitude
    t = np.where(steps, t0 + (t1 - t0) * u[:, 1], np.nan)
    a = np.where(steps, a0 + (a1 - a0) * u[:, 2], 0.0)
    return RunDraw(x0=x0, step_time=t, step_amplitude=a, noise_seed=int(rng.integers(2**31)))


def campaign_reference(draw: RunDraw, Ts: float) -> Reference:
    """The reference of a run: the steps of ``draw`` sampled at ``Ts``.

    Axis ``a`` steps at sample ``ceil(t_a / Ts)`` (as :func:`cmdlib.closedloop.step_reference`).

    Returns
    -------
    Reference
    """
    k = [int(math.ceil(t / Ts - 1e-9)) if math.isfinite(t) else None for t in draw.step_time]
    values = np.zeros((max([kk for kk in k if kk is not None], default=0) + 1, len(AXES)))
    for j, kk in enumerate(k):
        if kk is not None:
            values[kk:, j] = draw.step_amplitude[j]
    return Reference(values, Ts=Ts, name="campaign steps")


@lru_cache(maxsize=4)
def _controller(controller_settings, backend: str) -> DualModeMPC:
    """One controller per process and settings (``simulate`` resets it before every run)."""
    return DualModeMPC(design_for(controller_settings), backend=backend)


def simulate_run(settings: CampaignSettings, seed: int, index: int, *, progress: bool = False) -> SimulationResult:
    """The closed loop of run ``index``: its whole time series (what :func:`run_case` measures).

    Parameters
    ----------
    settings : CampaignSettings
    seed, index : int
    progress : bool
        tqdm progress bar over the steps.

    Returns
    -------
    SimulationResult
        Named ``"campaign run <index> (seed <seed>)"``; a fall is reported in ``.health``.
    """
    draw = draw_run(settings, seed, index)
    cs = settings.controller_settings()
    reference = campaign_reference(draw, cs.Ts)
    name = f"campaign run {index} (seed {seed})"
    mpc = _controller(cs, settings.backend)
    if settings.plant == "nonlinear":
        return simulate(mpc, draw.x0, reference, settings.duration, name=name, fall_angle=settings.fall_angle,
                        progress=progress)
    exp = prototype_settings(seed=draw.noise_seed)
    params = exp.plant_params()
    controller = ExperimentController(mpc, noise=exp.noise, delay_samples=exp.delay_samples)
    return simulate(controller, draw.x0, reference, settings.duration, plant=ExperimentPlant(params, exp.friction),
                    params=params, Ts=exp.update_period, reference_Ts=cs.Ts, name=name,
                    fall_angle=settings.fall_angle, progress=progress)


#: Columns of a campaign's records: name -> (dtype, width; 0 for a scalar).
RECORD_FIELDS = {
    "index": (np.int64, 0),
    "x0": (np.float64, N_X),                 # initial state, paper order
    "step_time": (np.float64, 3),            # s, NaN where the axis does not step
    "step_amplitude": (np.float64, 3),       # m, m, rad
    "n_steps": (np.int64, 0),                # controller steps computed
    "max_abs_tau": (np.float64, 0),          # N m
    "tau_excess": (np.float64, 0),           # max |tau| - limit, N m (<= INPUT_LIMIT_TOL required)
    "n_clipped": (np.int64, 0),              # inputs clipped to the limit by the controller
    "fell": (np.bool_, 0),
    "fall_time": (np.float64, 0),            # s, NaN without a fall
    "started_feasible": (np.bool_, 0),       # the first QP was feasible: x0 and its preview in the MCAS
    "n_qp_failures": (np.int64, 0),
    "n_safe_actions": (np.int64, 0),
    "longest_safe_action_run": (np.int64, 0),
    "ended_in_safe_action": (np.bool_, 0),
    "time_in_mas": (np.float64, 0),          # s
    "mas_entry_time": (np.float64, 0),       # s, NaN if the run ends outside the MAS
    "ended_in_mas": (np.bool_, 0),
    "final_error": (np.float64, 3),          # C x - r at the last instant (m, m, rad); NaN after a fall
    "soft_excess": (np.float64, 4),          # max |x_i| - limit per soft output (theta_p, v_x, v_y, phi_dot)
    "soft_time": (np.float64, 4),            # s beyond each soft limit
    "max_abs_theta_p": (np.float64, 0),      # rad
    "wall_s": (np.float64, 0),               # wall-clock time of the run (not compared)
}


@dataclass(frozen=True, eq=False)
class CampaignRun:
    """The record of one run (fields: :data:`RECORD_FIELDS`; vectors as tuples of float).

    Two records are equal when every field but ``wall_s`` is equal, NaN equal to NaN.
    """

    index: int
    x0: tuple
    step_time: tuple
    step_amplitude: tuple
    n_steps: int
    max_abs_tau: float
    tau_excess: float
    n_clipped: int
    fell: bool
    fall_time: float
    started_feasible: bool
    n_qp_failures: int
    n_safe_actions: int
    longest_safe_action_run: int
    ended_in_safe_action: bool
    time_in_mas: float
    mas_entry_time: float
    ended_in_mas: bool
    final_error: tuple
    soft_excess: tuple
    soft_time: tuple
    max_abs_theta_p: float
    wall_s: float = field(default=math.nan)

    def __eq__(self, other):
        if not isinstance(other, CampaignRun):
            return NotImplemented
        return all(np.array_equal(getattr(self, f), getattr(other, f), equal_nan=True)
                   for f in RECORD_FIELDS if f != "wall_s")

    __hash__ = None

    @classmethod
    def from_columns(cls, columns: Mapping[str, np.ndarray], i: int) -> CampaignRun:
        """Row ``i`` of a campaign's columns."""
        values = {}
        for name, (dtype, width) in RECORD_FIELDS.items():
            v = columns[name][i]
            values[name] = tuple(float(e) for e in v) if width else np.asarray(v).item()
        return cls(**values)


def measure_run(index: int, draw: RunDraw, result: SimulationResult, wall_s: float = math.nan) -> CampaignRun:
    """The record of a run from its time series.

    Returns
    -------
    CampaignRun
    """
    h = result.health
    limits = result.settings["output_limits"]
    limit = float(result.settings["torque_limit"])
    controlled = result.status != closedloop.FELL_STATUS
    u = result.u[controlled]
    max_tau = float(np.max(np.abs(u))) if u.size else 0.0
    absx = np.abs(result.x)
    over = np.stack([absx[:, i] > limits[n] for n, i in zip(OUTPUT_NAMES, OUTPUT_STATE_INDICES)])
    entry = closedloop.mas_entry_time(result) if not h.fell else None
    final = closedloop.final_tracking_error(result) if not h.fell else np.full(3, np.nan)
    return CampaignRun(
        index=int(index), x0=tuple(float(v) for v in draw.x0), step_time=tuple(float(v) for v in draw.step_time),
        step_amplitude=tuple(float(v) for v in draw.step_amplitude), n_steps=h.n_control_steps,
        max_abs_tau=max_tau, tau_excess=max_tau - limit, n_clipped=int(np.sum(result.clipped)),
        fell=h.fell, fall_time=math.nan if h.fall_time is None else float(h.fall_time),
        started_feasible=bool(result.success[0]) if h.n_control_steps else False,
        n_qp_failures=h.n_qp_failures, n_safe_actions=int(np.sum(result.safe_action)),
        longest_safe_action_run=h.longest_safe_action_run, ended_in_safe_action=h.ended_in_safe_action,
        time_in_mas=float(np.sum(result.in_mas[controlled])) * result.Ts,
        mas_entry_time=math.nan if entry is None else float(entry), ended_in_mas=h.ended_in_mas,
        final_error=tuple(float(v) for v in final),
        soft_excess=tuple(float(np.max(absx[:, i]) - limits[n]) for n, i in zip(OUTPUT_NAMES, OUTPUT_STATE_INDICES)),
        soft_time=tuple(float(v) * result.Ts for v in over.sum(axis=1)),
        max_abs_theta_p=float(np.max(absx[:, STATE_NAMES.index("theta_p")])), wall_s=float(wall_s),
    )


def run_case(case: CampaignCase) -> CampaignRun:
    """Run one case and measure it (pure: the record depends on ``case`` only, ``wall_s`` aside).

    The loop's one warning per failing run is held back (falls and failures are the
    campaign's results, counted in the record).

    Returns
    -------
    CampaignRun
    """
    log = logging.getLogger(simulate.__module__)
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        return replay(case.settings, case.seed, case.index)[1]
    finally:
        log.setLevel(level)


def _columns(runs: Sequence[CampaignRun]) -> dict[str, np.ndarray]:
    """Records as columns (:data:`RECORD_FIELDS`), row ``i`` = ``runs[i]``."""
    out = {}
    for name, (dtype, width) in RECORD_FIELDS.items():
        shape = (len(runs), width) if width else (len(runs),)
        out[name] = np.array([getattr(r, name) for r in runs], dtype=dtype).reshape(shape)
    return out


@dataclass(frozen=True, eq=False)
class Campaign:
    """The records of a campaign, as columns (row ``i`` = run ``i``).

    Attributes
    ----------
    settings : CampaignSettings
    seed : int
    columns : dict of str -> ndarray
        :data:`RECORD_FIELDS`.
    wall_time_s : float
        Wall-clock time of the call that produced it (NaN when loaded).
    executor : str
        What computed the runs of that call.
    n_computed : int
        Runs computed by that call (the rest were read from the directory).
    """

    settings: CampaignSettings
    seed: int
    columns: dict
    wall_time_s: float = math.nan
    executor: str = ""
    n_computed: int = 0

    def __len__(self) -> int:
        return int(self.columns["index"].shape[0])

    def run(self, i: int) -> CampaignRun:
        """The record of run ``i``."""
        if not 0 <= i < len(self):
            raise ValueError(f"index must be in [0, {len(self) - 1}], got {i!r}")
        return CampaignRun.from_columns(self.columns, i)

    @property
    def runs(self) -> tuple:
        """Every record, in run order."""
        return tuple(CampaignRun.from_columns(self.columns, i) for i in range(len(self)))

    @property
    def torque_limit(self) -> float:
        """The hard torque limit of (37), N m."""
        return float(self.settings.controller_settings().limits.torque)

    def state(self, name: str) -> np.ndarray:
        """Initial value of one state over the runs, ``(n,)``."""
        return self.columns["x0"][:, STATE_NAMES.index(name)]

    def to_npz(self, path) -> Path:
        """Write the columns, ``settings_json`` and ``seed`` to a compressed ``.npz``, atomically."""
        arrays = dict(self.columns)
        arrays["settings_json"] = np.array(json.dumps(to_jsonable(self.settings)))
        arrays["seed"] = np.array(self.seed)
        arrays["format"] = np.array(FORMAT)
        return atomic_write(path, lambda fh: np.savez_compressed(fh, **arrays))

    @classmethod
    def from_npz(cls, path) -> Campaign:
        """Read a campaign written by :meth:`to_npz`."""
        with np.load(Path(path), allow_pickle=False) as data:
            if int(data["format"]) != FORMAT:
                raise ValueError(f"{path}: campaign file format {int(data['format'])}, expected {FORMAT}")
            missing = sorted(set(RECORD_FIELDS) - set(data.files))
            if missing:
                raise ValueError(f"{path}: campaign file without columns {missing}")
            columns = {name: data[name] for name in RECORD_FIELDS}
            settings = CampaignSettings.from_dict(json.loads(str(data["settings_json"])))
            seed = int(data["seed"])
        if not np.array_equal(columns["index"], np.arange(columns["index"].shape[0])):
            raise ValueError(f"{path}: the runs are not 0, 1, ..., n-1 in order")
        return cls(settings, seed, columns)


class _SharedBar:
    """A tqdm-like factory for :func:`run_sweep` that counts every chunk on one bar."""

    def __init__(self, bar):
        self.bar = bar

    def __call__(self, total: int, desc: str):
        return self

    def update(self, n: int = 1) -> None:
        self.bar.update(n)

    def close(self) -> None:
        """The shared bar outlives a chunk: closed by the campaign."""


def _progress(progress: bool, total: int, initial: int):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc="campaign", unit="run", file=sys.stderr)


def _code_version() -> str:
    """Source version of this module and of everything a run depends on."""
    return code_version(sys.modules[__name__], closedloop, experiment, uncertainty)


def _resume(out: Path | None, settings: CampaignSettings, seed: int) -> list:
    """The records already in ``out`` (none if it holds no campaign); the header is (re)written."""
    if out is None:
        return []
    out.mkdir(parents=True, exist_ok=True)
    header = {"format": FORMAT, "settings": settings, "seed": seed, "code_version": _code_version(),
              "files": [CAMPAIGN_FILE, RUNS_FILE, SUMMARY_FILE]}
    done = []
    if (out / RUNS_FILE).exists():
        stored = Campaign.from_npz(out / RUNS_FILE)
        if stored.settings != settings or stored.seed != seed:
            raise ValueError(f"out {out} holds a campaign with other settings or another seed "
                             f"(seed {stored.seed}); choose another directory")
        done = list(stored.runs)
        old = json.loads((out / CAMPAIGN_FILE).read_text()) if (out / CAMPAIGN_FILE).exists() else {}
        if old.get("code_version") not in (None, header["code_version"]):
            logger.warning("%s: continuing a campaign started with other code (%s, now %s)", out,
                           old.get("code_version"), header["code_version"])
            header["code_version_started"] = old.get("code_version")
    write_json(out / CAMPAIGN_FILE, header)
    return done


def _save(out: Path, campaign: Campaign) -> None:
    campaign.to_npz(out / RUNS_FILE)
    write_json(out / SUMMARY_FILE, campaign_summary(campaign))


def run_campaign(settings: CampaignSettings | None = None, runs: int = 100, *, seed: int = 0,
                 out: str | Path | None = None, executor: Any = None, max_workers: int = 1,
                 chunk: int = DEFAULT_CHUNK, progress: bool = False) -> Campaign:
    """Run (or continue) a campaign: run ``i`` is :func:`run_case` of ``CampaignCase(settings, seed, i)``.

    Parameters
    ----------
    settings : CampaignSettings, optional
        The distribution (default ``CampaignSettings()``, the module docstring).
    runs, seed : int
        Number of runs (``>= 1``) and campaign seed (``>= 0``).
    out : path, optional
        Directory of the results (module docstring). Runs of this campaign (same settings
        and seed) already in it are kept and only the missing ones computed; another
        campaign there is a ValueError.
    executor : object, optional
        Anything with ``submit(fn, arg)`` (a ``concurrent.futures`` executor, a
        ``dask.distributed.Client``) for :func:`cmdlib.analysis.sweep.run_sweep`; not shut down.
    max_workers : int
        Without ``executor``: 1 runs serially here, more starts (and stops) a process pool.
    chunk : int
        Runs between two writes of ``out``.
    progress : bool
        tqdm progress bar on stderr.

    Returns
    -------
    Campaign
        The first ``runs`` runs (a directory holding more keeps them).
    """
    settings = CampaignSettings() if settings is None else settings
    if not isinstance(settings, CampaignSettings):
        raise ValueError(f"settings must be a CampaignSettings, got {type(settings).__name__}")
    runs, seed = check_count("runs", runs, 1), check_seed("seed", seed)
    max_workers, chunk = check_count("max_workers", max_workers, 1), check_count("chunk", chunk, 1)
    out = None if out is None else Path(out)
    t0 = time.perf_counter()
    done = _resume(out, settings, seed)
    start = len(done)
    own = ProcessPool(max_workers) if executor is None and max_workers > 1 and runs > start else None
    run_on = executor if executor is not None else own
    label = "serial" if run_on is None else executor_label(run_on)
    bar = _progress(progress, runs, min(start, runs))
    try:
        for first in range(start, runs, chunk):
            cases = [CampaignCase(settings, seed, i) for i in range(first, min(first + chunk, runs))]
            res = run_sweep(run_case, cases, executor=run_on, max_workers=1, cache_namespace=None,
                            progress=False if bar is None else _SharedBar(bar))
            done.extend(res.values)
            if out is not None:
                _save(out, Campaign(settings, seed, _columns(done)))
    finally:
        if bar is not None:
            bar.close()
        if own is not None:
            own.shutdown(wait=True, cancel_futures=True)
    return Campaign(settings, seed, _columns(done[:runs]), wall_time_s=time.perf_counter() - t0, executor=label,
                    n_computed=max(runs - start, 0))


def load_campaign(directory: str | Path = CAMPAIGN_DIR) -> Campaign:
    """The campaign stored in ``directory`` (default :data:`CAMPAIGN_DIR`, the committed one).

    Raises
    ------
    ValueError
        If the directory holds no campaign results.
    """
    path = Path(directory) / RUNS_FILE
    if not path.is_file():
        raise ValueError(f"directory {directory} holds no campaign ({RUNS_FILE} missing)")
    return Campaign.from_npz(path)


def replay(settings: CampaignSettings, seed: int, index: int, *, progress: bool = False) -> tuple:
    """Run ``index`` of the campaign ``(settings, seed)`` alone: its time series and its record.

    Returns
    -------
    (SimulationResult, CampaignRun)
        The record equals the campaign's record of that run (``wall_s`` aside).
    """
    result = simulate_run(settings, seed, index, progress=progress)
    return result, measure_run(index, draw_run(settings, seed, index), result,
                               float(result.timing.get("total_s", math.nan)))
