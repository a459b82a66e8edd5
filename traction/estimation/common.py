"""Pieces the estimators share: input checks, a time-stamped history, forces from t_s."""

from __future__ import annotations

import bisect
import math
from collections import deque

import numpy as np

from traction.contracts import Measurement
from traction.estimation.paper import Estimate
from traction.model.params import ModelParams


def nonfinite(**values: float) -> list[str]:
    """Names of the values that are NaN or infinite."""
    return [k for k, v in values.items() if not math.isfinite(v)]


class History:
    """Recent samples of named signals, for looking them up at a frame's capture time."""

    def __init__(self, horizon_s: float, *names: str) -> None:
        self.horizon_s = horizon_s
        self.times: deque[float] = deque()
        self.series = {n: deque() for n in names}

    def __bool__(self) -> bool:
        return bool(self.times)

    def append(self, t: float, **values: float) -> None:
        self.times.append(t)
        for n, v in values.items():
            self.series[n].append(v)
        while self.times and self.times[0] < t - self.horizon_s:
            self.times.popleft()
            for s in self.series.values():
                s.popleft()

    def at(self, name: str, t: float) -> float:
        """Linear interpolation at ``t`` (held at the ends of the history)."""
        times, s = self.times, self.series[name]
        if t <= times[0]:
            return s[0]
        if t >= times[-1]:
            return s[-1]
        i = bisect.bisect_left(times, t)
        w = (t - times[i - 1]) / (times[i] - times[i - 1])
        return s[i - 1] + w * (s[i] - s[i - 1])


def offset_compliance_correct(est, z: float, u: float, F: float) -> float:
    """One camera frame's Kalman correction of ``est``'s ``[c0, c1]`` (``x``, ``P``) in
    ``t = u - c0 - c1 F``: the observers' shared step. A frame beyond ``jump_sigma`` re-opens
    the covariance (the relation changed: re-learn from this frame). Sets ``innovation_mm``,
    ``K``, ``jumps``; returns the innovation's variance before any re-opening."""
    s = est.settings
    h = np.array([-1.0, -F])  # t = u + h . x
    S = float(h @ est.P @ h) + s.r_mm2
    S0 = S
    est.innovation_mm = z - (u + float(h @ est.x))
    if abs(est.innovation_mm) > s.jump_sigma * math.sqrt(S):
        est.jumps += 1
        est.P = np.diag([s.p0_mm2, s.p1_mm2_N2])
        S = float(h @ est.P @ h) + s.r_mm2
    est.K = est.P @ h / S
    est.x = est.x + est.K * est.innovation_mm
    est.P = (np.eye(2) - np.outer(est.K, h)) @ est.P
    est.P = 0.5 * (est.P + est.P.T)
    return S0


def estimate_from_spring(
    params: ModelParams,
    G: float,
    m: Measurement,
    ts: float,
    bad: list[str],
    problem: str,
    zero_age_s: float = math.nan,
) -> Estimate:
    """The forces and state from a spring deformation ``ts`` (mm) and the gauge:
    F_s = k_s t_s, F_p = F_d - F_s, F_g = G F_d, d_p = d_l + t_s; d_u as measured."""
    Fs = params.ks_N_per_mm * ts
    return Estimate(
        time_s=m.time_s,
        Fg_N=G * m.Fd_N,
        Fp_N=m.Fd_N - Fs,
        Fs_N=Fs,
        Fd_N=m.Fd_N,
        dp_mm=m.dl_mm + ts,
        ds_mm=m.dl_mm,
        ts_mm=ts,
        kt_N_per_mm=params.kt_N_per_mm,
        ct_N_s_per_mm=params.ct_N_s_per_mm,
        camera_age_s=m.camera_age_s,
        healthy=not bad,
        problem=f"non-finite {', '.join(bad)}" if bad else problem,
        du_mm=m.du_mm,
        zero_age_s=zero_age_s,
    )
