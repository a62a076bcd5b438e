"""Plant-parameter mismatch and measurement noise of the experiment-like plant (Section V).

The controller is designed for Table I; on the prototype the plant differs from it and the
state is a noisy estimate.  :class:`ParameterMismatch` scales the plant's Table I values by a
seeded uniform draw, :class:`MeasurementNoise` adds seeded white Gaussian noise to each
measured state.  Both are fields of :class:`cmdlib.analysis.experiment.ExperimentSettings`;
the Monte Carlo of :mod:`cmdlib.analysis.montecarlo` draws them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from cmdlib.paper import TABLE_I
from cmdlib.params import RobotParams
from cmdlib.validate import check_nonneg, check_seed

__all__ = ["TABLE_I_FIELDS", "PROTOTYPE_NOISE_STD", "ParameterMismatch", "MeasurementNoise"]

#: The Table I fields of :class:`cmdlib.params.RobotParams` (everything but ``g``), in the
#: order of :data:`cmdlib.paper.TABLE_I`.
TABLE_I_FIELDS = tuple(TABLE_I)

#: Default standard deviations of the measurement noise in the paper's state order (m, rad, m/s,
#: rad/s): odometry 0.5 mm, heading and IMU lean 1 mrad, encoder-differenced velocities over
#: 10 ms 5 mm/s and 5 mrad/s (about one count), gyro lean rate 10 mrad/s. Assumptions, not measurements.
PROTOTYPE_NOISE_STD = (5e-4, 5e-4, 1e-3, 1e-3, 5e-3, 5e-3, 5e-3, 1e-2)

# Independent random streams derived from one integer seed: default_rng((seed, stream)).
_MISMATCH_STREAM, _NOISE_STREAM = 1, 2


@dataclass(frozen=True)
class ParameterMismatch:
    """Plant parameters that differ from the controller's Table I by a seeded random draw.

    Every entry of every Table I field (elementwise for the tuple fields ``alpha``, ``l`` and
    ``I_p``, so e.g. ``l_1`` and ``-l_4`` are drawn independently) is multiplied by
    ``1 + (percent / 100) U`` with ``U`` uniform in [-1, 1], drawn from
    ``np.random.default_rng((seed, 1))`` in the order of :data:`TABLE_I_FIELDS`: the same seed
    gives the same direction at every ``percent`` (common random numbers).  ``percent``, the
    half-width of the draw, is ``0 <= percent < 100`` (0: the plant is Table I; else ValueError, as
    for a negative seed).
    """

    percent: float = 0.0
    seed: int = 0

    def __post_init__(self):
        p = check_nonneg("percent", self.percent)
        if p >= 100:
            raise ValueError(f"percent must be < 100, got {self.percent!r}")
        object.__setattr__(self, "percent", p)
        object.__setattr__(self, "seed", check_seed("seed", self.seed))

    def total_factors(self) -> dict:
        """The factor applied to every Table I field: ``{field: float or tuple of float}`` (1.0 at 0 %)."""
        defaults = RobotParams()
        sizes = {n: len(getattr(defaults, n)) if isinstance(getattr(defaults, n), tuple) else 1 for n in TABLE_I_FIELDS}
        rng = np.random.default_rng((self.seed, _MISMATCH_STREAM))
        drawn = {n: 1.0 + (self.percent / 100.0) * rng.uniform(-1.0, 1.0, sizes[n]) if self.percent > 0
                 else np.ones(sizes[n]) for n in TABLE_I_FIELDS}
        return {n: (tuple(float(v) for v in drawn[n]) if isinstance(getattr(defaults, n), tuple) else float(drawn[n][0]))
                for n in TABLE_I_FIELDS}

    def apply(self, params: RobotParams | None = None) -> RobotParams:
        """The plant's parameters: ``params`` (Table I when omitted) itself when every factor is 1, else a
        copy with each field multiplied (elementwise) by :meth:`total_factors`."""
        params = RobotParams() if params is None else params
        factors = self.total_factors()
        if all(np.all(np.asarray(f) == 1.0) for f in factors.values()):
            return params
        scale = lambda v, k: tuple(a * b for a, b in zip(v, k)) if isinstance(v, tuple) else v * k  # noqa: E731
        return dataclasses.replace(params, **{n: scale(getattr(params, n), k) for n, k in factors.items()})


@dataclass(frozen=True)
class MeasurementNoise:
    """White Gaussian noise on each measured state, drawn from ``np.random.default_rng((seed, 2))``
    (restarted by every ``reset()`` of :class:`ExperimentController`, so a run is reproducible).
    ``std`` (8,): the standard deviation per state in the paper's order; zeros (the default) switch
    the noise off (:data:`PROTOTYPE_NOISE_STD`: the prototype's); ValueError for a wrong length,
    negative or non-finite entries, or a negative seed.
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
        object.__setattr__(self, "std", tuple(check_nonneg(f"std[{i}]", v) for i, v in enumerate(std)))
        object.__setattr__(self, "seed", check_seed("seed", self.seed))

    @property
    def is_zero(self) -> bool:
        """True when every standard deviation is 0."""
        return not any(self.std)

    def scaled(self, factor: float) -> MeasurementNoise:
        """The same noise (a MeasurementNoise) with every standard deviation multiplied by ``factor`` (>= 0)."""
        k = check_nonneg("factor", factor)
        return dataclasses.replace(self, std=tuple(k * s for s in self.std))

    def rng(self) -> np.random.Generator:
        """A fresh generator for one run (a ``numpy.random.Generator``)."""
        return np.random.default_rng((self.seed, _NOISE_STREAM))
