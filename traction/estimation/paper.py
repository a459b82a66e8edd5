"""The paper's force estimator (eqs. 1-4): the latest camera frame held between frames."""

from __future__ import annotations

import math

from traction.contracts import Estimate, Measurement
from traction.estimation.tare import Tare
from traction.model.geometry import grasp_ratio
from traction.model.params import ModelParams


class PaperEstimator:
    """F_s = k_s t_s (latest frame), F_p = F_d - F_s, F_g = G(theta) F_d.

    The model state follows the paper's kinematics: d_s = d_l, d_p = d_l + d_u.
    Tissue parameters are the nominal ones (no identification). A tare
    (:meth:`tare_begin`, :meth:`tare_end`) takes its zero off F_d; none is taken unless asked.
    """

    name = "paper"

    def __init__(self, params: ModelParams) -> None:
        self.params = params
        self.G = grasp_ratio(params)
        self.tare = Tare()

    def reset(self) -> None:
        self.tare.reset()

    def tare_begin(self, t: float) -> None:
        self.tare.begin()

    def tare_end(self, t: float) -> tuple[float, int]:
        return self.tare.end(t)

    def update(self, m: Measurement) -> Estimate:
        p = self.params
        m = self.tare.apply(m)
        Fs = p.ks_N_per_mm * m.ts_mm
        Fp = m.Fd_N - Fs
        Fg = self.G * m.Fd_N
        values = {"time": m.time_s, "F_d": m.Fd_N, "t_s": m.ts_mm, "d_l": m.dl_mm, "d_u": m.du_mm}
        bad = [k for k, v in values.items() if not math.isfinite(v)]
        return Estimate(
            time_s=m.time_s,
            Fg_N=Fg,
            Fp_N=Fp,
            Fs_N=Fs,
            Fd_N=m.Fd_N,
            dp_mm=m.dl_mm + m.du_mm,
            ds_mm=m.dl_mm,
            ts_mm=m.ts_mm,
            kt_N_per_mm=p.kt_N_per_mm,
            ct_N_s_per_mm=p.ct_N_s_per_mm,
            camera_age_s=m.camera_age_s,
            healthy=not bad,
            problem=f"non-finite {', '.join(bad)}" if bad else "",
            du_mm=m.du_mm,
            zero_age_s=self.tare.age(m.time_s),
        )
