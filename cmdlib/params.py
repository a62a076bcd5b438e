"""Robot parameters of the Collinear Mecanum Drive (paper Table I).

:class:`RobotParams` is an immutable, validated value. ``RobotParams()`` is
Table I; variants are made with :func:`dataclasses.replace` or
:meth:`RobotParams.scaled`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["RobotParams", "TABLE_I", "GRAVITY"]

#: Standard gravity used by the model, m s^-2.
GRAVITY = 9.81


def _as_float_tuple(value, n, name):
    try:
        seq = tuple(float(v) for v in value)
    except TypeError as exc:  # not iterable
        raise ValueError(f"{name} must be a sequence of {n} numbers, got {value!r}") from exc
    if len(seq) != n:
        raise ValueError(f"{name} must have {n} entries, got {len(seq)}: {value!r}")
    return seq


@dataclass(frozen=True)
class RobotParams:
    """Physical parameters of the Collinear Mecanum Drive (paper Table I).

    Parameters
    ----------
    alpha : (4,) tuple of float
        Roller angles alpha_i of wheels 1..4, rad. Table I: (-pi/4, pi/4, pi/4, -pi/4).
        ``sin(alpha_i)`` must not vanish (the constraint (1) divides by it).
    l : (4,) tuple of float
        Wheel offsets l_i along the body axis b_x, m. Table I: (0.105, 0.063, -0.063, -0.105).
    r_w : float
        Wheel radius, m.
    m_p, m_w : float
        Pendulum (body) mass and the mass of one wheel, kg.
    I_p : (3,) tuple of float
        Principal inertias (I_px, I_py, I_pz) of the pendulum about its centre of mass, kg m^2.
    I_wx, I_wyz : float
        Wheel inertia about its axle and about a diameter, kg m^2.
    h_p : float
        Height of the pendulum centre of mass above the wheel axis, m.
    g : float
        Gravitational acceleration, m s^-2.

    Raises
    ------
    ValueError
        Naming the field and value, for a non-positive mass, radius, height or
        inertia, an inertia tensor that is not positive definite, an alpha with
        ``sin(alpha) = 0`` or a non-finite entry.
    """

    alpha: tuple = (-math.pi / 4, math.pi / 4, math.pi / 4, -math.pi / 4)
    l: tuple = (0.105, 0.063, -0.063, -0.105)
    r_w: float = 0.03
    m_p: float = 2.47
    m_w: float = 0.145
    I_p: tuple = (0.0173, 0.025, 0.025)
    I_wx: float = 5.51e-5
    I_wyz: float = 5e-5
    h_p: float = 0.055
    g: float = GRAVITY

    def __post_init__(self):
        set_ = lambda name, v: object.__setattr__(self, name, v)  # noqa: E731
        set_("alpha", _as_float_tuple(self.alpha, 4, "alpha"))
        set_("l", _as_float_tuple(self.l, 4, "l"))
        set_("I_p", _as_float_tuple(self.I_p, 3, "I_p"))
        for name in ("r_w", "m_p", "m_w", "I_wx", "I_wyz", "h_p", "g"):
            try:
                set_(name, float(getattr(self, name)))
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{name} must be a number, got {getattr(self, name)!r}") from exc
        for f in dataclasses.fields(self):
            v = np.asarray(getattr(self, f.name), dtype=float)
            if not np.all(np.isfinite(v)):
                raise ValueError(f"{f.name} must be finite, got {getattr(self, f.name)!r}")
        for name in ("r_w", "m_p", "m_w", "h_p", "g"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        for i, a in enumerate(self.alpha):
            if abs(math.sin(a)) < 1e-9:
                raise ValueError(
                    f"alpha[{i}] must have sin(alpha) != 0 (constraint (1) divides by it), got {a!r}"
                )
        for i, v in enumerate(self.I_p):
            if v <= 0:
                raise ValueError(
                    f"I_p[{i}] must be > 0 (pendulum inertia must be positive definite), got {v!r}"
                )
        for name in ("I_wx", "I_wyz"):
            if getattr(self, name) <= 0:
                raise ValueError(
                    f"{name} must be > 0 (wheel inertia must be positive definite), got {getattr(self, name)!r}"
                )

    # ------------------------------------------------------------------
    def as_vector(self) -> np.ndarray:
        """Parameters as the flat vector the generated model functions take.

        Returns
        -------
        p : (18,) ndarray
            ``[alpha_1..4, l_1..4, r_w, m_p, m_w, I_px, I_py, I_pz, I_wx, I_wyz, h_p, g]``
            (the order of :data:`PARAM_NAMES`).
        """
        return np.array(
            [*self.alpha, *self.l, self.r_w, self.m_p, self.m_w, *self.I_p, self.I_wx, self.I_wyz, self.h_p, self.g],
            dtype=float,
        )

    def scaled(self, factors: dict) -> "RobotParams":
        """Return a copy with some fields multiplied by factors.

        Parameters
        ----------
        factors : dict
            ``{field_name: factor}``; tuple fields are scaled elementwise.

        Returns
        -------
        RobotParams
        """
        changes = {}
        for name, k in factors.items():
            if name not in {f.name for f in dataclasses.fields(self)}:
                raise ValueError(f"unknown parameter field {name!r}")
            v = getattr(self, name)
            changes[name] = tuple(float(k) * x for x in v) if isinstance(v, tuple) else float(k) * v
        return dataclasses.replace(self, **changes)

    def table(self) -> list:
        """Rows ``(symbol, value, unit)`` of Table I for display.

        Returns
        -------
        list of tuple
        """
        return [
            ("alpha_1, alpha_4", f"{self.alpha[0]:.4f}, {self.alpha[3]:.4f}", "rad"),
            ("alpha_2, alpha_3", f"{self.alpha[1]:.4f}, {self.alpha[2]:.4f}", "rad"),
            ("m_p", f"{self.m_p:g}", "kg"),
            ("m_w", f"{self.m_w:g}", "kg"),
            ("I_px", f"{self.I_p[0]:g}", "kg m^2"),
            ("I_py, I_pz", f"{self.I_p[1]:g}, {self.I_p[2]:g}", "kg m^2"),
            ("I_wx", f"{self.I_wx:g}", "kg m^2"),
            ("I_wyz", f"{self.I_wyz:g}", "kg m^2"),
            ("l_1, l_2, l_3, l_4", ", ".join(f"{v:g}" for v in self.l), "m"),
            ("r_w", f"{self.r_w:g}", "m"),
            ("h_p", f"{self.h_p:g}", "m"),
        ]


#: Names of the entries of :meth:`RobotParams.as_vector`.
PARAM_NAMES = (
    "alpha_1", "alpha_2", "alpha_3", "alpha_4", "l_1", "l_2", "l_3", "l_4", "r_w", "m_p", "m_w",
    "I_px", "I_py", "I_pz", "I_wx", "I_wyz", "h_p", "g",
)

#: Table I of the paper.
TABLE_I = RobotParams()
