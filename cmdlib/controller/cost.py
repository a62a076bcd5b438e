r"""The cost and the feedforward of Sections III-C and III-D: equations (21)-(36).

The stage cost (21) in exact form (:func:`stage_cost_rows`, departure 4 of :mod:`cmdlib.controller`),
the infinite-horizon cost matrix S of (27)-(28) by an exact Lyapunov solve in deviation
coordinates (:func:`cost_matrix`, departure 5), the preview feedforward L_r, P of (29)-(32)
(:func:`feedforward`), the prediction model in feedforward coordinates (34)-(35)
(:func:`feedforward_model`, departure 6) and the weight of c_inf in (36) (:func:`c_inf_cost`,
departure 7).

Arguments are named as in the paper: the closed loop ``Phi`` (16), the input matrix ``B`` (12),
the gain ``K`` (13), the steady-state maps ``M_x``, ``M_u`` (15), the weights ``Q``, ``R`` (21)
and the control and preview horizons ``n_c``, ``n_r``; shapes are the CMD's
(``n_x, n_u, n_y = 8, 4, 3``; another model's from its layout).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from cmdlib.controller.layout import ZLayout, block_selector, shift_matrix
from cmdlib.model import N_U, N_X

__all__ = ["deviation_coordinates", "stage_cost_rows", "stage_costs", "cost_matrix", "cost_blocks", "feedforward",
           "feedforward_model", "c_inf_cost"]


# --------------------------------------------------------------------------- (21)-(28)
def _first_deviation_selector(n_r: int, n_y: int) -> np.ndarray:
    """Selector of delta r_1 in the n_r deviation blocks of n_y (empty when n_r = 0)."""
    return block_selector(n_r, n_y, 0) if n_r > 0 else np.zeros((n_y, 0))


def deviation_coordinates(M_x: np.ndarray, n_c: int, n_r: int, n_u: int = N_U) -> np.ndarray:
    """Map T_dev from [x; c; r] to the deviation coordinates [x~; c; dr] of the cost (28).

    :math:`\\tilde x = x - M_x \\bar r`, :math:`\\delta r_i = r_i - \\bar r` (i = 1..n_r), with
    :math:`\\bar r` the held last preview block (departure 5).  On the c_inf = 0 subspace
    the model is strictly stable in these coordinates.  ``T_dev`` is
    (8 + 4 n_c + 3 n_r, 8 + 4 n_c + 3 (n_r + 1)).
    """
    n_x, n_y = M_x.shape
    n_c4, n_dr = n_u * n_c, n_y * n_r
    T_dev = np.zeros((n_x + n_c4 + n_dr, n_x + n_c4 + n_y * (n_r + 1)))
    E_last = block_selector(n_r + 1, n_y, n_r)
    T_dev[:n_x, :n_x] = np.eye(n_x)
    T_dev[:n_x, n_x + n_c4:] = -M_x @ E_last
    T_dev[n_x:n_x + n_c4, n_x:n_x + n_c4] = np.eye(n_c4)
    if n_r > 0:
        T_dev[n_x + n_c4:, n_x + n_c4:] = np.hstack([np.eye(n_dr), np.zeros((n_dr, n_y))]) \
            - np.tile(E_last, (n_r, 1))
    return T_dev


def _deviation_model(Phi: np.ndarray, B: np.ndarray, M_x: np.ndarray, n_c: int, n_r: int) -> np.ndarray:
    """Psi0 on the c_inf = 0 subspace in the coordinates of :func:`deviation_coordinates`."""
    (n_x, n_u), n_y = B.shape, M_x.shape[1]
    n_c4 = n_u * n_c
    n_dev = n_x + n_c4 + n_y * n_r
    A_dev = np.zeros((n_dev, n_dev))
    A_dev[:n_x, :n_x] = Phi
    A_dev[:n_x, n_x:n_x + n_c4] = B @ block_selector(n_c, n_u, 0)
    A_dev[:n_x, n_x + n_c4:] = (np.eye(n_x) - Phi) @ M_x @ _first_deviation_selector(n_r, n_y)
    A_dev[n_x:n_x + n_c4, n_x:n_x + n_c4] = shift_matrix(n_c, n_u, hold_last=False)
    if n_r > 0:
        A_dev[n_x + n_c4:, n_x + n_c4:] = shift_matrix(n_r, n_y, hold_last=False)
    return A_dev


def stage_cost_rows(Phi: np.ndarray, B: np.ndarray, K: np.ndarray, M_x: np.ndarray,
                    n_c: int, n_r: int) -> tuple[np.ndarray, np.ndarray]:
    """Stage-cost rows of (21), replacing K_xss, K_uss of (22)-(23) (departure 4).

    In the deviation coordinates :math:`z = [\\tilde x; \\underline c; \\underline{\\delta r}]`
    of :func:`deviation_coordinates`, the deviations that (21) weights are

    .. math::  x_{k+1} - M_x r_{k+1} = E_x z_k = \\Phi (\\tilde x - M_x \\delta r_1) + B c_1,
               \\qquad u_k - M_u r_{k+1} = E_u z_k = -K (\\tilde x - M_x \\delta r_1) + c_1,

    so :math:`l_k = |E_x z_k|_Q^2 + |E_u z_k|_R^2`; ``E_x`` is (8, 8 + 4 n_c + 3 n_r), ``E_u``
    (4, 8 + 4 n_c + 3 n_r).
    """
    D_c1 = block_selector(n_c, B.shape[1], 0)
    Dd1 = _first_deviation_selector(n_r, M_x.shape[1])
    E_x = np.hstack([Phi, B @ D_c1, -Phi @ M_x @ Dd1])
    E_u = np.hstack([-K, D_c1, K @ M_x @ Dd1])
    return E_x, E_u


def stage_costs(x_next: np.ndarray, u: np.ndarray, r_next: np.ndarray, M_x: np.ndarray, M_u: np.ndarray,
                Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Stage costs l_k of (21) along a trajectory (the terms whose infinite sum is J of (28)).

    .. math::  l_k = |x_{k+1} - M_x r_{k+1}|_Q^2 + |u_k - M_u r_{k+1}|_R^2 .

    ``x_next`` (N, 8) holds the states :math:`x_{k+1}`, k = 0..N-1, ``u`` (N, 4) the inputs
    :math:`u_k`, ``r_next`` (N, 3) the reference each step targets, :math:`r_{k+1}` (departure 1);
    the result is (N,).
    """
    x_next, u, r_next = (np.asarray(a, dtype=float) for a in (x_next, u, r_next))
    if x_next.ndim != 2 or u.ndim != 2 or r_next.ndim != 2 or not x_next.shape[0] == u.shape[0] == r_next.shape[0]:
        raise ValueError(f"x_next, u, r_next must be 2-D with one row per step, got shapes {x_next.shape}, "
                         f"{u.shape}, {r_next.shape}")
    e_x = x_next - r_next @ M_x.T
    e_u = u - r_next @ M_u.T
    return np.einsum("ki,ij,kj->k", e_x, Q, e_x) + np.einsum("ki,ij,kj->k", e_u, R, e_u)


