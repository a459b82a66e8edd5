"""The transmission-aware estimator: forces through the calibrated instrument, with a bound.

Where the paper's estimator reads the gauge as the jaws' cable force, this one reads it as what
it is, the cable's force at the proximal end of the sheath, through a calibration
(:mod:`traction.calibration`, the model in :mod:`traction.model.transmission`):

1. **The gauge**: ``F_prox = (F_d - z) / gain``. The zero ``z`` is a slow Kalman state (a
   random walk at the drift's stated rate): it starts at the calibrated zero and its bound
   grows with the drift; each camera frame that shows the spring at rest with the jaws open
   (``|t| < rest_mm``, the driver at its start) measures it, since then the proximal force is
   inside the sheath's band about zero.
2. **The sheath**: the jaw-side force ``F_j`` lies in the stick band's inverse
   (:func:`~traction.model.transmission.jaw_band`). While the cable slides it sits on the
   band's edge; while it sticks the jaw side does not move. So ``F_j`` is a play operator inside
   the band (``sheath = "play"``), its direction (``sliding``: +1 proximal, -1 distal, 0
   stuck) exposed. ``sheath = "direction"`` (the default) also reads the cable's motion at the
   sheath's friction point (``x = play(d_u) - F_prox / k_1``): moving more than ``slide_mm``
   over ``slide_window_s``, the cable slides, so ``F_j`` is on that edge of the band (the
   proximal end pulling: the low edge; the jaws pulling it, in a pull: the high one).
   ``sheath = "middle"`` takes the band's middle.
3. **The spring at loop rate**: the observer's structure (:mod:`traction.estimation.observer`)
   with the upper driver's output behind its calibrated play and the jaw-side force:
   ``t = play(d_u) - c0 - c1 F_j``, ``[c0, c1]`` a Kalman state corrected by each camera frame
   at its own capture time, the reading less the calibrated offset.
4. **The forces**: ``F_s`` from the calibrated spring, ``F_p = F_j - F_s``, ``F_g = G F_j``.

**The bound** (``Fg_bound_N``, ``Fp_bound_N`` on the estimate): what is hard, added: the
distance from ``F_j`` to the band's farther edge (where in the band a stuck cable sits is not
observable), the spring guide's share of the friction (its split from the seal's is not
identified) and the last camera frame's innovation (the loop-rate prediction's miss, which a
closing jaw or a slip shows first); plus twice the standard deviation of what is statistical:
the zero's state, the gain's, the friction's, k_s's, n's, the offset's and G's calibrated
uncertainty at the present forces, and the spring's Kalman variance.
"""

from __future__ import annotations

import collections
import dataclasses
import math

import numpy as np

from traction.contracts import Estimate, Measurement
from traction.estimation.common import History, nonfinite, offset_compliance_correct
from traction.estimation.tare import Tare
from traction.model.params import ModelParams
from traction.model.transmission import (
    SPRING_FIT_RANGE_MM,
    TransmissionParams,
    jaw_band,
    spring_elastic,
)
from traction.settings import param, validate

SHEATH_MODES = ("direction", "play", "middle")


@dataclasses.dataclass(frozen=True)
class TransmissionSettings:
    """The transmission-aware estimator's settings (the calibration itself is not here: it is
    the estimator's model, given beside the forceps')."""

    sheath: str = dataclasses.field(
        default="direction", metadata={"doc": "direction | play | middle"}
    )
    slide_window_s: float = param(0.1, lo=0.0, lo_open=True, unit="s", doc="x's motion over")
    slide_mm: float = param(0.0003, lo=0.0, unit="mm", doc="x's motion that means sliding")
    # the seal's and the spring guide's friction flip together, so a calibration resolves
    # their sum only (traction.calibration.fit); this share of it is put at the spring guide
    guide_share: float = param(0.5, lo=0.0, hi=1.0, doc="share of the friction at the guide")
    q0_mm2: float = param(1e-8, lo=0.0, unit="mm^2", doc="spring offset random walk, per period")
    q1_mm2_N2: float = param(1e-9, lo=0.0, unit="(mm/N)^2", doc="compliance random walk")
    r_mm2: float = param(9e-6, lo=0.0, lo_open=True, unit="mm^2", doc="camera noise on t")
    p0_mm2: float = param(0.04, lo=0.0, lo_open=True, unit="mm^2")
    p1_mm2_N2: float = param(1e-3, lo=0.0, lo_open=True, unit="(mm/N)^2")
    jump_sigma: float = param(5.0, lo=0.0, lo_open=True, allow_inf=True)
    gauge_noise_N: float = param(0.003, lo=0.0, lo_open=True, unit="N", doc="gauge's noise")
    rest_mm: float = param(0.01, lo=0.0, unit="mm", doc="|t| below this: the spring at rest")
    history_s: float = param(1.0, lo=0.05, unit="s")
    camera_rate_hz: float = param(30.0, lo=1.0, unit="Hz")
    stale_frames: float = param(2.5, lo=1.0, doc="frame periods without a new frame: flagged")

    def __post_init__(self) -> None:
        if self.sheath not in SHEATH_MODES:
            from traction.settings import SettingsError

            raise SettingsError(
                f"TransmissionSettings.sheath = {self.sheath!r}: expected one of {SHEATH_MODES}"
            )
        validate(self)


