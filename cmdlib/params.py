"""Robot parameters of the Collinear Mecanum Drive (paper Table I) and of a two-wheeled pendulum.

:class:`RobotParams` is an immutable, validated value. ``RobotParams()`` is Table I
(:data:`cmdlib.paper.TABLE_I`); variants are made with :func:`dataclasses.replace` or
:meth:`RobotParams.scaled`. The authors' prototype values are
:data:`cmdlib.model.prototype.PROTOTYPE_PARAMS`.

:class:`TwipParams` are the parameters of the two-wheeled inverted pendulum of
:mod:`cmdlib.model.twip` (the conclusion's adaptation of the method): by default the Table I
pendulum on the CMD's two outer wheels.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass

import numpy as np

from cmdlib import paper

__all__ = ["RobotParams", "TABLE_I", "GRAVITY", "PARAM_NAMES", "TwipParams", "TWIP_PARAM_NAMES", "TWIP_TABLE_I"]

#: Standard gravity used by the model, m s^-2 (the paper does not print one).
GRAVITY = 9.81


def _number(name, value):
    """``value`` as a float; ``ValueError`` naming ``name`` unless it is a real number (bools are not)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a number, got {value!r}")
    return float(value)


def _numbers(name, value, n):
    """``value`` as a tuple of ``n`` floats (each checked by :func:`_number` as ``name[i]``)."""
    if isinstance(value, (str, bytes)):
        raise ValueError(f"{name} must be a sequence of {n} numbers, got {value!r}")
    try:
        items = tuple(value)
    except TypeError as exc:  # not iterable
        raise ValueError(f"{name} must be a sequence of {n} numbers, got {value!r}") from exc
    if len(items) != n:
        raise ValueError(f"{name} must have {n} entries, got {len(items)}: {value!r}")
    return tuple(_number(f"{name}[{i}]", v) for i, v in enumerate(items))


def _validate(obj, tuple_sizes: dict) -> None:
    """Convert and check the fields of a parameter dataclass in place (``ValueError`` naming the field).

    ``tuple_sizes`` maps each tuple field to its length; every other field is a scalar.
    Masses, radii, heights, ``g`` and inertias must be positive, everything finite.
    """
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        n = tuple_sizes.get(f.name)
        object.__setattr__(obj, f.name, _number(f.name, value) if n is None else _numbers(f.name, value, n))
    for f in dataclasses.fields(obj):
        v = np.asarray(getattr(obj, f.name), dtype=float)
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{f.name} must be finite, got {getattr(obj, f.name)!r}")
    for name in ("r_w", "m_p", "m_w", "h_p", "g"):
        if getattr(obj, name) <= 0:
            raise ValueError(f"{name} must be > 0, got {getattr(obj, name)!r}")
    for i, v in enumerate(obj.I_p):
        if v <= 0:
            raise ValueError(f"I_p[{i}] must be > 0 (pendulum inertia must be positive definite), got {v!r}")
    for name in ("I_wx", "I_wyz"):
        if (v := getattr(obj, name)) <= 0:
            raise ValueError(f"{name} must be > 0 (wheel inertia must be positive definite), got {v!r}")


