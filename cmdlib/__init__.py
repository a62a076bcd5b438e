"""cmdlib: a workbench reproducing *Dual-mode Model Predictive Control of an
Omnidirectional Wheeled Inverted Pendulum* (Watson, Gladwin, Prescott, Conran,
IEEE/ASME T-MECH 2019).

Modules follow the paper:

- :mod:`cmdlib.params`      Table I robot parameters
- :mod:`cmdlib.model`       Section II: symbolic Collinear Mecanum Drive model
"""

__version__ = "0.1.0"