class TransmissionEstimator:
    """See the module docstring. ``calibration`` is the instrument's
    :class:`~traction.model.transmission.TransmissionParams` (default: the drawings, with
    which this estimator is the observer with the paper's forces and a bound)."""

    name = "transmission"

    def __init__(
        self,
        params: ModelParams,
        settings: TransmissionSettings | None = None,
        calibration: TransmissionParams | None = None,
    ) -> None:
        self.params = params
        self.settings = settings or TransmissionSettings()
        self.calibration = calibration or TransmissionParams.nominal(params)
        self.reset()

    def reset(self) -> None:
        s, c = self.settings, self.calibration
        self.x = np.zeros(2)  # [c0 mm, c1 mm/N]
        self.P = np.diag([s.p0_mm2, s.p1_mm2_N2])
        self.Q = np.diag([s.q0_mm2, s.q1_mm2_N2])
        self.K = np.zeros(2)
        self.innovation_mm = 0.0
        self.jumps = 0
        # the gauge's zero: its value at the last correction (or the calibration's), and its
        # variance then; the drift's rate is unknown within its stated half-width, so the
        # zero's variance grows with the square of the time since
        self._zero0_N = c["gauge_zero_N"]
        self._zero0_var_N2 = (0.5 * c.uncertainty["gauge_zero_N"]) ** 2
        self._zero0_time: float | None = None
        self._drift_sd = 0.5 * c.uncertainty["gauge_drift_N_per_s"]
        self.zero_N = self._zero0_N
        self.zero_var_N2 = self._zero0_var_N2
        self.zero_updates = 0
        self._tare = Tare()  # the readings of a tare (tare_begin, tare_end)
        self.Fj_N = math.nan
        self.h_N = 0.0  # the spring guide's stop
        self._t_prev: float | None = None
        total = c["sheath_coulomb_N"] + c["spring_hyst_N"]
        self.H_guide_N = c["spring_hyst_N"] if c["spring_hyst_N"] > 0 else s.guide_share * total
        self.Fc_seal_N = total - self.H_guide_N
        self.band_N = (math.nan, math.nan)
        self.sliding = 0
        self.u_out: float | None = None
        self.x_cable = math.nan
        self._xs: collections.deque[float] = collections.deque()
        self._period = 0.0
        self.frame_id: int | None = None
        self.last_arrival = -math.inf
        self.last_time = math.nan
        self.stale = False
        self.du_start: float | None = None
        self.history = History(s.history_s, "u", "Fj")

    # -- pieces --------------------------------------------------------------------------

    def _zero_step(self, m: Measurement) -> None:
        if self._zero0_time is None:
            self._zero0_time = m.time_s
        dt = max(m.time_s - self._zero0_time, 0.0)
        self.zero_N = self._zero0_N + self.calibration["gauge_drift_N_per_s"] * dt
        self.zero_var_N2 = self._zero0_var_N2 + (self._drift_sd * dt) ** 2

    def _zero_correct(self, Fd: float) -> None:
        """A frame with the spring at rest, jaws open: the proximal force is in the band about
        a zero jaw force, [-F_c, F_c] at the gauge; a uniform's variance."""
        c = self.calibration
        Fc = c["sheath_coulomb_N"] + c["spring_hyst_N"]
        r = Fc**2 / 3.0 * c["gauge_gain"] ** 2 + self.settings.gauge_noise_N**2
        S = self.zero_var_N2 + r
        k = self.zero_var_N2 / S
        self.zero_N += k * (Fd - self.zero_N)
        self.zero_var_N2 *= 1.0 - k
        self._zero0_N, self._zero0_var_N2, self._zero0_time = (
            self.zero_N,
            self.zero_var_N2,
            self.last_time,
        )
        self.zero_updates += 1

    def tare_begin(self, t: float) -> None:
        """The jaws are open and still from now: a tare (:mod:`traction.estimation.tare`)."""
        self._tare.begin()

    def tare_end(self, t: float) -> tuple[float, int]:
        """The tare's mean is the zero, whatever the calibration's said: its variance is the
        sheath's band at rest (a bias that does not average out) and the noise's mean. A zero
        that moved since the calibration (more than its stated drift) is taken whole, where
        the frames at rest alone (each weighed against the calibration's zero) barely move it."""
        zero, n = self._tare.end(t)
        if n:
            c = self.calibration
            Fc = c["sheath_coulomb_N"] + c["spring_hyst_N"]
            var = Fc**2 / 3.0 * c["gauge_gain"] ** 2 + self.settings.gauge_noise_N**2 / n
            self.zero_N = self._zero0_N = zero
            self.zero_var_N2 = self._zero0_var_N2 = var
            self._zero0_time = t
            self.zero_updates += 1
        return zero, n

    def _spring(self, t: float) -> float:
        c = self.calibration
        return spring_elastic(t, c["ks_N_per_mm"], c["spring_n_per_mm"])

    # -- the step ------------------------------------------------------------------------

    def update(self, m: Measurement) -> Estimate:
        s, c = self.settings, self.calibration
        bad = nonfinite(time=m.time_s, F_d=m.Fd_N, d_l=m.dl_mm, d_u=m.du_mm)
        if bad:
            return self._estimate(m, bad, math.nan, "")
        if self._period == 0.0 and m.time_s > self.last_time:  # False while last_time is NaN
            self._period = m.time_s - self.last_time
        self.last_time = m.time_s
        self._tare.sample(m.Fd_N)
        self._zero_step(m)
        if self.du_start is None:
            self.du_start = m.du_mm
        # the upper driver's output behind its play
        b2 = 0.5 * c["backlash_upper_mm"]
        self.u_out = (
            m.du_mm if self.u_out is None else min(max(self.u_out, m.du_mm - b2), m.du_mm + b2)
        )
        # the gauge and the sheath
        Fprox = (m.Fd_N - self.zero_N) / c["gauge_gain"]
        lo, hi = jaw_band(Fprox, c["sheath_mu_theta"], self.Fc_seal_N)
        if not (math.isfinite(lo) and math.isfinite(hi)):  # a reading past a double's range
            return self._estimate(m, bad, math.nan, "")  # through the friction's inverse
        self.band_N = (lo, hi)
        # the cable at the sheath's friction point: the driver's output less the proximal
        # segment's stretch (stuck or sliding, F_prox = k1 (u - x)); the spring at this step,
        # predicted with the last jaw-side force; its guide's stop
        self.x_cable = float(self.u_out - Fprox / c["sheath_k_N_per_mm"])
        Fj_last = self.Fj_N if math.isfinite(self.Fj_N) else 0.5 * (lo + hi)
        t_pred = float(self.x_cable - self.x[0] - self.x[1] * Fj_last)
        if self._t_prev is not None:
            kh = c["spring_hyst_k_N_per_mm"]
            self.h_N = min(
                max(self.h_N + kh * (t_pred - self._t_prev), -self.H_guide_N), self.H_guide_N
            )
        self._t_prev = t_pred
        self._xs.append(self.x_cable)
        n = max(1, round(s.slide_window_s / self._period)) if self._period > 0 else 1
        while len(self._xs) > n + 1:
            self._xs.popleft()
        dx = self._xs[-1] - self._xs[0]
        if s.sheath == "middle" or not math.isfinite(self.Fj_N):
            Fj, self.sliding = 0.5 * (lo + hi), 0
        elif s.sheath == "direction" and abs(dx) > s.slide_mm:
            # the cable moves at the friction point: it slides, so F_j is on that edge (the
            # proximal end pulling: the low jaw-side edge; the jaws pulling it: the high one)
            self.sliding = 1 if dx > 0 else -1
            Fj = lo if dx > 0 else hi
        else:
            Fj = self.Fj_N
            if Fj < lo:
                Fj, self.sliding = lo, +1  # the proximal end pulls: sliding proximally
            elif Fj > hi:
                Fj, self.sliding = hi, -1  # the jaws pull the cable: sliding distally
            else:
                self.sliding = 0
        self.Fj_N = Fj
        self.P = self.P + self.Q
        self.history.append(m.time_s, u=self.x_cable, Fj=Fj)
        new = m.cam_frame_id >= 0 and m.cam_frame_id != self.frame_id
        if new and math.isfinite(m.ts_mm) and math.isfinite(m.cam_time_s):
            self.frame_id = m.cam_frame_id
            self.last_arrival = m.time_s
            ct = m.cam_time_s
            t_read = m.ts_mm - c["camera_offset_mm"]
            offset_compliance_correct(
                self, t_read, self.history.at("u", ct), self.history.at("Fj", ct)
            )
            at_start = abs(m.du_mm - self.du_start) < max(c["backlash_upper_mm"], 0.005) + 1e-3
            if abs(t_read) < s.rest_mm and at_start:
                self._zero_correct(m.Fd_N)
        if self.last_arrival == -math.inf:
            self.last_arrival = m.time_s
        self.stale = m.time_s - self.last_arrival > s.stale_frames / s.camera_rate_hz
        t = float(self.x_cable - self.x[0] - self.x[1] * Fj)
        problem = ""
        if self.stale:
            problem = f"camera stream stale: no new frame for {m.time_s - self.last_arrival:.3f} s"
        return self._estimate(m, bad, t, problem)

    def bounds(self, t: float) -> tuple[float, float]:
        """(F_g bound, F_p bound) in N at the present state: the band's part plus 2 sigma."""
        c, u = self.calibration, self.calibration.uncertainty
        lo, hi = self.band_N
        Fj = self.Fj_N
        # anywhere in the band: the edge a slide puts it on is a judgement from micrometres of
        # the cable's motion, so the bound does not lean on it
        band = max(hi - Fj, Fj - lo, 0.0)
        # on F_s (so F_p) only: the split of the friction between the seal and the spring
        # guide is not identified (the guide's stop may be off by up to the share put there),
        # and the spring's loop-rate prediction against the last frame (a jaw that closes, a
        # slip: what the filter has not learnt yet shows here first)
        ks = c["ks_N_per_mm"]
        spring_hard = self.H_guide_N + ks * abs(self.innovation_mm)
        gain = c["gauge_gain"]
        Fprox = abs(Fj)
        # 1 sigma of each statistical part (the uncertainties are 95 % half-widths)
        sd_zero = math.sqrt(self.zero_var_N2) / gain
        sd_gain = 0.5 * u["gauge_gain"] * Fprox / gain
        # the band's edges move with the friction's calibrated uncertainty
        sd_band = 0.5 * (u["sheath_mu_theta"] * abs(Fj) + u["sheath_coulomb_N"])
        sd_Fj = math.hypot(sd_zero, sd_gain, sd_band)
        h = np.array([1.0, Fj])
        sd_t = math.sqrt(max(float(h @ self.P @ h), 0.0) + self.settings.r_mm2)
        sd_Fs = math.hypot(
            ks * sd_t,
            0.5 * u["ks_N_per_mm"] * abs(t),
            0.5 * u["spring_n_per_mm"] * ks * abs(t * abs(t) - 0.75 * SPRING_FIT_RANGE_MM * t),
            ks * 0.5 * u["camera_offset_mm"],
        )
        G = c["G"]
        Fg_b = G * (band + 2.0 * sd_Fj) + u["G"] * abs(Fj)
        Fp_b = band + spring_hard + 2.0 * math.hypot(sd_Fj, sd_Fs)
        return Fg_b, Fp_b

    def _estimate(self, m: Measurement, bad: list[str], t: float, problem: str) -> Estimate:
        p, c = self.params, self.calibration
        Fj = self.Fj_N
        Fs = math.nan if bad else self._spring(t) + self.h_N
        Fg, Fp = c["G"] * Fj, Fj - Fs
        if bad or not all(math.isfinite(f) for f in (t, Fg, Fp, Fs)):
            # (every input finite, readings near a double's range can make the forces so:
            # no estimate then, never a healthy one that is not a number)
            nan = math.nan
            return Estimate(
                time_s=m.time_s,
                Fg_N=nan,
                Fp_N=nan,
                Fs_N=nan,
                Fd_N=m.Fd_N,
                dp_mm=nan,
                ds_mm=m.dl_mm,
                ts_mm=nan,
                kt_N_per_mm=p.kt_N_per_mm,
                ct_N_s_per_mm=p.ct_N_s_per_mm,
                camera_age_s=m.camera_age_s,
                healthy=False,
                problem=f"non-finite {', '.join(bad)}" if bad else "no finite estimate",
                du_mm=m.du_mm,
            )
        Fg_b, Fp_b = self.bounds(t)
        return Estimate(
            time_s=m.time_s,
            Fg_N=Fg,
            Fp_N=Fp,
            Fs_N=Fs,
            Fd_N=m.Fd_N,
            dp_mm=m.dl_mm + t,
            ds_mm=m.dl_mm,
            ts_mm=t,
            kt_N_per_mm=p.kt_N_per_mm,
            ct_N_s_per_mm=p.ct_N_s_per_mm,
            camera_age_s=m.camera_age_s,
            healthy=True,
            problem=problem,
            du_mm=m.du_mm,
            Fg_bound_N=Fg_b,
            Fp_bound_N=Fp_b,
            # the calibration's zero counts as measured at the run's start (its own age is
            # not in the calibration file); each frame at rest with the jaws open re-measures it
            zero_age_s=max(m.time_s - self._zero0_time, 0.0),
        )
