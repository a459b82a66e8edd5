"""A tare: the gauge's zero measured with the jaws open and still, before a grasp (issue 32).

The paper, the observer and the compensated estimators hold one (:class:`Tare`); the
transmission-aware one folds a tare into its own zero's state
(:meth:`~traction.estimation.transmission.TransmissionEstimator.tare_end`). Algorithm 1 takes
one at the resection's start (``ResectionSettings.tare_s``).
"""

from __future__ import annotations

import dataclasses
import math

from traction.contracts import Measurement


class Tare:
    """The gauge's zero measured with the jaws open and still before a grasp (a tare): the
    mean of the raw readings between :meth:`begin` and :meth:`end`. An estimator that holds
    one subtracts :attr:`zero_N` from every reading (0 until a tare) and reports the time
    since it as ``Estimate.zero_age_s`` (NaN before any)."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.zero_N = 0.0
        self.at_s = math.nan
        self._sum, self._n, self._on = 0.0, 0, False

    def begin(self) -> None:
        self._sum, self._n, self._on = 0.0, 0, True

    def sample(self, Fd: float) -> None:
        if self._on and math.isfinite(Fd):
            self._sum += Fd
            self._n += 1

    def end(self, t: float) -> tuple[float, int]:
        """Close the tare at time ``t``: (the zero, the readings it is the mean of). A tare
        with no finite reading keeps the zero it had."""
        self._on = False
        if self._n:
            self.zero_N, self.at_s = self._sum / self._n, t
        return self.zero_N, self._n

    def apply(self, m: Measurement) -> Measurement:
        """``m`` with the tare's zero taken off its gauge reading (sampled first)."""
        self.sample(m.Fd_N)
        if self.zero_N == 0.0:
            return m
        return dataclasses.replace(m, Fd_N=m.Fd_N - self.zero_N)

    def age(self, t: float) -> float:
        return t - self.at_s  # NaN before any tare
