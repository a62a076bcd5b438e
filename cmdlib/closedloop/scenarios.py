"""Named closed-loop scenarios of Section IV (Figs 7-11 and the stopping-distance text).

Each :class:`Scenario` is an immutable value: initial state, reference factory, duration,
controller-settings overrides and the figure it reproduces, every number from
:data:`cmdlib.paper.SCENARIO` (manoeuvres), :data:`cmdlib.paper.CLAIMS` and
:data:`cmdlib.paper.TIMING` (the values the paper reports).  :func:`run_scenario` designs the
controller (through the on-disk cache of :func:`cmdlib.controller.design_controller`), runs
:func:`cmdlib.closedloop.simulate` and returns the :class:`cmdlib.closedloop.SimulationResult`;
:func:`scenario_summary` is its summary with the figure and the paper's values;
:func:`scenario_rows` lists the scenarios (name, figure, description) as a table.

The TWIP scenarios run :class:`~cmdlib.controller.DualModeMPC` of
:class:`cmdlib.controller.TwipSettings` on :data:`cmdlib.model.TWIP_MODEL` (its controllable
subsystem) and the TWIP's nonlinear plant; their state has seven entries and the reference is
the pose with ``r_x = 0``.  A scenario may take options passed to its reference factory
(``run_scenario("heading-step", options={"phi": 2.0})``); ``heading_aware`` runs
:class:`cmdlib.controller.heading.HeadingAwareMPC` around the paper's controller.  A horizon
override ``n_c`` sets ``n_c = n_r`` and clips the slack horizons ``n_i`` (for ``n_c = 28`` the
paper's R "was reduced" without a value: it stays 0.2 I_4, as in the authors' scripts).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from cmdlib.closedloop.loop import simulate
from cmdlib.closedloop.references import Reference, constant_reference, lemniscate_reference, step_reference
from cmdlib.closedloop.result import SimulationResult
from cmdlib.controller import DualModeMPC, design_controller, paper_settings, twip_settings
from cmdlib.controller.heading import HeadingAwareMPC
from cmdlib.model import STATE_NAMES, TWIP_MODEL
from cmdlib.model.twip import TWIP_STATE_NAMES
from cmdlib.paper import CLAIMS, SCENARIO, SIMULATION, TIMING

__all__ = ["Scenario", "SCENARIOS", "scenario_names", "get_scenario", "scenario_settings", "run_scenario",
           "scenario_summary", "scenario_rows", "HEADING_STEP", "heading_step_reference"]

#: The heading-step manoeuvre (beyond the paper): times (s), step sizes (m) and the default heading (rad).
HEADING_STEP = MappingProxyType({"t_phi": 0.5, "t_x": 3.0, "t_y": 6.0, "amplitude": 1.0, "duration": 16.0, "phi": 1.5})


def _origin(*, Ts: float) -> Reference:
    """Reference held at the origin (regulation); valid for any ``Ts``."""
    return constant_reference((0.0, 0.0, 0.0))


def _x0(names: tuple = STATE_NAMES, **states) -> tuple:
    unknown = set(states) - set(names)
    if unknown:
        raise ValueError(f"unknown state names {sorted(unknown)}")
    return tuple(float(states.get(n, 0.0)) for n in names)


@dataclass(frozen=True)
class Scenario:
    """One named closed-loop experiment of Section IV (an immutable value, validated).

    ``paper`` holds the values the paper reports for the run, keyed like
    :meth:`cmdlib.closedloop.SimulationResult.summary` (``stopping.`` prefixes a field of
    :class:`~cmdlib.closedloop.metrics.StoppingMeasure`; the paper's times are qpOASES on an
    i7-4720HQ, not comparable in absolute terms).
    """

    name: str                                   # for run_scenario and ``python -m cmdlib simulate``
    description: str                            # one line, without the horizon (describe adds it)
    x0: tuple                                   # initial state in the model's state order
    reference: Callable[[float], Reference]     # reference(Ts=Ts, **options) -> Reference
    duration: float                             # s
    settings_overrides: tuple = ()              # (field, value) of ControllerSettings; n_c as scenario_settings
    figure: str = ""                            # the figure or text passage it reproduces
    paper: tuple = ()                           # (summary key, value) pairs
    options: tuple = ()                         # (name, default) keyword options of reference
    heading_aware: bool = False                 # run HeadingAwareMPC around the paper's controller
    model: object = None                        # TWIP_MODEL for the TWIP scenarios; None: the CMD
    base_settings: Callable = paper_settings    # settings sized for the model

    def __post_init__(self):
        x0 = tuple(float(v) for v in self.x0)
        n_x = len(STATE_NAMES if self.model is None else self.model.state_names)
        if len(x0) != n_x or not np.all(np.isfinite(x0)):
            raise ValueError(f"x0 must be {n_x} finite numbers, got {self.x0!r}")
        object.__setattr__(self, "x0", x0)
        if not (np.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"duration must be > 0, got {self.duration!r}")
        if not callable(self.reference):
            raise ValueError(f"reference must be a callable Ts -> Reference, got {self.reference!r}")
        overrides = tuple((str(k), v) for k, v in self.settings_overrides)
        object.__setattr__(self, "settings_overrides", overrides)
        object.__setattr__(self, "paper", tuple((str(k), float(v)) for k, v in self.paper))
        object.__setattr__(self, "options", tuple((str(k), float(v)) for k, v in self.options))

    def initial_state(self, overrides=None) -> np.ndarray:
        """Initial state (8,) ((7,) for the TWIP) with ``overrides`` ``{state name: value}`` applied;
        ValueError for a name the model does not have or a non-finite value."""
        x0 = np.array(self.x0, dtype=float)
        names = STATE_NAMES if self.model is None else self.model.state_names
        for name, value in dict(overrides or {}).items():
            if name not in names:
                raise ValueError(f"x0: {name!r} is not a state of scenario {self.name!r} ({', '.join(names)})")
            if not np.isfinite(float(value)):
                raise ValueError(f"x0: {name} must be finite, got {value!r}")
            x0[names.index(name)] = float(value)
        return x0

    def make_reference(self, Ts: float, options=None) -> Reference:
        """The reference sampled at ``Ts`` with ``options`` (values of :attr:`options`, the others
        at their defaults); ValueError for an option the scenario does not have."""
        opts = dict(self.options)
        unknown = sorted(set(options or {}) - set(opts))
        if unknown:
            have = ", ".join(opts) if opts else "none"
            raise ValueError(f"scenario {self.name!r} has no option {', '.join(map(repr, unknown))} "
                             f"(its options: {have})")
        opts.update(options or {})
        return self.reference(Ts=Ts, **opts)

    def describe(self, n_c: int | None = None, n_r: int | None = None) -> str:
        """The description with the horizon ``n_c, n_r`` of the run when it is a setting of the
        scenario or differs from its own (default: the scenario's, ``n_r = n_c`` unless given)."""
        own_h = _own_horizon(self.name)
        ran = own_h if n_c is None else (int(n_c), int(n_c if n_r is None else n_r))
        text = self.description
        if ran != own_h or "n_c" in dict(self.settings_overrides):
            text += f", {_horizon_text(*ran)}"
        if ran != own_h:
            text += f" (the scenario's own horizon: {_horizon_text(*own_h)})"
        return text


def _own_horizon(name: str) -> tuple[int, int]:
    """``(n_c, n_r)`` of a scenario's own settings (``n_r = None`` in the settings means ``n_c``)."""
    s = scenario_settings(name)
    return s.n_c, s.n_c if s.n_r is None else s.n_r


def _horizon_text(n_c: int, n_r: int) -> str:
    return f"n_c = n_r = {n_c}" if n_c == n_r else f"n_c = {n_c}, n_r = {n_r}"


def heading_step_reference(phi: float = HEADING_STEP["phi"], *, Ts: float = SIMULATION["Ts"]) -> Reference:
    """The heading-step reference: r_phi steps to ``phi`` (rad), then r_x and r_y by 1 m (:data:`HEADING_STEP`).

    Each step takes effect at the first sample at or after its time (as :func:`step_reference`).
    """
    h = HEADING_STEP
    phi = float(phi)
    if not np.isfinite(phi):
        raise ValueError(f"phi must be finite, got {phi!r}")
    a = h["amplitude"]
    steps = [step_reference(axis, h[key], value, Ts=Ts).values
             for axis, key, value in (("phi", "t_phi", phi), ("x", "t_x", a), ("y", "t_y", a))]
    n = max(len(v) for v in steps)
    values = sum(np.vstack([v, np.repeat(v[-1:], n - len(v), axis=0)]) for v in steps)
    return Reference(values, Ts=Ts, name=f"heading-step(phi={phi:g})")


_STEP = (SCENARIO["step_time"], SCENARIO["step_amplitude"])
_FIGURE8 = functools.partial(lemniscate_reference, SCENARIO["figure8_a"], SCENARIO["figure8_lap_time"])
_STEP_TEXT = f"steps 0 -> {SCENARIO['step_amplitude']:g} {{unit}} at t = {SCENARIO['step_time']:g} s from rest " \
             f"at the origin, {SCENARIO['step_duration']:g} s"
_V_DIST, _V_REG = SCENARIO["disturbance_v_y"], SCENARIO["regulation_v_y"]
_HS = HEADING_STEP
_HEADING_TEXT = (f"heading step to phi at t = {_HS['t_phi']:g} s, then {_HS['amplitude']:g} m steps in r_x at "
                 f"{_HS['t_x']:g} s and r_y at {_HS['t_y']:g} s, {_HS['duration']:g} s, heading-aware controller")
_LAP = f"one {SCENARIO['figure8_lap_time']:g} s lap of the lemniscate (a = {SCENARIO['figure8_a']:g} m, phi = 0)"

_ALL = (
    Scenario(name="step-y", description="Fig 7: r_y " + _STEP_TEXT.format(unit="m"), x0=_x0(),
             reference=functools.partial(step_reference, "y", *_STEP), duration=SCENARIO["step_duration"],
             figure="Fig. 7", paper=(("step_time_max", TIMING["peak_s"][10]),)),
    Scenario(name="step-x", description="Fig 8: r_x " + _STEP_TEXT.format(unit="m"), x0=_x0(),
             reference=functools.partial(step_reference, "x", *_STEP), duration=SCENARIO["step_duration"],
             figure="Fig. 8"),
    Scenario(name="step-phi",
             description="r_phi " + _STEP_TEXT.format(unit="rad") + " (omitted in the paper as 'very similar')",
             x0=_x0(), reference=functools.partial(step_reference, "phi", *_STEP), duration=SCENARIO["step_duration"],
             figure="Section IV-A (text)"),
    Scenario(name="disturbance-vy",
             description=f"Fig 9: initial v_y = {_V_DIST:g} m/s (twice its limit), reference at the origin, "
                         f"{SCENARIO['step_duration']:g} s",
             x0=_x0(v_y=_V_DIST), reference=_origin, duration=SCENARIO["step_duration"], figure="Fig. 9",
             paper=(("stopping.return_overshoot", CLAIMS["fig9_overshoot"].value),)),
    Scenario(name="regulation-vy1",
             description=f"initial v_y = {_V_REG:g} m/s, reference at the origin, {SCENARIO['step_duration']:g} s "
                         f"(paper: stops in {CLAIMS['stopping_distance'].shown}, enters the MAS after "
                         f"{CLAIMS['mas_entry_time'].shown})",
             x0=_x0(v_y=_V_REG), reference=_origin, duration=SCENARIO["step_duration"], figure="Section IV-C (text)",
             paper=(("stopping.stopping_distance", CLAIMS["stopping_distance"].value),
                    ("stopping.mas_entry_time", CLAIMS["mas_entry_time"].value))),
    Scenario(name="figure8", description=f"Figs 10-11: {_LAP} from the origin", x0=_x0(), reference=_FIGURE8,
             duration=SCENARIO["figure8_lap_time"], figure="Figs. 10-11",
             paper=(("cross_coupling_peak", CLAIMS["cross_coupling"].value),)),
    Scenario(name="figure8-nc28", description="Fig 10 (red): the figure-8 with the longer horizon", x0=_x0(),
             reference=_FIGURE8, duration=SCENARIO["figure8_lap_time"],
             settings_overrides=(("n_c", SCENARIO["figure8_long_n_c"]),), figure="Fig. 10",
             paper=(("step_time_max", TIMING["peak_s"][SCENARIO["figure8_long_n_c"]]),)),
    Scenario(name="heading-step", description=_HEADING_TEXT, x0=_x0(), reference=heading_step_reference,
             duration=HEADING_STEP["duration"], figure="beyond the paper (Section VI)",
             options=(("phi", HEADING_STEP["phi"]),), heading_aware=True),
    Scenario(name="twip-step-forward", description="TWIP: r_y (forward) " + _STEP_TEXT.format(unit="m"),
             x0=_x0(TWIP_STATE_NAMES), reference=functools.partial(step_reference, "y", *_STEP),
             duration=SCENARIO["step_duration"], figure="beyond the paper (conclusion: the TWIP)",
             model=TWIP_MODEL, base_settings=twip_settings),
    Scenario(name="twip-step-heading", description="TWIP: r_phi " + _STEP_TEXT.format(unit="rad"),
             x0=_x0(TWIP_STATE_NAMES), reference=functools.partial(step_reference, "phi", *_STEP),
             duration=SCENARIO["step_duration"], figure="beyond the paper (conclusion: the TWIP)",
             model=TWIP_MODEL, base_settings=twip_settings),
)

#: Read-only mapping name -> :class:`Scenario`.
SCENARIOS = MappingProxyType({s.name: s for s in _ALL})


def scenario_names() -> tuple:
    """Names of the scenarios (tuple of str), in the paper's order."""
    return tuple(SCENARIOS)


def get_scenario(name: str) -> Scenario:
    """Look a scenario up by name (ValueError listing the valid names otherwise).

    Examples
    --------
    >>> from cmdlib.closedloop import get_scenario
    >>> sc = get_scenario("disturbance-vy")
    >>> sc.figure, sc.x0[5], sc.duration
    ('Fig. 9', 2.0, 6.0)
    """
    try:
        return SCENARIOS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown scenario {name!r}; valid scenarios: {', '.join(SCENARIOS)}") from None


def scenario_settings(name: str, *, n_c: int | None = None, settings=None):
    """Controller settings of the scenario ``name``.

    ``settings`` (default the scenario's ``base_settings()``: :func:`cmdlib.controller.paper_settings`,
    or :func:`cmdlib.controller.twip_settings` for a TWIP scenario) with the scenario's overrides,
    then the horizon override ``n_c``: ``n_c = n_r = n_c``, ``n_i`` clipped to ``n_c``.
    """
    sc = get_scenario(name)
    s = sc.base_settings() if settings is None else settings
    overrides = dict(sc.settings_overrides)
    if n_c is not None:
        overrides["n_c"] = n_c
    if "n_c" in overrides:
        nc = overrides.pop("n_c")
        if isinstance(nc, bool) or not isinstance(nc, (int, np.integer)) or nc < 1:
            raise ValueError(f"n_c must be an integer >= 1, got {nc!r}")
        nc = int(nc)
        overrides = {"n_c": nc, "n_r": overrides.pop("n_r", nc), "n_i": tuple(min(v, nc) for v in s.n_i), **overrides}
    return dataclasses.replace(s, **overrides) if overrides else s


def run_scenario(name: str, *, n_c: int | None = None, backend: str = "daqp", plant: str = "nonlinear",
                 settings=None, params=None, design=None, preview: bool = True, progress: bool = False,
                 options=None, x0=None, make_controller=None) -> SimulationResult:
    """Design the controller for a scenario and run its closed loop (``settings["scenario"] = name``).

    Parameters
    ----------
    name, n_c, settings
        The scenario and its settings, see :func:`scenario_settings`.
    backend : str
        QP backend of :class:`cmdlib.controller.DualModeMPC`.
    plant : {"nonlinear", "linear"}
        Plant of :func:`cmdlib.closedloop.simulate`.
    params : RobotParams or model value, optional
        Robot parameters for the design and the plant (Table I; the scenario's ``model`` for a
        TWIP scenario).
    design : ControllerDesign, optional
        A design to reuse; it must have been made with exactly the scenario's settings
        (else ``ValueError``).
    preview : bool
        Reference preview on (the paper's runs) or off.
    progress : bool
        tqdm progress bar.
    options : mapping, optional
        Values of the scenario's options (:attr:`Scenario.options`, e.g. ``{"phi": 2.0}``).
    x0 : mapping, optional
        ``{state name: value}`` replacing entries of the scenario's initial state
        (:meth:`Scenario.initial_state`).
    make_controller : callable, optional
        ``make_controller(design)`` in place of ``DualModeMPC(design, backend=backend)`` (e.g.
        :func:`cmdlib.export.compiled_controller`, the exported C step).

    Raises
    ------
    ValueError
        Unknown scenario (the message lists the valid names), an option the scenario does not
        have, the linear plant for a heading-aware scenario, or mismatched ``design``.

    Examples
    --------
    >>> from cmdlib.closedloop import run_scenario
    >>> result = run_scenario("step-y")                       # Fig 7, from the cached design
    >>> result.n_samples, result.health.ok, result.summary()["input_violation"] <= 1e-9
    (172, True, True)
    """
    sc = get_scenario(name)
    if sc.heading_aware and plant == "linear":
        raise ValueError(f"scenario {name!r} needs the nonlinear plant: the linear model (12) keeps the position "
                         f"kinematics of phi = 0, which a heading-aware run leaves")
    s = scenario_settings(name, n_c=n_c, settings=settings)
    reference = sc.make_reference(s.Ts, options)
    params = sc.model if params is None else params
    if design is None:
        design = design_controller(s, params)
    elif design.settings != s:
        raise ValueError(f"design was made for other settings than scenario {name!r} needs: "
                         f"{design.settings!r} != {s!r}")
    controller = DualModeMPC(design, backend=backend) if make_controller is None else make_controller(design)
    if sc.heading_aware:
        controller = HeadingAwareMPC(controller)
    return simulate(controller, sc.initial_state(x0), reference, sc.duration, plant=plant, params=params,
                    preview=preview, progress=progress, name=name)


def scenario_summary(result: SimulationResult) -> dict:
    """:meth:`SimulationResult.summary` of a scenario run with its figure, description and paper values.

    The description and the paper's values describe what ran: with a horizon other than
    the scenario's own (``--nc``) the description gives both horizons and ``paper`` is empty
    (the paper's values are for the scenario's horizon; ``paper_horizon`` names it).

    ``result`` is a run of :func:`run_scenario` (``settings["scenario"]`` names the scenario).
    Returns the summary plus ``figure``, ``description``, ``paper`` ({summary key: value}) and
    ``paper_horizon`` (``{"n_c", "n_r"}`` the paper's values belong to); for a scenario with options
    or the heading-aware controller also ``reference`` (its name, with the options) and
    ``controller``.
    """
    sc = get_scenario(result.settings["scenario"])
    own_h = dict(zip(("n_c", "n_r"), _own_horizon(sc.name)))
    ran = {"n_c": result.settings["n_c"], "n_r": result.settings["n_r"]}
    summary = result.summary()
    summary["figure"] = sc.figure
    summary["description"] = sc.describe(ran["n_c"], ran["n_r"])
    summary["paper"] = dict(sc.paper) if ran == own_h else {}
    summary["paper_horizon"] = own_h
    if sc.options or sc.heading_aware:
        summary["reference"] = result.settings.get("reference")
        summary["controller"] = "heading-aware" if sc.heading_aware else "paper (phi = 0 linearisation)"
    return summary


def scenario_rows() -> list[dict]:
    """The scenarios as rows ``{"scenario", "figure", "description"}`` for :func:`cmdlib.report.markdown_table`."""
    return [{"scenario": s.name, "figure": s.figure, "description": s.describe()} for s in SCENARIOS.values()]
