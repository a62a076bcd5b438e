"""Section II: the Collinear Mecanum Drive model, derived symbolically.

- :mod:`cmdlib.model.state`     the names and sizes of state, input, output and reference
  (the single home of :data:`STATE_NAMES`, :data:`INPUT_NAMES`, :data:`OUTPUT_NAMES`,
  :data:`OUTPUT_STATE_INDICES`, :data:`REFERENCE_NAMES`, :data:`N_X`, :data:`N_U`,
  :data:`N_Y`), state conversions and the inverse kinematics (2);
- :mod:`cmdlib.model.symbolic`  the derivation (1)-(11), one function per equation, every
  parameter symbolic;
- :mod:`cmdlib.model.codegen`   numeric code generated from it and its verified cache
  (a cached file runs only if its SHA-256 is the digest recorded in the package);
- :mod:`cmdlib.model.plant`     the model evaluated: ``M``, ``C``, ``G``, ``H``, energy,
  the plant ``f(x, u)``, the full eight-coordinate model (3), open-loop simulation;
- :mod:`cmdlib.model.linear`    linearisation about upright rest and the discrete-time
  prediction model (12), the PBH test;
- :mod:`cmdlib.model.friction`  friction as a generalised force of (11): the authors' viscous
  model (plant hook and linearisation) and the experiment stand-in's Coulomb law;
- :mod:`cmdlib.model.prototype` the authors' committed prototype values and their
  reference linearisation;
- :mod:`cmdlib.model.twip`      the two-wheeled inverted pendulum: the same derivation with
  the constraints (1) redefined and zeta's velocity reduced (the paper's conclusion);
- :mod:`cmdlib.model.models`    the model family as values (:class:`Model`,
  :class:`TwipModel`, :data:`MODELS`): ``linearise()``, ``plant()``, names, cache identity.

The derivation takes a few seconds; its generated numeric functions are cached on disk
(see :mod:`cmdlib.model.codegen`).
"""

from cmdlib.model.codegen import numeric_functions
from cmdlib.model.friction import CoulombFriction, FrictionForce, ViscousFriction, damping_matrix
from cmdlib.model.linear import discretise, linearise, separation_index, uncontrollable_modes
from cmdlib.model.models import (
    MODELS,
    PROTOTYPE_MODEL,
    TABLE_I_MODEL,
    TWIP_MODEL,
    Model,
    RobotModel,
    TwipModel,
    as_model,
    get_model,
)
from cmdlib.model.plant import (
    CORIOLIS_FORMS,
    Plant,
    coriolis_matrix,
    energy,
    full_model_accelerations,
    gravity_vector,
    input_map,
    mass_matrix,
    paper_christoffel_C,
    plant,
    simulate_open_loop,
)
from cmdlib.model.state import (
    INPUT_NAMES,
    N_U,
    N_X,
    N_Y,
    OUTPUT_NAMES,
    OUTPUT_STATE_INDICES,
    PURE_MOTIONS,
    REFERENCE_NAMES,
    STATE_NAMES,
    inverse_kinematics,
    pure_motion_wheel_speeds,
    state_to_zeta,
    zeta_to_state,
)
from cmdlib.model.prototype import PROTOTYPE_FRICTION, PROTOTYPE_PARAMS, reference_linearisation
from cmdlib.model.symbolic import SymbolicModel, derive_symbolic, reduced_model_expressions
from cmdlib.model.twip import (
    TWIP_INPUT_NAMES,
    TWIP_STATE_NAMES,
    TwipPlant,
    derive_twip_symbolic,
    twip_energy,
    twip_full_model_accelerations,
    twip_linearise,
    twip_plant,
)

__all__ = [
    "STATE_NAMES",
    "INPUT_NAMES",
    "OUTPUT_NAMES",
    "OUTPUT_STATE_INDICES",
    "REFERENCE_NAMES",
    "N_X",
    "N_U",
    "N_Y",
    "PURE_MOTIONS",
    "CORIOLIS_FORMS",
    "SymbolicModel",
    "derive_symbolic",
    "numeric_functions",
    "Plant",
    "plant",
    "linearise",
    "discretise",
    "inverse_kinematics",
    "pure_motion_wheel_speeds",
    "mass_matrix",
    "coriolis_matrix",
    "paper_christoffel_C",
    "gravity_vector",
    "input_map",
    "energy",
    "state_to_zeta",
    "zeta_to_state",
    "full_model_accelerations",
    "simulate_open_loop",
    "reduced_model_expressions",
    "uncontrollable_modes", "separation_index",
    "ViscousFriction",
    "CoulombFriction",
    "FrictionForce",
    "damping_matrix",
    "PROTOTYPE_PARAMS",
    "PROTOTYPE_FRICTION",
    "reference_linearisation",
    "RobotModel",
    "Model",
    "TwipModel",
    "TABLE_I_MODEL",
    "PROTOTYPE_MODEL",
    "TWIP_MODEL",
    "MODELS",
    "as_model",
    "get_model",
    "TWIP_STATE_NAMES",
    "TWIP_INPUT_NAMES",
    "TwipPlant",
    "twip_plant",
    "twip_linearise",
    "twip_energy",
    "twip_full_model_accelerations",
    "derive_twip_symbolic",
]
