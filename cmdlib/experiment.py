r"""Section V without the robot: an experiment-like plant and a robustness study.

The paper's Section V runs the controller of Section III on the prototype. What differs from
the simulations of Section IV is listed there: state estimates with noise, a control update
"as continuously as execution time allows, with a typical control update rate of 10 ms"
while the controller is designed at :math:`T_s = 35` ms, torque limits held for many samples,
and "static friction in the Mecanum wheel roller bearings" that leaves a steady-state error
in :math:`x` (Fig. 14). No hardware is available, so this module builds the plant and the
measurement chain that stand in for it. Every effect is a field of
:class:`ExperimentSettings`, switchable on its own and seeded:

==========================  ==============================================================
effect                      what it does
==========================  ==============================================================
:class:`ParameterMismatch`  the plant's Table I values scaled by given factors, or drawn
                            uniformly within ``+-percent`` (the controller keeps Table I)
:class:`MeasurementNoise`   white Gaussian noise added to each measured state, seeded
``delay_samples``           the input computed at instant k is applied from instant
                            k + delay (one sample of computation delay in the prototype)
``update_period``           the loop period (10 ms) of a controller designed at T_s = 35 ms
:class:`Friction`           roller-bearing and axle friction, Coulomb (smooth tanh) plus
                            viscous, as generalised forces added to (11)
==========================  ==============================================================

``ExperimentSettings()`` switches everything off and reproduces the nominal simulation of
:func:`cmdlib.scenarios.run_scenario` exactly; :func:`prototype_settings` switches on the
documented defaults used for Figs 12-15.

Friction model
--------------
Both friction effects are generalised forces ``Q(zeta, zeta_dot)`` added to the right-hand
side of (11) through the ``generalised_force`` hook of :class:`cmdlib.model.Plant`.

*Roller bearings.* At wheel ``i`` the constraint (1) says that the wheel's contact point (the
rim point under the hub, which carries the roller axle) does not move along the roller axis
``n_i = (cos alpha_i, sin alpha_i)`` in B: in body coordinates (1) reads
``n_i . v_c,i = 0`` with ``v_c,i = (v_x, v_y + l_i phi' + r_w theta_i')``. Along the
perpendicular free-rolling direction ``e_i = (-sin alpha_i, cos alpha_i)`` the contact point
moves at ``v_roll,i = e_i . v_c,i`` and the roller spins at ``v_roll,i / r_roller``. A
bearing torque ``T(omega)`` on that spin dissipates ``T omega``, which is the power of the
force ``F_i = T / r_roller`` along ``e_i`` at the contact, so with the contact-point Jacobian
``J_c,i = d v_c,i / d zeta_dot`` (2 x 4, ``theta_i'`` from (2)) and ``j_i = e_i^T J_c,i`` the
generalised force is ``Q_roll = -sum_i j_i^T F_i(j_i zeta_dot)``. Substituting (2) gives the
closed form ``v_roll,i = -v_x / sin(alpha_i)``: the rollers turn only when the robot moves
along its axle, so roller friction acts on the x subsystem alone, which is the paper's
explanation of the x offset of Fig. 14.

*Axles.* Each motor and its bearings act between wheel ``i`` and the pendulum, on the relative
rate ``omega_i = theta_i' - theta_p'``. Because ``H = Lambda^T E`` (the input map of (11)),
``omega = H(zeta)^T zeta_dot`` and an axle torque vector ``T_a`` enters exactly like the motor
torques: ``Q_axle = H(zeta) T_a(omega)``.

*Coulomb law.* ``F(v) = F_c tanh(v / v_s) + b v`` with a small smoothing speed ``v_s``. A
discontinuous ``sign(v)`` would make the adaptive DOP853 integrator of
:func:`cmdlib.simulate.simulate` chatter around ``v = 0`` (it must resolve the switching
with tiny steps, and its error estimate is meaningless across the jump); the tanh is smooth,
so the integrator keeps its accuracy, at the price that the robot is never held exactly: near
rest the Coulomb term is a steep viscous damper of slope ``F_c / v_s``, and a position error
that the controller's stiffness ``k_x`` cannot push through it creeps away with a time constant
of about ``(damping / k_x)``, some ten seconds with the defaults. Over the paper's 6 s runs this
is the static offset of Fig. 14, bounded by :func:`friction_band`. The steep slope costs the
integrator 2-5 times more right-hand-side evaluations per interval (see the notebook); a
smaller ``v_s`` holds the robot more firmly and costs more.

Default values (:class:`Friction`) and why they are plausible for this robot: the wheels
have ``r_w = 30`` mm, so their rollers are small (an effective rolling radius of about 6 mm
at the contact) and typically run on plain bushings on a steel pin. With a quarter of the
robot's weight per wheel (``(m_p + 4 m_w) g / 4 = 7.5`` N), a bushing friction coefficient of
about 0.2 and a pin radius of about 1.5 mm the bearing torque is
``0.2 x 7.5 N x 1.5 mm = 2.2 mN m``; 2 mN m is used, i.e. 0.33 N at the contact, plus a
viscous 1e-6 N m s/rad (grease; 0.24 mN m at v_x = 1 m/s, where the roller spins at 236 rad/s).
Smoothing speed 2 mm/s of the contact point. The axles get 2 mN m Coulomb (2 % of the 0.1
N m torque limit: motor bearings and seals; a gearbox would be worse) and 2e-5 N m s/rad
viscous (0.7 mN m at 1 m/s), smoothed over 0.05 rad/s. These are assumptions of the
stand-in, not measurements of the prototype; :meth:`Friction.scaled` varies them.

Update period and preview
-------------------------
The robot's controller is designed at ``T_s = 35`` ms but updated every 10 ms. Its preview
must still advance in 35 ms reference samples (its prediction model steps 35 ms): the
reference is held between its 35 ms samples, and at loop instant ``t`` the controller gets
the held reference read at ``t + T_s, t + 2 T_s, ...``, i.e. the window of the 35 ms sample
``j = floor(t / T_s)`` that contains ``t`` (``simulate(..., Ts=0.01, reference_Ts=0.035)``).
The safe action of a failed solve shifts the previous plan by one 35 ms step; at a 10 ms
update this shift is too long, which only matters after a failed solve.

Robustness study
----------------
:func:`run_monte_carlo_case` is the pure, top-level per-run function of a frozen
:class:`MonteCarloCase`; :func:`monte_carlo` maps it with :func:`cmdlib.sweep.run_sweep` over
any ``concurrent.futures`` executor (cached on disk, progress bar) and
:class:`MonteCarloStudy` tabulates the fraction of runs that stay upright and feasible, the
worst input, the worst output violation and the tracking error per mismatch level. One
command reruns it: ``python -m cmdlib montecarlo [--runs N] [--levels ...]``.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .params import RobotParams

__all__ = [
    "TABLE_I_FIELDS",
    "PROTOTYPE_NOISE_STD",
    "ParameterMismatch",
    "MeasurementNoise",
    "Friction",
    "FrictionForce",
    "ExperimentSettings",
    "prototype_settings",
    "ExperimentPlant",
    "RobotFell",
    "ExperimentController",
    "run_experiment",
    "steady_state_offset",
    "MonteCarloCase",
    "MonteCarloRunResult",
    "run_monte_carlo_case",
    "monte_carlo_cases",
    "MonteCarloStudy",
    "monte_carlo",
    "FIGURE_PANELS",
    "FIGURE_SCENARIOS",
    "friction_band",
    "saturation_time",
    "tracking_lag",
    "comparison_rows",
    "rows_to_markdown",
    "plot_figure_panels",
    "plot_beside",
    "plot_monte_carlo",
    "add_montecarlo_arguments",
    "run_montecarlo_cli",
]

#: The Table I fields of :class:`cmdlib.params.RobotParams` (everything but ``g``).
TABLE_I_FIELDS = ("alpha", "l", "r_w", "m_p", "m_w", "I_p", "I_wx", "I_wyz", "h_p")

#: Default standard deviations of the measurement noise, paper state order
#: ``[x, y, phi, theta_p, v_x, v_y, phi_dot, theta_p_dot]`` (m, m, rad, rad, m/s, m/s,
#: rad/s, rad/s). Odometry positions 0.5 mm; heading 1 mrad; IMU lean 1 mrad (a filtered
#: MEMS IMU); encoder-differenced velocities over 10 ms 5 mm/s and 5 mrad/s (the order of one
#: encoder count per 10 ms); gyro lean rate 10 mrad/s. Assumptions, not measurements.
PROTOTYPE_NOISE_STD = (5e-4, 5e-4, 1e-3, 1e-3, 5e-3, 5e-3, 5e-3, 1e-2)

# Independent random streams derived from one integer seed: default_rng((seed, stream)).
_MISMATCH_STREAM = 1
_NOISE_STREAM = 2
_OUTPUT_STATES = (("theta_p", 3), ("v_x", 4), ("v_y", 5), ("phi_dot", 6))


def _check_seed(name: str, seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"{name} must be an integer >= 0, got {seed!r}")
    return int(seed)


def _check_nonneg(name: str, value) -> float:
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a number >= 0, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number >= 0, got {value!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return v


def _check_pos(name: str, value) -> float:
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a number > 0, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number > 0, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return v


# ---------------------------------------------------------------------------
# Parameter mismatch
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class ParameterMismatch:
    """Plant parameters that differ from the controller's Table I.

    The plant's parameters are Table I with each selected value multiplied by a factor: the
    explicit ``factors`` times, when ``percent > 0``, a factor drawn uniformly in
    ``[1 - percent/100, 1 + percent/100]`` for every entry of every field in ``fields``
    (elementwise for the tuple fields ``alpha``, ``l`` and ``I_p``, so e.g. ``l_1`` and
    ``-l_4`` are drawn independently).

    Parameters
    ----------
    factors : tuple of (str, float or tuple) pairs, or dict
        Explicit factors per Table I field, e.g. ``(("m_p", 1.1), ("I_p", (1, 1.2, 1)))``;
        a scalar scales every entry of a tuple field. Stored sorted by field name.
    percent : float
        Half-width of the random draw, percent, ``0 <= percent < 100``.
    seed : int
        Seed of the draw: ``np.random.default_rng((seed, 1))``. The draw is
        ``1 + (percent / 100) * U`` with ``U`` uniform in ``[-1, 1]`` for every entry of
        :data:`TABLE_I_FIELDS` in that order (entries outside ``fields`` are drawn and
        discarded), so the same seed gives the same direction at every ``percent``.
    fields : tuple of str
        Fields the random draw applies to (default: every Table I value).

    Raises
    ------
    ValueError
        Unknown field, non-positive or non-finite factor, ``percent`` outside ``[0, 100)``,
        negative seed.
    """

    factors: tuple = ()
    percent: float = 0.0
    seed: int = 0
    fields: tuple = TABLE_I_FIELDS

    def __post_init__(self):
        items = self.factors.items() if isinstance(self.factors, dict) else self.factors
        out = []
        defaults = RobotParams()
        for pair in items:
            try:
                name, k = pair
            except (TypeError, ValueError):
                raise ValueError(f"factors must be (field, factor) pairs, got {pair!r}") from None
            if name not in TABLE_I_FIELDS:
                raise ValueError(f"factors: unknown Table I field {name!r}; valid: {TABLE_I_FIELDS}")
            ref = getattr(defaults, name)
            if isinstance(ref, tuple):
                ks = (k,) * len(ref) if np.ndim(k) == 0 else tuple(k)
                if len(ks) != len(ref):
                    raise ValueError(f"factors[{name!r}] must be a number or {len(ref)} numbers, got {k!r}")
                k = tuple(_check_pos(f"factors[{name!r}]", v) for v in ks)
            else:
                k = _check_pos(f"factors[{name!r}]", k)
            out.append((str(name), k))
        names = [n for n, _ in out]
        if len(set(names)) != len(names):
            raise ValueError(f"factors: a field is given twice in {names}")
        object.__setattr__(self, "factors", tuple(sorted(out, key=lambda pair: pair[0])))
        p = _check_nonneg("percent", self.percent)
        if p >= 100:
            raise ValueError(f"percent must be < 100, got {self.percent!r}")
        object.__setattr__(self, "percent", p)
        object.__setattr__(self, "seed", _check_seed("seed", self.seed))
        fields = tuple(self.fields)
        for name in fields:
            if name not in TABLE_I_FIELDS:
                raise ValueError(f"fields: unknown Table I field {name!r}; valid: {TABLE_I_FIELDS}")
        object.__setattr__(self, "fields", fields)

    @property
    def is_identity(self) -> bool:
        """True when every factor is exactly 1 (the plant is Table I)."""
        return all(np.all(np.asarray(f) == 1.0) for f in self.total_factors().values())

    def total_factors(self) -> dict:
        """The factor applied to every Table I field.

        Returns
        -------
        dict
            ``{field: float or tuple of float}`` for each of :data:`TABLE_I_FIELDS`
            (1.0 where nothing is changed).
        """
        defaults = RobotParams()
        sizes = {n: (len(getattr(defaults, n)) if isinstance(getattr(defaults, n), tuple) else 1) for n in TABLE_I_FIELDS}
        drawn = {n: np.ones(sizes[n]) for n in TABLE_I_FIELDS}
        if self.percent > 0:
            rng = np.random.default_rng((self.seed, _MISMATCH_STREAM))
            for n in TABLE_I_FIELDS:
                d = 1.0 + (self.percent / 100.0) * rng.uniform(-1.0, 1.0, sizes[n])
                if n in self.fields:
                    drawn[n] = d
        for n, k in self.factors:
            drawn[n] = drawn[n] * np.asarray(k, dtype=float)
        return {n: (tuple(float(v) for v in drawn[n]) if isinstance(getattr(defaults, n), tuple) else float(drawn[n][0]))
                for n in TABLE_I_FIELDS}

    def apply(self, params: RobotParams | None = None) -> RobotParams:
        """The plant's parameters.

        Parameters
        ----------
        params : RobotParams, optional
            Nominal parameters (Table I when omitted).

        Returns
        -------
        RobotParams
            ``params`` itself when :attr:`is_identity`, else a copy with each field
            multiplied (elementwise) by :meth:`total_factors`.
        """
        params = RobotParams() if params is None else params
        factors = self.total_factors()
        if all(np.all(np.asarray(f) == 1.0) for f in factors.values()):
            return params
        changes = {}
        for n, k in factors.items():
            v = getattr(params, n)
            changes[n] = tuple(a * b for a, b in zip(v, k)) if isinstance(v, tuple) else v * k
        return dataclasses.replace(params, **changes)


# ---------------------------------------------------------------------------
# Measurement noise
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class MeasurementNoise:
    """White Gaussian noise on each measured state.

    Parameters
    ----------
    std : (8,) tuple of float
        Standard deviation per state in the paper's order (m, m, rad, rad, m/s, m/s, rad/s,
        rad/s); zeros (the default) switch the noise off. :data:`PROTOTYPE_NOISE_STD` holds
        the defaults of :func:`prototype_settings`.
    seed : int
        The noise of a run is drawn from ``np.random.default_rng((seed, 2))``, restarted by
        every ``reset()`` of :class:`ExperimentController`, so a run is reproducible.

    Raises
    ------
    ValueError
        Wrong length, negative or non-finite entries, negative seed.
    """

    std: tuple = (0.0,) * 8
    seed: int = 0

    def __post_init__(self):
        try:
            std = tuple(self.std)
        except TypeError:
            raise ValueError(f"std must be 8 numbers, got {self.std!r}") from None
        if len(std) != 8:
            raise ValueError(f"std must have 8 entries (one per state), got {len(std)}: {self.std!r}")
        object.__setattr__(self, "std", tuple(_check_nonneg(f"std[{i}]", v) for i, v in enumerate(std)))
        object.__setattr__(self, "seed", _check_seed("seed", self.seed))

    @property
    def is_zero(self) -> bool:
        """True when every standard deviation is 0."""
        return not any(self.std)

    def scaled(self, factor: float) -> "MeasurementNoise":
        """The same noise with every standard deviation multiplied by ``factor`` (>= 0).

        Returns
        -------
        MeasurementNoise
        """
        k = _check_nonneg("factor", factor)
        return dataclasses.replace(self, std=tuple(k * s for s in self.std))

    def rng(self) -> np.random.Generator:
        """A fresh generator for one run.

        Returns
        -------
        numpy.random.Generator
        """
        return np.random.default_rng((self.seed, _NOISE_STREAM))


# ---------------------------------------------------------------------------
# Friction
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Friction:
    """Roller-bearing and axle friction (Coulomb, smoothed by tanh, plus viscous).

    Defaults are the documented values of the module docstring ("Default values").

    Parameters
    ----------
    roller_coulomb_torque : float
        Coulomb torque of one roller's bearing, N m (default 2e-3).
    roller_viscous : float
        Viscous coefficient on the roller's spin, N m s/rad (default 1e-6).
    roller_radius : float
        Effective rolling radius of a roller at the contact, m (default 6e-3); the contact
        force is ``torque / roller_radius``.
    roller_smoothing_speed : float
        ``v_s`` of ``tanh(v_roll / v_s)``, speed of the contact point along the roller's
        free-rolling direction, m/s (default 2e-3).
    axle_coulomb_torque : float
        Coulomb torque between wheel and pendulum, per wheel, N m (default 2e-3).
    axle_viscous : float
        Viscous coefficient on ``theta_i' - theta_p'``, N m s/rad (default 2e-5).
    axle_smoothing_rate : float
        ``omega_s`` of ``tanh(omega / omega_s)``, rad/s (default 0.05).

    Raises
    ------
    ValueError
        Negative or non-finite values, or a non-positive radius or smoothing.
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
            object.__setattr__(self, name, _check_nonneg(name, getattr(self, name)))
        for name in ("roller_radius", "roller_smoothing_speed", "axle_smoothing_rate"):
            object.__setattr__(self, name, _check_pos(name, getattr(self, name)))

    @classmethod
    def none(cls) -> "Friction":
        """All friction coefficients zero.

        Returns
        -------
        Friction
        """
        return cls(roller_coulomb_torque=0.0, roller_viscous=0.0, axle_coulomb_torque=0.0, axle_viscous=0.0)

    @property
    def is_zero(self) -> bool:
        """True when every coefficient is zero."""
        return not (self.roller_coulomb_torque or self.roller_viscous or self.axle_coulomb_torque or self.axle_viscous)

    def scaled(self, factor: float) -> "Friction":
        """Every Coulomb and viscous coefficient multiplied by ``factor`` (>= 0).

        Smoothing and radius are kept, so ``scaled(0)`` is frictionless and ``scaled(k)`` is
        linear in ``k``.

        Returns
        -------
        Friction
        """
        k = _check_nonneg("factor", factor)
        return dataclasses.replace(
            self,
            roller_coulomb_torque=k * self.roller_coulomb_torque,
            roller_viscous=k * self.roller_viscous,
            axle_coulomb_torque=k * self.axle_coulomb_torque,
            axle_viscous=k * self.axle_viscous,
        )

    @property
    def roller_contact_force(self) -> float:
        """Coulomb force at one roller contact, ``roller_coulomb_torque / roller_radius``, N."""
        return self.roller_coulomb_torque / self.roller_radius


