r"""Friction as a generalised force ``Q(zeta, zeta')`` added to the right-hand side of (11).

The paper's generalised forces (10) have no friction. Two friction laws are modelled, each a
frozen value that :class:`FrictionForce` turns into the ``generalised_force`` hook of
:class:`cmdlib.model.Plant`:

* :class:`ViscousFriction`, the authors' model (``Q_fric`` of ``model_derivation.m`` in
  :data:`cmdlib.paper.AUTHOR_REPOSITORY`, values in :mod:`cmdlib.model.prototype`): viscous
  terms on each axle (``k_vw (theta_i' - theta_p')``), between wheel and ground
  (``K_rw theta_i'``) and in the rollers (``k_vr``, spin rates from the rollers' rolling
  constraint, :func:`roller_rate_map`), projected onto the reduced coordinates. It is linear,
  ``Q = -D(phi) zeta'`` (:func:`damping_matrix`), so :func:`cmdlib.model.linearise` can take it.
  The committed code writes the roller's own damping ``-k_vr omega_i`` in accelerations, so it
  never reaches their linearisation; ``roller_self_damping=True`` adds it.
* :class:`CoulombFriction`, the friction of the experiment-like plant of Section V
  (:mod:`cmdlib.analysis.experiment`): a smoothed Coulomb law plus a viscous term,
  ``F(v) = F_c tanh(v / v_s) + b v``, in the roller bearings and the axles. By (1) and (2) a
  roller turns only when the robot moves along its axle (contact speed ``-v_x / sin(alpha_i)``),
  so roller friction acts on the x subsystem alone; the axle torques act between wheel and
  pendulum on ``H(zeta)^T zeta'`` and enter like the motor torques, ``Q = H T(H^T zeta')``.
  The ``tanh`` keeps the right-hand side smooth for the adaptive integrator of
  :func:`cmdlib.closedloop.simulate`; the values and why they are plausible are in the book's
  Section V chapter (``notebooks/05_experiment.md``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from cmdlib.model.state import inverse_kinematics
from cmdlib.params import TABLE_I, RobotParams
from cmdlib.validate import check_nonneg, check_pos

__all__ = ["ViscousFriction", "CoulombFriction", "FrictionForce", "roller_rate_map", "body_damping_matrix",
           "damping_matrix"]


@dataclass(frozen=True)
class ViscousFriction:
    """The authors' three viscous friction coefficients (N m s/rad) and the roller radius ``r_r`` (m).

    ``roller_self_damping`` adds the roller's own damping that the committed code loses (module
    docstring); ``False`` (default) reproduces the committed model.  ValueError for a negative or
    non-finite coefficient, or a radius that is not in ``(0, r_w)`` at use.
    """

    k_vw: float       # wheel-pendulum (axle)
    K_rw: float       # wheel-ground
    k_vr: float       # rollers
    r_r: float
    roller_self_damping: bool = False

    def __post_init__(self):
        for name in ("k_vw", "K_rw", "k_vr", "r_r"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise ValueError(f"{name} must be a number, got {value!r}")
            value = float(value)
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
            object.__setattr__(self, name, value)
        if self.r_r <= 0:
            raise ValueError(f"r_r must be > 0, got {self.r_r!r}")
        if not isinstance(self.roller_self_damping, bool):
            raise ValueError(f"roller_self_damping must be True or False, got {self.roller_self_damping!r}")

    def _law(self, params: RobotParams):
        """``Q = -T D_b T^T zeta'`` with the heading rotation ``T`` written out."""
        D_b = body_damping_matrix(self, params)

        def law(zeta, zeta_dot):
            c, s = math.cos(zeta[2]), math.sin(zeta[2])
            xd, yd, phid, thd = zeta_dot
            qb = D_b @ np.array([c * xd + s * yd, -s * xd + c * yd, phid, thd])
            return np.array([s * qb[1] - c * qb[0], -s * qb[0] - c * qb[1], -qb[2], -qb[3]])

        return law


