"""Trivial controllers that exercise the loop before the PID and MPC exist.

- ``hold``: zero velocity.
- ``feedforward``: open loop; drives the paper model's state to the reference's static
  inverse, ignoring the measurements.
- ``decoupled-p``: a proportional loop per force through the model's static decoupling
  (F_g through t_s with the fast gauge, F_p through d_p with the camera-based estimate).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from traction.contracts import Command, Estimate
from traction.control.base import Controller
from traction.model.geometry import grasp_ratio
from traction.model.params import ModelParams
from traction.reference import Reference
from traction.settings import param, to_dict, validate


class Hold(Controller):
    name = "hold"

    def __call__(self, t: float, est: Estimate, ref: Reference) -> Command:
        return Command.hold()


def static_inverse(params: ModelParams, G: float, Fg: float, Fp: float) -> tuple[float, float]:
    """Paper-model state (d_p, t_s) in mm at rest giving forces (F_g, F_p)."""
    dp = Fp / params.kt_N_per_mm
    ts = (Fg / G - Fp) / params.ks_N_per_mm
    return dp, ts


class Feedforward(Controller):
    """u2 = d(t_s*)/dt, u1 = d(d_p*)/dt - u2 from the reference one period ahead."""

    name = "feedforward"

    def __init__(self, params: ModelParams, period_s: float) -> None:
        self.params, self.period_s = params, period_s
        self.G = grasp_ratio(params)

    def __call__(self, t: float, est: Estimate, ref: Reference) -> Command:
        T = self.period_s
        (fg0, fp0), (fg1, fp1) = ref.preview([t, t + T])
        dp0, ts0 = static_inverse(self.params, self.G, fg0, fp0)
        dp1, ts1 = static_inverse(self.params, self.G, fg1, fp1)
        u2 = (ts1 - ts0) / T
        return Command((dp1 - dp0) / T - u2, u2)


@dataclasses.dataclass(frozen=True)
class DecoupledPSettings:
    kg_per_s: float = param(3.0, lo=0.0, unit="1/s", doc="F_g loop bandwidth")
    kp_per_s: float = param(2.0, lo=0.0, unit="1/s", doc="F_p loop bandwidth")

    def __post_init__(self) -> None:
        validate(self)


class DecoupledP(Controller):
    """u2 = kg (F_g* - F_g)/(G k_s), u1 = kp (F_p* - F_p)/k_t - u2; holds when unhealthy."""

    name = "decoupled-p"

    def __init__(self, params: ModelParams, settings: DecoupledPSettings | None = None) -> None:
        self.params = params
        self.settings = settings or DecoupledPSettings()
        self.G = grasp_ratio(params)

    def __call__(self, t: float, est: Estimate, ref: Reference) -> Command:
        if not est.healthy:
            return Command.hold()
        fg, fp = ref.at(t)
        s, p = self.settings, self.params
        u2 = s.kg_per_s * (fg - est.Fg_N) / (self.G * p.ks_N_per_mm)
        up = s.kp_per_s * (fp - est.Fp_N) / p.kt_N_per_mm
        return Command(up - u2, u2)

    def describe(self) -> dict[str, Any]:
        return {"controller": self.name, "settings": to_dict(self.settings)}