def cost_matrix(Phi: np.ndarray, B: np.ndarray, K: np.ndarray, M_x: np.ndarray, Q: np.ndarray,
                R: np.ndarray, n_c: int, n_r: int) -> np.ndarray:
    """Infinite-horizon cost matrix S of (27)-(28): J = z' S z on z = [x; c; r], c_inf = 0.

    The Lyapunov series (27) of the stage cost :func:`stage_cost_rows` is summed exactly by a
    discrete Lyapunov solve in the strictly stable deviation coordinates
    (:func:`deviation_coordinates`, departure 5) and mapped back,
    :math:`S = T_{dev}^T S_{dev} T_{dev}`: symmetric (n, n), ``n = 8 + 4 n_c + 3 (n_r + 1)``, blocks
    ``[[S_x, S_xc, S_xr], [., S_c, S_cr], [., ., S_r]]``.  ValueError if the Lyapunov equation is
    solved inaccurately (relative residual > 1e-8).
    """
    T_dev = deviation_coordinates(M_x, n_c, n_r, B.shape[1])
    A_dev = _deviation_model(Phi, B, M_x, n_c, n_r)
    E_x, E_u = stage_cost_rows(Phi, B, K, M_x, n_c, n_r)
    L = E_x.T @ Q @ E_x + E_u.T @ R @ E_u
    S_dev = scipy.linalg.solve_discrete_lyapunov(A_dev.T, L)
    S_dev = 0.5 * (S_dev + S_dev.T)
    resid = np.abs(A_dev.T @ S_dev @ A_dev + L - S_dev).max()
    if not np.isfinite(resid) or resid > 1e-8 * max(1.0, np.abs(S_dev).max()):
        raise ValueError(f"cost Lyapunov equation (27) solved inaccurately (residual {resid:.2e})")
    S = T_dev.T @ S_dev @ T_dev
    return 0.5 * (S + S.T)


