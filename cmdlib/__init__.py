"""cmdlib: a workbench reproducing *Dual-mode Model Predictive Control of an Omnidirectional
Wheeled Inverted Pendulum* (Watson, Gladwin, Prescott, Conran, IEEE/ASME T-MECH 24(6), 2019,
doi:10.1109/TMECH.2019.2943708).

The package in one line per layer (imports point down only; see ARCHITECTURE.md)::

    paper, report   the paper as data (claims, presets, sources); tables, JSON, atomic files
    params, cache   Table I robot parameters; the verified on-disk cache
    model           Section II: symbolic CMD model, plant, linearisation
    qp, sets, controller   QP backends; MAS and sections (III-F, III-H); the dual-mode MPC (III-A..G)
    closedloop      references, the closed loop on the nonlinear plant, metrics, named scenarios (IV)
    analysis        feasibility, sweeps, timing, Section V, studies beyond the paper, scoreboard
    plots, cli      figures; ``python -m cmdlib ...``

The names of ``__all__`` are the front door, imported on first use (:mod:`cmdlib.lazy`), so
``import cmdlib`` loads no numpy; everything else is imported from its module.
"""

from cmdlib import lazy

#: Front-door name -> where it is defined.
_FRONT_DOOR = {
    "paper": "cmdlib.paper", "RobotParams": "cmdlib.params:RobotParams",
    "linearise": "cmdlib.model:linearise", "discretise": "cmdlib.model:discretise", "plant": "cmdlib.model:plant",
    "ControllerSettings": "cmdlib.controller:ControllerSettings", "Limits": "cmdlib.controller:Limits",
    "paper_settings": "cmdlib.controller:paper_settings", "fig5_settings": "cmdlib.controller:fig5_settings",
    "fig6_settings": "cmdlib.controller:fig6_settings", "design_controller": "cmdlib.controller:design_controller",
    "ControllerDesign": "cmdlib.controller:ControllerDesign", "DualModeMPC": "cmdlib.controller:DualModeMPC",
    "make_qp_solver": "cmdlib.qp:make_qp_solver",
    "maximal_admissible_set": "cmdlib.sets:maximal_admissible_set", "Polytope": "cmdlib.sets:Polytope",
    "simulate": "cmdlib.closedloop:simulate", "SimulationResult": "cmdlib.closedloop:SimulationResult",
    "step_reference": "cmdlib.closedloop:step_reference",
    "lemniscate_reference": "cmdlib.closedloop:lemniscate_reference",
    "constant_reference": "cmdlib.closedloop:constant_reference", "run_scenario": "cmdlib.closedloop:run_scenario",
    "mcas_section": "cmdlib.analysis.mcas:mcas_section",
    "compute_scoreboard": "cmdlib.analysis.scoreboard:compute_scoreboard",
}
_front_door, __dir__ = lazy.attach(__name__, _FRONT_DOOR)


def __getattr__(name: str):
    """A front-door name of ``__all__``, or ``__version__`` (the installed version: pyproject.toml
    is its single source), on first use."""
    if name == "__version__":
        return lazy.module("importlib.metadata").version("cmdlib")
    return _front_door(name)


__all__ = list(_FRONT_DOOR)
