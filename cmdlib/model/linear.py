"""The linear prediction model of Section III: (11) linearised about upright rest, then (12).

:func:`linearise` gives the continuous-time ``(A, B)`` from the symbolic Jacobians of the
generated code (with an optional viscous friction, :mod:`cmdlib.model.friction`);
:func:`discretise` holds the input over a sample to obtain the discrete-time model (12)
``x_{k+1} = A x_k + B u_k``; :func:`uncontrollable_modes` is the PBH test of a pair
``(A, B)``.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from cmdlib.model.codegen import numeric_functions
from cmdlib.model.friction import ViscousFriction, damping_matrix
from cmdlib.model.state import N_U, N_X
from cmdlib.paper import SIMULATION
from cmdlib.params import TABLE_I, RobotParams

__all__ = ["linearise", "discretise", "uncontrollable_modes", "separation_index"]


def linearise(params: RobotParams | None = None, *, friction: ViscousFriction | None = None):
    """Continuous-time linearisation of (11) about upright rest with ``phi = 0`` (Section III).

    Built from the symbolic Jacobians of ``w = H tau - C zeta' - G`` (not finite
    differences): at rest ``w = 0``, so ``zeta'' = M(0)^{-1} w`` has Jacobian
    ``M(0)^{-1} dw``; the rotation between global and body velocities is the identity at
    ``phi = 0`` and its derivative multiplies zero velocity. :func:`discretise` turns the
    result into the prediction model (12): ``A`` (8, 8) in the state order
    ``[x, y, phi, theta_p, v_x, v_y, phi_dot, theta_p_dot]``, ``B`` (8, 4) in the input order
    ``[tau_1, tau_2, tau_3, tau_4]``.

    ``friction`` (a ViscousFriction) adds ``Q = -D(phi) zeta'`` to (11) (the authors' prototype
    model, :mod:`cmdlib.model.friction`): its Jacobian ``-M(0)^{-1} D(0)`` joins the velocity
    block. ``None`` (default): the paper's frictionless model, computed exactly as before.
    """
    pr = params if params is not None else TABLE_I
    M0, Jz, Jzd, Jt = numeric_functions().linear_terms(pr.as_vector())
    Minv = np.linalg.inv(M0)
    A = np.zeros((N_X, N_X))
    A[0:4, 4:8] = np.eye(4)
    A[4:8, 0:4] = Minv @ Jz
    A[4:8, 4:8] = Minv @ Jzd if friction is None else Minv @ (Jzd - damping_matrix(friction, pr, 0.0))
    B = np.zeros((N_X, N_U))
    B[4:8, :] = Minv @ Jt
    return A, B


def discretise(A, B, Ts: float = SIMULATION["Ts"]):
    """Zero-order-hold discretisation of ``(A, B)``: the prediction model (12) of the paper.

    ``Ad = e^{A Ts}``, ``Bd = int_0^Ts e^{A s} ds B`` for ``A`` (n, n), ``B`` (n, m) and the sample
    period ``Ts`` (s; default the paper's, :data:`cmdlib.paper.SIMULATION` ``["Ts"]``).
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    if not (np.isfinite(Ts) and Ts > 0):
        raise ValueError(f"Ts must be a positive number, got {Ts!r}")
    n, m = B.shape
    if A.shape != (n, n):
        raise ValueError(f"A must be ({n}, {n}) to match B {B.shape}, got {A.shape}")
    blk = np.zeros((n + m, n + m))
    blk[:n, :n] = A
    blk[:n, n:] = B
    E = expm(blk * Ts)
    return E[:n, :n], E[:n, n:]


def uncontrollable_modes(A, B, *, tol: float = 1e-9) -> list[tuple[complex, np.ndarray]]:
    """The Popov-Belevitch-Hautus test: the eigenvalues of ``A`` that ``B`` cannot move.

    ``lambda`` is uncontrollable when ``rank [A - lambda I, B] < n``; the left null space of
    that matrix holds the directions ``w`` with ``w^T A = lambda w^T`` and ``w^T B = 0``,
    which no input reaches.  ``A`` is (n, n), ``B`` (n, m); ``tol`` is relative to the largest
    entry of ``[A, B]`` on the singular values of ``[A - lambda I, B]``, and eigenvalues closer
    than ``sqrt(tol)`` are one mode.

    Returns one ``(lambda, W)`` per uncontrollable distinct eigenvalue, the (n, k) columns of ``W``
    an orthonormal basis of the uncontrollable left directions; empty when ``(A, B)`` is
    controllable.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n = A.shape[0]
    scale = max(np.abs(A).max(), np.abs(B).max(), 1.0)
    distinct: list[complex] = []
    for lam in np.linalg.eigvals(A):
        if all(abs(lam - mu) > np.sqrt(tol) * scale for mu in distinct):
            distinct.append(complex(lam))
    out = []
    for lam in distinct:
        shift = lam.real if abs(lam.imag) <= np.sqrt(tol) * scale else lam  # real arithmetic for real modes
        U, sv, _ = np.linalg.svd(np.hstack([A - shift * np.eye(n), B]))
        rank = int(np.sum(sv > tol * scale))
        if rank < n:
            out.append((complex(shift), U[:, rank:]))
    return out


def separation_index(x_nonlinear, x_linear, *, state: int = 3, rel: float = 0.01) -> int | None:
    """First sample where a nonlinear run leaves its linearisation by more than ``rel``, or None.

    ``x_nonlinear``, ``x_linear`` (n, N_X) are the same initial value response of (11) and of its
    linearisation on one time grid; ``state`` is the column compared (default 3, ``theta_p``),
    ``rel`` the relative difference ``|x_nl - x_lin| > rel |x_lin|`` (default 1 %).
    """
    x_nl, x_lin = np.asarray(x_nonlinear, float), np.asarray(x_linear, float)
    if x_nl.shape != x_lin.shape:
        raise ValueError(f"runs of different shapes {x_nl.shape} and {x_lin.shape}")
    apart = np.abs(x_nl[:, state] - x_lin[:, state]) > rel * np.abs(x_lin[:, state])
    return int(np.argmax(apart)) if apart.any() else None
