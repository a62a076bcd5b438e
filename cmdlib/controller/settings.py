r"""Settings of the dual-mode MPC of Section III: :class:`Limits`, :class:`ControllerSettings`.

Both are immutable, validated values (a bad field raises :class:`ValueError` naming it); make
variants with :func:`dataclasses.replace`.  The defaults and the presets
(:func:`paper_settings`, :func:`fig5_settings`, :func:`fig6_settings`) are read from
:mod:`cmdlib.paper` (:data:`~cmdlib.paper.SIMULATION`, :data:`~cmdlib.paper.FIG5`,
:data:`~cmdlib.paper.FIG6`); no paper number is typed here.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, ClassVar

import numpy as np

from cmdlib.controller.layout import CMD_LAYOUT, TWIP_LAYOUT, ModelLayout
from cmdlib.model import OUTPUT_NAMES, STATE_NAMES
from cmdlib.paper import FIG5, FIG6, SIMULATION
from cmdlib.sets import DEFAULT_EPS

__all__ = ["SLACK_SCHEMES", "MAX_N_C", "R_MIN_RELATIVE_EIGENVALUE", "Limits", "ControllerSettings",
           "paper_settings", "fig5_settings", "fig6_settings", "settings_rows", "TWIP_COUNTERPART",
           "TwipLimits", "TwipSettings", "twip_settings"]

#: Slack schemes of Section III-G.
SLACK_SCHEMES = ("shared", "individual", "none")
#: Largest control horizon accepted (the QP has 4 n_c perturbation variables and the MAS grows
#: with n_c; the paper uses at most 28).
MAX_N_C = 200
#: Smallest eigenvalue of R accepted, relative to max(largest eigenvalue of R, largest Q): below
#: it the Riccati equation of (13) is numerically singular (``control.dlqr`` warns of an
#: ill-conditioned matrix from R = 1e-16 I_4 with the paper's Q and fails from about 1e-30).
R_MIN_RELATIVE_EIGENVALUE = 1e-12

_NUMBER = (int, float, np.floating, np.integer)


def _float_tuple(name: str, value: Any, length: int) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a sequence of {length} numbers, got {value!r}") from exc
    if arr.ndim != 1 or arr.shape[0] != length:
        raise ValueError(f"{name} must have length {length}, got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return tuple(float(v) for v in arr)


def _int_tuple(name: str, value: Any, length: int) -> tuple[int, ...]:
    try:
        items = tuple(value)
    except TypeError as exc:
        raise ValueError(f"{name} must be a sequence of {length} integers, got {value!r}") from exc
    if len(items) != length:
        raise ValueError(f"{name} must have length {length}, got {value!r}")
    out = []
    for v in items:
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise ValueError(f"{name} must contain integers, got {value!r}")
        out.append(int(v))
    return tuple(out)


def _is_number(value: Any) -> bool:
    return isinstance(value, _NUMBER) and not isinstance(value, bool)


def _positive_number(name: str, value: Any) -> float:
    """``value`` as a float if it is a finite number > 0, else a ValueError naming ``name``."""
    if not _is_number(value):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return float(value)


def _check_n_c(n_c: Any) -> int:
    """Validated control horizon, ``1 <= n_c <= MAX_N_C``."""
    if isinstance(n_c, bool) or not isinstance(n_c, (int, np.integer)):
        raise ValueError(f"n_c must be an integer, got {n_c!r}")
    if n_c < 1:
        raise ValueError(f"n_c must be >= 1, got {n_c!r}")
    if n_c > MAX_N_C:
        raise ValueError(f"n_c must be <= {MAX_N_C}, got {n_c!r}")
    return int(n_c)


def _weight_matrix_R(R: Any, Q: tuple[float, ...], n_u: int) -> tuple[tuple[float, ...], ...]:
    """R as a validated n_u x n_u nested tuple (scalar, diagonal or full symmetric positive definite)."""
    R_arr = np.asarray(R, dtype=float) if not isinstance(R, str) else None
    if R_arr is None or R_arr.ndim > 2:
        raise ValueError(f"R must be a scalar, {n_u} diagonal values or a {n_u}x{n_u} matrix, got {R!r}")
    if R_arr.ndim == 0:
        R_arr = float(R_arr) * np.eye(n_u)
    elif R_arr.ndim == 1:
        if R_arr.shape != (n_u,):
            raise ValueError(f"R diagonal must have length {n_u}, got {R!r}")
        R_arr = np.diag(R_arr)
    elif R_arr.shape != (n_u, n_u):
        raise ValueError(f"R must be {n_u}x{n_u}, got shape {R_arr.shape}")
    if not np.all(np.isfinite(R_arr)):
        raise ValueError(f"R must be finite, got {R!r}")
    if not np.allclose(R_arr, R_arr.T, rtol=0, atol=1e-12 * max(1.0, np.abs(R_arr).max())):
        raise ValueError(f"R must be symmetric, got {R!r}")
    eig = np.linalg.eigvalsh(R_arr)
    if eig.min() <= 0:
        raise ValueError(f"R must be positive definite, got {R!r}")
    scale = max(float(eig.max()), max(Q))
    if eig.min() < R_MIN_RELATIVE_EIGENVALUE * scale:
        raise ValueError(
            f"R is too ill-conditioned for the LQR gain (13): smallest eigenvalue {eig.min():.3g} < "
            f"{R_MIN_RELATIVE_EIGENVALUE:g} x max(largest eigenvalue of R, largest Q) = "
            f"{R_MIN_RELATIVE_EIGENVALUE * scale:.3g}, got {R!r}")
    return tuple(tuple(float(v) for v in row) for row in R_arr)


@dataclass(frozen=True)
class Limits:
    """Constraint limits of Section III-F (37), all symmetric about zero.

    ``torque`` is the wheel torque limit :math:`\\bar\\tau` (N m), a hard constraint on each of the
    four inputs; ``theta_p``, ``v_x``, ``v_y``, ``phi_dot`` the soft output limits on the lean angle
    (rad), body velocities (m/s) and yaw rate (rad/s).  Defaults from :data:`cmdlib.paper.SIMULATION`.
    """

    torque: float = SIMULATION["torque"]
    theta_p: float = SIMULATION["theta_p"]
    v_x: float = SIMULATION["v_x"]
    v_y: float = SIMULATION["v_y"]
    phi_dot: float = SIMULATION["phi_dot"]

    def __post_init__(self) -> None:
        _check_limits(self)

    @property
    def output_vector(self) -> np.ndarray:
        """(4,) ndarray: output limits in the order of :data:`OUTPUT_NAMES`."""
        return np.array([self.theta_p, self.v_x, self.v_y, self.phi_dot])

    def output_limits(self, names: tuple) -> np.ndarray:
        """The limits of the outputs ``names`` (fields of this value), in that order."""
        return _output_limits(self, names)


def _check_limits(limits) -> None:
    """Every field of a limits value a finite number > 0, stored as float (ValueError naming it)."""
    for f in dataclasses.fields(limits):
        value = getattr(limits, f.name)
        if not _is_number(value):
            raise ValueError(f"limits.{f.name} must be a number, got {value!r}")
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"limits.{f.name} must be finite and > 0, got {value!r}")
        object.__setattr__(limits, f.name, float(value))


def _output_limits(limits, names: tuple) -> np.ndarray:
    missing = [n for n in names if n not in {f.name for f in dataclasses.fields(limits)}]
    if missing:
        raise ValueError(f"limits {type(limits).__name__} has no limit for the outputs {missing}")
    return np.array([getattr(limits, n) for n in names])


@dataclass(frozen=True)
class ControllerSettings:
    """Immutable, validated settings of the dual-mode MPC (Section III).

    Make variants with :func:`dataclasses.replace`.  Defaults are the settings of the
    simulation figures (:data:`cmdlib.paper.SIMULATION`), sized for the CMD
    (:attr:`model_layout`); :class:`TwipSettings` sizes them for the two-wheeled pendulum.

    Parameters
    ----------
    Ts : float
        Sampling period (s), Section III-E.
    n_c : int
        Control horizon: number of free perturbation blocks (13),
        ``1 <= n_c <=`` :data:`MAX_N_C`.
    n_r : int or None
        Preview horizon (18): the preview vector holds ``n_r + 1`` references.
        ``None`` (stored as such) means ``n_r = n_c``, the paper's choice; the
        value in force is :attr:`n_preview`.
    Q : sequence of 8 floats
        Diagonal of the state weight of (21), >= 0.
    R : float, 4 floats or 4x4 nested sequence
        Input weight of (21): a scalar times :math:`I_4`, a diagonal or a symmetric positive
        definite matrix (stored 4x4), smallest eigenvalue at least
        :data:`R_MIN_RELATIVE_EIGENVALUE` times max(largest of R, largest Q).
    limits : Limits
        Constraint limits (37).
    slack : {"shared", "individual", "none"}
        Slack scheme of III-G: individual slacks for the first ``n_i`` steps of each output
        and one shared slack for the rest; one slack per output row; or hard output rows.
    n_i : 4 ints
        Individual-slack horizon per output (theta_p, v_x, v_y, phi_dot),
        ``0 <= n_i <= n_c``.
    slack_weights_initial, slack_weights_shared : 4 floats
        Diagonal of :math:`S_s` (36) for the individual slacks of the first ``n_i`` steps and
        for the shared slack, per output (in the "individual" scheme: rows of steps ``<= n_i``
        and later rows).
    c_inf_weight : float
        :math:`W` of (36), > 0 (:math:`S_{c_\\infty}` is a per-step cost, so 500 reproduces the
        author's 1e-12).
    use_c_inf : bool
        Include the constant perturbation :math:`c_\\infty` (III-D).
    mas_tol : float
        Tolerance of the MAS LPs (redundancy and termination tests).
    mas_eps : float
        Gilbert-Tan tightening of the MAS's steady-state rows,
        :math:`G \\Psi_\\infty Z \\le (1 - \\epsilon) f` (finite determination with the
        marginally stable model), ``0 < mas_eps < 1``.
    output_start : {0, 1}
        First predicted step with the soft output rows of (37): 0 applies them to the current
        state as (37) does (the first individual slack only absorbs an existing violation); 1
        starts at :math:`x_{k+1}` (compared in the Section III chapter).
    """

    #: The model the settings are sized for (Q has ``n_x`` entries, R is ``n_u x n_u``, ``n_i`` and
    #: the slack weights have one entry per output); not a field.
    model_layout: ClassVar[ModelLayout] = CMD_LAYOUT
    #: The class of :attr:`limits` (its fields name the outputs); not a field.
    limits_type: ClassVar[type] = Limits

    Ts: float = SIMULATION["Ts"]
    n_c: int = SIMULATION["n_c"]
    n_r: int | None = None
    Q: tuple[float, ...] = SIMULATION["Q"]
    R: Any = SIMULATION["R"]
    limits: Limits = field(default_factory=Limits)
    slack: str = "shared"
    n_i: tuple[int, ...] = SIMULATION["n_i"]
    slack_weights_initial: tuple[float, ...] = SIMULATION["slack_weights_initial"]
    slack_weights_shared: tuple[float, ...] = SIMULATION["slack_weights_shared"]
    c_inf_weight: float = SIMULATION["c_inf_weight"]
    use_c_inf: bool = True
    mas_tol: float = SIMULATION["mas_tol"]
    mas_eps: float = DEFAULT_EPS
    output_start: int = 0

    def __post_init__(self) -> None:
        setv = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731

        setv("Ts", _positive_number("Ts", self.Ts))
        setv("n_c", _check_n_c(self.n_c))
        if self.n_r is not None:
            if isinstance(self.n_r, bool) or not isinstance(self.n_r, (int, np.integer)):
                raise ValueError(f"n_r must be an integer or None, got {self.n_r!r}")
            if self.n_r < 0:
                raise ValueError(f"n_r must be >= 0, got {self.n_r!r}")
            setv("n_r", int(self.n_r))

        lay = self.model_layout
        output_names = lay.output_names
        Q = _float_tuple("Q", self.Q, lay.n_x)
        if min(Q) < 0:
            raise ValueError(f"Q must be positive semi-definite (diagonal >= 0), got {Q!r}")
        setv("Q", Q)
        setv("R", _weight_matrix_R(self.R, Q, lay.n_u))

        if not isinstance(self.limits, self.limits_type):
            raise ValueError(f"limits must be a {self.limits_type.__name__} instance, got {self.limits!r}")
        if self.slack not in SLACK_SCHEMES:
            raise ValueError(f"slack must be one of {SLACK_SCHEMES}, got {self.slack!r}")
        n_i = _int_tuple("n_i", self.n_i, len(output_names))
        for name, v in zip(output_names, n_i):
            if v < 0 or v > self.n_c:
                raise ValueError(f"n_i must satisfy 0 <= n_i <= n_c = {self.n_c}, got n_i[{name}] = {v}")
        setv("n_i", n_i)
        for name in ("slack_weights_initial", "slack_weights_shared"):
            w = _float_tuple(name, getattr(self, name), len(output_names))
            if min(w) <= 0:
                raise ValueError(f"{name} must be > 0, got {w!r}")
            setv(name, w)

        for name in ("c_inf_weight", "mas_tol"):
            setv(name, _positive_number(name, getattr(self, name)))
        if not _is_number(self.mas_eps):
            raise ValueError(f"mas_eps must be a number, got {self.mas_eps!r}")
        if not 0 < self.mas_eps < 1:
            raise ValueError(f"mas_eps must satisfy 0 < mas_eps < 1, got {self.mas_eps!r}")
        setv("mas_eps", float(self.mas_eps))
        if self.output_start not in (0, 1) or isinstance(self.output_start, bool):
            raise ValueError(f"output_start must be 0 or 1, got {self.output_start!r}")
        setv("output_start", int(self.output_start))
        if not isinstance(self.use_c_inf, (bool, np.bool_)):
            raise ValueError(f"use_c_inf must be a bool, got {self.use_c_inf!r}")
        setv("use_c_inf", bool(self.use_c_inf))

    @property
    def n_preview(self) -> int:
        """The preview horizon n_r in force: ``n_r``, or ``n_c`` when ``n_r`` is None.

        ``n_r = None`` is stored as given, so ``dataclasses.replace(s, n_c=28)``
        previews 28 steps too.
        """
        return self.n_c if self.n_r is None else self.n_r

    @property
    def Q_matrix(self) -> np.ndarray:
        """(n_x, n_x) ndarray, (8, 8) for the CMD: the state weight Q of (21)."""
        return np.diag(self.Q)

    @property
    def R_matrix(self) -> np.ndarray:
        """(n_u, n_u) ndarray, (4, 4) for the CMD: the input weight R of (21)."""
        return np.array(self.R, dtype=float)


def paper_settings() -> ControllerSettings:
    """Settings of the simulation figures (Figs 7-11 at n_c = 10, :data:`cmdlib.paper.SIMULATION`).

    T_s = 0.035 s, n_c = n_r = 10, Q = diag(1, 1, 1, 0, 0, 0, 0, 0.01), R = 0.2 I_4, shared
    slacks with n_i = (3, 1, 3, 1), W = 500.

    Examples
    --------
    >>> import dataclasses
    >>> from cmdlib.controller import paper_settings
    >>> s = paper_settings()
    >>> s.Ts, s.n_c, s.n_preview, s.limits.torque
    (0.035, 10, 10, 0.1)
    >>> dataclasses.replace(s, n_c=28).n_preview              # n_r = None follows n_c
    28
    >>> dataclasses.replace(s, n_c=0)
    Traceback (most recent call last):
    ...
    ValueError: n_c must be >= 1, got 0
    """
    return ControllerSettings()


def _figure_settings(n_c: int, weights: Any) -> ControllerSettings:
    n_c = _check_n_c(n_c)
    return ControllerSettings(n_c=n_c, Q=weights["Q"], R=weights["R"],
                              n_i=tuple(min(v, n_c) for v in SIMULATION["n_i"]))


def fig5_settings(n_c: int) -> ControllerSettings:
    """Settings of Fig. 5: Q = diag(1, 1, 1, 0, 0, 0, 0, 0), R = 0.1 I_4 (Section III-E).

    Q and R of :data:`cmdlib.paper.FIG5`, ``n_i`` capped at the control horizon ``n_c`` (the
    figure's are :data:`cmdlib.paper.FIGURE_N_C`), the rest default.
    """
    return _figure_settings(n_c, FIG5)


def fig6_settings(n_c: int) -> ControllerSettings:
    """Settings of Fig. 6: Q = diag(1, 1, 1, 0, 0, 0, 0, 0.01), R = 0.2 I_4 (Section III-H).

    Q and R of :data:`cmdlib.paper.FIG6`, ``n_i`` capped at ``n_c``, the rest default.
    """
    return _figure_settings(n_c, FIG6)


#: The CMD state each state of the TWIP's controllable subsystem corresponds to (its forward speed
#: ``v`` along ``b_y`` is the CMD's ``v_y``): the TWIP's default weights and limits are the
#: CMD's of :data:`cmdlib.paper.SIMULATION` restricted to these states.
TWIP_COUNTERPART = MappingProxyType({"y": "y", "phi": "phi", "theta_p": "theta_p", "v": "v_y",
                                     "phi_dot": "phi_dot", "theta_p_dot": "theta_p_dot"})
_TWIP_STATES = [STATE_NAMES.index(TWIP_COUNTERPART[n]) for n in TWIP_LAYOUT.controller_state_names]
_TWIP_OUTPUTS = [OUTPUT_NAMES.index(TWIP_COUNTERPART[n]) for n in TWIP_LAYOUT.output_names]


def _restricted(values: tuple, indices: list) -> tuple:
    return tuple(values[i] for i in indices)


@dataclass(frozen=True)
class TwipLimits:
    """Constraint limits (37) of the two-wheeled pendulum (:mod:`cmdlib.model.twip`), symmetric about zero.

    ``torque`` is the wheel torque limit (N m), hard, on each of the two wheels; ``theta_p``, ``v``,
    ``phi_dot`` the soft limits on the lean (rad), the forward speed (m/s) and the yaw rate (rad/s).
    Defaults: the CMD's of :data:`cmdlib.paper.SIMULATION` (``v`` that of ``v_y``).
    """

    torque: float = SIMULATION["torque"]
    theta_p: float = SIMULATION["theta_p"]
    v: float = SIMULATION[TWIP_COUNTERPART["v"]]
    phi_dot: float = SIMULATION["phi_dot"]

    def __post_init__(self) -> None:
        _check_limits(self)

    def output_limits(self, names: tuple) -> np.ndarray:
        """The limits of the outputs ``names`` (fields of this value), in that order."""
        return _output_limits(self, names)


@dataclass(frozen=True)
class TwipSettings(ControllerSettings):
    """:class:`ControllerSettings` of the TWIP's controllable subsystem (:data:`cmdlib.controller.layout.TWIP_LAYOUT`).

    The fields and their meaning are those of :class:`ControllerSettings`, sized for the
    subsystem: ``Q`` has six entries (``y, phi, theta_p, v, phi_dot, theta_p_dot``), ``R`` is
    2 x 2, ``n_i`` and the slack weights have one entry per output ``(theta_p, v, phi_dot)``,
    ``limits`` is a :class:`TwipLimits`.  Defaults: the paper's simulation settings restricted
    to the states the pendulum shares with the CMD (:data:`TWIP_COUNTERPART`):
    ``Q = diag(1, 1, 0, 0, 0, 0.01)``, ``R = 0.2 I_2``, ``n_i = (3, 3, 1)``.
    """

    model_layout: ClassVar[ModelLayout] = TWIP_LAYOUT
    limits_type: ClassVar[type] = TwipLimits

    Q: tuple[float, ...] = _restricted(SIMULATION["Q"], _TWIP_STATES)
    limits: TwipLimits = field(default_factory=TwipLimits)
    n_i: tuple[int, ...] = _restricted(SIMULATION["n_i"], _TWIP_OUTPUTS)
    slack_weights_initial: tuple[float, ...] = _restricted(SIMULATION["slack_weights_initial"], _TWIP_OUTPUTS)
    slack_weights_shared: tuple[float, ...] = _restricted(SIMULATION["slack_weights_shared"], _TWIP_OUTPUTS)


def twip_settings() -> TwipSettings:
    """The default :class:`TwipSettings` (the paper's simulation settings on the TWIP's subsystem)."""
    return TwipSettings()


def settings_rows(settings: ControllerSettings) -> list[dict[str, Any]]:
    """One row per field of ``settings``, for a table (:func:`cmdlib.report.markdown_table`).

    ``{"setting": name, "value": value}`` in field order; a diagonal ``R`` as ``"R (diagonal)"``,
    ``n_r`` with the horizon in force, ``limits`` as a dict.
    """
    if not isinstance(settings, ControllerSettings):
        raise TypeError(f"settings must be a ControllerSettings, got {type(settings).__name__}")
    rows = []
    for f in dataclasses.fields(settings):
        name, value = f.name, getattr(settings, f.name)
        if name == "R":
            R = settings.R_matrix
            if np.array_equal(R, np.diag(np.diag(R))):
                name, value = "R (diagonal)", tuple(np.diag(R).tolist())
        elif name == "n_r":
            value = f"{value} (n_r in force: {settings.n_preview})"
        elif name == "limits":
            value = dataclasses.asdict(value)
        rows.append({"setting": name, "value": value})
    return rows