class FrictionForce:
    """The friction generalised force ``Q(zeta, zeta_dot, tau)`` of (11) (module docstring).

    Parameters
    ----------
    friction : Friction
    params : RobotParams, optional
        Plant parameters (geometry of the contact Jacobians, ``H``); Table I when omitted.

    Notes
    -----
    Callable as the ``generalised_force`` of :class:`cmdlib.model.Plant`.
    """

    def __init__(self, friction: Friction, params: RobotParams | None = None):
        self.friction = friction
        self.params = RobotParams() if params is None else params
        pr = self.params
        self._alpha = tuple(pr.alpha)
        self._l = tuple(pr.l)
        self._r_w = pr.r_w
        self._inv_sin = tuple(1.0 / math.sin(a) for a in pr.alpha)
        f = friction
        self._Fc = f.roller_coulomb_torque / f.roller_radius
        self._br = f.roller_viscous / f.roller_radius**2
        self._vs = f.roller_smoothing_speed
        self._Ta = f.axle_coulomb_torque
        self._ba = f.axle_viscous
        self._ws = f.axle_smoothing_rate
        self._roller = bool(f.roller_coulomb_torque or f.roller_viscous)
        self._axle = bool(f.axle_coulomb_torque or f.axle_viscous)

    # -- the general route (contact-point Jacobians, H from the symbolic model) ---------
    def contact_jacobians(self, zeta) -> np.ndarray:
        """Contact-point Jacobians ``J_c,i = d v_c,i / d zeta_dot`` in B.

        ``v_c,i = (v_x, v_y + l_i phi' + r_w theta_i')`` with ``theta_i'`` from (2).

        Parameters
        ----------
        zeta : (4,) array_like

        Returns
        -------
        J_c : (4, 2, 4) ndarray
            One (2, 4) Jacobian per wheel.
        """
        from cmdlib import model

        phi = float(zeta[2])
        c, s = math.cos(phi), math.sin(phi)
        W = np.zeros((4, 4))  # theta' = W zeta_dot, eq. (2), from the model's inverse kinematics
        for j in range(4):
            e = np.zeros(8)
            e[2] = phi
            e[4:8] = [c * (j == 0) + s * (j == 1), -s * (j == 0) + c * (j == 1), float(j == 2), float(j == 3)]
            W[:, j] = model.inverse_kinematics(e, self.params)
        J = np.zeros((4, 2, 4))
        J[:, 0, 0] = c
        J[:, 0, 1] = s
        J[:, 1, 0] = -s
        J[:, 1, 1] = c
        J[:, 1, 2] = np.asarray(self._l)
        J[:, 1, :] += self._r_w * W
        return J

    def rolling_jacobian(self, zeta) -> np.ndarray:
        """Rows ``j_i = e_i^T J_c,i``: contact speed along each roller's free-rolling direction.

        Parameters
        ----------
        zeta : (4,) array_like

        Returns
        -------
        J : (4, 4) ndarray
            ``v_roll = J zeta_dot``; by (2) every row is ``-(cos phi, sin phi, 0, 0) / sin(alpha_i)``,
            i.e. ``v_roll,i = -v_x / sin(alpha_i)``.
        """
        Jc = self.contact_jacobians(zeta)
        a = np.asarray(self._alpha)
        return -np.sin(a)[:, None] * Jc[:, 0, :] + np.cos(a)[:, None] * Jc[:, 1, :]

    def general_force(self, zeta, zeta_dot) -> np.ndarray:
        """The force by the general route: contact Jacobians and ``H`` of :func:`cmdlib.model.input_map`.

        Slower than calling the object (which uses the closed forms); kept as the reference.

        Parameters
        ----------
        zeta, zeta_dot : (4,) array_like

        Returns
        -------
        Q : (4,) ndarray
        """
        from cmdlib import model

        zd = np.asarray(zeta_dot, dtype=float)
        J = self.rolling_jacobian(zeta)
        v = J @ zd
        Q = -J.T @ (self._Fc * np.tanh(v / self._vs) + self._br * v)
        H = model.input_map(zeta, self.params)
        w = H.T @ zd
        return Q - H @ (self._Ta * np.tanh(w / self._ws) + self._ba * w)

    # -- the fast route used by the integrator -------------------------------------------
    def __call__(self, zeta, zeta_dot, tau=None) -> np.ndarray:
        """Generalised friction force (closed forms of the rolling Jacobian and of ``H``).

        Parameters
        ----------
        zeta, zeta_dot : (4,) array_like
        tau : (4,) array_like, optional
            Unused (the friction does not depend on the motor torques).

        Returns
        -------
        Q : (4,) ndarray
            ``-sum_i j_i^T F_i(j_i zeta_dot) - H(zeta) T_a(H^T zeta_dot)`` with
            ``j_i = -(cos phi, sin phi, 0, 0) / sin(alpha_i)`` and column ``i`` of ``H``
            ``-(cos(alpha_i + phi) / (r_w sin(alpha_i)), sin(alpha_i + phi) / (r_w sin(alpha_i)),
            l_i / r_w, 1)``.
        """
        phi = float(zeta[2])
        xd, yd, phid, thd = (float(v) for v in zeta_dot)
        c, s = math.cos(phi), math.sin(phi)
        qx = qy = qphi = qth = 0.0
        tanh = math.tanh
        if self._roller:
            vx = c * xd + s * yd
            Fc, br, vs = self._Fc, self._br, self._vs
            g = 0.0
            for k in self._inv_sin:
                v = -vx * k
                g += k * (Fc * tanh(v / vs) + br * v)
            qx += g * c
            qy += g * s
        if self._axle:
            Ta, ba, ws, rw = self._Ta, self._ba, self._ws, self._r_w
            for a, k, li in zip(self._alpha, self._inv_sin, self._l):
                ca, sa = math.cos(a + phi) * k / rw, math.sin(a + phi) * k / rw
                lr = li / rw
                w = -ca * xd - sa * yd - lr * phid - thd        # theta_i' - theta_p' = H_i^T zeta'
                T = Ta * tanh(w / ws) + ba * w
                qx += ca * T
                qy += sa * T
                qphi += lr * T
                qth += T
        return np.array([qx, qy, qphi, qth])


