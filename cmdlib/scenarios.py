"""Named closed-loop scenarios of Section IV (Figs 7-11 and the stopping-distance text).

Each :class:`Scenario` is an immutable value: initial state, reference factory, duration,
controller-settings overrides and the figure it reproduces (settings from
``shared/REFERENCE_SETTINGS.md``). :func:`run_scenario` designs the controller (through the
on-disk cache of :func:`cmdlib.controller.design_controller`), runs
:func:`cmdlib.simulate.simulate` and returns the :class:`~cmdlib.simulate.SimulationResult`.

=================  =========  ===========================================================
name               figure     scenario
=================  =========  ===========================================================
``step-y``         Fig 7      x0 = 0, r_y steps 0 -> 1 m at t = 2 s, 6 s, preview on
``step-x``         Fig 8      the same with the step in r_x
``step-phi``       (text)     the same with a 1 rad step in r_phi ("very similar", omitted)
``disturbance-vy`` Fig 9      reference at the origin, initial v_y = 2 m/s, 6 s
``regulation-vy1`` (text)     reference at the origin, initial v_y = 1 m/s, 6 s: stopping
                              distance 0.53 m and 0.56 s to enter the MAS (Section IV-C)
``figure8``        Figs 10-11 one 10 s lap of the lemniscate (a = 1 m), phi = 0, from the
                              origin; n_c = 10 (``n_c=28`` for the red curve of Fig 10)
``figure8-nc28``   Fig 10     ``figure8`` with n_c = n_r = 28 as a settings override
=================  =========  ===========================================================

A horizon override ``n_c`` sets ``n_c = n_r = n_c`` (the paper increases both to 28) and
clips the individual-slack horizons ``n_i`` to ``n_c``. For ``n_c = 28`` the paper also says R
"was reduced" without a value: R stays 0.2 I_4 here (REFERENCE_SETTINGS: the figure scripts use
0.2 I_4).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from .simulate import Reference, SimulationResult, constant_reference, lemniscate_reference, simulate, step_reference

__all__ = ["Scenario", "SCENARIOS", "scenario_names", "get_scenario", "scenario_settings", "run_scenario"]


def _origin(*, Ts: float) -> Reference:
    """Reference held at the origin (regulation); valid for any ``Ts``."""
    return constant_reference((0.0, 0.0, 0.0))


def _x0(**states) -> tuple:
    names = ("x", "y", "phi", "theta_p", "v_x", "v_y", "phi_dot", "theta_p_dot")
    unknown = set(states) - set(names)
    if unknown:
        raise ValueError(f"unknown state names {sorted(unknown)}")
    return tuple(float(states.get(n, 0.0)) for n in names)


@dataclass(frozen=True)
class Scenario:
    """One named closed-loop experiment of Section IV.

    Parameters
    ----------
    name : str
        Identifier used by :func:`run_scenario` and ``python -m cmdlib simulate``.
    description : str
        One line for listings.
    x0 : (8,) tuple of float
        Initial state in the paper's order ``[x, y, phi, theta_p, v_x, v_y, phi_dot,
        theta_p_dot]``.
    reference : callable
        ``reference(Ts=Ts) -> Reference``: the reference sampled at the loop's ``T_s``.
    duration : float
        Run length, s.
    settings_overrides : tuple of (str, object) pairs
        Fields of :class:`cmdlib.controller.ControllerSettings` to replace; ``n_c`` is
        expanded as in :func:`scenario_settings`.
    figure : str
        The paper's figure (or text passage) it reproduces.
    paper : tuple of (str, float) pairs
        Values the paper reports for this run, keyed like
        :meth:`cmdlib.simulate.SimulationResult.summary` (``stopping.`` prefixes a field of
        :class:`~cmdlib.simulate.StoppingMeasure`); times are the paper's qpOASES timings on
        an i7-4720HQ, not comparable in absolute terms.
    """

    name: str
    description: str
    x0: tuple
    reference: Callable[[float], Reference]
    duration: float
    settings_overrides: tuple = ()
    figure: str = ""
    paper: tuple = ()

    def __post_init__(self):
        x0 = tuple(float(v) for v in self.x0)
        if len(x0) != 8 or not np.all(np.isfinite(x0)):
            raise ValueError(f"x0 must be 8 finite numbers, got {self.x0!r}")
        object.__setattr__(self, "x0", x0)
        if not (np.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"duration must be > 0, got {self.duration!r}")
        if not callable(self.reference):
            raise ValueError(f"reference must be a callable Ts -> Reference, got {self.reference!r}")
        overrides = tuple((str(k), v) for k, v in self.settings_overrides)
        object.__setattr__(self, "settings_overrides", overrides)
        object.__setattr__(self, "paper", tuple((str(k), float(v)) for k, v in self.paper))

    def initial_state(self) -> np.ndarray:
        """Initial state.

        Returns
        -------
        x0 : (8,) ndarray
        """
        return np.array(self.x0)

    def make_reference(self, Ts: float) -> Reference:
        """The reference sampled at ``Ts``.

        Parameters
        ----------
        Ts : float
            Loop sample time, s.

        Returns
        -------
        Reference
        """
        return self.reference(Ts=Ts)


_ALL = (
    Scenario(
        name="step-y",
        description="Fig 7: r_y steps 0 -> 1 m at t = 2 s from rest at the origin, 6 s",
        x0=_x0(),
        reference=functools.partial(step_reference, "y", 2.0, 1.0),
        duration=6.0,
        figure="Fig. 7",
        paper=(("step_time_max", 3e-3),),
    ),
    Scenario(
        name="step-x",
        description="Fig 8: r_x steps 0 -> 1 m at t = 2 s from rest at the origin, 6 s",
        x0=_x0(),
        reference=functools.partial(step_reference, "x", 2.0, 1.0),
        duration=6.0,
        figure="Fig. 8",
    ),
    Scenario(
        name="step-phi",
        description="r_phi steps 0 -> 1 rad at t = 2 s from rest (omitted in the paper as 'very similar'), 6 s",
        x0=_x0(),
        reference=functools.partial(step_reference, "phi", 2.0, 1.0),
        duration=6.0,
        figure="Section IV-A (text)",
    ),
    Scenario(
        name="disturbance-vy",
        description="Fig 9: initial v_y = 2 m/s (twice its limit), reference at the origin, 6 s",
        x0=_x0(v_y=2.0),
        reference=_origin,
        duration=6.0,
        figure="Fig. 9",
        paper=(("stopping.return_overshoot", 0.0),),
    ),
    Scenario(
        name="regulation-vy1",
        description="initial v_y = 1 m/s, reference at the origin, 6 s (paper: stops in 0.53 m, enters the MAS after 0.56 s)",
        x0=_x0(v_y=1.0),
        reference=_origin,
        duration=6.0,
        figure="Section IV-C (text)",
        paper=(("stopping.stopping_distance", 0.53), ("stopping.mas_entry_time", 0.56)),
    ),
    Scenario(
        name="figure8",
        description="Figs 10-11: one 10 s lap of the lemniscate (a = 1 m, phi = 0) from the origin",
        x0=_x0(),
        reference=functools.partial(lemniscate_reference, 1.0, 10.0),
        duration=10.0,
        figure="Figs. 10-11",
        paper=(("cross_coupling_peak", 2e-2),),
    ),
    Scenario(
        name="figure8-nc28",
        description="Fig 10 (red): the figure-8 with n_c = n_r = 28",
        x0=_x0(),
        reference=functools.partial(lemniscate_reference, 1.0, 10.0),
        duration=10.0,
        settings_overrides=(("n_c", 28),),
        figure="Fig. 10",
        paper=(("step_time_max", 6.4e-3),),
    ),
)

#: Read-only mapping name -> :class:`Scenario`.
SCENARIOS = MappingProxyType({s.name: s for s in _ALL})


def scenario_names() -> tuple:
    """Names of the scenarios, in the paper's order.

    Returns
    -------
    tuple of str
    """
    return tuple(SCENARIOS)


def get_scenario(name: str) -> Scenario:
    """Look a scenario up by name.

    Raises
    ------
    ValueError
        For an unknown name; the message lists the valid names.
    """
    try:
        return SCENARIOS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown scenario {name!r}; valid scenarios: {', '.join(SCENARIOS)}") from None


def scenario_settings(name: str, *, n_c: int | None = None, settings=None):
    """Controller settings of a scenario.

    Parameters
    ----------
    name : str
        Scenario name.
    n_c : int, optional
        Horizon override: sets ``n_c = n_r = n_c`` and clips ``n_i`` to ``n_c``; applied
        after the scenario's own overrides.
    settings : ControllerSettings, optional
        Base settings (default :func:`cmdlib.controller.paper_settings`).

    Returns
    -------
    ControllerSettings
    """
    from cmdlib.controller import paper_settings

    sc = get_scenario(name)
    s = paper_settings() if settings is None else settings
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


def run_scenario(
    name: str,
    *,
    n_c: int | None = None,
    backend: str = "daqp",
    plant: str = "nonlinear",
    settings=None,
    params=None,
    design=None,
    preview: bool = True,
    progress: bool = False,
) -> SimulationResult:
    """Design the controller for a scenario and run its closed loop.

    Parameters
    ----------
    name : str
        One of :func:`scenario_names`.
    n_c : int, optional
        Horizon override (``n_c = n_r``), see :func:`scenario_settings`.
    backend : str
        QP backend of :class:`cmdlib.controller.DualModeMPC`.
    plant : {"nonlinear", "linear"}
        Plant of :func:`cmdlib.simulate.simulate`.
    settings : ControllerSettings, optional
        Base settings (default :func:`cmdlib.controller.paper_settings`).
    params : RobotParams, optional
        Robot parameters for the design and the plant (Table I).
    design : ControllerDesign, optional
        A design to reuse; it must have been made with exactly the scenario's settings
        (else ``ValueError``).
    preview : bool
        Reference preview on (the paper's runs) or off.
    progress : bool
        tqdm progress bar.

    Returns
    -------
    SimulationResult
        With ``settings["scenario"] = name``.

    Raises
    ------
    ValueError
        Unknown scenario (the message lists the valid names) or mismatched ``design``.
    """
    from cmdlib.controller import DualModeMPC, design_controller

    sc = get_scenario(name)
    s = scenario_settings(name, n_c=n_c, settings=settings)
    if design is None:
        design = design_controller(s, params)
    elif design.settings != s:
        raise ValueError(f"design was made for other settings than scenario {name!r} needs: {design.settings!r} != {s!r}")
    controller = DualModeMPC(design, backend=backend)
    return simulate(
        controller,
        sc.initial_state(),
        sc.make_reference(s.Ts),
        sc.duration,
        plant=plant,
        params=params,
        preview=preview,
        progress=progress,
        name=name,
    )
