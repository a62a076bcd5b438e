"""cmdlib: a workbench reproducing *Dual-mode Model Predictive Control of an
Omnidirectional Wheeled Inverted Pendulum* (Watson, Gladwin, Prescott, Conran,
IEEE/ASME T-MECH 2019).

Modules follow the paper:

- :mod:`cmdlib.params`       Table I robot parameters (immutable, validated)
- :mod:`cmdlib.model`        Section II: symbolic Collinear Mecanum Drive model, plant, linearisation
- :mod:`cmdlib.controller`   Sections III-A..G: dual-mode MPC design and per-step controller
- :mod:`cmdlib.sets`         Sections III-F, III-H: MAS (Gilbert-Tan), redundancy removal, exact 2-D sections
- :mod:`cmdlib.feasibility`  Sections III-D, III-H: MCAS cross-sections, implied constraints, sweeps
- :mod:`cmdlib.qp`           QP backends behind one call (warm DAQP, cold DAQP, clarabel, cvxpy)
- :mod:`cmdlib.simulate`     closed loop on the nonlinear plant, references, metrics
- :mod:`cmdlib.scenarios`    the paper's named scenarios (Figs 7-11)
- :mod:`cmdlib.bench`        execution-time benchmarks (Section IV timing)
- :mod:`cmdlib.experiment`   Section V without the robot: experiment-like plant, Monte Carlo
- :mod:`cmdlib.scoreboard`   every numeric claim of the paper beside cmdlib's value
- :mod:`cmdlib.sweep`        map a pure function over settings with any executor, cached
- :mod:`cmdlib.cache`        keyed, atomic on-disk cache under ``data/cache``
- :mod:`cmdlib.plots`, :mod:`cmdlib.drawing`  figures (take results and axes, never compute)
- :mod:`cmdlib.cli`          ``python -m cmdlib ...``
"""

__version__ = "0.1.0"