# ---------------------------------------------------------------------------
# Settings, plant and controller wrapper
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class ExperimentSettings:
    """Every effect of the experiment-like plant; the defaults switch all of them off.

    Parameters
    ----------
    mismatch : ParameterMismatch
        Plant parameters against the controller's Table I (default: none).
    noise : MeasurementNoise
        Noise on the measured state (default: none).
    friction : Friction or None
        Roller and axle friction (default ``None``: frictionless as in Section II).
    delay_samples : int
        Computation delay in loop samples, ``>= 0``: the input computed at instant k is
        applied over ``[t_{k+d}, t_{k+d+1})``; zero torque is applied before the first one.
    update_period : float or None
        Loop period, s (``None``: the controller's ``T_s``, as in Section IV; the prototype:
        0.01). The preview still advances in ``T_s`` samples (module docstring).

    Raises
    ------
    ValueError
        Wrong types, a negative delay or a non-positive update period.
    """

    mismatch: ParameterMismatch = field(default_factory=ParameterMismatch)
    noise: MeasurementNoise = field(default_factory=MeasurementNoise)
    friction: Friction | None = None
    delay_samples: int = 0
    update_period: float | None = None

    def __post_init__(self):
        if not isinstance(self.mismatch, ParameterMismatch):
            raise ValueError(f"mismatch must be a ParameterMismatch, got {self.mismatch!r}")
        if not isinstance(self.noise, MeasurementNoise):
            raise ValueError(f"noise must be a MeasurementNoise, got {self.noise!r}")
        if self.friction is not None and not isinstance(self.friction, Friction):
            raise ValueError(f"friction must be a Friction or None, got {self.friction!r}")
        d = self.delay_samples
        if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or d < 0:
            raise ValueError(f"delay_samples must be an integer >= 0, got {d!r}")
        object.__setattr__(self, "delay_samples", int(d))
        if self.update_period is not None:
            object.__setattr__(self, "update_period", _check_pos("update_period", self.update_period))

    def plant_params(self) -> RobotParams:
        """Plant parameters: Table I with :attr:`mismatch` applied.

        Returns
        -------
        RobotParams
        """
        return self.mismatch.apply(RobotParams())