@dataclass(frozen=True)
class CoulombFriction:
    """Roller-bearing and axle friction of the experiment-like plant: ``T tanh(v / v_s) + b v``.

    Torques in N m, viscous coefficients in N m s/rad; a roller's contact force is its torque
    over ``roller_radius`` (m); ``roller_smoothing_speed`` is the contact speed ``v_s`` (m/s)
    and ``axle_smoothing_rate`` the axle rate (rad/s) of the ``tanh``. The defaults are the
    stand-in's assumptions (``notebooks/05_experiment.md``), not measurements of the prototype.
    ValueError for negative or non-finite values, or a non-positive radius or smoothing.
    """

    roller_coulomb_torque: float = 2e-3
    roller_viscous: float = 1e-6
    roller_radius: float = 6e-3
    roller_smoothing_speed: float = 2e-3
    axle_coulomb_torque: float = 2e-3
    axle_viscous: float = 2e-5
    axle_smoothing_rate: float = 0.05

    def __post_init__(self):
        for name in ("roller_coulomb_torque", "roller_viscous", "axle_coulomb_torque", "axle_viscous"):
            object.__setattr__(self, name, check_nonneg(name, getattr(self, name)))
        for name in ("roller_radius", "roller_smoothing_speed", "axle_smoothing_rate"):
            object.__setattr__(self, name, check_pos(name, getattr(self, name)))

    @classmethod
    def none(cls) -> "CoulombFriction":
        """All friction coefficients zero."""
        return cls(roller_coulomb_torque=0.0, roller_viscous=0.0, axle_coulomb_torque=0.0, axle_viscous=0.0)

    @property
    def is_zero(self) -> bool:
        """True when every coefficient is zero."""
        return not (self.roller_coulomb_torque or self.roller_viscous or self.axle_coulomb_torque or self.axle_viscous)

    def scaled(self, factor: float) -> "CoulombFriction":
        """Every Coulomb and viscous coefficient times ``factor`` (>= 0); smoothing and radius kept."""
        k = check_nonneg("factor", factor)
        return dataclasses.replace(self, roller_coulomb_torque=k * self.roller_coulomb_torque,
                                   roller_viscous=k * self.roller_viscous,
                                   axle_coulomb_torque=k * self.axle_coulomb_torque, axle_viscous=k * self.axle_viscous)

    def _law(self, params: RobotParams):
        """``Q = -sum_i j_i^T F_i(j_i zeta') - H(zeta) T_a(H^T zeta')`` in closed form: ``j_i =
        -(cos phi, sin phi, 0, 0) / sin(alpha_i)``, column ``i`` of ``H`` ``-(cos(alpha_i + phi) / s_i,
        sin(alpha_i + phi) / s_i, l_i / r_w, 1)`` with ``s_i = r_w sin(alpha_i)``."""
        alpha, ls, rw = tuple(params.alpha), tuple(params.l), params.r_w
        inv_sin = tuple(1.0 / math.sin(a) for a in params.alpha)
        Fc, br = self.roller_coulomb_torque / self.roller_radius, self.roller_viscous / self.roller_radius**2
        vs, Ta, ba, ws = self.roller_smoothing_speed, self.axle_coulomb_torque, self.axle_viscous, self.axle_smoothing_rate
        roller = bool(self.roller_coulomb_torque or self.roller_viscous)
        axle = bool(self.axle_coulomb_torque or self.axle_viscous)
        tanh = math.tanh

        def law(zeta, zeta_dot):
            phi = float(zeta[2])
            xd, yd, phid, thd = (float(v) for v in zeta_dot)
            c, s = math.cos(phi), math.sin(phi)
            qx = qy = qphi = qth = 0.0
            if roller:
                vx = c * xd + s * yd
                g = 0.0
                for k in inv_sin:
                    v = -vx * k
                    g += k * (Fc * tanh(v / vs) + br * v)
                qx += g * c
                qy += g * s
            if axle:
                for a, k, li in zip(alpha, inv_sin, ls):
                    ca, sa = math.cos(a + phi) * k / rw, math.sin(a + phi) * k / rw
                    lr = li / rw
                    w = -ca * xd - sa * yd - lr * phid - thd        # theta_i' - theta_p' = H_i^T zeta'
                    T = Ta * tanh(w / ws) + ba * w
                    qx += ca * T
                    qy += sa * T
                    qphi += lr * T
                    qth += T
            return np.array([qx, qy, qphi, qth])

        return law


