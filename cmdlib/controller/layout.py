r"""Index layouts of Section III-B: the autonomous state, its block matrices (18)-(19), the model's sizes.

:class:`ZLayout` slices :math:`Z = [x; \underline c; c_\infty; \underline r]` (35 without the
slack block); :func:`block_selector` and :func:`shift_matrix` build :math:`D_{c1}`,
:math:`D_{r1}`, :math:`E_c` and the shifts :math:`D_c` (19), :math:`D_r` (18).
:class:`ModelLayout` is what the design knows of its model (sizes, predicted states, tracked
references, constrained outputs), read by :func:`model_layout` from a model value:
:data:`CMD_LAYOUT` (the default) and :data:`TWIP_LAYOUT` (the TWIP's controllable subsystem).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cmdlib.model import TABLE_I_MODEL, TWIP_MODEL

__all__ = ["ModelLayout", "model_layout", "CMD_LAYOUT", "TWIP_LAYOUT", "ZLayout", "block_selector", "shift_matrix"]

#: The pose reference ``[r_x, r_y, r_phi]`` of the closed loop is the first three states of every model.
_POSE_STATES = 3


@dataclass(frozen=True)
class ModelLayout:
    """Sizes and indices of the model a design controls (made by :func:`model_layout`)."""

    state_names: tuple  # the model's full state (what the plant integrates and the loop measures)
    input_names: tuple  # the inputs (n_u = len(input_names))
    # the model states the controller predicts, in model coordinates (all of them for the CMD; the controllable
    # subsystem 1..6 for the TWIP)
    state_indices: tuple
    # model states the references track; they are pose states (< 3), so they are also the columns of the loop's pose
    # reference [r_x, r_y, r_phi] the controller reads
    reference_state_indices: tuple
    output_state_indices: tuple  # model states with soft limits (37)
    output_names: tuple  # their names, the fields of the limits value

    def __post_init__(self):
        n = len(self.state_names)
        for field in ("state_indices", "reference_state_indices", "output_state_indices"):
            idx = tuple(int(i) for i in getattr(self, field))
            if not all(0 <= i < n for i in idx) or len(set(idx)) != len(idx):
                raise ValueError(f"{field} must be distinct indices below {n}, got {idx!r}")
            object.__setattr__(self, field, idx)
        missing = set(self.reference_state_indices + self.output_state_indices) - set(self.state_indices)
        if missing:
            raise ValueError(f"state_indices {self.state_indices!r} must hold the references and outputs, "
                             f"missing {sorted(missing)}")
        if max(self.reference_state_indices) >= _POSE_STATES:
            raise ValueError(f"reference_state_indices must be pose states (< {_POSE_STATES}), "
                             f"got {self.reference_state_indices!r}")
        if len(self.output_names) != len(self.output_state_indices):
            raise ValueError(f"output_names {self.output_names!r} must name the output_state_indices "
                             f"{self.output_state_indices!r}")

    @property
    def n_x(self) -> int:
        """Size of the controller's state (the predicted model states)."""
        return len(self.state_indices)

    @property
    def n_u(self) -> int:
        """Number of inputs."""
        return len(self.input_names)

    @property
    def n_y(self) -> int:
        """Number of tracked references (rows of C in (12))."""
        return len(self.reference_state_indices)

    @property
    def n_model_states(self) -> int:
        """Size of the model's full state."""
        return len(self.state_names)

    @property
    def is_full(self) -> bool:
        """The controller predicts every model state (no state dropped)."""
        return self.state_indices == tuple(range(self.n_model_states))

    @property
    def reference_indices(self) -> tuple:
        """The reference states in the controller's state coordinates."""
        return tuple(self.state_indices.index(i) for i in self.reference_state_indices)

    @property
    def output_indices(self) -> tuple:
        """The constrained outputs in the controller's state coordinates."""
        return tuple(self.state_indices.index(i) for i in self.output_state_indices)

    @property
    def controller_state_names(self) -> tuple:
        """Names of the controller's state."""
        return tuple(self.state_names[i] for i in self.state_indices)