def prototype_settings(*, seed: int = 0, friction: Friction | None = None, noise_scale: float = 1.0,
                       mismatch: ParameterMismatch | None = None) -> ExperimentSettings:
    """The stand-in for the paper's prototype (Section V) used for Figs 12-15.

    Friction :class:`Friction` defaults, noise :data:`PROTOTYPE_NOISE_STD`, one sample of
    computation delay, a 10 ms update of the 35 ms controller, Table I plant (no mismatch).

    Parameters
    ----------
    seed : int
        Noise seed.
    friction : Friction, optional
        Replaces the default friction.
    noise_scale : float
        Multiplies every noise standard deviation.
    mismatch : ParameterMismatch, optional
        Plant parameter mismatch (default none).

    Returns
    -------
    ExperimentSettings
    """
    return ExperimentSettings(
        mismatch=ParameterMismatch() if mismatch is None else mismatch,
        noise=MeasurementNoise(PROTOTYPE_NOISE_STD, seed=seed).scaled(noise_scale),
        friction=Friction() if friction is None else friction,
        delay_samples=1,
        update_period=0.01,
    )


class ExperimentPlant:
    """The continuous plant of the experiment: (11) with mismatched parameters and friction.

    Parameters
    ----------
    params : RobotParams, optional
        Plant parameters (Table I when omitted).
    friction : Friction, optional
        ``None`` or an all-zero :class:`Friction`: the frictionless model of Section II (the
        right-hand side is then exactly :class:`cmdlib.model.Plant`'s).

    Notes
    -----
    Has ``.rhs(t, x, u)``, so :func:`cmdlib.simulate.simulate` integrates it like the
    nominal plant.
    """

    def __init__(self, params: RobotParams | None = None, friction: Friction | None = None):
        from cmdlib import model

        self.params = RobotParams() if params is None else params
        self.friction = friction
        force = None if friction is None or friction.is_zero else FrictionForce(friction, self.params)
        self.friction_force = force
        self._plant = model.Plant(self.params, generalised_force=force)

    def __call__(self, x, u) -> np.ndarray:
        """State derivative ``x' = f(x, u)``.

        Parameters
        ----------
        x : (8,) array_like
        u : (4,) array_like

        Returns
        -------
        xdot : (8,) ndarray
        """
        return self._plant(x, u)

    def rhs(self, t, x, u) -> np.ndarray:
        """``f(x, u)`` with an unused time argument.

        Parameters
        ----------
        t : float
        x : (8,) array_like
        u : (4,) array_like

        Returns
        -------
        xdot : (8,) ndarray
        """
        return self._plant(x, u)


class RobotFell(RuntimeError):
    """Raised by :class:`ExperimentController` when ``|theta_p|`` passes its ``fall_angle``.

    Attributes
    ----------
    step : int
        Loop instant at which the fall was detected.
    theta_p : float
        The true lean angle then, rad.
    """

    def __init__(self, step: int, theta_p: float, fall_angle: float):
        super().__init__(f"|theta_p| = {abs(theta_p):.3g} rad passed the fall angle {fall_angle:g} rad at step {step}")
        self.step = int(step)
        self.theta_p = float(theta_p)


class ExperimentController:
    """A controller seen through the measurement chain: noisy state in, delayed input out.

    Parameters
    ----------
    controller : DualModeMPC
        Or any object with ``.design``, ``.reset()`` and ``.step(x, r_preview)`` returning a
        dataclass with a ``u`` field.
    noise : MeasurementNoise, optional
        Added to the state before every step (none by default).
    delay_samples : int
        The input returned at instant k is the one computed at k - d (zero torque before the
        first); the other fields of the returned step describe the computation made at k.
    fall_angle : float, optional
        If given, a true ``|theta_p|`` above it raises :class:`RobotFell` (the model has no
        floor, so a fallen robot's run means nothing and costs a lot to integrate).

    Attributes
    ----------
    measured : (N, 8) ndarray
        The states the controller was given since the last ``reset()``.
    """

    def __init__(self, controller, *, noise: MeasurementNoise | None = None, delay_samples: int = 0,
                 fall_angle: float | None = None):
        self.controller = controller
        self.fall_angle = None if fall_angle is None else _check_pos("fall_angle", fall_angle)
        self.noise = MeasurementNoise() if noise is None else noise
        if isinstance(delay_samples, bool) or not isinstance(delay_samples, (int, np.integer)) or delay_samples < 0:
            raise ValueError(f"delay_samples must be an integer >= 0, got {delay_samples!r}")
        self.delay_samples = int(delay_samples)
        self._std = np.asarray(self.noise.std, dtype=float)
        self.reset()

    @property
    def design(self):
        """The wrapped controller's design."""
        return self.controller.design

    @property
    def backend(self):
        """The wrapped controller's QP backend name (``None`` if it has none)."""
        return getattr(self.controller, "backend", None)

    def reset(self) -> None:
        """Reset the controller, restart the noise stream and empty the delay line."""
        self.controller.reset()
        self._rng = self.noise.rng()
        self._queue = collections.deque(np.zeros(4) for _ in range(self.delay_samples))
        self._measured = []
        self._true = []
        self._applied = []
        self._success = []

    @property
    def measured(self) -> np.ndarray:
        """(N, 8) ndarray: measured states since the last reset."""
        return np.array(self._measured).reshape(-1, 8)

    def history(self) -> dict:
        """What the wrapper saw since the last reset (also after :class:`RobotFell`).

        Returns
        -------
        dict
            ``x`` (k, 8) true states (including the one that raised :class:`RobotFell`),
            ``measured``, ``u`` (applied inputs) and ``success`` (QP successes) of the steps
            completed.
        """
        return {"x": np.array(self._true).reshape(-1, 8), "measured": self.measured,
                "u": np.array(self._applied).reshape(-1, 4), "success": np.array(self._success, dtype=bool)}

    def step(self, x, r_preview):
        """One controller step on the measured state, returning the delayed input.

        Parameters
        ----------
        x : (8,) array_like
            True state at this instant.
        r_preview : (n_r + 1, 3) array_like

        Returns
        -------
        StepResult
            The wrapped step's result with ``u`` replaced by the input applied now.
        """
        x = np.asarray(x, dtype=float)
        self._true.append(x.copy())
        if self.fall_angle is not None and abs(x[3]) > self.fall_angle:
            raise RobotFell(len(self._true) - 1, float(x[3]), self.fall_angle)
        if not self.noise.is_zero:
            x = x + self._std * self._rng.standard_normal(8)
        self._measured.append(x.copy())
        res = self.controller.step(x, r_preview)
        if self.delay_samples:
            self._queue.append(np.array(res.u, dtype=float))
            res = dataclasses.replace(res, u=self._queue.popleft())
        self._applied.append(np.array(res.u, dtype=float))
        self._success.append(bool(res.success))
        return res


@functools.lru_cache(maxsize=8)
def _design(settings):
    from cmdlib.controller import design_controller

    return design_controller(settings)


