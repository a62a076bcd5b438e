"""The model family as values: which robot, which parameters, which friction.

A model value gives what the controller, the sets and the loop need of Section II:
``linearise()``, ``discretise(Ts)``, ``plant()`` and the names of its states, inputs, outputs and
references.  Frozen dataclasses, so :func:`cmdlib.cache.canonical_settings` keys a cache by them.
:class:`Model` is the CMD (:data:`TABLE_I_MODEL`, the authors' :data:`PROTOTYPE_MODEL`),
:class:`TwipModel` the two-wheeled pendulum (:data:`TWIP_MODEL`); :func:`as_model` turns
``None`` or a :class:`~cmdlib.params.RobotParams` into a :class:`Model` with the same
linearisation, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from cmdlib.model import state, twip
from cmdlib.model.friction import ViscousFriction
from cmdlib.model.linear import discretise, linearise
from cmdlib.model.plant import Plant, plant
from cmdlib.model.prototype import PROTOTYPE_FRICTION, PROTOTYPE_PARAMS
from cmdlib.params import TABLE_I, TWIP_TABLE_I, RobotParams, TwipParams

__all__ = ["Model", "TwipModel", "TABLE_I_MODEL", "PROTOTYPE_MODEL", "TWIP_MODEL", "as_model"]


@dataclass(frozen=True)
class Model:
    """The Collinear Mecanum Drive of Section II with given parameters and friction.

    ``name`` is a short identifier (``"table_i"``, ``"prototype"``, or any for a variant);
    ``friction`` ``None`` gives the paper's frictionless generalised forces (10).  State, input,
    output and reference names are those of :mod:`cmdlib.model.state`.
    """

    name: str = "table_i"
    params: RobotParams = TABLE_I
    friction: ViscousFriction | None = None

    state_names: ClassVar[tuple] = state.STATE_NAMES
    input_names: ClassVar[tuple] = state.INPUT_NAMES
    output_names: ClassVar[tuple] = state.OUTPUT_NAMES
    output_state_indices: ClassVar[tuple] = state.OUTPUT_STATE_INDICES
    reference_names: ClassVar[tuple] = state.REFERENCE_NAMES
    reference_state_indices: ClassVar[tuple] = (0, 1, 2)
    #: States a linear controller predicts: all eight (the model is controllable at rest).
    controller_state_indices: ClassVar[tuple] = tuple(range(len(state.STATE_NAMES)))

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name must be a non-empty string, got {self.name!r}")
        if not isinstance(self.params, RobotParams):
            raise TypeError(f"params must be a RobotParams, got {type(self.params).__name__}")
        if self.friction is not None and not isinstance(self.friction, ViscousFriction):
            raise TypeError(f"friction must be a ViscousFriction or None, got {type(self.friction).__name__}")

    def linearise(self) -> tuple[np.ndarray, np.ndarray]:
        """:func:`cmdlib.model.linearise` of ``params`` and ``friction``: ``A`` (8, 8), ``B`` (8, 4)."""
        return linearise(self.params, friction=self.friction)

    def discretise(self, Ts: float) -> tuple[np.ndarray, np.ndarray]:
        """The prediction model (12) at ``Ts``: :func:`cmdlib.model.discretise` of :meth:`linearise`."""
        return discretise(*self.linearise(), Ts)

    def plant(self, *, coriolis: str = "projected") -> Plant:
        """:func:`cmdlib.model.plant` of ``params`` and ``friction``."""
        return plant(self.params, coriolis=coriolis, friction=self.friction)


@dataclass(frozen=True)
class TwipModel:
    """The two-wheeled inverted pendulum of :mod:`cmdlib.model.twip`.

    ``params`` default to :data:`cmdlib.params.TWIP_TABLE_I`.  State ``[x, y, phi, theta_p, v,
    phi_dot, theta_p_dot]``, input ``[tau_1, tau_2]``.  The lateral position ``x`` (state 0) is
    uncontrollable in :meth:`linearise`; a linear MPC predicts the other six states and tracks
    ``(y, phi)`` (:data:`reference_state_indices`).
    """

    name: str = "twip"
    params: TwipParams = TWIP_TABLE_I

    state_names: ClassVar[tuple] = twip.TWIP_STATE_NAMES
    input_names: ClassVar[tuple] = twip.TWIP_INPUT_NAMES
    output_names: ClassVar[tuple] = twip.TWIP_OUTPUT_NAMES
    output_state_indices: ClassVar[tuple] = twip.TWIP_OUTPUT_STATE_INDICES
    reference_names: ClassVar[tuple] = twip.TWIP_REFERENCE_NAMES
    reference_state_indices: ClassVar[tuple] = twip.TWIP_REFERENCE_STATE_INDICES
    #: States a linear controller predicts: the controllable subsystem ``y .. theta_p_dot``
    #: (the lateral position ``x``, state 0, is uncontrollable at rest).
    controller_state_indices: ClassVar[tuple] = tuple(range(1, len(twip.TWIP_STATE_NAMES)))

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name must be a non-empty string, got {self.name!r}")
        if not isinstance(self.params, TwipParams):
            raise TypeError(f"params must be a TwipParams, got {type(self.params).__name__}")

    def linearise(self) -> tuple[np.ndarray, np.ndarray]:
        """:func:`cmdlib.model.twip.twip_linearise`: ``A`` (7, 7), ``B`` (7, 2)."""
        return twip.twip_linearise(self.params)

    def discretise(self, Ts: float) -> tuple[np.ndarray, np.ndarray]:
        """Zero-order hold of :meth:`linearise` at ``Ts``."""
        return discretise(*self.linearise(), Ts)

    def plant(self) -> twip.TwipPlant:
        """:class:`cmdlib.model.twip.TwipPlant` of ``params``."""
        return twip.TwipPlant(self.params)


#: The paper's model: Table I, no friction.
TABLE_I_MODEL = Model("table_i")
#: The authors' committed prototype model (:mod:`cmdlib.model.prototype`).
PROTOTYPE_MODEL = Model("prototype", PROTOTYPE_PARAMS, PROTOTYPE_FRICTION)
#: The two-wheeled pendulum with the Table I pendulum and wheels.
TWIP_MODEL = TwipModel()


def as_model(value: Model | TwipModel | RobotParams | None = None):
    """A model value from ``None`` (Table I), a :class:`~cmdlib.params.RobotParams` or a model.

    ``as_model(None)`` is :data:`TABLE_I_MODEL`, ``as_model(params)`` is
    ``Model("custom", params)`` (or :data:`TABLE_I_MODEL` when ``params`` is Table I); a
    :class:`Model` or :class:`TwipModel` is returned unchanged. Every result linearises
    exactly as :func:`cmdlib.model.linearise` of the parameters.  TypeError for any other value.
    """
    if value is None:
        return TABLE_I_MODEL
    if isinstance(value, (Model, TwipModel)):
        return value
    if isinstance(value, RobotParams):
        return TABLE_I_MODEL if value == TABLE_I else Model("custom", value)
    raise TypeError(f"model must be None, a RobotParams, a Model or a TwipModel, got {type(value).__name__}")
