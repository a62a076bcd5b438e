"""Section II: the Collinear Mecanum Drive model, derived symbolically.

:mod:`~cmdlib.model.state` (names and sizes of state, input, output, reference; conversions,
the inverse kinematics (2)), :mod:`~cmdlib.model.symbolic` (the derivation (1)-(11)),
:mod:`~cmdlib.model.codegen` (numeric code generated from it, cached and verified by digest),
:mod:`~cmdlib.model.plant` (M, C, G, H, energy, the plant ``f(x, u)``, the full model (3),
open-loop simulation), :mod:`~cmdlib.model.linear` (linearisation and the discrete model (12)),
:mod:`~cmdlib.model.friction` (friction laws as generalised forces), :mod:`~cmdlib.model.prototype`
(the authors' prototype),
:mod:`~cmdlib.model.twip` (the two-wheeled pendulum) and :mod:`~cmdlib.model.models` (the model
family as values: :class:`Model`, :class:`TwipModel`).
"""

from cmdlib.model.codegen import numeric_functions
from cmdlib.model.friction import CoulombFriction, FrictionForce, ViscousFriction, damping_matrix
from cmdlib.model.linear import discretise, linearise
from cmdlib.model.models import PROTOTYPE_MODEL, TABLE_I_MODEL, TWIP_MODEL, Model, TwipModel, as_model
from cmdlib.model.plant import Plant, energy, input_map, plant, simulate_open_loop
from cmdlib.model.prototype import PROTOTYPE_PARAMS
from cmdlib.model.state import (INPUT_NAMES, N_U, N_X, N_Y, OUTPUT_NAMES, OUTPUT_STATE_INDICES, REFERENCE_NAMES,
                                STATE_NAMES, inverse_kinematics, pure_motion_wheel_speeds, state_to_zeta, zeta_to_state)
from cmdlib.model.symbolic import derive_symbolic, reduced_model_expressions

__all__ = [
    # names and sizes
    "STATE_NAMES", "INPUT_NAMES", "OUTPUT_NAMES", "OUTPUT_STATE_INDICES", "REFERENCE_NAMES", "N_X", "N_U", "N_Y",
    "state_to_zeta", "zeta_to_state", "inverse_kinematics", "pure_motion_wheel_speeds",
    # the derivation, its numeric code, the plant and the linear model
    "derive_symbolic", "reduced_model_expressions", "numeric_functions", "Plant", "plant", "energy", "input_map",
    "simulate_open_loop", "linearise", "discretise",
    # friction: the prototype model's viscous law, the experiment stand-in's Coulomb law
    "ViscousFriction", "CoulombFriction", "FrictionForce", "damping_matrix",
    # the models as values
    "Model", "TwipModel", "TABLE_I_MODEL", "PROTOTYPE_MODEL", "PROTOTYPE_PARAMS", "TWIP_MODEL", "as_model",
]
