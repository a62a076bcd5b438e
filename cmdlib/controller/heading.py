r"""Heading-aware tracking: the dual-mode MPC linearised about the current heading.

The model (12) linearises the position kinematics :math:`\dot p = R(\phi) v` about
:math:`\phi = 0`; at another heading its error :math:`(R(\phi) - I) v` is first order in
:math:`v` and the paper's loop degrades from 1 rad on.  :class:`HeadingAwareMPC` gives the
designed controller (same K, MAS (38), QP (36)) the state and preview in the body frame of the
measured heading :math:`\psi`, centred on the robot (:func:`body_frame_problem`):

.. math::  \hat x_k = (0, 0, 0, \theta_{p,k}, v_k, \dot\phi_k, \dot\theta_{p,k}), \qquad
           \hat r_{k+i} = \bigl(R(\psi)^T (p^r_{k+i} - p_k),\ \phi^r_{k+i} - \psi\bigr).

The translation and the heading shift are exact symmetries of (11) and (12), and the rotation
makes the current sample's kinematics exact; along the prediction the error is second order
(heading change times speed), re-taken at every sample.  The derivation and the runs are in the
navigation chapter (``notebooks/07_navigation.md``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cmdlib.controller.design import ControllerDesign
from cmdlib.controller.online import DualModeMPC, StepResult
from cmdlib.model import N_X, N_Y, STATE_NAMES

__all__ = ["HeadingAwareMPC", "body_frame_problem", "rotation"]

_X, _Y, _PHI = (STATE_NAMES.index(n) for n in ("x", "y", "phi"))


def rotation(phi: float) -> np.ndarray:
    r"""The rotation :math:`R(\phi)` (2, 2) from the body frame to the world frame:
    :math:`\dot p = R(\phi) (v_x, v_y)`."""
    c, s = np.cos(phi), np.sin(phi)
    return np.array([[c, -s], [s, c]])


def body_frame_problem(x: Any, r_preview: Any, n_blocks: int) -> tuple[np.ndarray, np.ndarray]:
    r"""The state and preview in the body frame of the current heading, centred on the robot.

    :math:`\hat x = x` with :math:`(x, y, \phi)` set to zero, and
    :math:`\hat r_i = (R(\phi)^T (p^r_i - p),\ \phi^r_i - \phi)` with :math:`p, \phi` the
    measured position and heading (module docstring).  The velocities are body-frame already.
    ``x`` (8,) is the measured state, ``r_preview`` the world-frame preview, (n_blocks, 3) with
    ``n_blocks = n_r + 1``, or (3,) for a constant one (ValueError for other shapes).
    """
    x = np.asarray(x, dtype=float)
    if x.shape != (N_X,):
        raise ValueError(f"x must have shape ({N_X},), got {x.shape}")
    r = np.asarray(r_preview, dtype=float)
    if r.shape == (N_Y,):
        r = np.broadcast_to(r, (n_blocks, N_Y))
    elif r.shape != (n_blocks, N_Y):
        raise ValueError(f"r_preview must have shape ({n_blocks}, {N_Y}) or ({N_Y},), got {r.shape}")
    psi = float(x[_PHI])
    x_hat = x.copy()
    x_hat[[_X, _Y, _PHI]] = 0.0
    r_hat = np.empty((n_blocks, N_Y))
    r_hat[:, :2] = (r[:, :2] - x[[_X, _Y]]) @ rotation(psi)    # rows: R(psi)^T (p_r - p)
    r_hat[:, 2] = r[:, 2] - psi
    return x_hat, r_hat


class HeadingAwareMPC:
    """A dual-mode MPC that tracks at any heading (module docstring).

    ``controller`` is wrapped unchanged (a :class:`~cmdlib.controller.BlockedMPC` works too; not
    a controller with its own position estimate, which would see the frame change at every
    step); each step it gets the body-frame problem of :func:`body_frame_problem`.
    """

    def __init__(self, controller: DualModeMPC) -> None:
        if not callable(getattr(controller, "step", None)) or not hasattr(controller, "design"):
            raise TypeError(f"controller must offer design and step(x, r_preview), got {type(controller).__name__}")
        self.controller = controller
        self._n_blocks = int(controller.design.n_r) + 1

    @property
    def design(self) -> ControllerDesign:
        """The wrapped controller's design."""
        return self.controller.design

    @property
    def backend(self) -> str | None:
        """The wrapped controller's QP backend."""
        return self.controller.backend

    def reset(self) -> None:
        """Reset the wrapped controller (warm start and safe-action memory)."""
        self.controller.reset()

    def step(self, x: Any, r_preview: Any) -> StepResult:
        """The wrapped controller's step on the body-frame problem of the measured state ``x`` and
        the world-frame preview ``r_preview`` (``u`` is frame-free)."""
        x_hat, r_hat = body_frame_problem(x, r_preview, self._n_blocks)
        return self.controller.step(x_hat, r_hat)
