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
- :mod:`cmdlib.model.friction`  viscous friction of the authors' prototype model as a
  generalised force of (11) (plant hook and linearisation);
- :mod:`cmdlib.model.prototype` the authors' committed prototype values and their
  reference linearisation;
- :mod:`cmdlib.model.twip`      the two-wheeled inverted pendulum: the same derivation with
  the constraints (1) redefined and zeta's velocity reduced (the paper's conclusion);
- :mod:`cmdlib.model.models`    the model family as values (:class:`Model`,
  :class:`TwipModel`): ``linearise()``, ``plant()``, names, cache identity.

The derivation takes a few seconds; its generated numeric functions are cached on disk
(see :mod:`cmdlib.model.codegen`).
"""

from cmdlib.model.codegen import numeric_functions
from cmdlib.model.friction import FrictionForce, ViscousFriction, damping_matrix
from cmdlib.model.linear import discretise, linearise
from cmdlib.model.models import PROTOTYPE_MODEL, TABLE_I_MODEL, TWIP_MODEL, Model, TwipModel, as_model
from cmdlib.model.plant import Plant, energy, input_map, plant, simulate_open_loop
from cmdlib.model.prototype import PROTOTYPE_PARAMS
from cmdlib.model.state import (INPUT_NAMES, N_U, N_X, N_Y, OUTPUT_NAMES, OUTPUT_STATE_INDICES, REFERENCE_NAMES,
                                STATE_NAMES, inverse_kinematics, pure_motion_wheel_speeds, state_to_zeta,
                                zeta_to_state)
from cmdlib.model.symbolic import derive_symbolic, reduced_model_expressions

__all__ = [
    # names and sizes
    "STATE_NAMES", "INPUT_NAMES", "OUTPUT_NAMES", "OUTPUT_STATE_INDICES", "REFERENCE_NAMES", "N_X", "N_U", "N_Y",
    "state_to_zeta", "zeta_to_state", "inverse_kinematics", "pure_motion_wheel_speeds",
    # the derivation, its numeric code, the plant and the linear model
    "derive_symbolic", "reduced_model_expressions", "numeric_functions", "Plant", "plant", "energy", "input_map",
    "simulate_open_loop", "linearise", "discretise",
    # friction of the prototype model
    "ViscousFriction", "FrictionForce", "damping_matrix",
    # the models as values
    "Model", "TwipModel", "TABLE_I_MODEL", "PROTOTYPE_MODEL", "PROTOTYPE_PARAMS", "TWIP_MODEL", "as_model",
]