def model_layout(model) -> ModelLayout:
    """The :class:`ModelLayout` of a model value (:class:`cmdlib.model.Model`, :class:`cmdlib.model.TwipModel`).

    Read from its name tuples: ``state_names``, ``input_names``, ``controller_state_indices``,
    ``reference_state_indices``, ``output_state_indices`` and ``output_names``.
    """
    return ModelLayout(state_names=tuple(model.state_names), input_names=tuple(model.input_names),
                       state_indices=tuple(model.controller_state_indices),
                       reference_state_indices=tuple(model.reference_state_indices),
                       output_state_indices=tuple(model.output_state_indices), output_names=tuple(model.output_names))


#: The Collinear Mecanum Drive: 8 states, 4 inputs, references (x, y, phi), outputs (37).
CMD_LAYOUT = model_layout(TABLE_I_MODEL)
#: The two-wheeled pendulum's controllable subsystem: states 1..6, 2 inputs, references (y, phi).
TWIP_LAYOUT = model_layout(TWIP_MODEL)


@dataclass(frozen=True)
class ZLayout:
    """Index slices of the slack-free autonomous state Z = [x; c; c_inf; r] (35).

    ``x`` has ``model.n_x`` entries, ``c`` ``n_c`` blocks of ``n_u``, ``c_inf`` one (if
    ``use_c_inf``), ``r`` ``n_r + 1`` blocks of ``n_y`` (8, 4, 3 for :data:`CMD_LAYOUT`).
    """

    n_c: int
    n_r: int
    use_c_inf: bool = True
    model: ModelLayout = CMD_LAYOUT

    @property
    def n_cinf(self) -> int:
        """Size of the c_inf block (4, or 0 without c_inf)."""
        return self.model.n_u if self.use_c_inf else 0

    @property
    def x(self) -> slice:
        """Slice of the state x (8)."""
        return slice(0, self.model.n_x)

    @property
    def c(self) -> slice:
        """Slice of the perturbation sequence (4 n_c)."""
        return slice(self.model.n_x, self.model.n_x + self.model.n_u * self.n_c)

    @property
    def c_inf(self) -> slice:
        """Slice of c_inf (4 or empty)."""
        return slice(self.c.stop, self.c.stop + self.n_cinf)

    @property
    def r(self) -> slice:
        """Slice of the preview vector (3 (n_r + 1))."""
        return slice(self.c_inf.stop, self.c_inf.stop + self.model.n_y * (self.n_r + 1))

    @property
    def n_z(self) -> int:
        """Dimension of Z."""
        return self.r.stop

    def blocks(self) -> list[dict]:
        """The blocks of Z in order, for a table: ``{"block of Z", "indices", "size"}`` for x, c, c_inf and r."""
        named = [("x", self.x), (f"c ({self.n_c} blocks of {self.model.n_u})", self.c)]
        if self.use_c_inf:
            named.append(("c_inf", self.c_inf))
        named.append((f"r ({self.n_r + 1} blocks of {self.model.n_y})", self.r))
        return [{"block of Z": name, "indices": f"{s.start}..{s.stop - 1}", "size": s.stop - s.start}
                for name, s in named]


def block_selector(n_blocks: int, size: int, index: int) -> np.ndarray:
    """Selector (size, n_blocks * size) of block ``index`` of ``n_blocks`` blocks of ``size`` entries.

    ``index = 0`` gives :math:`D_{c1}`, :math:`D_{r1}` of (20); ``n_blocks - 1``, transposed,
    :math:`E_c` of (35).
    """
    E = np.zeros((size, n_blocks * size))
    E[:, index * size:(index + 1) * size] = np.eye(size)
    return E


def shift_matrix(n_blocks: int, size: int, hold_last: bool) -> np.ndarray:
    """Block up-shift of ``n_blocks`` blocks of ``size``: :math:`D_c` of (19) (last block zero) or,
    with ``hold_last``, :math:`D_r` of (18) (last held)."""
    D = np.eye(n_blocks * size, k=size)
    if hold_last:
        D[-size:, -size:] = np.eye(size)
    return D
