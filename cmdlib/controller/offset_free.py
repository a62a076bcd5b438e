r"""Offset-free tracking with an input-disturbance observer (Section V, Fig. 14).

Section V proposes integral action against the x offset of Fig. 14. The disturbance is
modelled at the input, :math:`x_{k+1} = A x_k + B (u_k + V d)`, with :math:`V` (4 x 3) an
orthonormal basis of the row space of :math:`B` (:func:`input_disturbance_basis`). Since
:math:`B V d` lies in the range of :math:`B`, the offset-free steady state of a reference is
the nominal one with a constant input offset, so the MPC of Section III runs unchanged on the
effective input :math:`\tilde u = u + V \hat d` and the applied torque is
:math:`u = \tilde u - V \hat d`. The design's torque limit is tightened by a margin
:math:`\delta` (:func:`offset_free_design`) and :math:`\|V \hat d\|_\infty` is saturated to
:math:`\delta`, so :math:`|u| \le \bar\tau`. The observer (:class:`DisturbanceObserver`)
corrects the estimate with the one-step prediction error of the measured state, its error
shrinking by :math:`1 - \alpha` per sample:

.. math::  \hat d_k = \hat d_{k-1} + \alpha (B V)^+ (x_k - A x_{k-1} - B u_{k-1} - B V \hat d_{k-1}),

with :math:`(A, B)` at the loop period and :math:`u_{k-1}` the input applied over the last
interval. :func:`offset_free_controller` builds the whole controller; the studies on the
experiment-like plant are in :mod:`cmdlib.analysis.fig14`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from cmdlib.controller.design import ControllerDesign, design_controller
from cmdlib.controller.online import DualModeMPC, StepResult
from cmdlib.controller.settings import paper_settings
from cmdlib.model import as_model

__all__ = ["input_disturbance_basis", "DisturbanceObserver", "offset_free_design", "OffsetFreeMPC",
           "observer_gain", "offset_free_controller"]


def input_disturbance_basis(B: Any, *, tol: float = 1e-9) -> np.ndarray:
    """Orthonormal basis V (m, rank B) of the row space of B (n, m): the torque patterns that act (Section V).

    ``B = B V V'``; for the robot (4, 3).  B may be continuous or discrete (the row space is the
    same for ZOH); ``tol`` is the relative singular-value threshold.
    """
    B = np.asarray(B, dtype=float)
    _, sv, Vt = np.linalg.svd(B)
    rank = int(np.sum(sv > tol * sv[0]))
    return Vt[:rank].T.copy()


class DisturbanceObserver:
    """Input-disturbance estimator d_k from the one-step prediction error (module docstring).

    ``A, B`` (8, 8), (8, 4) are the discrete model at the loop period, ``V`` (4, p) the disturbance
    directions (:func:`input_disturbance_basis`), ``gain`` alpha in (0, 1]: the estimation error
    shrinks by (1 - alpha) per sample.  The current estimate is ``d`` (p,).
    """

    def __init__(self, A: Any, B: Any, V: Any, gain: float) -> None:
        if isinstance(gain, bool) or not isinstance(gain, (int, float, np.floating)) or not 0 < gain <= 1:
            raise ValueError(f"gain must satisfy 0 < gain <= 1, got {gain!r}")
        self.A = np.array(A, dtype=float)
        self.B = np.array(B, dtype=float)
        self.V = np.array(V, dtype=float)
        self.gain = float(gain)
        self._BV = self.B @ self.V
        self._BV_pinv = np.linalg.pinv(self._BV)
        self.reset()

    def reset(self) -> None:
        """Zero estimate, no previous sample."""
        self.d = np.zeros(self.V.shape[1])
        self._x_prev: np.ndarray | None = None
        self._u_prev: np.ndarray | None = None

    def update(self, x: Any) -> np.ndarray:
        """Correct the estimate with the measured state ``x`` (8,); returns a copy of the estimate (p,)."""
        x = np.asarray(x, dtype=float)
        if self._x_prev is not None and self._u_prev is not None:
            e = x - self.A @ self._x_prev - self.B @ self._u_prev - self._BV @ self.d
            self.d = self.d + self.gain * (self._BV_pinv @ e)
        self._x_prev = x.copy()
        return self.d.copy()

    def record_input(self, u: Any) -> None:
        """The input (4,) applied from the last measured instant to the next one."""
        self._u_prev = np.array(u, dtype=float)


def offset_free_design(settings: Any = None, *, margin: float = 0.01, params: Any = None) -> ControllerDesign:
    """Design for :class:`OffsetFreeMPC`: the torque limit tightened by ``margin``.

    ``settings`` (default :func:`cmdlib.controller.paper_settings`) hold the true limit
    ``limits.torque``; ``margin`` (delta, N m, ``0 < margin < limits.torque``) is the budget of
    the disturbance correction.  The design has ``settings.limits.torque = torque - margin``.
    """
    s = paper_settings() if settings is None else settings
    tau = s.limits.torque
    if not (isinstance(margin, (int, float, np.floating)) and 0 < margin < tau):
        raise ValueError(f"margin must satisfy 0 < margin < torque = {tau}, got {margin!r}")
    return design_controller(dataclasses.replace(s, limits=dataclasses.replace(s.limits, torque=tau - margin)), params)


class OffsetFreeMPC:
    """Dual-mode MPC with an input-disturbance observer: offset-free tracking (Section V).

    Parameters
    ----------
    controller : DualModeMPC or BlockedMPC
        Built on :func:`offset_free_design` (torque limit tau - margin).
    A_obs, B_obs : (8, 8), (8, 4) array_like
        Discrete model at the loop period for the observer (the design's (A, B) when the
        loop runs at T_s).
    gain : float
        Observer gain alpha in (0, 1].
    margin : float
        delta, N m: |V d_hat|_inf is saturated to it, so |u| <= tau - delta + delta = tau.
    delay_samples : int
        Samples between computing and applying an input (the observer uses the applied one).

    Notes
    -----
    A step's ``excess`` and ``clipped`` are the wrapped controller's (its input before the
    clip against the tightened limit); since ``|V d_hat| <= margin`` they bound the excess of
    the applied torque over the true limit.
    """

    def __init__(self, controller: DualModeMPC, *, A_obs: Any, B_obs: Any, gain: float = 0.05,
                 margin: float = 0.01, delay_samples: int = 0) -> None:
        self.controller = controller
        self.V = input_disturbance_basis(B_obs)
        self.observer = DisturbanceObserver(A_obs, B_obs, self.V, gain)
        if not (isinstance(margin, (int, float, np.floating)) and margin > 0):
            raise ValueError(f"margin must be > 0, got {margin!r}")
        self.margin = float(margin)
        if isinstance(delay_samples, bool) or not isinstance(delay_samples, (int, np.integer)) or delay_samples < 0:
            raise ValueError(f"delay_samples must be an integer >= 0, got {delay_samples!r}")
        self.delay_samples = int(delay_samples)
        self.reset()

    @property
    def design(self) -> ControllerDesign:
        """The wrapped controller's design (its torque limit is tau - margin)."""
        return self.controller.design

    @property
    def backend(self) -> str:
        """QP backend of the wrapped controller."""
        return self.controller.backend

    def reset(self) -> None:
        """Reset controller and observer."""
        self.controller.reset()
        self.observer.reset()
        self._computed: list[np.ndarray] = []
        self._estimates: list[np.ndarray] = []
        self._saturated: list[bool] = []

    @property
    def estimates(self) -> np.ndarray:
        """(N, 3) ndarray: disturbance estimates since the last reset."""
        return np.array(self._estimates).reshape(-1, self.V.shape[1])

    @property
    def saturated(self) -> np.ndarray:
        """(N,) ndarray of bool: the estimate was saturated to the margin."""
        return np.array(self._saturated, dtype=bool)

    def step(self, x: Any, r_preview: Any) -> StepResult:
        """Estimate d, run the MPC on the effective input, apply u = u_tilde - V d_hat.

        The wrapped step (:meth:`DualModeMPC.step`) with ``u`` replaced by the applied torque;
        ``excess`` stays the wrapped MPC's (class notes).
        """
        d = self.observer.update(x)
        corr = self.V @ d
        peak = float(np.abs(corr).max()) if corr.size else 0.0
        sat = peak > self.margin
        if sat:
            corr *= self.margin / peak
        res = self.controller.step(x, r_preview)
        u = np.asarray(res.u, dtype=float) - corr
        self._computed.append(u.copy())
        k = len(self._computed) - 1 - self.delay_samples
        self.observer.record_input(self._computed[k] if k >= 0 else np.zeros_like(u))
        self._estimates.append(d)
        self._saturated.append(sat)
        return dataclasses.replace(res, u=u)