def run_experiment(scenario: str, settings: ExperimentSettings | None = None, *, n_c: int | None = None,
                   backend: str = "daqp", design=None, duration: float | None = None,
                   fall_angle: float | None = None, progress: bool = False, controller_out: list | None = None):
    """Run a Section IV scenario on the experiment-like plant (Figs 12-15).

    The controller is designed for Table I at ``T_s`` exactly as in
    :func:`cmdlib.scenarios.run_scenario`; the plant, the measurement, the delay and the
    update period follow ``settings``.

    Parameters
    ----------
    scenario : str
        A name of :func:`cmdlib.scenarios.scenario_names` ("step-y" for Fig 12,
        "disturbance-vy" Fig 13, "step-x" Fig 14, "figure8" Fig 15).
    settings : ExperimentSettings, optional
        Default ``ExperimentSettings()``: everything off, the nominal simulation.
    n_c : int, optional
        Horizon override (``n_c = n_r``).
    backend : str
        QP backend.
    design : ControllerDesign, optional
        A design for the scenario's settings to reuse.
    duration : float, optional
        Run length, s (default: the scenario's).
    fall_angle : float, optional
        Stop with :class:`RobotFell` once ``|theta_p|`` exceeds it (default: never).
    progress : bool
        tqdm progress bar.
    controller_out : list, optional
        If given, the :class:`ExperimentController` used is appended to it (to read its
        :meth:`~ExperimentController.history` after a :class:`RobotFell`).

    Returns
    -------
    SimulationResult
        Row k at ``t_k = k update_period``; ``x`` is the true state, ``u`` the applied
        input; ``settings["experiment"]`` records ``settings``.

    Raises
    ------
    RobotFell
        Only with ``fall_angle``.
    RuntimeError
        If the integration fails (from :func:`cmdlib.simulate.simulate`).
    """
    from cmdlib.controller import DualModeMPC
    from cmdlib.scenarios import get_scenario, scenario_settings
    from cmdlib.simulate import _settings_dict, simulate

    settings = ExperimentSettings() if settings is None else settings
    if not isinstance(settings, ExperimentSettings):
        raise ValueError(f"settings must be an ExperimentSettings, got {type(settings).__name__}")
    sc = get_scenario(scenario)
    cs = scenario_settings(scenario, n_c=n_c)
    if design is None:
        design = _design(cs)
    elif design.settings != cs:
        raise ValueError(f"design was made for other settings than scenario {scenario!r} needs")
    params = settings.plant_params()
    plant = ExperimentPlant(params, settings.friction)
    controller = ExperimentController(DualModeMPC(design, backend=backend), noise=settings.noise,
                                      delay_samples=settings.delay_samples, fall_angle=fall_angle)
    if controller_out is not None:
        controller_out.append(controller)
    result = simulate(
        controller,
        sc.initial_state(),
        sc.make_reference(cs.Ts),
        sc.duration if duration is None else float(duration),
        plant=plant,
        params=params,
        Ts=cs.Ts if settings.update_period is None else settings.update_period,
        reference_Ts=cs.Ts,
        progress=progress,
        name=scenario,
    )
    run_settings = dict(result.settings)
    run_settings["experiment"] = _settings_dict(settings)
    return dataclasses.replace(result, settings=run_settings)


def steady_state_offset(result, axis: str = "x", *, window: float = 0.5) -> float:
    """Mean tracking error ``C x - r`` along ``axis`` over the last ``window`` seconds.

    Parameters
    ----------
    result : SimulationResult
    axis : {"x", "y", "phi"}
    window : float
        Averaging window at the end of the run, s (> 0).

    Returns
    -------
    float
        m (x, y) or rad (phi); negative = short of the reference for a positive step.
    """
    i = {"x": 0, "y": 1, "phi": 2}.get(axis)
    if i is None:
        raise ValueError(f"axis must be 'x', 'y' or 'phi', got {axis!r}")
    window = _check_pos("window", window)
    sel = result.t >= result.t[-1] - window - 1e-12
    return float(np.mean(result.x[sel, i] - result.ref[sel, i]))


def friction_band(friction: Friction, design, params: RobotParams | None = None) -> float:
    """Half-width of the x band in which Coulomb friction can hold the robot against the controller.

    At rest with every other state at its target the controller (13) produces the
    generalised x force ``k_x e`` for a position error ``e``, ``k_x = |H_x K_x|`` (row x of
    ``H(0)``, column x of ``K``); the Coulomb friction can resist at most
    ``F = 4 F_roller / |sin alpha| + T_axle sum_i |H_x,i|`` (module docstring). A robot
    that comes to rest in x stays within ``|e| <= F / k_x``: the steady-state x offset of
    Fig 14 is bounded by this band, which is proportional to the friction.

    Parameters
    ----------
    friction : Friction
    design : ControllerDesign
        For ``K``.
    params : RobotParams, optional
        Plant parameters (Table I).

    Returns
    -------
    float
        m.
    """
    from cmdlib import model

    p = RobotParams() if params is None else params
    H = model.input_map(np.zeros(4), p)
    coulomb = friction.roller_contact_force * float(np.sum(1.0 / np.abs(np.sin(p.alpha))))
    coulomb += friction.axle_coulomb_torque * float(np.sum(np.abs(H[0])))
    return coulomb / abs(float(H[0] @ np.asarray(design.K)[:, 0]))


def comparison_rows(nominal, experiment, *, lag_axis: str | None = None) -> list:
    """Measured figures of a nominal run and an experiment-like run, side by side.

    Parameters
    ----------
    nominal, experiment : SimulationResult
    lag_axis : {"x", "y"}, optional
        Also report :func:`tracking_lag` along this axis (the figure-of-8).

    Returns
    -------
    list of (str, float, float)
        ``(quantity, nominal, experiment)``: max |tau| (N m), longest unbroken input
        saturation (s), output violations ``max |x_i| - limit`` (theta_p, v_x, v_y), the x
        and y offsets over the last 0.5 s (m), the RMS x and y tracking errors (m), failed
        QP solves, and the lag (s) if asked.
    """
    rows = []
    for label, f in (
        ("max |tau| (N m)", lambda r: float(np.max(np.abs(r.u)))),
        ("longest input saturation (s)", lambda r: saturation_time(r)["longest_s"]),
        ("theta_p violation (rad)", lambda r: float(np.max(np.abs(r.x[:, 3]))) - r.settings["output_limits"]["theta_p"]),
        ("v_x violation (m/s)", lambda r: float(np.max(np.abs(r.x[:, 4]))) - r.settings["output_limits"]["v_x"]),
        ("v_y violation (m/s)", lambda r: float(np.max(np.abs(r.x[:, 5]))) - r.settings["output_limits"]["v_y"]),
        ("x offset, last 0.5 s (m)", lambda r: steady_state_offset(r, "x")),
        ("y offset, last 0.5 s (m)", lambda r: steady_state_offset(r, "y")),
        ("RMS x error (m)", lambda r: float(np.sqrt(np.mean((r.x[:, 0] - r.ref[:, 0]) ** 2)))),
        ("RMS y error (m)", lambda r: float(np.sqrt(np.mean((r.x[:, 1] - r.ref[:, 1]) ** 2)))),
        ("failed QP solves", lambda r: float(np.sum(~r.success))),
    ):
        rows.append((label, f(nominal), f(experiment)))
    if lag_axis is not None:
        rows.append((f"{lag_axis} lag behind the reference (s)", tracking_lag(nominal, lag_axis),
                     tracking_lag(experiment, lag_axis)))
    return rows


def rows_to_markdown(rows, headers=("quantity", "simulation", "experiment-like")) -> str:
    """A Markdown table of ``(label, value, value, ...)`` rows (numbers to 4 significant figures).

    Parameters
    ----------
    rows : sequence of tuple
    headers : sequence of str

    Returns
    -------
    str
    """
    fmt = lambda v: f"{v:.4g}" if isinstance(v, (float, np.floating)) else str(v)  # noqa: E731
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def saturation_time(result, *, tol: float = 1e-9) -> dict:
    """How long the input sits on the torque limit (Fig 14: "saturate the input for a large
    number of timesteps").

    Parameters
    ----------
    result : SimulationResult
    tol : float
        A sample is saturated when some ``|tau_i| >= limit - tol``.

    Returns
    -------
    dict
        ``total_s`` (time with some wheel saturated), ``longest_s`` (longest unbroken stretch),
        ``samples`` (number of saturated instants), ``longest_samples``.
    """
    lim = result.settings.get("torque_limit")
    if lim is None:
        raise ValueError("result.settings has no torque_limit")
    sat = np.max(np.abs(result.u), axis=1) >= float(lim) - tol
    longest = run = 0
    for v in sat:
        run = run + 1 if v else 0
        longest = max(longest, run)
    Ts = float(result.settings["Ts"])
    return {"total_s": float(sat.sum() * Ts), "longest_s": float(longest * Ts), "samples": int(sat.sum()),
            "longest_samples": int(longest)}


def tracking_lag(result, axis: str = "y", *, max_lag: float = 1.5, resolution: float = 1e-3) -> float:
    """Time lag of a coordinate behind its reference (the figure-of-8 lag of Figs 10 and 15).

    The delay ``d`` in ``[0, max_lag]`` that minimises the mean squared difference between
    ``p(t)`` and the (linearly interpolated) reference ``r(t - d)`` over the samples with
    ``t >= max_lag``.

    Parameters
    ----------
    result : SimulationResult
    axis : {"x", "y", "phi"}
    max_lag : float
        Largest delay searched, s.
    resolution : float
        Grid step of the search, s.

    Returns
    -------
    float
        Lag, s.
    """
    i = {"x": 0, "y": 1, "phi": 2}.get(axis)
    if i is None:
        raise ValueError(f"axis must be 'x', 'y' or 'phi', got {axis!r}")
    max_lag = _check_pos("max_lag", max_lag)
    t, p, r = result.t, result.x[:, i], result.ref[:, i]
    sel = t >= max_lag
    if sel.sum() < 2:
        raise ValueError(f"the run ({t[-1]:g} s) is too short for max_lag = {max_lag:g} s")
    lags = np.arange(0.0, max_lag + 0.5 * resolution, _check_pos("resolution", resolution))
    cost = [np.mean((p[sel] - np.interp(t[sel] - d, t, r)) ** 2) for d in lags]
    return float(lags[int(np.argmin(cost))])


