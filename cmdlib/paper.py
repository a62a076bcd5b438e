"""The paper as data: its claims, the settings behind its figures, and where each setting comes from.

Watson, Gladwin, Prescott, Conran, *Dual-mode Model Predictive Control of an Omnidirectional
Wheeled Inverted Pendulum*, IEEE/ASME Transactions on Mechatronics 24(6), 2964-2975, 2019,
doi:10.1109/TMECH.2019.2943708.

This is the only module in which a number printed in the paper, or a setting the paper leaves
out, is typed.  Everything that shows or uses a paper number (the scoreboard, the figure
presets, the scenarios, the timing targets) reads it from here.  The module is a leaf: it
imports nothing from :mod:`cmdlib`, so :mod:`cmdlib.params` and :mod:`cmdlib.controller` can
build their values from it.

Settings the paper does not print were read from the first author's public MATLAB research
code, GitHub repository ``matthew-t-watson/CollinearMecanumDrive`` (folder ``MPC/``, its figure
scripts; GPL-3.0; values only, no code).  :data:`SETTING_SOURCES` lists each one with its
source; the book page "Settings and their sources" shows that table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType

__all__ = ["CITATION", "AUTHOR_REPOSITORY", "TABLE_I", "SIMULATION", "FIG5", "FIG6", "FIGURE_N_C",
           "EXPECTED_VIOLATION", "SECTION_V_Y_RANGE", "SECTION_V_Y_STEP", "SECTION_THROUGH_THETA_P_DOT",
           "SCENARIO", "TIMING", "PaperClaim", "CLAIMS", "SettingSource", "SETTING_SOURCES", "AUTHOR_VELOCITY_OCTAGON"]

#: Bibliographic data of the reproduced paper.
CITATION = MappingProxyType({
    "authors": "M. T. Watson, D. T. Gladwin, T. J. Prescott, S. O. Conran",
    "title": "Dual-mode Model Predictive Control of an Omnidirectional Wheeled Inverted Pendulum",
    "journal": "IEEE/ASME Transactions on Mechatronics", "volume": 24, "number": 6, "pages": "2964-2975",
    "year": 2019, "doi": "10.1109/TMECH.2019.2943708",
})

#: The first author's public research code, the source of the settings the paper omits.
AUTHOR_REPOSITORY = "matthew-t-watson/CollinearMecanumDrive"

# --------------------------------------------------------------------------- Section II, Table I
#: Table I of the paper: physical parameters of the Collinear Mecanum Drive (SI units, rad).
TABLE_I = MappingProxyType({
    "alpha": (-math.pi / 4, math.pi / 4, math.pi / 4, -math.pi / 4),
    "l": (0.105, 0.063, -0.063, -0.105),
    "r_w": 0.03,
    "m_p": 2.47,
    "m_w": 0.145,
    "I_p": (0.0173, 0.025, 0.025),
    "I_wx": 5.51e-5,
    "I_wyz": 5e-5,
    "h_p": 0.055,
})

# --------------------------------------------------------------------------- Controller settings behind the figures
#: Controller of the simulation figures (Figs 7-11, n_c = 10).  Order of Q: (x, y, phi, theta_p,
#: v_x, v_y, phi_dot, theta_p_dot); of the slack weights and n_i: (theta_p, v_x, v_y, phi_dot).
SIMULATION = MappingProxyType({
    "Ts": 0.035,
    "n_c": 10,
    "Q": (1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.01),
    "R": 0.2,
    "torque": 0.1,
    "theta_p": 0.3,
    "v_x": 1.0,
    "v_y": 1.0,
    "phi_dot": 4.0,
    "n_i": (3, 1, 3, 1),
    "slack_weights_initial": (1e4, 1e-5, 1e-5, 1e-5),
    "slack_weights_shared": (1e5, 1e5, 1e2, 1e2),
    "c_inf_weight": 500.0,
    "mas_tol": 1e-9,
})

#: Fig. 5 (Section III-E): the weights that differ from :data:`SIMULATION`.
FIG5 = MappingProxyType({"Q": (1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0), "R": 0.1})
#: Fig. 6 (Section III-H): theta_p_dot weighted 0.01, R = 0.2 I_4.
FIG6 = MappingProxyType({"Q": (1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.01), "R": 0.2})
#: Control horizons drawn in Figs 5-6.
FIGURE_N_C = (1, 2, 4, 8, 16)
#: Expected violation set of Section III-H: the QP must stay feasible for |v_y| <= 3 m/s and
#: |theta_p| <= 0.4 rad.
EXPECTED_VIOLATION = MappingProxyType({"v_y": 3.0, "theta_p": 0.4})
#: The v_y range over which the authors sweep the Fig 5-6 sections (m/s).
SECTION_V_Y_RANGE = (-5.0, 5.0)
#: The v_y grid step of the authors' section sweep (m/s; two LPs per grid point).
SECTION_V_Y_STEP = 0.01
#: theta_p_dot of the hatched sections of Figs 5-6 (rad/s).
SECTION_THROUGH_THETA_P_DOT = 4.0

# --------------------------------------------------------------------------- Scenarios (Figs 4, 7-15)
#: The manoeuvres of Sections IV-V.
SCENARIO = MappingProxyType({
    "step_time": 2.0,            # s, reference step of Figs 7-8 (and the phi step)
    "step_amplitude": 1.0,       # m (rad for the phi step)
    "step_duration": 6.0,        # s
    "disturbance_v_y": 2.0,      # m/s, Fig 9 and Fig 4: twice the v_y limit
    "regulation_v_y": 1.0,       # m/s, the regulation claim of IV-C
    "figure8_a": 1.0,            # m, lemniscate of Bernoulli
    "figure8_lap_time": 10.0,    # s, Figs 10-11
    "figure8_long_n_c": 28,      # the longer horizon of the figure-of-8 and the timing claim
    "n_i_values": (1, 2, 3),     # Fig 4
    "experiment_period": 0.01,   # s, typical control update period on the prototype (Section V)
})

#: Execution-time facts of Section IV (qpOASES on an Intel i7-4720HQ).
TIMING = MappingProxyType({
    "peak_s": MappingProxyType({10: 3e-3, 28: 6.4e-3}),
    "peak_scenario": MappingProxyType({10: "step-y", 28: "figure8"}),
    "loop_period_s": 10e-3,
    "solver": "qpOASES",
    "cpu": "Intel i7-4720HQ",
})

#: The authors' committed (v_x, v_y) velocity limit: an octagon (16 rows, each side twice),
#: vertices (+-1, 0), (0, +-1), (+-0.707, +-0.707); the paper's text describes a box.
AUTHOR_VELOCITY_OCTAGON = tuple((math.cos(k * math.pi / 4), math.sin(k * math.pi / 4)) for k in range(8))


# --------------------------------------------------------------------------- Claims
@dataclass(frozen=True)
class PaperClaim:
    """One number (or statement) the paper reports."""

    key: str  # stable identifier (the scoreboard's row key)
    text: str  # the claim in words, with its section or figure
    value: float | None  # the printed number, in SI units (None for a statement)
    shown: str  # the value as the paper prints it, e.g. "0.53 m"
    section: str  # section or figure of the paper
    unit: str  # SI unit of :attr:`value` ("" for counts and statements)
    # how a measured value is compared: "rel:0.2" (within 20 %), "exact", "factor:2" (within a factor 2), "abs:5e-3" (at
    # most 5e-3 away), "below" (smaller is an improvement) or "statement"
    tolerance: str

    def describe_tolerance(self) -> str:
        """The tolerance in words, for tables."""
        kind, _, arg = self.tolerance.partition(":")
        if kind == "rel":
            return f"within {float(arg) * 100:g} %"
        if kind == "factor":
            return f"within a factor {float(arg):g}"
        if kind == "abs":
            return f"at most {float(arg):g} {self.unit}".rstrip()
        return {"exact": "exact", "below": "faster than the paper", "statement": "statement"}[kind]

    def agrees(self, measured: float | None) -> bool:
        """Whether ``measured`` reproduces the claim under :attr:`tolerance`."""
        kind, _, arg = self.tolerance.partition(":")
        if measured is None or self.value is None:
            return False
        if kind == "rel":
            return abs(measured - self.value) <= float(arg) * abs(self.value)
        if kind == "exact":
            return measured == self.value
        if kind == "factor":
            k = float(arg)
            return self.value / k <= measured <= self.value * k
        if kind == "abs":
            return abs(measured - self.value) <= float(arg)
        if kind == "below":
            return measured < self.value
        return False


_CLAIMS = (
    PaperClaim("mas_output_rows", "MAS output constraints, n_c = 10", 90.0, "about 90", "III-G", "", "rel:0.2"),
    PaperClaim("dof_without_slack", "QP degrees of freedom without per-constraint slack", 52.0, "52",
               "III-G", "", "exact"),
    PaperClaim("dof_individual_slack", "QP degrees of freedom with one slack per constraint", 142.0, "142",
               "III-G", "", "exact"),
    PaperClaim("n_s", "number of slack variables with sharing, n_i = (3, 1, 3, 1)", 12.0, "12", "III-G", "", "exact"),
    PaperClaim("step_without_cinf", "largest feasible step translation without c_inf, n_c = 10", 0.1,
               "about 0.1 m", "III-D", "m", "factor:2"),
    PaperClaim("step_with_cinf", "with c_inf every reference step is feasible", None, "all steps", "III-D",
               "", "statement"),
    PaperClaim("fig5_min_nc", "smallest n_c whose MCAS covers |v_y| <= 3, |theta_p| <= 0.4", 8.0, "8",
               "Fig 5", "", "exact"),
    PaperClaim("fig6_small_nc", "with theta_p_dot weighted 0.01 a small n_c covers the same set", None,
               "small n_c", "Fig 6", "", "statement"),
    PaperClaim("stopping_distance", "regulation from v_y = 1 m/s: stopping distance", 0.53, "0.53 m",
               "IV-C", "m", "rel:0.1"),
    PaperClaim("mas_entry_time", "regulation from v_y = 1 m/s: time to enter the MAS", 0.56, "0.56 s",
               "IV-C", "s", "rel:0.1"),
    PaperClaim("cross_coupling", "v_x-phi cross-coupling peak on the figure-of-8", 2e-2, "2e-2 rad",
               "Fig 11", "rad", "factor:2"),
    PaperClaim("input_limit", "hard torque limit |tau| <= 0.1 N m never exceeded", 0.0, "no violation",
               "IV", "N m", "abs:1e-9"),
    PaperClaim("fig9_overshoot", "return to the origin after v_y = 2 m/s with no overshoot", 0.0,
               "no overshoot", "Fig 9", "m", "abs:5e-3"),
    PaperClaim("exec_peak_nc10", "execution time peaks at the reference step (qpOASES)", 3e-3, "3 ms",
               "Fig 7", "s", "below"),
    PaperClaim("exec_worst_nc28", "n_c = 28: worst-case execution time, too slow for a 10 ms loop", 6.4e-3,
               "6.4 ms", "IV-B", "s", "below"),
)
#: Every claim of the paper the scoreboard recomputes, by key.
CLAIMS = MappingProxyType({c.key: c for c in _CLAIMS})


# --------------------------------------------------------------------------- Sources of the settings
@dataclass(frozen=True)
class SettingSource:
    """A setting, its value and where it comes from (the paper or the authors' code)."""

    setting: str
    value: str
    source: str


_CODE = f"authors' code ({AUTHOR_REPOSITORY}, MPC/ figure scripts)"
#: Each setting behind the figures with its source (shown on the book page "Settings and their sources").
SETTING_SOURCES = (
    SettingSource("robot parameters", "Table I", "paper, Table I"),
    SettingSource("T_s", "0.035 s", "paper, Section III-E"),
    SettingSource("n_c = n_r", "10 (28 for the long figure-of-8)", "paper, Section IV"),
    SettingSource("Q", "diag(1, 1, 1, 0, 0, 0, 0, 0.01)", "paper, Section III-H"),
    SettingSource("R", "0.2 I_4 (Figs 7-11), 0.1 I_4 (Fig 5)",
                  f"{_CODE}; the paper's text first states 0.1 I_4"),
    SettingSource("torque limit per wheel", "0.1 N m", _CODE),
    SettingSource("theta_p limit", "0.3 rad", _CODE),
    SettingSource("v_x, v_y limits", "1 m/s each (box)",
                  f"paper's text (box); {_CODE} uses a 16-row octagon"),
    SettingSource("phi_dot limit", "4 rad/s", _CODE),
    SettingSource("MAS", "minimal (redundant rows removed), LP tolerance 1e-9", _CODE),
    SettingSource("slack scheme", "individual slacks for the first n_i steps, one shared per state after",
                  "paper, Section III-G"),
    SettingSource("n_i", "(3, 1, 3, 1) for (theta_p, v_x, v_y, phi_dot)", f"paper, III-G (n_s = 12); {_CODE}"),
    SettingSource("slack weights, first steps", "(1e4, 1e-5, 1e-5, 1e-5) for (theta_p, v_x, v_y, phi_dot)",
                  f"{_CODE}, ordered by its slack masks"),
    SettingSource("slack weights, shared", "(1e5, 1e5, 1e2, 1e2) for (theta_p, v_x, v_y, phi_dot)",
                  f"{_CODE}, ordered by its slack masks"),
    SettingSource("c_inf weight W", "500 x per-step cost",
                  f"{_CODE} uses 1e-12 on an eigenvalue-nudged Lyapunov cost (about 5e14 x per-step); "
                  "500 is the same weight on the exact per-step cost"),
    SettingSource("figure-of-8", "lemniscate of Bernoulli, a = 1 m, 10 s per lap, phi = 0", _CODE),
    SettingSource("Fig 5-6 sections", "v_y swept over -5..5 m/s, slacks free (no bounds, no cost)", _CODE),
)
