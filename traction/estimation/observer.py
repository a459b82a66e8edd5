"""A multi-rate observer: the spring deformation at loop rate, corrected by the 30 Hz camera.

Model (the cable between the upper driver and the forceps head, see the simulated plant):
the cable travels d_u = t_s + c0 + c1 F_d, where c0 is the jaw travel (an offset) and c1
the cable's compliance. So between camera frames the spring deformation is predicted from the
encoder and the fast gauge, t_s = d_u - c0 - c1 F_d, and theta = [c0, c1] is the state of a
Kalman filter (random walks, process noise ``q0``, ``q1`` per control period). Each camera
frame is a measurement of t_s at the frame's *own capture time*: d_u and F_d at that time are
interpolated from a short history, so the camera's latency drops out of the correction.

Forces: F_s = k_s t_s, F_p = F_d - F_s, F_g = G F_d. The filter exposes its prior and
posterior state and covariance, gain and innovation (filterpy style). When no frame has
arrived for ``stale_frames`` frame periods it flags the stream (the estimate's ``problem``)
while the covariance keeps growing; an innovation beyond ``jump_sigma`` (the jaws closing on
the tissue, a slip) re-opens the covariance so the filter re-learns at once.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from traction.contracts import Measurement
from traction.estimation.common import (
    History,
    estimate_from_spring,
    nonfinite,
    offset_compliance_correct,
)
from traction.estimation.paper import Estimate
from traction.estimation.tare import Tare
from traction.model.geometry import grasp_ratio
from traction.model.params import ModelParams
from traction.settings import param, validate


@dataclasses.dataclass(frozen=True)
class ObserverSettings:
    q0_mm2: float = param(1e-8, lo=0.0, unit="mm^2", doc="offset random walk, per period")
    q1_mm2_N2: float = param(1e-9, lo=0.0, unit="(mm/N)^2", doc="compliance random walk")
    r_mm2: float = param(9e-6, lo=0.0, lo_open=True, unit="mm^2", doc="camera noise on t_s")
    p0_mm2: float = param(0.04, lo=0.0, lo_open=True, unit="mm^2", doc="initial offset var")
    p1_mm2_N2: float = param(1e-3, lo=0.0, lo_open=True, unit="(mm/N)^2")
    jump_sigma: float = param(5.0, lo=0.0, lo_open=True, allow_inf=True)
    history_s: float = param(1.0, lo=0.05, unit="s")
    camera_rate_hz: float = param(30.0, lo=1.0, unit="Hz")
    stale_frames: float = param(2.5, lo=1.0, doc="frame periods without a new frame: flagged")

    def __post_init__(self) -> None:
        validate(self)


class ObserverEstimator:
    """See the module docstring."""

    name = "observer"

    def __init__(self, params: ModelParams, settings: ObserverSettings | None = None) -> None:
        self.params = params
        self.settings = settings or ObserverSettings()
        self.G = grasp_ratio(params)
        self.reset()

    def reset(self) -> None:
        s = self.settings
        self.x = np.zeros(2)  # [c0 mm, c1 mm/N]
        self.P = np.diag([s.p0_mm2, s.p1_mm2_N2])
        self.Q = np.diag([s.q0_mm2, s.q1_mm2_N2])
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()
        self.K = np.zeros(2)
        self.innovation_mm = 0.0
        self.innovation_var_mm2 = 0.0
        self.frame_id: int | None = None
        self.last_frame_time = -math.inf  # capture time of the newest frame
        self.last_arrival = -math.inf  # when it arrived (the measurement's time)
        self.jumps = 0
        self.stale = False
        self.history = History(s.history_s, "du", "Fd")
        self.tare = Tare()

    def tare_begin(self, t: float) -> None:
        """The jaws are open and still from now: a tare (:mod:`traction.estimation.tare`)."""
        self.tare.begin()

    def tare_end(self, t: float) -> tuple[float, int]:
        return self.tare.end(t)

    def ts_variance(self, Fd: float) -> float:
        """Variance of the predicted t_s (mm^2) at gauge reading ``Fd``."""
        h = np.array([1.0, Fd])
        return float(h @ self.P @ h)

    def _correct(self, z: float, du: float, Fd: float) -> None:
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()
        self.innovation_var_mm2 = offset_compliance_correct(self, z, du, Fd)

    def update(self, m: Measurement) -> Estimate:
        s = self.settings
        m = self.tare.apply(m)
        bad = nonfinite(time=m.time_s, F_d=m.Fd_N, d_l=m.dl_mm, d_u=m.du_mm)
        if not bad:
            self.P = self.P + self.Q  # time update: theta is a random walk
            self.history.append(m.time_s, du=m.du_mm, Fd=m.Fd_N)
            new = m.cam_frame_id >= 0 and m.cam_frame_id != self.frame_id
            if new and math.isfinite(m.ts_mm) and math.isfinite(m.cam_time_s):
                self.frame_id = m.cam_frame_id
                self.last_frame_time = m.cam_time_s
                self.last_arrival = m.time_s
                c = m.cam_time_s
                self._correct(m.ts_mm, self.history.at("du", c), self.history.at("Fd", c))
        if self.last_arrival == -math.inf and math.isfinite(m.time_s):
            self.last_arrival = m.time_s  # the first time seen sets the clock (a NaN never)
        frame_period = 1.0 / s.camera_rate_hz
        self.stale = m.time_s - self.last_arrival > s.stale_frames * frame_period
        # a plain float (the same value): numpy scalars make every reader of the estimate copy it
        ts = float(m.du_mm - self.x[0] - self.x[1] * m.Fd_N)
        problem = ""
        if self.stale:
            problem = f"camera stream stale: no new frame for {m.time_s - self.last_arrival:.3f} s"
        return estimate_from_spring(
            self.params, self.G, m, ts, bad, problem, self.tare.age(m.time_s)
        )