# ---------------------------------------------------------------------------
# Monte Carlo
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class MonteCarloCase:
    """Settings of one Monte Carlo run (a pure function's argument: frozen and picklable).

    Parameters
    ----------
    scenario : str
        Scenario name (default "step-y", Figs 7/12).
    mismatch_percent : float
        Half-width of the uniform parameter draw (:class:`ParameterMismatch`), percent.
    noise_scale : float
        Multiplier of :data:`PROTOTYPE_NOISE_STD`.
    seed : int
        Seed of both the parameter draw and the noise (independent streams).
    duration : float
        Run length, s.
    friction : Friction or None
        Plant friction (default: the :class:`Friction` defaults).
    delay_samples : int
        Computation delay in loop samples.
    update_period : float or None
        Loop period, s (default 0.01).
    fall_angle : float
        The run "falls" if ``|theta_p|`` ever exceeds this, rad (default 0.6, twice the
        0.3 rad lean limit, well past the 0.4 rad the paper expects to recover from).
    backend : str
        QP backend.
    """

    scenario: str = "step-y"
    mismatch_percent: float = 0.0
    noise_scale: float = 1.0
    seed: int = 0
    duration: float = 6.0
    friction: Friction | None = field(default_factory=Friction)
    delay_samples: int = 1
    update_period: float | None = 0.01
    fall_angle: float = 0.6
    backend: str = "daqp"

    def __post_init__(self):
        from cmdlib.scenarios import get_scenario

        get_scenario(self.scenario)
        object.__setattr__(self, "mismatch_percent", _check_nonneg("mismatch_percent", self.mismatch_percent))
        object.__setattr__(self, "noise_scale", _check_nonneg("noise_scale", self.noise_scale))
        object.__setattr__(self, "seed", _check_seed("seed", self.seed))
        object.__setattr__(self, "duration", _check_pos("duration", self.duration))
        object.__setattr__(self, "fall_angle", _check_pos("fall_angle", self.fall_angle))
        self.experiment_settings()  # validates the rest

    def experiment_settings(self) -> ExperimentSettings:
        """The :class:`ExperimentSettings` of this run.

        Returns
        -------
        ExperimentSettings
        """
        return ExperimentSettings(
            mismatch=ParameterMismatch(percent=self.mismatch_percent, seed=self.seed),
            noise=MeasurementNoise(PROTOTYPE_NOISE_STD, seed=self.seed).scaled(self.noise_scale),
            friction=self.friction,
            delay_samples=self.delay_samples,
            update_period=self.update_period,
        )


@dataclass(frozen=True)
class MonteCarloRunResult:
    """Measured figures of one Monte Carlo run (no wall-clock times, so runs compare exactly).

    Attributes
    ----------
    case : MonteCarloCase
    status : str
        "ok", "fell" (``|theta_p|`` passed ``fall_angle``), "infeasible" (a QP solve failed and
        the safe action was used) or "diverged: <message>" (the integration failed).
    upright : bool
        ``max |theta_p| <= fall_angle`` and the run completed.
    feasible : bool
        Every QP solve succeeded.
    n_failed_solves : int
    max_abs_input : float
        ``max |tau|``, N m.
    max_abs_theta_p : float
        rad.
    output_violation : tuple of 4 float
        ``max |x_i| - limit_i`` for (theta_p, v_x, v_y, phi_dot), positive = violated.
    worst_output_violation : float
        Largest of ``output_violation`` relative to its limit (dimensionless).
    rms_position_error : float
        RMS over the run of ``|(x, y) - (r_x, r_y)|``, m.
    final_position_error : float
        Mean of ``|(x, y) - (r_x, r_y)|`` over the last 0.5 s, m (the steady-state error).
    """

    case: MonteCarloCase
    status: str
    upright: bool
    feasible: bool
    n_failed_solves: int
    max_abs_input: float
    max_abs_theta_p: float
    output_violation: tuple
    worst_output_violation: float
    rms_position_error: float
    final_position_error: float

    @property
    def success(self) -> bool:
        """Stayed upright and feasible."""
        return self.upright and self.feasible


def run_monte_carlo_case(case: MonteCarloCase) -> MonteCarloRunResult:
    """Run one Monte Carlo case (pure: the result depends on ``case`` only).

    The run stops early when ``|theta_p|`` passes ``case.fall_angle`` (status "fell"; its
    figures cover the run up to the fall). The controller's per-step warnings about failed
    solves are silenced during the run (they are counted in ``n_failed_solves``).

    Parameters
    ----------
    case : MonteCarloCase

    Returns
    -------
    MonteCarloRunResult
        A failed integration is a result with status "diverged: ...", not an exception.
    """
    import logging

    from cmdlib.scenarios import scenario_settings

    limits = scenario_settings(case.scenario).limits
    log = logging.getLogger("cmdlib.controller")
    level = log.level
    log.setLevel(logging.ERROR)
    out = []
    try:
        res = run_experiment(case.scenario, case.experiment_settings(), backend=case.backend,
                             duration=case.duration, fall_angle=case.fall_angle, controller_out=out)
        x, u, ref, success, status = res.x, res.u, res.ref, res.success, None
    except RobotFell:
        h = out[0].history()
        x, u, ref, success, status = h["x"], h["u"], None, h["success"], "fell"
    except RuntimeError as exc:
        nan4 = (math.nan,) * 4
        return MonteCarloRunResult(case, f"diverged: {exc}", False, False, -1, math.nan, math.nan, nan4,
                                   math.nan, math.nan, math.nan)
    finally:
        log.setLevel(level)
    lim = {"theta_p": limits.theta_p, "v_x": limits.v_x, "v_y": limits.v_y, "phi_dot": limits.phi_dot}
    viol = tuple(float(np.max(np.abs(x[:, i])) - lim[n]) for n, i in _OUTPUT_STATES)
    rel = max(v / lim[n] for v, (n, _) in zip(viol, _OUTPUT_STATES))
    n_failed = int(np.sum(~np.asarray(success, dtype=bool)))
    th = float(np.max(np.abs(x[:, 3])))
    if ref is None:
        rms = final = math.nan
    else:
        e = np.hypot(x[:, 0] - ref[:, 0], x[:, 1] - ref[:, 1])
        tail = res.t >= res.t[-1] - 0.5 - 1e-12
        rms, final = float(np.sqrt(np.mean(e**2))), float(np.mean(e[tail]))
    if status is None:
        status = "ok" if n_failed == 0 else "infeasible"
    return MonteCarloRunResult(
        case=case, status=status, upright=status != "fell", feasible=n_failed == 0, n_failed_solves=n_failed,
        max_abs_input=float(np.max(np.abs(u))), max_abs_theta_p=th, output_violation=viol,
        worst_output_violation=float(rel), rms_position_error=rms, final_position_error=final,
    )


def monte_carlo_cases(levels: Sequence[float], runs: int, *, noise_scales: Sequence[float] = (1.0,),
                      seed: int = 0, **case_fields) -> tuple:
    """The grid of cases: every mismatch level x noise scale x run.

    Run ``i`` uses seed ``seed + i`` at every level and noise scale (common random numbers:
    the same parameter direction and noise sequence, scaled), so differences between levels
    are not sampling noise.

    Parameters
    ----------
    levels : sequence of float
        Mismatch half-widths, percent.
    runs : int
        Runs per (level, noise scale), >= 1.
    noise_scales : sequence of float
        Multipliers of :data:`PROTOTYPE_NOISE_STD`.
    seed : int
        First seed.
    **case_fields
        Other :class:`MonteCarloCase` fields (scenario, duration, friction, ...).

    Returns
    -------
    tuple of MonteCarloCase
        Ordered by level, then noise scale, then run.
    """
    if isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or runs < 1:
        raise ValueError(f"runs must be an integer >= 1, got {runs!r}")
    seed = _check_seed("seed", seed)
    if not len(levels) or not len(noise_scales):
        raise ValueError(f"levels and noise_scales must be non-empty, got {levels!r}, {noise_scales!r}")
    return tuple(
        MonteCarloCase(mismatch_percent=lev, noise_scale=ns, seed=seed + i, **case_fields)
        for lev in levels for ns in noise_scales for i in range(int(runs))
    )


