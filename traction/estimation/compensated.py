"""A latency-compensated force estimator for the loop rate (the MPC's default).

The paper's estimate of F_s (and so of F_p) changes only when a camera frame arrives (30 Hz)
and lags by the camera's latency. Here the spring deformation is predicted every period from
the encoder, t_s = d_u + delta, and the offset delta (jaw travel, cable stretch) is corrected
by each camera frame against d_u *at the frame's own capture time* (interpolated from a short
history), so the latency drops out. delta is a random walk estimated by a scalar Kalman filter
at its steady-state gain; an innovation beyond ``jump_sigma`` standard deviations (the jaws
closing on the tissue, a slip) resets delta to the frame's value. F_g = G F_d and
F_p = F_d - k_s t_s use the fast gauge.

Internals are exposed (``delta_mm``, ``gain``, ``innovation_mm``, ``prior_mm``) for tests
and plots. The full multi-rate observer of the model is a later, richer estimator.
"""

from __future__ import annotations

import dataclasses
import math

from traction.contracts import Measurement
from traction.estimation.common import History, estimate_from_spring, nonfinite
from traction.estimation.paper import Estimate
from traction.estimation.tare import Tare
from traction.model.geometry import grasp_ratio
from traction.model.params import ModelParams
from traction.settings import param, validate


@dataclasses.dataclass(frozen=True)
class CompensatedSettings:
    q_mm2: float = param(
        1e-6,
        lo=0.0,
        lo_open=True,
        unit="mm^2",
        doc="random-walk variance of delta per camera frame",
    )
    r_mm2: float = param(
        9e-6, lo=0.0, lo_open=True, unit="mm^2", doc="camera noise variance on t_s"
    )
    history_s: float = param(1.0, lo=0.05, unit="s", doc="encoder history for latency")
    stale_after_s: float = param(
        0.2, lo=0.0, lo_open=True, unit="s", doc="a camera frame older than this is reported stale"
    )
    jump_sigma: float = param(
        4.0,
        lo=0.0,
        lo_open=True,
        allow_inf=True,
        doc="an innovation beyond this many sigma resets delta to it",
    )

    def __post_init__(self) -> None:
        validate(self)

    @property
    def prior_var_mm2(self) -> float:
        """Steady-state prior variance of the random walk observed with noise."""
        q, r = self.q_mm2, self.r_mm2
        return (q + math.sqrt(q * q + 4 * q * r)) / 2

    @property
    def gain(self) -> float:
        """Steady-state Kalman gain."""
        return self.prior_var_mm2 / (self.prior_var_mm2 + self.r_mm2)


class CompensatedEstimator:
    """See the module docstring."""

    name = "compensated"

    def __init__(self, params: ModelParams, settings: CompensatedSettings | None = None):
        self.params = params
        self.settings = settings or CompensatedSettings()
        self.G = grasp_ratio(params)
        self.gain = self.settings.gain
        self.innovation_sigma_mm = math.sqrt(self.settings.prior_var_mm2 + self.settings.r_mm2)
        self.reset()

    def reset(self) -> None:
        self.delta_mm = 0.0
        self.prior_mm = 0.0
        self.innovation_mm = 0.0
        self.frame_id: int | None = None
        self.jumps = 0
        self.history = History(self.settings.history_s, "du")
        self.tare = Tare()

    def tare_begin(self, t: float) -> None:
        """The jaws are open and still from now: a tare (:mod:`traction.estimation.tare`)."""
        self.tare.begin()

    def tare_end(self, t: float) -> tuple[float, int]:
        return self.tare.end(t)

    def update(self, m: Measurement) -> Estimate:
        s = self.settings
        m = self.tare.apply(m)
        bad = nonfinite(time=m.time_s, F_d=m.Fd_N, d_l=m.dl_mm, d_u=m.du_mm)
        if not bad:
            self.history.append(m.time_s, du=m.du_mm)
            if m.cam_frame_id != self.frame_id and math.isfinite(m.ts_mm):
                self.frame_id = m.cam_frame_id
                self.prior_mm = self.delta_mm
                du_then = self.history.at("du", m.cam_time_s)
                self.innovation_mm = m.ts_mm - du_then - self.prior_mm
                jump = abs(self.innovation_mm) > s.jump_sigma * self.innovation_sigma_mm
                self.jumps += jump
                k = 1.0 if jump else self.gain
                self.delta_mm = self.prior_mm + k * self.innovation_mm
        stale = m.camera_age_s > s.stale_after_s
        problem = f"camera frame {m.camera_age_s:.3f} s old" if stale else ""
        return estimate_from_spring(
            self.params, self.G, m, m.du_mm + self.delta_mm, bad, problem, self.tare.age(m.time_s)
        )
