"""The authors' prototype model: the parameter values and friction committed with their code.

The first author's public repository (:data:`cmdlib.paper.AUTHOR_REPOSITORY`,
``matthew-t-watson/CollinearMecanumDrive``) derives the model in ``model_derivation.m``
and evaluates it with the values of its function ``substituteParameters``. They differ
from Table I of the paper (the README of ``data/author_model/`` lists every difference):
a heavier and taller pendulum with the measured inertia, a slightly smaller wheel, the
roller angles alternating and the wheel offsets in the reverse order, and three viscous
friction coefficients (:mod:`cmdlib.model.friction`).

:data:`PROTOTYPE_PARAMS` and :data:`PROTOTYPE_FRICTION` are those values;
``cmdlib.model.linearise(PROTOTYPE_PARAMS, friction=PROTOTYPE_FRICTION)`` reproduces the
authors' linearisation at rest (``data/author_model/linearisation.json``,
:func:`reference_linearisation`): every entry of ``A`` and ``B`` agrees to rounding
(``tests/test_prototype.py``). The rollers of their model are massless, so
their spin rates follow from the rolling constraint and they enter only through the
friction forces, which cmdlib projects the same way; the one term of the committed
``Q_fric`` that does not reach their linearisation (the roller's own damping, written in
accelerations there) is left out by default (:mod:`cmdlib.model.friction`); the entries it
and the roller terms change are checked in ``tests/test_prototype.py``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from cmdlib.model.friction import ViscousFriction
from cmdlib.model.state import INPUT_NAMES, STATE_NAMES
from cmdlib.paper import AUTHOR_REPOSITORY
from cmdlib.params import GRAVITY, RobotParams

__all__ = ["PROTOTYPE_SOURCE", "PROTOTYPE_PARAMS", "PROTOTYPE_FRICTION", "REFERENCE_LINEARISATION",
           "reference_linearisation", "linearisation_differences"]

#: Where the prototype's values come from.
PROTOTYPE_SOURCE = f"{AUTHOR_REPOSITORY}, model_derivation.m (function substituteParameters)"

_M_TOTAL, _M_W = 3.22, 0.145  # total mass and one wheel, kg, as committed

#: The prototype's parameters as committed in ``model_derivation.m`` (:data:`PROTOTYPE_SOURCE`): the
#: body mass is the total less four wheels, the centre of mass 0.07 m above the axle corrected for
#: the wheels, the pendulum inertia "measured in pendulum experiment".
PROTOTYPE_PARAMS = RobotParams(alpha=(np.pi / 4, -np.pi / 4, np.pi / 4, -np.pi / 4), l=(-0.105, -0.063, 0.063, 0.105),
                               r_w=0.0595 / 2, m_p=_M_TOTAL - 4 * _M_W, m_w=_M_W, I_p=(0.0315, 0.0534, 0.0271),
                               I_wx=5.12e-5, I_wyz=0.00011, h_p=4 * _M_W * 0.07 / (_M_TOTAL - 4 * _M_W) + 0.07,
                               g=GRAVITY)

#: The prototype's viscous friction as committed in ``model_derivation.m`` (wheel-pendulum k_vw,
#: wheel-ground K_rw, rollers k_vr, N m s/rad; roller radius m), without roller self-damping.
PROTOTYPE_FRICTION = ViscousFriction(k_vw=2.33e-5, K_rw=1.97e-4, k_vr=1.01e-4, r_r=0.0055)

#: The authors' linearisation at rest, copied from their repository (see its README).
REFERENCE_LINEARISATION = Path(__file__).resolve().parents[2] / "data" / "author_model" / "linearisation.json"


def reference_linearisation(path: str | Path | None = None) -> dict:
    """The authors' continuous-time linearisation at rest, from ``data/author_model/linearisation.json``
    (or ``path``, a file of the same form).

    ``A`` (8, 8) and ``B`` (8, 4) ndarrays in cmdlib's state and input order, ``facts``
    (eigenvalues of A, singular values of B, the unstable pole without friction), ``parameters``
    and ``source`` as in the file.  ValueError for a file whose state or input order is not
    cmdlib's, or whose matrices have the wrong shape.
    """
    data = json.loads(Path(REFERENCE_LINEARISATION if path is None else path).read_text())
    if tuple(data["state_order"]) != STATE_NAMES or tuple(data["input_order"]) != INPUT_NAMES:
        raise ValueError(f"reference linearisation: state/input order must be {STATE_NAMES} / {INPUT_NAMES}, "
                         f"got {data['state_order']} / {data['input_order']}")
    A, B = np.array(data["A"], dtype=float), np.array(data["B"], dtype=float)
    if A.shape != (8, 8) or B.shape != (8, 4):
        raise ValueError(f"reference linearisation: A must be (8, 8) and B (8, 4), got {A.shape}, {B.shape}")
    return {"A": A, "B": B, "facts": data["facts"], "parameters": data["parameters"], "source": data["source"]}


def linearisation_differences(A, B, A_ref, B_ref, *, threshold: float = 0.0) -> list[dict]:
    """Entries of ``(A, B)`` that differ from a reference by more than ``threshold``, as table rows.

    Rows ``{"matrix", "row", "column", "value", "reference", "difference"}`` with the state and
    input names, largest difference first (for :func:`cmdlib.report.markdown_table`).
    """
    rows = []
    for name, M, R, cols in (("A", A, A_ref, STATE_NAMES), ("B", B, B_ref, INPUT_NAMES)):
        M, R = np.asarray(M, dtype=float), np.asarray(R, dtype=float)
        for i, j in zip(*np.nonzero(np.abs(M - R) > threshold)):
            rows.append({"matrix": name, "row": STATE_NAMES[i], "column": cols[j], "value": float(M[i, j]),
                         "reference": float(R[i, j]), "difference": float(M[i, j] - R[i, j])})
    return sorted(rows, key=lambda r: -abs(r["difference"]))