@dataclass(frozen=True, eq=False)
class MonteCarloStudy:
    """Results of :func:`monte_carlo`, with the per-level table.

    Attributes
    ----------
    results : tuple of MonteCarloRunResult
        In the order of the cases.
    n_computed : int
        Runs computed by this call (the rest came from the cache).
    wall_time_s : float
    executor : str
    """

    results: tuple
    n_computed: int = 0
    wall_time_s: float = 0.0
    executor: str = "serial"

    def table(self) -> list:
        """One row per (mismatch level, noise scale).

        Returns
        -------
        list of dict
            Keys ``mismatch_percent, noise_scale, runs, fraction_ok, fraction_upright,
            fraction_feasible, worst_input`` (N m, over every run that did not diverge),
            ``worst_output_violation`` (relative to the limit, max over the upright runs and the
            states; a fallen run violates by construction), ``worst_violation`` (dict per state,
            max over the upright runs, in the state's unit), ``mean_rms_position_error,
            max_rms_position_error,
            mean_final_position_error`` (m; over the runs that stayed upright; the final error
            is the mean over the last 0.5 s).
        """
        groups = {}
        for r in self.results:
            groups.setdefault((r.case.mismatch_percent, r.case.noise_scale), []).append(r)
        rows = []
        for (lev, ns), rs in sorted(groups.items()):
            ok = [r for r in rs if r.upright]
            fin = [r for r in rs if not r.status.startswith("diverged")]
            rows.append({
                "mismatch_percent": lev,
                "noise_scale": ns,
                "runs": len(rs),
                "fraction_ok": sum(r.success for r in rs) / len(rs),
                "fraction_upright": len(ok) / len(rs),
                "fraction_feasible": sum(r.feasible for r in rs) / len(rs),
                "worst_input": max((r.max_abs_input for r in fin), default=math.nan),
                "worst_output_violation": max((r.worst_output_violation for r in ok), default=math.nan),
                "worst_violation": {n: max((r.output_violation[j] for r in ok), default=math.nan)
                                    for j, (n, _) in enumerate(_OUTPUT_STATES)},
                "mean_rms_position_error": float(np.mean([r.rms_position_error for r in ok])) if ok else math.nan,
                "max_rms_position_error": max((r.rms_position_error for r in ok), default=math.nan),
                "mean_final_position_error": float(np.mean([r.final_position_error for r in ok])) if ok else math.nan,
            })
        return rows

    def to_markdown(self) -> str:
        """:meth:`table` as a Markdown table.

        Returns
        -------
        str
        """
        head = ("| mismatch (%) | noise x | runs | upright & feasible | upright | feasible | worst abs(tau) (N m) "
                "| worst violation / limit | theta_p viol. (rad) | v_y viol. (m/s) | RMS pos. error (m) "
                "| final pos. error (m) |")
        lines = [head, "|" + "---|" * (head.count("|") - 1)]
        for r in self.table():
            lines.append(
                f"| {r['mismatch_percent']:g} | {r['noise_scale']:g} | {r['runs']} | {r['fraction_ok']:.2f} "
                f"| {r['fraction_upright']:.2f} | {r['fraction_feasible']:.2f} | {r['worst_input']:.4f} "
                f"| {r['worst_output_violation']:.3f} | {r['worst_violation']['theta_p']:+.4f} "
                f"| {r['worst_violation']['v_y']:+.4f} | {r['mean_rms_position_error']:.4f} "
                f"| {r['mean_final_position_error']:.4f} |"
            )
        return "\n".join(lines)

    def to_json(self) -> dict:
        """JSON-able summary: the table and every run's figures.

        Returns
        -------
        dict
        """
        from cmdlib.simulate import _jsonable, _settings_dict

        runs = []
        for r in self.results:
            d = {f.name: getattr(r, f.name) for f in dataclasses.fields(r) if f.name != "case"}
            d["case"] = _settings_dict(r.case)
            runs.append(d)
        return _jsonable({"table": self.table(), "runs": runs, "n_computed": self.n_computed,
                          "wall_time_s": self.wall_time_s, "executor": self.executor})


def _cache_version() -> str:
    from cmdlib import cache, controller, model, params, qp, scenarios, sets, simulate

    return cache.source_version(sys.modules[__name__], simulate, controller, model, params, qp, sets, scenarios)


def monte_carlo(levels: Sequence[float] = (0.0, 10.0, 20.0), runs: int = 8, *,
                noise_scales: Sequence[float] = (1.0,), seed: int = 0, executor=None,
                max_workers: int | None = None, progress: bool = True, cache: bool = True,
                refresh: bool = False, cache_root=None, **case_fields) -> MonteCarloStudy:
    """Seeded Monte Carlo over parameter mismatch and noise (cached, parallel).

    Parameters
    ----------
    levels : sequence of float
        Mismatch half-widths, percent.
    runs : int
        Runs per level and noise scale.
    noise_scales : sequence of float
        Multipliers of :data:`PROTOTYPE_NOISE_STD`.
    seed : int
        First seed (see :func:`monte_carlo_cases`).
    executor : concurrent.futures.Executor, optional
        Any executor (or ``dask.distributed.Client``); default a local process pool.
    max_workers : int, optional
        Workers of the default pool (1: serial).
    progress : bool
        tqdm progress bar.
    cache : bool
        Cache every run under ``data/cache/montecarlo`` (keyed by its case and the source of
        the modules involved).
    refresh : bool
        Recompute cached runs.
    cache_root : path-like, optional
        Cache root (default :func:`cmdlib.cache.cache_root`).
    **case_fields
        Other :class:`MonteCarloCase` fields (scenario, duration, friction, ...).

    Returns
    -------
    MonteCarloStudy
    """
    from cmdlib.sweep import run_sweep

    cases = monte_carlo_cases(levels, runs, noise_scales=noise_scales, seed=seed, **case_fields)
    sweep = run_sweep(run_monte_carlo_case, cases, executor=executor, max_workers=max_workers, progress=progress,
                      cache_namespace="montecarlo" if cache else None,
                      version=_cache_version() if cache else None, refresh=refresh, cache_root=cache_root,
                      desc="monte carlo")
    return MonteCarloStudy(results=tuple(sweep.values), n_computed=sweep.n_computed,
                           wall_time_s=sweep.wall_time_s, executor=sweep.executor)


# ---------------------------------------------------------------------------
# Plots
# ---------------------------------------------------------------------------
#: Panels of the paper's experimental figures, in reading order (row by row, two columns),
#: as laid out by the author's figure scripts (``REFERENCE_SETTINGS.md``): Fig 12 as Fig 7;
#: Fig 13 only torques, y, theta_p and v_y; Figs 14-15 both positions and both velocities.
FIGURE_PANELS = {
    12: ("tau", "c0", "c_inf", "J", "y", "theta_p", "v_y", "t_exec"),
    13: ("tau", "y", "theta_p", "v_y"),
    14: ("tau", "c0", "c_inf", "J", "x", "y", "v_x", "v_y", "theta_p", "t_exec"),
    15: ("tau", "c0", "c_inf", "J", "x", "y", "v_x", "v_y", "theta_p", "t_exec"),
}
#: Scenario of each experimental figure.
FIGURE_SCENARIOS = {12: "step-y", 13: "disturbance-vy", 14: "step-x", 15: "figure8"}

_PANEL_STATE = {"x": 0, "y": 1, "theta_p": 3, "v_x": 4, "v_y": 5}
_PANEL_LABEL = {
    "tau": r"$\tau$ (N m)", "c0": r"$c_0$ (N m)", "c_inf": r"$c_\infty$ (N m)", "J": r"$J$",
    "x": r"$x$ (m)", "y": r"$y$ (m)", "theta_p": r"$\theta_p$ (rad)", "v_x": r"$v_x$ (m/s)",
    "v_y": r"$v_y$ (m/s)",
}


def plot_figure_panels(result, figure: int, *, axes=None):
    """One run in the panel layout of the paper's Fig 12, 13, 14 or 15 (:data:`FIGURE_PANELS`).

    Trajectories solid, references dashed, constraints dot-dashed (the conventions of
    :mod:`cmdlib.plots`); the four wheels differ in colour and line style.

    Parameters
    ----------
    result : SimulationResult
    figure : {12, 13, 14, 15}
    axes : sequence of Axes, optional
        One per panel of ``FIGURE_PANELS[figure]``; a new two-column figure if omitted.

    Returns
    -------
    cmdlib.plots.Drawn
        ``axes``/``artists`` keyed by panel name.
    """
    import matplotlib.pyplot as plt

    from cmdlib import plots

    if figure not in FIGURE_PANELS:
        raise ValueError(f"figure must be one of {sorted(FIGURE_PANELS)}, got {figure!r}")
    names = FIGURE_PANELS[figure]
    nrows = len(names) // 2
    if axes is None:
        fig, grid = plt.subplots(nrows, 2, sharex=True, figsize=(7.2, 1.8 * nrows))
        axes = grid.ravel()
    axes = list(np.ravel(np.asarray(axes, dtype=object)))
    if len(axes) != len(names):
        raise ValueError(f"axes must hold {len(names)} Axes ({', '.join(names)}), got {len(axes)}")
    ax = dict(zip(names, axes))
    t = result.t
    limits = result.settings.get("output_limits") or {}
    art = {}

    def limit_lines(a, lim):
        return [] if lim is None else [a.axhline(lim, **plots.CONSTRAINT), a.axhline(-lim, **plots.CONSTRAINT)]

    for name in names:
        a = ax[name]
        if name == "t_exec":
            art[name] = plots.plot_exec_time(result, ax=a).artists["t_exec"]
            continue
        if name in ("tau", "c0", "c_inf"):
            Y = {"tau": result.u, "c0": result.c0, "c_inf": result.c_inf}[name]
            sub = {"tau": r"\tau_{%d}", "c0": r"c_{0,%d}", "c_inf": r"c_{\infty,%d}"}[name]
            art[name] = [a.plot(t, Y[:, j], drawstyle="steps-post", label=f"${sub % (j + 1)}$", **plots.SERIES[j])[0]
                         for j in range(4)]
            if name == "tau":
                art[name] += limit_lines(a, result.settings.get("torque_limit"))
                a.legend(ncol=2, loc="best")
        elif name == "J":
            art[name] = [a.plot(t, result.J, **plots.SERIES[0])[0]]
        else:
            i = _PANEL_STATE[name]
            art[name] = [a.plot(t, result.x[:, i], **plots.SERIES[0])[0]]
            if i < 3:
                art[name].append(a.plot(t, result.ref[:, i], drawstyle="steps-post", **plots.REFERENCE)[0])
            else:
                art[name] += limit_lines(a, limits.get(name))
        a.set_ylabel(_PANEL_LABEL[name])
    for a in axes[-2:]:
        a.set_xlabel("t (s)")
    return plots.Drawn(axes[0].figure, ax, art)