def observer_gain(time_constant: float, period: float) -> float:
    """Observer gain ``alpha = 1 - exp(-period / time_constant)`` in (0, 1) of an error time constant
    (s, > 0) at the loop ``period`` (s, > 0)."""
    for name, v in (("time_constant", time_constant), ("period", period)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be > 0, got {v!r}")
    return float(-np.expm1(-period / time_constant))


def offset_free_controller(settings: Any = None, *, margin: float = 0.01, time_constant: float = 1.0,
                           period: float | None = None, delay_samples: int = 0, params: Any = None,
                           backend: str = "daqp") -> OffsetFreeMPC:
    """The offset-free MPC: :func:`offset_free_design`, its :class:`DualModeMPC` and the observer.

    ``settings``, ``margin`` as :func:`offset_free_design`; ``time_constant`` (s) is the observer's
    error time constant (:func:`observer_gain` at ``period``); ``period`` (s) the loop period the
    observer's model is discretised at (default the design's ``T_s``); ``delay_samples`` the
    computation delay of the loop; ``params`` the prediction model of design and observer (Table I).
    """
    design = offset_free_design(settings, margin=margin, params=params)
    period = design.settings.Ts if period is None else period
    A_obs, B_obs = as_model(params).discretise(period)
    return OffsetFreeMPC(DualModeMPC(design, backend=backend), A_obs=A_obs, B_obs=B_obs,
                         gain=observer_gain(time_constant, period), margin=margin, delay_samples=delay_samples)