def cost_blocks(S: np.ndarray, n_c: int, n_x: int = N_X, n_u: int = N_U) -> tuple[np.ndarray, np.ndarray]:
    """Copies of the blocks S_c (4 n_c, 4 n_c) and S_cr (4 n_c, 3 (n_r + 1)) of the cost matrix (28)
    of :func:`cost_matrix` (``n_x``, ``n_u``: the model's sizes)."""
    sc = slice(n_x, n_x + n_u * n_c)
    sr = slice(n_x + n_u * n_c, S.shape[0])
    return S[sc, sc].copy(), S[sc, sr].copy()


# --------------------------------------------------------------------------- (29)-(35)
def feedforward(S_c: np.ndarray, S_cr: np.ndarray, K: np.ndarray, M_x: np.ndarray, M_u: np.ndarray,
                n_c: int, n_r: int) -> tuple[np.ndarray, np.ndarray]:
    """Preview feedforward of (29)-(32): L_r = -S_c^-1 S_cr and P of Fig. 3.

    (29)-(30): the unconstrained optimum is :math:`\\underline c = L_r \\underline r`
    (:math:`S_{xc} = 0`); (32): :math:`u = -K x + P \\underline r + \\hat c_0` with
    :math:`P = (K M_x + M_u) D_{r1} + D_{c1} L_r`.

    ``S_c``, ``S_cr`` are the blocks of (28) (:func:`cost_blocks`), S_c positive definite.  Returns
    ``(L_r, P)``, (4 n_c, 3 (n_r + 1)) and (4, 3 (n_r + 1)).
    """
    cho = scipy.linalg.cho_factor(S_c)
    L_r = -scipy.linalg.cho_solve(cho, S_cr)
    P = (K @ M_x + M_u) @ block_selector(n_r + 1, M_x.shape[1], 0) + block_selector(n_c, K.shape[0], 0) @ L_r
    return L_r, P


def feedforward_model(Psi0: np.ndarray, L_r: np.ndarray, Phi: np.ndarray, B: np.ndarray, M_x: np.ndarray,
                      lay: ZLayout) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Autonomous model (34)-(35) in the feedforward coordinates Zh = [x; c_hat; c_inf; r].

    :math:`\\hat Z = T \\hat Z` with :math:`\\hat{\\underline c} = \\underline c - L_r \\underline r`
    and :math:`\\Psi = T \\Psi_0 T^{-1}`; the :math:`\\hat{\\underline c}` row keeps the term
    :math:`(D_c L_r - L_r D_r)` that (34) omits (departure 6).

    ``Psi0`` and ``L_r`` come from :func:`cmdlib.controller.design.prediction_model` and
    :func:`feedforward`.  Returns ``(Psi, T_ff, Gamma)``: the exact prediction model on Zh and the
    change of variables Zh = T_ff Z, both (n_z, n_z), and the (8, 3 (n_r + 1)) reference block of the
    x row of (34), :math:`B D_{c1} L_r + (I - \\Phi) M_x D_{r1}`.
    """
    Gamma = B @ block_selector(lay.n_c, lay.model.n_u, 0) @ L_r \
        + (np.eye(lay.model.n_x) - Phi) @ M_x @ block_selector(lay.n_r + 1, lay.model.n_y, 0)
    T_ff = np.eye(lay.n_z)
    T_ff[lay.c, lay.r] = -L_r
    T_inv = np.eye(lay.n_z)
    T_inv[lay.c, lay.r] = L_r
    return T_ff @ Psi0 @ T_inv, T_ff, Gamma


def c_inf_cost(Phi: np.ndarray, B: np.ndarray, K: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Weight S_cinf of c_inf in the QP (36): the per-step steady-state cost (departure 7).

    A constant perturbation moves the steady state by :math:`N c_\\infty`,
    :math:`N = (I - \\Phi)^{-1} B`, and the input by :math:`(I - K N) c_\\infty`; so
    :math:`S_{c_\\infty} = N^T Q N + (I - K N)^T R (I - K N)`, (4, 4).
    """
    N = np.linalg.solve(np.eye(B.shape[0]) - Phi, B)
    IKN = np.eye(B.shape[1]) - K @ N
    S_cinf = N.T @ Q @ N + IKN.T @ R @ IKN
    return 0.5 * (S_cinf + S_cinf.T)
