"""References of the closed loop: sampled ``r_k = [r_x, r_y, r_phi]_k`` and the preview window (18).

:class:`Reference` holds the samples ``k = 0, 1, ...`` and serves the controller's preview
window; it is held at its last value past its end.  :func:`step_reference` (Figs 7-8),
:func:`lemniscate_reference` (Figs 10-11) and :func:`constant_reference` (Fig 9) build the
paper's references with the values of :data:`cmdlib.paper.SCENARIO`;
:func:`waypoint_reference` the sparse waypoints of Section VI.  Any ``(M, 3)`` array works too
(:func:`as_reference`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cmdlib.model import N_Y, REFERENCE_NAMES
from cmdlib.paper import SCENARIO, SIMULATION
from cmdlib.validate import check_pos

__all__ = ["Reference", "step_reference", "lemniscate_reference", "constant_reference", "as_reference",
           "waypoint_reference"]

#: Reference component of each step axis.
AXES = {name[2:]: i for i, name in enumerate(REFERENCE_NAMES)}   # {"x": 0, "y": 1, "phi": 2}


def _finite(name: str, value: Any) -> float:
    """``value`` as a finite float, else a ValueError naming ``name``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


@dataclass(frozen=True, eq=False)
class Reference:
    """A sampled reference ``r_k``, ``k = 0, 1, ...``, held at its last value past its end.

    Parameters
    ----------
    values : (M, 3) array_like
        ``[r_x, r_y, r_phi]`` at ``k = 0 .. M-1`` (m, m, rad). Stored as a read-only copy.
    Ts : float or None
        Sample time the samples were made for, s. ``None`` means valid at any sample time
        (a constant, or an array the caller sampled at the controller's ``T_s``).
    name : str
        Short label kept in the result's settings.

    ValueError for a shape other than ``(M, 3)`` with ``M >= 1``, a non-finite entry or ``Ts <= 0``.
    """

    values: np.ndarray
    Ts: float | None = None
    name: str = "array"

    def __post_init__(self):
        v = np.array(self.values, dtype=float)
        if v.ndim != 2 or v.shape[1] != N_Y or v.shape[0] < 1:
            raise ValueError(f"values must have shape (M, 3) with M >= 1, got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError("values must be finite, got a non-finite reference sample")
        v.flags.writeable = False
        object.__setattr__(self, "values", v)
        if self.Ts is not None:
            object.__setattr__(self, "Ts", check_pos("Ts", self.Ts))

    def __len__(self) -> int:
        return self.values.shape[0]

    def at(self, k: int) -> np.ndarray:
        """Reference ``r_k`` (3,), held at the last sample for ``k >= M``."""
        return self.window(k, 1)[0]

    def window(self, k: int, n: int) -> np.ndarray:
        """``n >= 1`` consecutive samples ``[r_k; ...; r_{k+n-1}]`` (n, 3), held past the end (``k >= 0``)."""
        if k < 0:
            raise ValueError(f"k must be >= 0, got {k}")
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        idx = np.minimum(np.arange(k, k + n), len(self) - 1)
        return self.values[idx].copy()

    def preview(self, k: int, n_r: int) -> np.ndarray:
        """Preview window (18) at step ``k``: ``[r_{k+1}; ...; r_{k+n_r+1}]`` (n_r + 1, 3)."""
        return self.window(k + 1, n_r + 1)

    def constant_preview(self, k: int, n_r: int) -> np.ndarray:
        """Window without preview: ``r_{k+1}`` repeated ``n_r + 1`` times, (n_r + 1, 3)."""
        return np.tile(self.at(k + 1), (n_r + 1, 1))

    def sampled(self, N: int) -> np.ndarray:
        """``[r_0; ...; r_{N-1}]`` (N, 3)."""
        return self.window(0, N)


def step_reference(axis: str, t_step: float = SCENARIO["step_time"], amplitude: float = SCENARIO["step_amplitude"],
                   *, Ts: float = SIMULATION["Ts"]) -> Reference:
    """Step of one reference component from 0 to ``amplitude`` at ``t_step`` (Figs 7, 8).

    ``r_k = amplitude e_axis`` for ``k T_s >= t_step`` (the first sample at or after the
    step time: ``k_step = ceil(t_step / T_s)``), else 0; ``amplitude`` in m (x, y) or rad (phi).
    ValueError naming the argument for an unknown axis, a negative or non-finite step time, a
    non-finite amplitude or ``Ts <= 0``.
    """
    if axis not in AXES:
        raise ValueError(f"axis must be one of {sorted(AXES)}, got {axis!r}")
    t_step = _finite("t_step", t_step)
    if t_step < 0:
        raise ValueError(f"t_step must be >= 0, got {t_step!r}")
    amplitude = _finite("amplitude", amplitude)
    Ts = check_pos("Ts", Ts)
    k_step = int(math.ceil(t_step / Ts - 1e-9))
    values = np.zeros((k_step + 1, N_Y))
    values[k_step:, AXES[axis]] = amplitude
    return Reference(values, Ts=Ts, name=f"step-{axis}({amplitude:g} at {t_step:g} s)")


def lemniscate_reference(a: float = SCENARIO["figure8_a"], lap_time: float = SCENARIO["figure8_lap_time"],
                         Ts: float = SIMULATION["Ts"], laps: int = 1) -> Reference:
    """Figure-of-8 (lemniscate of Bernoulli) reference of Figs 10-11, constant phi = 0.

    With ``N = round(lap_time / T_s)`` samples per lap and ``s_k = 2 pi k / N + pi / 2``::

        r_x = a sqrt(2) cos(s) / (sin(s)^2 + 1)
        r_y = a sqrt(2) cos(s) sin(s) / (sin(s)^2 + 1)

    for ``k = 0 .. laps N`` (the closing sample ``k = laps N`` is included, so the held value
    past the end is the origin). It starts at the origin heading down and left, reaches
    ``|r_x| = sqrt(2) a`` and ``|r_y| = a / 2``.  ``a`` is the size parameter (m), ``lap_time`` the
    duration of one lap and ``Ts`` the sample time (s), ``laps >= 1``.
    """
    a = check_pos("a", a)
    Ts = check_pos("Ts", Ts)
    N = int(round(check_pos("lap_time", lap_time) / Ts))
    if N < 2:
        raise ValueError(f"lap_time must span at least 2 samples of Ts, got lap_time={lap_time!r}")
    if isinstance(laps, bool) or int(laps) != laps or laps < 1:
        raise ValueError(f"laps must be an integer >= 1, got {laps!r}")
    k = np.arange(int(laps) * N + 1)
    s = 2.0 * np.pi * k / N + np.pi / 2.0
    den = np.sin(s) ** 2 + 1.0
    values = np.zeros((k.size, N_Y))
    values[:, 0] = a * np.sqrt(2.0) * np.cos(s) / den
    values[:, 1] = a * np.sqrt(2.0) * np.cos(s) * np.sin(s) / den
    return Reference(values, Ts=Ts, name=f"lemniscate(a={a:g}, lap={lap_time:g} s, laps={int(laps)})")


def constant_reference(r=(0.0, 0.0, 0.0)) -> Reference:
    """Constant reference ``r = [r_x, r_y, r_phi]`` (3,) (regulation, Fig 9)."""
    r = np.asarray(r, dtype=float)
    if r.shape != (N_Y,):
        raise ValueError(f"r must have shape (3,), got {r.shape}")
    return Reference(r[None, :], Ts=None, name=f"constant({r[0]:g}, {r[1]:g}, {r[2]:g})")


def as_reference(reference, Ts: float) -> Reference:
    """The reference argument of :func:`cmdlib.closedloop.simulate` as a :class:`Reference`: a
    Reference (refused if made for another ``Ts``), a (3,) constant or samples (M, 3) at ``Ts``."""
    if isinstance(reference, Reference):
        if reference.Ts is not None and not math.isclose(reference.Ts, Ts, rel_tol=1e-12):
            raise ValueError(f"reference was sampled at Ts={reference.Ts!r} but the loop runs at Ts={Ts!r}")
        return reference
    arr = np.asarray(reference)
    if np.iscomplexobj(arr):
        raise ValueError("reference must be real, got complex values")
    arr = np.asarray(arr, dtype=float)
    if arr.shape == (N_Y,):
        return constant_reference(arr)
    return Reference(arr, Ts=Ts, name="array")


def waypoint_reference(waypoints: Any, Ts: float, dwell: float | Sequence[float]) -> Reference:
    """Piecewise-constant reference through sparse waypoints (Section VI).

    Waypoint i is the reference for ``round(dwell_i / Ts)`` samples, then the next one
    takes over; the last one is held for ever (:class:`Reference` holds its last sample).
    No trajectory between waypoints is generated: the MPC derives it.

    Parameters
    ----------
    waypoints : (n, 3) array_like
        Poses ``(x, y, phi)`` (m, m, rad), n >= 1.
    Ts : float
        Sample time of the reference (the controller's T_s), s.
    dwell : float or (n,) sequence of float
        Time each waypoint is held before the next becomes active, s (> 0, at least one
        sample).  The last waypoint's dwell sets where the sampled array ends: the values
        have shape (sum_i round(dwell_i / Ts), 3).
    """
    W = np.asarray(waypoints, dtype=float)
    if W.ndim != 2 or W.shape[1] != N_Y or W.shape[0] < 1:
        raise ValueError(f"waypoints must have shape (n, 3) with n >= 1, got {W.shape}")
    if not np.all(np.isfinite(W)):
        raise ValueError("waypoints must be finite")
    Ts = check_pos("Ts", Ts)
    d = np.broadcast_to(np.asarray(dwell, dtype=float), (W.shape[0],)) if np.ndim(dwell) == 0 \
        else np.asarray(dwell, dtype=float)
    if d.shape != (W.shape[0],):
        raise ValueError(f"dwell must be a number or have one entry per waypoint ({W.shape[0]}), got shape {d.shape}")
    counts = np.rint(d / Ts).astype(int) if np.all(np.isfinite(d)) else None
    if counts is None or np.any(counts < 1):
        raise ValueError(f"dwell must be finite and at least one sample (Ts = {Ts}), got {d.tolist()}")
    return Reference(np.repeat(W, counts, axis=0), Ts=Ts, name="waypoints")