class FrictionForce:
    """A friction law as the ``generalised_force`` ``Q(zeta, zeta', tau)`` of :class:`cmdlib.model.Plant`
    with the plant's ``params`` (Table I when omitted)."""

    def __init__(self, friction: ViscousFriction | CoulombFriction, params: RobotParams | None = None):
        if not isinstance(friction, (ViscousFriction, CoulombFriction)):
            raise ValueError(f"friction must be a ViscousFriction or a CoulombFriction, got {friction!r}")
        self.friction = friction
        self.params = TABLE_I if params is None else params
        self._law = friction._law(self.params)

    def __call__(self, zeta, zeta_dot, tau=None) -> np.ndarray:
        """``Q`` (4,) for ``zeta``, ``zeta_dot`` (4,); the torques ``tau`` do not enter."""
        return self._law(zeta, zeta_dot)


# --------------------------------------------------------------------------- the authors' damping matrix
def roller_rate_map(params: RobotParams, r_r: float) -> np.ndarray:
    """Roller spin rates from body velocities, ``omega = W [v_x, v_y, phi', theta_p']``.

    The rolling constraint of ``model_derivation.m`` (the contact point moves along the
    free-rolling direction with the roller) and (1) give ``omega_i = v_x / (r_r sin(alpha_i))``;
    ``W`` is (4, 4).
    """
    W = np.zeros((4, 4))
    W[:, 0] = 1.0 / (r_r * np.sin(np.asarray(params.alpha)))
    return W


def body_damping_matrix(friction: ViscousFriction, params: RobotParams) -> np.ndarray:
    """``D_b`` (4, 4): the friction force in body velocities, ``Q_b = -D_b [v_x, v_y, phi', theta_p']``.

    With ``theta' = L [v_x, v_y, phi', theta_p']`` the inverse kinematics (2), the sum of the axle
    term ``k_vw r^T r`` (``r = L - e_theta_p``), the wheel-ground term
    ``K_rw L^T L``, the committed roller reaction (``k_vr cos(alpha_i) omega_i`` on wheel
    ``i`` and ``k_vr / (r_r - r_w) sum_j sin(alpha_j) omega_j`` along ``b_x``; not symmetric)
    and, with ``roller_self_damping``, ``k_vr W^T W``.  ValueError unless ``r_r`` is smaller than
    the wheel radius.
    """
    if params.r_w <= friction.r_r:
        raise ValueError(f"r_r must be smaller than the wheel radius r_w = {params.r_w!r}, got {friction.r_r!r}")
    a = np.asarray(params.alpha)
    L = np.column_stack([inverse_kinematics(np.concatenate([np.zeros(4), e]), params) for e in np.eye(4)])
    W = roller_rate_map(params, friction.r_r)
    rel = L - np.array([0.0, 0.0, 0.0, 1.0])
    D = friction.k_vw * rel.T @ rel + friction.K_rw * L.T @ L
    along_bx = np.zeros((4, 4))
    along_bx[0] = np.sin(a) @ W / (friction.r_r - params.r_w)
    D = D + -friction.k_vr * (L.T @ (np.cos(a)[:, None] * W) + along_bx)
    if friction.roller_self_damping:
        D = D + friction.k_vr * W.T @ W
    return D


def damping_matrix(friction: ViscousFriction, params: RobotParams, phi: float = 0.0) -> np.ndarray:
    """``D(phi) = T(phi) D_b T(phi)^T`` (4, 4) of ``Q = -D(phi) zeta'``, ``T`` the heading rotation on ``(x', y')``."""
    c, s = math.cos(phi), math.sin(phi)
    T = np.array([[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    return T @ body_damping_matrix(friction, params) @ T.T