@dataclass(frozen=True)
class RobotParams:
    """Physical parameters of the Collinear Mecanum Drive (paper Table I).

    Parameters
    ----------
    alpha : (4,) tuple of float
        Roller angles alpha_i of wheels 1..4, rad. ``sin(alpha_i)`` must not vanish (the
        constraint (1) divides by it).
    l : (4,) tuple of float
        Wheel offsets l_i along the body axis b_x, m.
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
        Gravitational acceleration, m s^-2 (:data:`GRAVITY`).

    The defaults are Table I of the paper, :data:`cmdlib.paper.TABLE_I`.

    Raises
    ------
    ValueError
        Naming the field and value, for a value that is not a real number (``True``, a
        string), a non-positive mass, radius, height or inertia, an inertia tensor that is
        not positive definite, an alpha with ``sin(alpha) = 0`` or a non-finite entry.

    Examples
    --------
    >>> import dataclasses
    >>> from cmdlib.params import RobotParams
    >>> p = RobotParams()                                     # Table I
    >>> p.r_w, p.h_p
    (0.03, 0.055)
    >>> dataclasses.replace(p, h_p=0.08).h_p                  # a variant, validated again
    0.08
    >>> RobotParams(m_p=-1.0)
    Traceback (most recent call last):
    ...
    ValueError: m_p must be > 0, got -1.0
    """

    alpha: tuple = paper.TABLE_I["alpha"]
    l: tuple = paper.TABLE_I["l"]
    r_w: float = paper.TABLE_I["r_w"]
    m_p: float = paper.TABLE_I["m_p"]
    m_w: float = paper.TABLE_I["m_w"]
    I_p: tuple = paper.TABLE_I["I_p"]
    I_wx: float = paper.TABLE_I["I_wx"]
    I_wyz: float = paper.TABLE_I["I_wyz"]
    h_p: float = paper.TABLE_I["h_p"]
    g: float = GRAVITY

    def __post_init__(self):
        _validate(self, {"alpha": 4, "l": 4, "I_p": 3})
        for i, a in enumerate(self.alpha):
            if abs(math.sin(a)) < 1e-9:
                raise ValueError(f"alpha[{i}] must have sin(alpha) != 0 (constraint (1) divides by it), got {a!r}")

    # ------------------------------------------------------------------
    def as_vector(self) -> np.ndarray:
        """Parameters as the flat (18,) vector the generated model functions take, in the order of
        :data:`PARAM_NAMES`: ``[alpha_1..4, l_1..4, r_w, m_p, m_w, I_px, I_py, I_pz, I_wx, I_wyz, h_p, g]``."""
        return np.array([*self.alpha, *self.l, self.r_w, self.m_p, self.m_w, *self.I_p, self.I_wx, self.I_wyz,
                         self.h_p, self.g], dtype=float)

    def scaled(self, factors: dict) -> "RobotParams":
        """A copy with the fields of ``factors`` ``{field_name: factor}`` multiplied (tuples elementwise)."""
        changes = {}
        for name, k in factors.items():
            if name not in {f.name for f in dataclasses.fields(self)}:
                raise ValueError(f"unknown parameter field {name!r}")
            v = getattr(self, name)
            changes[name] = tuple(float(k) * x for x in v) if isinstance(v, tuple) else float(k) * v
        return dataclasses.replace(self, **changes)

    def table(self) -> list[dict]:
        """Table I for display: rows ``{"parameter", "value", "unit"}`` (for :func:`cmdlib.report.markdown_table`).

        ``parameter`` is the symbol in LaTeX math (``$m_p$``), ``value`` the formatted value.
        """
        rows = [
            (r"\alpha_1, \alpha_4", f"{self.alpha[0]:.4f}, {self.alpha[3]:.4f}", "rad"),
            (r"\alpha_2, \alpha_3", f"{self.alpha[1]:.4f}, {self.alpha[2]:.4f}", "rad"), ("m_p", f"{self.m_p:g}", "kg"),
            ("m_w", f"{self.m_w:g}", "kg"), ("I_{px}", f"{self.I_p[0]:g}", "kg m^2"),
            ("I_{py}, I_{pz}", f"{self.I_p[1]:g}, {self.I_p[2]:g}", "kg m^2"), ("I_{wx}", f"{self.I_wx:g}", "kg m^2"),
            ("I_{wyz}", f"{self.I_wyz:g}", "kg m^2"), ("l_1, l_2, l_3, l_4", ", ".join(f"{v:g}" for v in self.l), "m"),
            ("r_w", f"{self.r_w:g}", "m"), ("h_p", f"{self.h_p:g}", "m"),
        ]
        return [{"parameter": f"${sym}$", "value": value, "unit": unit} for sym, value, unit in rows]


#: Names of the entries of :meth:`RobotParams.as_vector`.
PARAM_NAMES = ("alpha_1", "alpha_2", "alpha_3", "alpha_4", "l_1", "l_2", "l_3", "l_4", "r_w", "m_p", "m_w",
               "I_px", "I_py", "I_pz", "I_wx", "I_wyz", "h_p", "g")

#: Table I of the paper as a :class:`RobotParams` value (the same as ``RobotParams()``).
TABLE_I = RobotParams()


@dataclass(frozen=True)
class TwipParams:
    """Physical parameters of a two-wheeled inverted pendulum (TWIP) in the CMD's frames.

    The conclusion of the paper adapts the method to the TWIP; :mod:`cmdlib.model.twip`
    derives its model. The defaults keep everything of Table I that applies to a TWIP: the
    same pendulum (``m_p``, ``I_p``, ``h_p``), two of the CMD's wheels (``m_w``, ``I_wx``,
    ``I_wyz``, ``r_w``), placed at the CMD's outer wheel offsets ``l_1 = 0.105 m`` and
    ``l_4 = -0.105 m`` (a track of 0.21 m).

    ``l`` holds the offsets of wheels 1 and 2 along the axle ``b_x``, m, which must differ; the
    other fields and the checks are those of :class:`RobotParams`.
    """

    l: tuple = (paper.TABLE_I["l"][0], paper.TABLE_I["l"][3])
    r_w: float = paper.TABLE_I["r_w"]
    m_p: float = paper.TABLE_I["m_p"]
    m_w: float = paper.TABLE_I["m_w"]
    I_p: tuple = paper.TABLE_I["I_p"]
    I_wx: float = paper.TABLE_I["I_wx"]
    I_wyz: float = paper.TABLE_I["I_wyz"]
    h_p: float = paper.TABLE_I["h_p"]
    g: float = GRAVITY

    def __post_init__(self):
        _validate(self, {"l": 2, "I_p": 3})
        if self.l[0] == self.l[1]:
            raise ValueError(f"l must hold two different wheel offsets (else yaw has no input), got {self.l!r}")

    def as_vector(self) -> np.ndarray:
        """Parameters as the flat (12,) vector the generated TWIP functions take, in the order of
        :data:`TWIP_PARAM_NAMES`: ``[l_1, l_2, r_w, m_p, m_w, I_px, I_py, I_pz, I_wx, I_wyz, h_p, g]``."""
        return np.array([*self.l, self.r_w, self.m_p, self.m_w, *self.I_p, self.I_wx, self.I_wyz, self.h_p, self.g],
                        dtype=float)


#: Names of the entries of :meth:`TwipParams.as_vector`.
TWIP_PARAM_NAMES = ("l_1", "l_2", "r_w", "m_p", "m_w", "I_px", "I_py", "I_pz", "I_wx", "I_wyz", "h_p", "g")

#: The Table I pendulum on two wheels, as a :class:`TwipParams` value (the same as ``TwipParams()``).
TWIP_TABLE_I = TwipParams()
