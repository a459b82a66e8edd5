"""The paper's traction state space, derived from the symbolic equations (eqs. 5-9).

States x = [d_p, d_s] (jaw and spring-base displacement relative to the tissue, mm), inputs
u = [u1, u2] (lower and upper driver velocity, mm/s), outputs y = [F_g, F_p] (N).
Kinematics: d_p = d_l + d_u, d_s = d_l, so x' = [u1 + u2, u1] and t_s = d_p - d_s.
Forces: F_p = tissue(d_p, d_p'), F_s = k_s t_s, F_d = F_p + F_s, F_g = G(theta) F_d.
A, B, C, D are ``casadi.jacobian`` of these expressions at an operating point, never typed in;
for the Kelvin-Voigt law they are constant and equal the paper's closed forms.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence

import casadi as ca
import numpy as np
import scipy.linalg

from traction.model.geometry import grasp_ratio_expr
from traction.model.params import ModelParams
from traction.model.tissue import KelvinVoigt, TissueLaw

#: Names of the geometry/spring part of the parameter vector, in order.
BASE_PARAM_NAMES = ("l2_mm", "l3_mm", "alpha0_rad", "theta_rad", "ks_N_per_mm")


@dataclasses.dataclass(frozen=True)
class LinearModel:
    """x' = A x + B u, y = C x + D u (continuous, ``dt_s is None``) or its ZOH discrete form."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt_s: float | None = None
    state_names: tuple[str, ...] = ("dp_mm", "ds_mm")
    input_names: tuple[str, ...] = ("u1_mm_s", "u2_mm_s")
    output_names: tuple[str, ...] = ("Fg_N", "Fp_N")

    def discretize(self, dt_s: float) -> LinearModel:
        """Exact zero-order-hold discretization with period ``dt_s`` (s)."""
        if self.dt_s is not None:
            raise ValueError("model is already discrete")
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s = {dt_s!r} must be a positive, finite period in seconds")
        n, m = self.B.shape
        M = np.zeros((n + m, n + m))
        M[:n, :n], M[:n, n:] = self.A, self.B
        E = scipy.linalg.expm(M * dt_s)
        return dataclasses.replace(self, A=E[:n, :n], B=E[:n, n:], dt_s=dt_s)

    def ctrb(self) -> np.ndarray:
        n = self.A.shape[0]
        return np.hstack([np.linalg.matrix_power(self.A, k) @ self.B for k in range(n)])

    def obsv(self) -> np.ndarray:
        n = self.A.shape[0]
        return np.vstack([self.C @ np.linalg.matrix_power(self.A, k) for k in range(n)])

    def rank_ctrb(self) -> int:
        return int(np.linalg.matrix_rank(self.ctrb()))

    def rank_obsv(self) -> int:
        return int(np.linalg.matrix_rank(self.obsv()))


class TractionModel:
    """Symbolic traction model for one tissue law; CasADi Functions are built once.

    Parameter vector ``p`` = ``BASE_PARAM_NAMES`` + the law's ``param_names``.
    With ``actuator_tau_s`` the drivers' first-order velocity lag is part of the model:
    states [d_p, d_s, v1, v2], v_i' = (u_i - v_i)/tau, x' = [v1 + v2, v1], and the forces see
    the drivers' velocities (D = 0). Without it (default) it is the paper's model.
    """

    def __init__(self, law: TissueLaw | None = None, actuator_tau_s: float | None = None) -> None:
        self.law = law or KelvinVoigt()
        self.actuator_tau_s = actuator_tau_s
        if actuator_tau_s is not None and not actuator_tau_s > 0:
            raise ValueError(f"actuator_tau_s = {actuator_tau_s!r} must be > 0 (or None)")
        self.param_names = BASE_PARAM_NAMES + self.law.param_names
        lag = actuator_tau_s is not None
        self.nx = 4 if lag else 2
        x = ca.SX.sym("x", self.nx)
        u = ca.SX.sym("u", 2)
        p = ca.SX.sym("p", len(self.param_names))
        l2, l3, alpha0, theta, ks = (p[i] for i in range(5))
        pt = p[5:]
        dp, ds = x[0], x[1]
        v = x[2:4] if lag else u
        xdot = ca.vertcat(v[0] + v[1], v[0])
        if lag:
            xdot = ca.vertcat(xdot, (u - v) / actuator_tau_s)
        Fp = self.law.force(dp, xdot[0], pt)
        Fs = ks * (dp - ds)
        Fd = Fp + Fs
        G = grasp_ratio_expr(theta, alpha0, l2, l3)
        y = ca.vertcat(G * Fd, Fp)
        self.dynamics = ca.Function("dynamics", [x, u, p], [xdot], ["x", "u", "p"], ["xdot"])
        self.outputs = ca.Function(
            "outputs", [x, u, p], [y, Fd, Fs], ["x", "u", "p"], ["y", "Fd", "Fs"]
        )
        self.jacobians = ca.Function(
            "jacobians",
            [x, u, p],
            [ca.jacobian(xdot, x), ca.jacobian(xdot, u), ca.jacobian(y, x), ca.jacobian(y, u)],
            ["x", "u", "p"],
            ["A", "B", "C", "D"],
        )

    def param_vector(
        self, params: ModelParams, tissue: Sequence[float] | None = None
    ) -> np.ndarray:
        """Numeric ``p`` from model params; ``tissue`` overrides the law's parameters
        (default for Kelvin-Voigt: the params' k_t, c_t)."""
        base = [params.l2_mm, params.l3_mm, params.alpha0_rad, params.theta_rad, params.ks_N_per_mm]
        if tissue is None:
            if not isinstance(self.law, KelvinVoigt):
                raise ValueError(f"tissue parameters {self.law.param_names} are required")
            tissue = (params.kt_N_per_mm, params.ct_N_s_per_mm)
        if len(tissue) != len(self.law.param_names):
            raise ValueError(f"expected tissue parameters {self.law.param_names}, got {tissue}")
        return np.array(base + [float(v) for v in tissue])

    def linearize(
        self,
        params: ModelParams,
        tissue: Sequence[float] | None = None,
        x0: Sequence[float] | None = None,
        u0: Sequence[float] = (0.0, 0.0),
    ) -> LinearModel:
        """Continuous linear model at operating point (x0, u0) (default: rest)."""
        p = self.param_vector(params, tissue)
        x0 = np.zeros(self.nx) if x0 is None else x0
        A, B, C, D = (np.array(M, dtype=float) for M in self.jacobians(x0, u0, p))
        names = ("dp_mm", "ds_mm", "v1_mm_s", "v2_mm_s")[: self.nx]
        return LinearModel(A, B, C, D, state_names=names)

    def output(
        self, params: ModelParams, x, u, tissue: Sequence[float] | None = None
    ) -> tuple[np.ndarray, float, float]:
        """(y = [F_g, F_p], F_d, F_s) at state x and input u."""
        y, Fd, Fs = self.outputs(x, u, self.param_vector(params, tissue))
        return np.array(y, dtype=float).ravel(), float(Fd), float(Fs)


@functools.cache
def kelvin_voigt_model() -> TractionModel:
    """The paper's model (Kelvin-Voigt tissue), built once per process."""
    return TractionModel(KelvinVoigt())


def paper_state_space(params: ModelParams, theta_deg: float | None = None) -> LinearModel:
    """The paper's continuous state space at ``theta_deg`` (default: the params' theta)."""
    if theta_deg is not None:
        params = params.with_(theta_deg=theta_deg)
    return kelvin_voigt_model().linearize(params)
