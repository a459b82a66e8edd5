"""Online tissue identification: recursive least squares with forgetting, and cut detection.

Two regressions (``TissueIDSettings.model``), both linear in their parameters, so least
squares is exact, cheap (5 x 5 at most) and has no linearization to go wrong:

- ``viscoelastic`` (the default): F_p = k d + k2 d^2 + c v + k_r z + f0, where
  z' = v - z / tau_r is the relaxation state of a Maxwell branch (stiffness k_r, a fixed time
  constant ``relax_tau_s``: one Prony term, as in quasi-linear viscoelasticity) and the
  quadratic follows a strain-stiffening elastic over the forgetting window. The elastic
  tangent is k + 2 k2 d; for motions faster than tau_r the branch adds k_r (``kt_short``, the
  stiffness an MPC with a 0.2 s horizon sees). d is the estimate's d_p and v its rate (a
  filtered difference of d_p: the drivers' speeds are not the jaws' while the cable
  stretches); F_p and d_p first pass the same second-order low-pass (``prefilter_s``), which
  keeps the relation linear and removes the jitter the drivers' friction puts on F_p.
  Updates run only while the jaws hold (the F_g estimate above ``contact_Fg_N``).
- ``kelvin_voigt`` (the first round's): F_p = k_t d + c_t v + f0 with v the drivers' applied
  velocities, updated only while moving. Exact for a Kelvin-Voigt tissue; on a stiffening or
  relaxing one it fits a secant over its memory.

Why these and not an EKF on the law's own parameters (k0, b, the rest position, c, k_r):
``benchmarks/identifiers.py`` replays all three on the identification study's runs. On the
observer's estimates (their offset jumps when the sheath's friction turns) the EKF ran away
in all four runs with the MPC in the loop (median tangent error 8.5-32x) and on the true
signals in two of them; the viscoelastic RLS's median error stayed within 0.3-19 %.

Confidence: the standard deviation of the tangent from the RLS covariance scaled by the
residual variance; ``confident`` when it is below ``confident_rel`` of k_t. A cut (a sudden
stiffness drop) shows as a run of residuals below ``-cut_N`` (the tissue pulls back less than
the model says) for ``cut_samples`` periods; the covariance is then re-opened so the estimate
re-learns. A cut-off (a tissue that no longer resists) is F_p below ``cutoff_N`` while the jaws
moved ``cutoff_mm`` away in the last second.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque

import numpy as np

from traction.contracts import PERIOD_S
from traction.estimation.paper import Estimate
from traction.settings import SettingsError, param, validate

MODELS = ("viscoelastic", "kelvin_voigt")


@dataclasses.dataclass(frozen=True)
class TissueIDSettings:
    model: str = "viscoelastic"
    lam: float = param(
        0.995, lo=0.9, hi=1.0, doc="forgetting factor per sample: a memory of 2 s at 100 Hz"
    )
    # Kelvin-Voigt only: the viscoelastic prior's covariance is set by kt_init, ct_init
    p0: float = param(10.0, lo=0.0, lo_open=True, doc="initial covariance scale")
    # Kelvin-Voigt: update only while moving; viscoelastic: the upper cable's speed that
    # counts as motion when its reversals are watched
    min_motion_mm_s: float = param(0.05, lo=0.0, unit="mm/s", doc="update only while moving")
    confident_rel: float = param(0.05, lo=0.0, lo_open=True)
    cut_N: float = param(0.05, lo=0.0, lo_open=True, unit="N")
    cut_rel: float = param(0.1, lo=0.0, doc="or this fraction of F_p, whichever is larger")
    cut_samples: int = param(5, lo=1)
    cutoff_N: float = param(0.05, lo=0.0, lo_open=True, unit="N")
    cutoff_mm: float = param(0.5, lo=0.0, lo_open=True, unit="mm")
    kt_init: float = param(0.25, lo=0.0, lo_open=True, unit="N/mm")
    ct_init: float = param(0.005, lo=0.0, unit="N s/mm")
    # viscoelastic only: between chicken's 2 s and beef's 3 s (soft tissues: 1-10 s)
    relax_tau_s: float = param(2.5, lo=0.0, lo_open=True, unit="s")
    prefilter_s: float = param(0.1, lo=0.0, unit="s", doc="F_p, d_p low-pass; 0 = none")
    velocity_tau_s: float = param(0.1, lo=0.0, lo_open=True, unit="s")
    contact_Fg_N: float = param(0.05, lo=0.0, unit="N", doc="identify only while F_g is above")
    # viscoelastic only: the sheath's friction turns with the upper cable, and the force
    # estimate's offset then moves by up to 0.13 N (chicken, beef) within a second: not a cut
    reversal_hold_s: float = param(1.0, lo=0.0, unit="s", doc="no cut this long after")
    period_s: float = param(PERIOD_S, lo=0.0, lo_open=True, hi=1.0, unit="s")

    def __post_init__(self) -> None:
        validate(self)
        if self.model not in MODELS:
            raise SettingsError(f"TissueIDSettings.model = {self.model!r}; known: {MODELS}")


class TissueID:
    """See the module docstring. ``update(est, v_mm_s)`` each period; read ``kt`` (the
    elastic tangent), ``ct``, ``kr`` and ``kt_short``."""

    def __init__(self, settings: TissueIDSettings | None = None) -> None:
        self.settings = settings or TissueIDSettings()
        self.viscoelastic = self.settings.model == "viscoelastic"
        self.reset()

    def _P0(self) -> np.ndarray:
        s = self.settings
        if not self.viscoelastic:  # [k_t, c_t, f0]
            return np.diag([s.p0, s.p0 * 1e-2, s.p0 * 10])
        k = s.kt_init  # [k, k2, c, k_r, f0]: a prior of the nominal tissue's order
        return np.diag([4 * k**2, k**2, 4 * s.ct_init**2 + 1e-4, 4 * k**2, 1.0])

    def reset(self) -> None:
        s = self.settings
        if self.viscoelastic:
            self.theta = np.array([s.kt_init, 0.0, s.ct_init, 0.0, 0.0])
        else:
            self.theta = np.array([s.kt_init, s.ct_init, 0.0])
        self.P = self._P0()
        self.noise_var = 1e-4
        self.residual = 0.0
        self._below = 0
        self.cuts: list[float] = []
        self.cut_off = False
        self.cut_off_at: float | None = None
        self.updates = 0
        self._hist: deque[tuple[float, float, float]] = deque()
        self.d = 0.0  # the (filtered) jaw displacement of the last update
        self._filt: list[float] | None = None  # two cascaded low-passes of [F_p, d_p]
        self._d_prev: float | None = None
        self._t_prev: float | None = None
        self._v = 0.0
        self._z = 0.0
        self._du: tuple[float, float, int] | None = None  # (d_u, its rate, its direction)
        self._hold_until = -math.inf
        self._recent: deque[float] = deque(maxlen=self.settings.cut_samples + 1)

    @property
    def kt(self) -> float:
        """The elastic tangent stiffness at the present displacement (N/mm)."""
        if self.viscoelastic:
            return float(self.theta[0] + 2.0 * self.theta[1] * self.d)
        return float(self.theta[0])

    @property
    def ct(self) -> float:
        return float(self.theta[2] if self.viscoelastic else self.theta[1])

    @property
    def kr(self) -> float:
        """The relaxation branch's stiffness (0 for the Kelvin-Voigt regression)."""
        return float(self.theta[3]) if self.viscoelastic else 0.0

    @property
    def kt_short(self) -> float:
        """The stiffness for motions faster than the relaxation: tangent + k_r."""
        return self.kt + max(self.kr, 0.0)

    @property
    def kt_std(self) -> float:
        g = np.zeros(len(self.theta))
        g[0] = 1.0
        if self.viscoelastic:
            g[1] = 2.0 * self.d
        return math.sqrt(max(float(g @ self.P @ g), 0.0) * self.noise_var)

    @property
    def confident(self) -> bool:
        return (
            self.updates > 50
            and self.kt > 0
            and self.kt_std < (self.settings.confident_rel * self.kt)
        )

    def update(self, est: Estimate, v_mm_s: float) -> None:
        if not (est.healthy and math.isfinite(est.Fp_N) and math.isfinite(est.dp_mm)):
            return
        self._watch_cut_off(est)
        if self.viscoelastic:
            self._watch_reversal(est)
            if not est.Fg_N >= self.settings.contact_Fg_N:
                self._filt, self._d_prev, self._t_prev = None, None, None  # released
                self._v = self._z = 0.0
                return
            phi, F = self._viscoelastic_regressor(est.Fp_N, est.dp_mm, est.time_s)
            # a cut is a drop of the force at the same place: seen at once on the unfiltered
            # force and displacement (the prefilter would spread it over its time constant)
            raw = phi.copy()
            raw[0], raw[1] = est.dp_mm, est.dp_mm**2
            cut = (float(est.Fp_N - raw @ self.theta), est.Fp_N)
        else:
            if abs(v_mm_s) < self.settings.min_motion_mm_s:
                return
            phi, F = np.array([est.dp_mm, v_mm_s, 1.0]), est.Fp_N
            cut = None
        self._step(est.time_s, phi, F, cut)

    # ----------------------------------------------------------------- internals
    def _watch_cut_off(self, est: Estimate) -> None:
        s, t = self.settings, est.time_s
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

    def _watch_reversal(self, est: Estimate) -> None:
        """Note when the upper cable turns (its encoder's filtered rate changes sign)."""
        s, du = self.settings, est.du_mm
        if not math.isfinite(du):
            return
        if self._du is None:
            self._du = (du, 0.0, 0)
            return
        prev, rate, sign = self._du
        h = s.period_s  # a rate for its sign only: the nominal step is enough
        rate += h / (s.velocity_tau_s + h) * ((du - prev) / h - rate)
        now = 1 if rate > s.min_motion_mm_s else -1 if rate < -s.min_motion_mm_s else 0
        if now and sign and now != sign:
            self._hold_until = est.time_s + s.reversal_hold_s
        self._du = (du, rate, now or sign)

    def _viscoelastic_regressor(self, Fp: float, dp: float, t: float) -> tuple[np.ndarray, float]:
        s = self.settings
        # the estimates' own time step (``period_s`` until there are two, or if it is not one)
        h = t - self._t_prev if self._t_prev is not None else s.period_s
        if not (math.isfinite(h) and h > 0.0):
            h = s.period_s
        self._t_prev = t
        if s.prefilter_s > 0.0:
            if self._filt is None:
                self._filt = [Fp, dp, Fp, dp]
            a = h / (s.prefilter_s + h)
            f = self._filt
            f[0] += a * (Fp - f[0])
            f[1] += a * (dp - f[1])
            f[2] += a * (f[0] - f[2])
            f[3] += a * (f[1] - f[3])
            Fp, dp = f[2], f[3]
        if self._d_prev is not None:
            step = dp - self._d_prev
            self._z = math.exp(-h / s.relax_tau_s) * self._z + step
            self._v += h / (s.velocity_tau_s + h) * (step / h - self._v)
        self._d_prev = self.d = dp
        return np.array([dp, dp * dp, self._v, self._z, 1.0]), Fp

    def _step(self, t: float, phi: np.ndarray, F: float, cut: tuple[float, float] | None) -> None:
        """One RLS update; ``cut``: the (residual, force) a cut is judged on, where that is
        not the regression's own (the viscoelastic model's unfiltered ones)."""
        s = self.settings
        self.residual = float(F - phi @ self.theta)
        r, F_now = (self.residual, F) if cut is None else cut
        threshold = max(s.cut_N, s.cut_rel * abs(F))
        held = t < self._hold_until  # the friction turning, not the tissue
        self._recent.append(F_now)
        # a cut makes the force fall; a force that only fails to rise while the jaws move is
        # the sheath sticking (the proximal gauge sees nothing until it slips), not a cut
        fell = cut is None or (F_now - self._recent[0]) < -0.5 * threshold
        self._below = self._below + 1 if (r < -threshold and not held and fell) else 0
        if self._below == s.cut_samples and self.updates > 50:
            self.cuts.append(t)
            self.P = self._P0()  # re-learn the new tissue
        Pphi = self.P @ phi
        gain = Pphi / (s.lam + phi @ Pphi)
        self.theta = self.theta + gain * self.residual
        self.P = (self.P - np.outer(gain, Pphi)) / s.lam
        self.noise_var = 0.99 * self.noise_var + 0.01 * self.residual**2
        self.updates += 1
