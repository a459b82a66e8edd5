"""The gauge's zero and its drift, watched from what the other sensors see (issue 32).

The force gauge is the only sensor of the jaws' cable force, so the F_p and F_g estimates carry
its zero's error whole: a zero drifting at -0.1 N/s took the true F_p to 3.2 N against a 2.4 N
limit, with every estimate reading the target. What the other sensors see instead is the
tissue: the jaws' position ``x = d_l + t_s`` (the lower encoder and the camera, no gauge) and a
tissue's mechanics, which tie a force to a stretch. :class:`DriftMonitor` checks the gauge
against them, at every period, in both supervisor engines (it is Python; the loop calls it
before the supervisor's step and it raises its findings as supervisor conditions through
:meth:`Supervisor.request`):

- **Creep at a steady target** (``gauge_drift``, reaction stop). Once F_p* has stood still
  for ``drift_settle_s`` and the estimate is within ``drift_settle_band_N`` of it, a tissue
  held at a steady force holds the jaws still: a stretch ``dx`` the estimate's change does
  not explain means the tissue's force changed by ``k dx`` unseen (``k``: the tissue's
  loading secant at the top of the last ramp, at least ``drift_k_min_N_per_mm``, the softest
  tissue's). That above ``drift_creep_N`` (on) or ``drift_creep_back_N`` (back), or at
  F_p* = 0 (a grasp's hold, where the tissue's stiffness is unknown) a creep on beyond
  ``drift_creep_mm`` that raised the estimate by less than ``drift_creep_N / 2`` per mm, is
  the gauge disagreeing with the tissue: a zero drifting down pulls the jaws on (the true
  force rising), one drifting up lets them back (a tissue never holds the same force at less
  stretch). An estimate that changes with the jaws still is no evidence (the estimators' own
  offsets move as the sheath's friction turns). A relaxing tissue creeps too, by its
  relaxation (measured on chicken and beef: under half the threshold).
- **The tissue softening along a steady ramp** (``gauge_drift``). Under a force that rises at
  a constant rate, a stiffening tissue's secant ``dF / dx`` (the estimate against the jaws'
  stretch, per ``drift_seg_mm`` of new stretch) only rises; a zero drifting down lowers it,
  since the jaws go further for each newton the gauge reports (by ``rate / (rate + drift)``
  with the controller holding the estimate on the ramp). The secant below ``1 -
  drift_soften`` times its highest in this ramp for two segments on end is the gauge
  disagreeing. It watches once F_p has risen ``drift_ramp_arm_N`` in the ramp (before, the
  jaws take up the tissue's slack and soft start). Indexed by the stretch, not the time: a
  limit cycle's swings of speed go back and forth along the same curve (the rule before it,
  the jaws' speed against its lowest in the ramp, stopped the MPC at k_t -50 %, theta 10,
  whose speed swung 0.25-1.5 mm/s at 0.8 Hz with no fault).
- **The zero's age** (``zero_untrusted``, logged; ``zero_refused``, stop, with
  ``untared = "refuse"``). At the grasp's start, an estimator that tracks no zero
  (``Estimate.zero_age_s`` NaN: no tare with the jaws open) or a zero older than
  ``zero_budget_N / zero_drift_N_per_s`` (a healthy gauge's drift would pass the budget) is
  said, or refused; the zero crossing its budget during a grasp is said once.

What it cannot see, and why (``docs/safety.md`` has the figures): a zero drifting down at a
rate well below the ramp's during a ramp on a stiffening tissue. The secant then falls by
``drift / (ramp rate + drift)``, which a tissue stiffening along the pull hides (on the bench a
-0.1 N/s drift in the 0.2 N/s ramp). It is caught at the next steady target.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

from traction.contracts import Estimate, Measurement

#: the conditions this monitor raises (Supervisor.REQUESTS)
CONDITIONS = ("gauge_drift", "zero_untrusted", "zero_refused")


class DriftMonitor:
    """See the module docstring. ``update`` each admitted period, before the supervisor's
    step, with the reference's F_p* at that time; ``sup`` is the supervisor it reports to."""

    def __init__(self, settings: Any, period_s: float) -> None:
        self.settings, self.T = settings, period_s
        self.reset()

    def reset(self) -> None:
        self.x_s = self.F_s = math.nan  # the jaws' position and F_p, low-passed
        self._target = math.nan
        self._target_t = -math.inf  # the time of the last target seen
        self._changed_t = -math.inf  # the time F_p* last changed
        self._rate = math.nan  # F_p*'s rate in the last period
        self._ramp_t = math.nan  # the time the present steady ramp began
        self._ramp_F = math.inf  # F_p when the ramp's check could begin
        self._seg: tuple[float, float] | None = None  # (x, F) where the last segment ended
        self._k_top = -math.inf  # the ramp's highest secant
        self._soft_last = 0.0  # the last segment's softening (1 - k / top)
        self._anchor: tuple[float, float, float] | None = None  # (t, x, F) at the settle
        self._load: deque[tuple[float, float, float]] = deque()  # (t, x, F) of the last second
        self.k_N_per_mm = math.nan  # the tissue's loading secant this episode used
        self._k_load = math.nan  # the last loading secant
        self.fired = False
        #: the largest of each statistic this run (a nominal run's margin to its threshold)
        self.peaks = {
            "creep_on_N": 0.0,
            "creep_back_N": 0.0,
            "creep_mm": 0.0,
            "ramp_soften": 0.0,
        }
        self._grasping = False
        self._zero_said = False

    # ------------------------------------------------------------------ the step
    def update(
        self,
        t: float,
        m: Measurement,
        est: Estimate,
        fp_target: float,
        sup: Any,
        pulls_tissue: bool = True,
    ) -> None:
        s = self.settings
        if self.fired or not math.isfinite(t):
            return
        self._zero(t, est, sup)
        if sup.mode != "normal" or getattr(sup, "letting_go", False) or not pulls_tissue:
            # the supervisor or the operator moves the jaws, or no tissue load is expected
            self._anchor, self._changed_t, self._ramp_t = None, t, t
            return
        x = m.dl_mm + m.ts_mm  # the encoder and the camera: no gauge in it
        F = est.Fp_N
        if not (math.isfinite(x) and math.isfinite(F) and est.healthy):
            return
        a = self.T / max(s.drift_filter_s, self.T)
        if not math.isfinite(self.x_s):
            self.x_s, self.F_s = x, F
        self.x_s += a * (x - self.x_s)
        self.F_s += a * (F - self.F_s)
        self._load.append((t, self.x_s, self.F_s))
        while self._load and self._load[0][0] < t - 1.0:
            self._load.popleft()
        (_, xa, Fa), (_, xb, Fb) = self._load[0], self._load[-1]
        ramping = math.isfinite(self._rate) and self._rate > 0 and fp_target > 0
        if ramping and xb - xa > 0.2 and Fb > Fa:  # a pull: the tissue's secant over 1 s
            self._k_load = (Fb - Fa) / (xb - xa)
        # the target: steady, ramping, or changed
        if not math.isfinite(fp_target):
            self._anchor, self._target = None, math.nan
            return
        # F_p*'s rate since the last target seen (a reading skipped above is no step in it)
        if not math.isfinite(self._target):
            rate = 0.0
        elif t > self._target_t:
            rate = (fp_target - self._target) / (t - self._target_t)
        else:
            rate = self._rate  # the same time again: no new rate
        if abs(rate - (self._rate if math.isfinite(self._rate) else rate)) > 1e-6 / self.T:
            self._changed_t, self._anchor = t, None  # a new segment of the reference
            self._ramp_t, self._seg = t, None
        self._target, self._rate, self._target_t = fp_target, rate, t
        held = self._grasping  # only a held tissue ties the force to the stretch
        if not held:
            self._anchor = None
            return
        if abs(rate) < 1e-9:
            self._steady(t, sup)
        elif rate > 0:
            self._ramp(t, sup)

    def _steady(self, t: float, sup: Any) -> None:
        s = self.settings
        if t - self._changed_t < s.drift_settle_s:
            return
        if self._anchor is None:
            if abs(self.F_s - self._target) > s.drift_settle_band_N:
                return  # the estimate still on its way to the target: the jaws move for it
            self._anchor = (t, self.x_s, self.F_s)
            self.k_N_per_mm = self._secant()
            return
        t0, x0, F0 = self._anchor
        dx, dF = self.x_s - x0, self.F_s - F0
        # the jaws' motion the estimate's change does not explain (an estimate that changes
        # with the jaws still is no evidence: the estimators' own offsets move as the sheath's
        # friction turns, measured at theta 10 deg)
        k_dx = self.k_N_per_mm * dx
        unseen = max(0.0, k_dx - max(dF, 0.0)) if dx > 0 else min(0.0, k_dx - min(dF, 0.0))
        # in force (the tissue's secant), or in distance whatever the tissue (a stiffening
        # tissue stretched from a grasp at F_p* = 0 is far stiffer than k_min says). The
        # distance rule: at F_p* = 0 only (a pull to a small steady target moves a soft
        # tissue's jaws that far for a few hundredths of a newton, measured in chicken and
        # beef resections) and forward only (a grasp closing on a slack tissue lets the jaws
        # back a millimetre, measured on chicken; a zero drifting up is caught by the force)
        unseen_on = dx > 0 and self._target == 0.0 and dF < 0.5 * s.drift_creep_N * dx
        far = unseen_on and dx > s.drift_creep_mm
        pk = self.peaks
        key = "creep_on_N" if unseen > 0 else "creep_back_N"
        pk[key] = max(pk[key], abs(unseen))
        if unseen_on:
            pk["creep_mm"] = max(pk["creep_mm"], dx)
        if unseen > s.drift_creep_N or -unseen > s.drift_creep_back_N or far:
            way = "on" if dx > 0 else "back"
            self._fire(
                t,
                sup,
                f"the jaws moved {way} {abs(dx):.2f} mm in {t - t0:.1f} s at a steady F_p* "
                f"while F_p read {dF:+.3f} N: the tissue ({self.k_N_per_mm:.2f} N/mm) says "
                f"{k_dx:+.3f} N; the gauge's zero drifts (or the tissue slips)",
            )

    def _ramp(self, t: float, sup: Any) -> None:
        """The tissue's secant along the stretch, per ``drift_seg_mm`` of new stretch in the
        ramp, against its highest in this ramp (see the module docstring)."""
        s = self.settings
        if t - self._ramp_t < s.drift_settle_s:
            self._ramp_F = self.F_s
            return  # the jaws take up the ramp first
        if self.F_s - self._ramp_F < s.drift_ramp_arm_N or self._seg is None:
            self._seg, self._k_top, self._soft_last = (self.x_s, self.F_s), -math.inf, 0.0
            return  # the tissue's slack first (a pull from a push, its soft start)
        xa, Fa = self._seg
        if self.x_s - xa < s.drift_seg_mm:
            return  # (the jaws going back, as in a limit cycle, make no segment)
        k = (self.F_s - Fa) / (self.x_s - xa)
        self._seg = (self.x_s, self.F_s)
        top = self._k_top = max(self._k_top, k)
        soft = 1.0 - k / top if top > 0 else 0.0
        both, self._soft_last = min(soft, self._soft_last), soft  # two segments on end
        self.peaks["ramp_soften"] = max(self.peaks["ramp_soften"], both)
        if both > s.drift_soften:
            self._fire(
                t,
                sup,
                f"the tissue's secant fell to {k:.3f} N/mm from {top:.3f} N/mm along the "
                f"stretch in a steady F_p* ramp ({self._rate:.3f} N/s): a stiffening tissue "
                "only stiffens; the gauge's zero drifts down (or the tissue slips)",
            )

    def _secant(self) -> float:
        """The tissue's loading secant (dF / dx of the low-passed estimate and position over
        the last second the jaws loaded it by 0.2 mm or more: the top of the last ramp),
        within [k_min, k_max]; k_min before any loading (the grasp)."""
        s = self.settings
        k = self._k_load if math.isfinite(self._k_load) else s.drift_k_min_N_per_mm
        return min(max(k, s.drift_k_min_N_per_mm), s.drift_k_max_N_per_mm)

    def _fire(self, t: float, sup: Any, cause: str) -> None:
        self.fired = True
        sup.request(t, "gauge_drift", True, cause)

    # ------------------------------------------------------------------ the zero
    def _zero(self, t: float, est: Estimate, sup: Any) -> None:
        s = self.settings
        grasping = math.isfinite(est.Fg_N) and est.Fg_N > s.drift_grasp_Fg_N
        start = grasping and not self._grasping
        if grasping != self._grasping:
            self._grasping = grasping
            self._anchor, self._k_load = None, math.nan
        if not grasping:
            return
        age = getattr(est, "zero_age_s", math.nan)
        rate = s.zero_drift_N_per_s
        stale = math.isfinite(age) and age * rate > s.zero_budget_N
        old = (
            f"the gauge's zero is {age:.0f} s old: at {rate:g} N/s it may be "
            f"{age * rate:.3f} N off (budget {s.zero_budget_N:g} N)"
        )
        if start and (not math.isfinite(age) or stale):
            why = (
                "no tare with the jaws open before this grasp (the estimator tracks no zero)"
                if not math.isfinite(age)
                else old
            )
            refuse = s.untared == "refuse"
            name = "zero_refused" if refuse else "zero_untrusted"
            sup.request(t, name, True, why + ("; refused" if refuse else ""))
            self._zero_said = True
        elif stale and not self._zero_said:
            why = old + ": tare with the jaws open before the next grasp"
            sup.request(t, "zero_untrusted", True, why)
            self._zero_said = True
