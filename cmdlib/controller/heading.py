r"""Heading-aware tracking: the dual-mode MPC linearised about the current heading.

Why the paper's controller needs it
-----------------------------------
The prediction model (12) is the linearisation of (11) about the upright equilibrium at
:math:`\phi = 0` with the *world* position :math:`p = (x, y)` in the state.  The velocities
:math:`v = (v_x, v_y)` of the state are body-frame velocities, and the exact position
kinematics are

.. math::  \dot p = R(\phi)\, v, \qquad R(\phi) = \begin{bmatrix} \cos\phi & -\sin\phi \\
           \sin\phi & \cos\phi \end{bmatrix},

whose linearisation about :math:`(\phi, v) = (0, 0)` is :math:`\dot p = v`.  At any other
heading the model integrates body-frame velocities as world displacements: its error
:math:`(R(\phi) - I)\, v` is *first order* in :math:`v`, with a coefficient
:math:`|R(\phi) - I| = 2 |\sin(\phi/2)|` that reaches 1 at :math:`\phi = \pi/3` and 2 at
:math:`\phi = \pi` (where the model believes a push forward moves the robot backward).  The
feedback then acts in the wrong direction: the loop degrades from 1 rad on and diverges
beyond about :math:`\pi/2`, while the QP stays feasible and nothing warns.

Everything else in (11) is invariant to the heading: the lean, the body velocities, the yaw
rate and the wheel torques do not depend on :math:`\phi`, and neither do the constraints (37)
(on :math:`\theta_p`, :math:`v_x`, :math:`v_y`, :math:`\dot\phi` and the torques).

The formulation
---------------
At every sample :math:`k`, with the measured heading :math:`\psi = \phi_k` and position
:math:`p_k`, the controller is given the state and the preview in the body frame of the
current heading, centred on the robot:

.. math::  \hat x_k = \bigl(0,\ 0,\ 0,\ \theta_{p,k},\ v_k,\ \dot\phi_k,\ \dot\theta_{p,k}\bigr),
           \qquad
           \hat r_{k+i} = \bigl(R(\psi)^T (p^r_{k+i} - p_k),\ \phi^r_{k+i} - \psi\bigr),
           \quad i = 1 .. n_r + 1,

and the designed :class:`~cmdlib.controller.DualModeMPC` (the same K, MAS (38) and QP (36))
is run on :math:`(\hat x_k, \hat{\underline r}_k)`.  In the coordinates
:math:`\xi = R(\psi)^T (p - p_k)` the exact kinematics are :math:`\dot \xi = R(\phi - \psi)\, v`,
whose linearisation about :math:`(\phi, v) = (\psi, 0)` is :math:`\dot \xi = v`: the paper's
model (12) *is* the linearisation about the current heading in these coordinates.

* **Exact.**  The translation by :math:`p_k` and the shift of :math:`\phi` by :math:`\psi` are
  exact symmetries of (11) and of the linear model (12): the position and the heading enter
  (12) only through the position and heading errors (their columns of :math:`A` are those of
  the identity, no other state depends on them, :math:`M_x` maps a reference to a rest state
  at that pose, and no constraint row involves them), so the shifted problem has the same QP
  solution up to rounding.  The rotation by :math:`R(\psi)^T` makes the current sample's kinematics exact:
  at :math:`t_k`, :math:`\phi = \psi` and :math:`\dot \xi = v` holds exactly, not only to
  first order.  The applied torque satisfies the hard limit exactly (the QP constrains the
  applied input itself, in any frame), and the output constraints are on heading-invariant
  quantities, so the constrained part of the prediction is the paper's.  At
  :math:`\psi = 0` and :math:`p_k = 0` the transformation is the identity.
* **Approximate.**  Along the prediction the heading changes while the frame stays at
  :math:`\psi`: the predicted displacement of step :math:`j` is off by
  :math:`(R(\phi_j - \psi) - I)\, v_j \approx (\phi_j - \psi) J v_j`, a *second-order* term
  (the product of the heading change since :math:`t_k` and the speed; zero when the heading
  preview is constant or the robot turns on the spot).  Since the frame is re-taken at every
  sample (receding horizon), the error of one prediction never accumulates over the run.  A
  reference whose heading turns while the position moves (a figure-of-8 with the heading along
  the path tangent) is tracked with this second-order error; the preview of :math:`\phi` itself
  stays as given (only shifted by :math:`\psi`).

The safe action of a failed solve (:mod:`cmdlib.controller.online`) shifts the previous
perturbations :math:`\underline c = \hat{\underline c} + L_r \underline r` with the previous
step's (transformed) preview: these are wheel torques, frame-free, so the shift remains the
dual-mode candidate in the new frame to the same second order.

The paper's :math:`\phi = 0` formulation stays :class:`~cmdlib.controller.DualModeMPC`,
unchanged (the paper's figures are reproduced with it); :class:`HeadingAwareMPC` wraps it (or
the move-blocked :class:`~cmdlib.controller.BlockedMPC`, or anything with its ``step``).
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
    r"""The rotation :math:`R(\phi)` from the body frame to the world frame.

    Parameters
    ----------
    phi : float
        Heading, rad.

    Returns
    -------
    (2, 2) ndarray
        :math:`[[\cos\phi, -\sin\phi], [\sin\phi, \cos\phi]]`, so that
        :math:`\dot p = R(\phi) (v_x, v_y)`.
    """
    c, s = np.cos(phi), np.sin(phi)
    return np.array([[c, -s], [s, c]])


def body_frame_problem(x: Any, r_preview: Any, n_blocks: int) -> tuple[np.ndarray, np.ndarray]:
    r"""The state and preview in the body frame of the current heading, centred on the robot.

    :math:`\hat x = x` with :math:`(x, y, \phi)` set to zero, and
    :math:`\hat r_i = (R(\phi)^T (p^r_i - p),\ \phi^r_i - \phi)` with :math:`p, \phi` the
    measured position and heading (module docstring).  The velocities are body-frame already.

    Parameters
    ----------
    x : (8,) array_like
        Measured state in the paper's order.
    r_preview : (n_blocks, 3) or (3,) array_like
        World-frame preview ``[r_{k+1}; ...]``; a (3,) vector is a constant preview.
    n_blocks : int
        Number of preview blocks of the controller (``n_r + 1``).

    Returns
    -------
    x_hat : (8,) ndarray
    r_hat : (n_blocks, 3) ndarray

    Raises
    ------
    ValueError
        For a state or preview of the wrong shape.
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

    Wraps a controller with the :class:`~cmdlib.controller.DualModeMPC` interface
    (``design``, ``backend``, ``reset()``, ``step(x, r_preview)``) and hands it, at every step,
    the state and the preview in the body frame of the measured heading
    (:func:`body_frame_problem`).  The wrapped controller, its MAS and its QP are unchanged.

    Parameters
    ----------
    controller : DualModeMPC
        The controller to wrap (a :class:`~cmdlib.controller.BlockedMPC` works too).  A
        controller with its own state estimate of the position (an observer) must not be
        wrapped: it would see the frame change at every step.

    Attributes
    ----------
    controller : DualModeMPC
        The wrapped controller.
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
        """The input for the measured state ``x`` and the world-frame preview ``r_preview``.

        Parameters
        ----------
        x : (8,) array_like
            Measured state (world position and heading, body-frame velocities).
        r_preview : (n_r + 1, 3) or (3,) array_like
            ``[r_{k+1}; ...; r_{k+n_r+1}]`` in the world frame.

        Returns
        -------
        StepResult
            Of the wrapped controller on the body-frame problem; ``u`` is frame-free (wheel
            torques) and ``c_hat`` is in the feedforward coordinates of the body-frame preview.
        """
        x_hat, r_hat = body_frame_problem(x, r_preview, self._n_blocks)
        return self.controller.step(x_hat, r_hat)
