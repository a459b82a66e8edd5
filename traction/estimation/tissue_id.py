"""Online tissue identification: recursive least squares with forgetting, and cut detection.

Why RLS (not an EKF on augmented states): the tissue law F_p = k_t d_p + c_t d_p' + f0 is
linear in its parameters, so least squares is exact, cheap (3 x 3) and has no linearization
to go wrong; forgetting (``lam``) lets it follow a stiffening tissue's local tangent and a
cut. f0 absorbs the unknown rest position of the grasped tissue. The regressor is
[d_p, d_p', 1] with d_p from the estimate and d_p' from the drivers' applied velocities.

Confidence: the standard deviation of k_t from the RLS covariance scaled by the residual
variance; ``confident`` when it is below ``confident_rel`` of k_t and the motion excited it.
A cut (a sudden stiffness drop) shows as a run of residuals below ``-cut_N`` (the tissue
pulls back less than the model says) for ``cut_samples`` periods; the covariance is then
re-opened so the estimate re-learns. A cut-off (a tissue that no longer resists) is F_p below
``cutoff_N`` while the jaws moved ``cutoff_mm`` away in the last second.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque

import numpy as np

from traction.estimation.paper import Estimate
from traction.settings import param, validate


@dataclasses.dataclass(frozen=True)
class TissueIDSettings:
    lam: float = param(0.995, lo=0.9, hi=1.0, doc="forgetting factor per sample")
    p0: float = param(10.0, lo=0.0, lo_open=True, doc="initial covariance scale")
    min_motion_mm_s: float = param(0.05, lo=0.0, unit="mm/s", doc="update only while moving")
    confident_rel: float = param(0.05, lo=0.0, lo_open=True)
    cut_N: float = param(0.05, lo=0.0, lo_open=True, unit="N")
    cut_rel: float = param(0.1, lo=0.0, doc="or this fraction of F_p, whichever is larger")
    cut_samples: int = param(5, lo=1)
    cutoff_N: float = param(0.05, lo=0.0, lo_open=True, unit="N")
    cutoff_mm: float = param(0.5, lo=0.0, lo_open=True, unit="mm")
    kt_init: float = param(0.25, lo=0.0, lo_open=True, unit="N/mm")
    ct_init: float = param(0.005, lo=0.0, unit="N s/mm")

    def __post_init__(self) -> None:
        validate(self)


class TissueID:
    """See the module docstring. ``update(est, v_mm_s)`` each period; read ``kt``, ``ct``."""

    def __init__(self, settings: TissueIDSettings | None = None) -> None:
        self.settings = settings or TissueIDSettings()
        self.reset()

    def reset(self) -> None:
        s = self.settings
        self.theta = np.array([s.kt_init, s.ct_init, 0.0])
        self.P = np.diag([s.p0, s.p0 * 1e-2, s.p0 * 10])
        self.noise_var = 1e-4
        self.residual = 0.0
        self._below = 0
        self.cuts: list[float] = []
        self.cut_off = False
        self.cut_off_at: float | None = None
        self.updates = 0
        self._hist: deque[tuple[float, float, float]] = deque()

    @property
    def kt(self) -> float:
        return float(self.theta[0])

    @property
    def ct(self) -> float:
        return float(self.theta[1])

    @property
    def kt_std(self) -> float:
        return math.sqrt(max(self.P[0, 0], 0.0) * self.noise_var)

    @property
    def confident(self) -> bool:
        return (
            self.updates > 50
            and self.kt > 0
            and self.kt_std < (self.settings.confident_rel * self.kt)
        )

    def update(self, est: Estimate, v_mm_s: float) -> None:
        s = self.settings
        if not (est.healthy and math.isfinite(est.Fp_N) and math.isfinite(est.dp_mm)):
            return
        t = est.time_s
        self._hist.append((t, est.Fp_N, est.dp_mm))
        while self._hist and self._hist[0][0] < t - 1.0:
            self._hist.popleft()
        moved = est.dp_mm - min(h[2] for h in self._hist)
        if (
            not self.cut_off
            and moved > s.cutoff_mm
            and est.Fp_N < s.cutoff_N
            and max(h[1] for h in self._hist) > s.cutoff_N
        ):
            self.cut_off, self.cut_off_at = True, t
        if abs(v_mm_s) < s.min_motion_mm_s:
            return
        phi = np.array([est.dp_mm, v_mm_s, 1.0])
        self.residual = float(est.Fp_N - phi @ self.theta)
        threshold = max(s.cut_N, s.cut_rel * abs(est.Fp_N))
        self._below = self._below + 1 if self.residual < -threshold else 0
        if self._below == s.cut_samples and self.updates > 50:
            self.cuts.append(t)
            self.P = np.diag([s.p0, s.p0 * 1e-2, s.p0 * 10])  # re-learn the new tissue
        Pphi = self.P @ phi
        gain = Pphi / (s.lam + phi @ Pphi)
        self.theta = self.theta + gain * self.residual
        self.P = (self.P - np.outer(gain, Pphi)) / s.lam
        self.noise_var = 0.99 * self.noise_var + 0.01 * self.residual**2
        self.updates += 1