def plot_beside(nominal, experiment, figure: int, *, labels=("simulation (Section IV)", "experiment-like plant")):
    """A nominal run and an experiment-like run side by side in the layout of ``figure``.

    Two blocks of :func:`plot_figure_panels`, left ``nominal`` and right ``experiment``, with
    the y-limits of each panel shared between the blocks so they compare by eye
    (except the wall-clock t_exec panel).

    Parameters
    ----------
    nominal, experiment : SimulationResult
    figure : {12, 13, 14, 15}
    labels : (str, str)
        Block headings.

    Returns
    -------
    tuple of cmdlib.plots.Drawn
        ``(left, right)``.
    """
    import matplotlib.pyplot as plt

    if figure not in FIGURE_PANELS:
        raise ValueError(f"figure must be one of {sorted(FIGURE_PANELS)}, got {figure!r}")
    nrows = len(FIGURE_PANELS[figure]) // 2
    fig = plt.figure(figsize=(12.0, 1.7 * nrows + 0.5))
    drawn = []
    for sf, res, lab in zip(fig.subfigures(1, 2, wspace=0.02), (nominal, experiment), labels):
        grid = sf.subplots(nrows, 2, sharex=True)
        drawn.append(plot_figure_panels(res, figure, axes=grid.ravel()))
        sf.suptitle(lab, fontsize=9)
    for name, a in drawn[0].axes.items():
        if name == "t_exec":  # wall-clock times of two different runs: not shared
            continue
        b = drawn[1].axes[name]
        lo = min(a.get_ylim()[0], b.get_ylim()[0])
        hi = max(a.get_ylim()[1], b.get_ylim()[1])
        a.set_ylim(lo, hi)
        b.set_ylim(lo, hi)
    return tuple(drawn)


def plot_monte_carlo(study: MonteCarloStudy, *, axes=None):
    """Robustness against mismatch level: success fraction, worst input, worst violation,
    tracking error; one line per noise scale.

    Parameters
    ----------
    study : MonteCarloStudy
    axes : sequence of 4 Axes, optional

    Returns
    -------
    cmdlib.plots.Drawn
        Panels "fraction_ok", "worst_input" (with the torque limit dot-dashed),
        "worst_output_violation", "mean_final_position_error" (mean over the upright runs of
        the error over the last 0.5 s).
    """
    import matplotlib.pyplot as plt

    from cmdlib import plots
    from cmdlib.scenarios import scenario_settings

    names = ("fraction_ok", "worst_input", "worst_output_violation", "mean_final_position_error")
    ylabels = ("upright and feasible (fraction)", r"worst $|\tau|$ (N m)", "worst output violation / limit",
               "final position error (m)")
    if axes is None:
        fig, grid = plt.subplots(2, 2, figsize=(7.2, 4.8), sharex=True)
        axes = grid.ravel()
    axes = list(np.ravel(np.asarray(axes, dtype=object)))
    if len(axes) != 4:
        raise ValueError(f"axes must hold 4 Axes, got {len(axes)}")
    rows = study.table()
    scales = sorted({r["noise_scale"] for r in rows})
    art = {n: [] for n in names}
    for j, ns in enumerate(scales):
        sel = [r for r in rows if r["noise_scale"] == ns]
        lev = [r["mismatch_percent"] for r in sel]
        for ax, n in zip(axes, names):
            art[n] += ax.plot(lev, [r[n] for r in sel], marker="o", label=f"noise x {ns:g}",
                              **plots.SERIES[j % len(plots.SERIES)])
    for ax, n, lab in zip(axes, names, ylabels):
        ax.set_ylabel(lab)
    for ax in axes[2:]:
        ax.set_xlabel("parameter mismatch (+- %)")
    axes[0].set_ylim(-0.05, 1.05)
    torque = {scenario_settings(r.case.scenario).limits.torque for r in study.results}
    for lim in torque:
        art["worst_input"].append(axes[1].axhline(lim, **plots.CONSTRAINT))
    axes[1].set_ylim(0.0, 1.2 * max(torque, default=0.1))
    axes[0].legend(loc="lower left")
    return plots.Drawn(axes[0].figure, dict(zip(names, axes)), art)


# ---------------------------------------------------------------------------
# Command line: python -m cmdlib montecarlo
# ---------------------------------------------------------------------------
def add_montecarlo_arguments(parser) -> None:
    """Declare the options of ``python -m cmdlib montecarlo``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
    """
    from cmdlib.cli import positive_int
    from cmdlib.scenarios import SCENARIOS

    parser.add_argument("--runs", type=positive_int, default=20, metavar="N", help="runs per level (default 20)")
    parser.add_argument("--levels", type=float, nargs="+", default=[0.0, 10.0, 20.0, 30.0, 40.0], metavar="PCT",
                        help="parameter mismatch half-widths in percent (default 0 10 20 30 40)")
    parser.add_argument("--noise-scales", type=float, nargs="+", default=[1.0], metavar="K",
                        help="multipliers of the default measurement noise (default 1)")
    parser.add_argument("--scenario", default="step-y", choices=tuple(SCENARIOS), help="scenario (default step-y)")
    parser.add_argument("--duration", type=float, default=6.0, help="run length in s (default 6)")
    parser.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    parser.add_argument("--workers", type=positive_int, default=None, help="worker processes (default: all cores)")
    parser.add_argument("--refresh", action="store_true", help="recompute cached runs")
    parser.add_argument("--no-cache", action="store_true", help="do not read or write the cache")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE", help="write the table and every run as JSON")


def run_montecarlo_cli(args) -> int:
    """Runner of ``python -m cmdlib montecarlo``: print the table, optionally write JSON.

    Parameters
    ----------
    args : argparse.Namespace

    Returns
    -------
    int
        0 (1 if a run exceeded the torque limit by more than 1e-9 N m).
    """
    from cmdlib.cli import CLIError

    if any(not (0 <= lev < 100) for lev in args.levels):
        raise CLIError(f"--levels must be percentages in [0, 100), got {args.levels}")
    if any(ns < 0 for ns in args.noise_scales):
        raise CLIError(f"--noise-scales must be >= 0, got {args.noise_scales}")
    if not (args.duration > 0):
        raise CLIError(f"--duration must be > 0, got {args.duration}")
    if args.seed < 0:
        raise CLIError(f"--seed must be >= 0, got {args.seed}")
    study = monte_carlo(args.levels, args.runs, noise_scales=args.noise_scales, seed=args.seed,
                        max_workers=args.workers, progress=not args.no_progress, cache=not args.no_cache,
                        refresh=args.refresh, scenario=args.scenario, duration=args.duration)
    print(study.to_markdown())
    print(f"{len(study.results)} runs ({study.n_computed} computed, the rest cached) in {study.wall_time_s:.1f} s "
          f"on {study.executor}")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        with open(args.json, "w") as fh:
            json.dump(study.to_json(), fh, indent=1, allow_nan=False)
            fh.write("\n")
        print(f"wrote {args.json}")
    from cmdlib.scenarios import scenario_settings

    limit = scenario_settings(args.scenario).limits.torque
    worst = max((r.max_abs_input for r in study.results if math.isfinite(r.max_abs_input)), default=0.0)
    if worst > limit + 1e-9:
        print(f"cmdlib montecarlo: error: torque limit exceeded by {worst - limit:.3g} N m", file=sys.stderr)
        return 1
    return 0


#: The Monte Carlo configuration shown in the Section V chapter (kept small for the book build).
BOOK_MONTE_CARLO = {"levels": (0.0, 20.0, 40.0), "runs": 4, "noise_scales": (1.0, 3.0), "duration": 6.0}


def rebuild_cache(*, max_workers: int | None = None, progress: bool = True, refresh: bool = True) -> dict:
    """Recompute the cached Monte Carlo of the Section V chapter (``python -m cmdlib cache rebuild``).

    Parameters
    ----------
    max_workers : int, optional
        Worker processes (default: all cores).
    progress : bool
        Show a progress bar.
    refresh : bool
        Overwrite existing results (True) or only fill in missing ones (False).

    Returns
    -------
    dict
        Number of runs and the wall-clock time.
    """
    import time

    t0 = time.perf_counter()
    study = monte_carlo(**BOOK_MONTE_CARLO, max_workers=max_workers, progress=progress, refresh=refresh)
    return {"monte_carlo_runs": len(study.results), "computed": study.n_computed,
            "time_s": time.perf_counter() - t0}

