"""The state, input, output and reference of the robot, and the kinematics (2) between them.

The single home of the name lists every other part of :mod:`cmdlib` uses
(:data:`STATE_NAMES`, :data:`INPUT_NAMES`, :data:`OUTPUT_NAMES`,
:data:`OUTPUT_STATE_INDICES`, :data:`REFERENCE_NAMES` and the sizes :data:`N_X`,
:data:`N_U`, :data:`N_Y`), the conversion between the paper's state (body-frame
velocities, Section III) and the reduced coordinates ``zeta`` of (11), and the
inverse kinematics (2).
"""

from __future__ import annotations

import numpy as np

from cmdlib.params import TABLE_I, RobotParams

__all__ = ["STATE_NAMES", "INPUT_NAMES", "OUTPUT_NAMES", "OUTPUT_STATE_INDICES", "REFERENCE_NAMES", "N_X", "N_U", "N_Y",
           "state_to_zeta", "zeta_to_state", "inverse_kinematics", "PURE_MOTIONS", "pure_motion_wheel_speeds"]

#: Paper's state order (Section III): body-frame velocities v_x, v_y.
STATE_NAMES = ("x", "y", "phi", "theta_p", "v_x", "v_y", "phi_dot", "theta_p_dot")
#: Wheel torques tau_1..tau_4.
INPUT_NAMES = ("tau_1", "tau_2", "tau_3", "tau_4")
#: Output-constrained states (37), in the order used by all per-state tuples.
OUTPUT_NAMES = ("theta_p", "v_x", "v_y", "phi_dot")
#: Their indices in the state x = [x, y, phi, theta_p, v_x, v_y, phi_dot, theta_p_dot].
OUTPUT_STATE_INDICES = (3, 4, 5, 6)
#: Reference components r = [r_x, r_y, r_phi] (C of (12) selects states 0, 1, 2).
REFERENCE_NAMES = ("r_x", "r_y", "r_phi")
#: Number of states, inputs and tracked outputs of the robot model (Section III).
N_X, N_U, N_Y = len(STATE_NAMES), len(INPUT_NAMES), len(REFERENCE_NAMES)

#: Unit body motions shown by :func:`pure_motion_wheel_speeds`: name -> state.
PURE_MOTIONS = {
    "v_x = 1 m/s": (0, 0, 0, 0, 1.0, 0, 0, 0), "v_y = 1 m/s": (0, 0, 0, 0, 0, 1.0, 0, 0),
    "phi_dot = 1 rad/s": (0, 0, 0, 0, 0, 0, 1.0, 0),
}


def state_to_zeta(x):
    """Split a state ``x`` (8,) with body-frame velocities into ``zeta = [x, y, phi, theta_p]`` and the
    global-frame ``zeta_dot = [x', y', phi', theta_p']``, both (4,)."""
    x = np.asarray(x, dtype=float)
    c, s = np.cos(x[2]), np.sin(x[2])
    zd = np.array([c * x[4] - s * x[5], s * x[4] + c * x[5], x[6], x[7]])
    return x[:4].copy(), zd


def zeta_to_state(zeta, zeta_dot):
    """Inverse of :func:`state_to_zeta`: the (8,) state of ``zeta``, ``zeta_dot`` (4,)."""
    zeta = np.asarray(zeta, dtype=float)
    zd = np.asarray(zeta_dot, dtype=float)
    c, s = np.cos(zeta[2]), np.sin(zeta[2])
    return np.array([*zeta, c * zd[0] + s * zd[1], -s * zd[0] + c * zd[1], zd[2], zd[3]])


def inverse_kinematics(x, params: RobotParams | None = None):
    """Wheel speeds from body motion, equation (2) of the paper, evaluated numerically.

    The symbolic form of the same equation, used by the derivation, is
    :func:`cmdlib.model.symbolic.null_space_basis`.

    Returns ``theta_i' = -(1/r_w) [cos(alpha_i + phi) x' + sin(alpha_i + phi) y'] / sin(alpha_i)
    - l_i phi' / r_w`` (4,), rad/s, at the state ``x`` (8,) in the paper's order.
    """
    pr = params if params is not None else TABLE_I
    x = np.asarray(x, dtype=float)
    zeta, zd = state_to_zeta(x)
    a = np.asarray(pr.alpha)
    ll = np.asarray(pr.l)
    phi = zeta[2]
    row = np.cos(a + phi) / np.sin(a) * zd[0] + np.sin(a + phi) / np.sin(a) * zd[1] + ll * zd[2]
    return -row / pr.r_w


def pure_motion_wheel_speeds(params: RobotParams | None = None) -> list[dict]:
    """Wheel speeds (2) of the unit body motions :data:`PURE_MOTIONS`, as table rows.

    One row per motion: ``{"motion": name, "wheel 1": theta_1', ..., "wheel 4": theta_4'}`` in
    rad/s (for :func:`cmdlib.report.markdown_table`).
    """
    rows = []
    for name, x in PURE_MOTIONS.items():
        speeds = inverse_kinematics(x, params)
        rows.append({"motion": name, **{f"wheel {i + 1}": float(v) for i, v in enumerate(speeds)}})
    return rows
