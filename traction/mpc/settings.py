"""The MPC's settings (:class:`MPCSettings`: horizon, weights, limits, solver) and the status
codes of its steps."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from traction.contracts import FG_MAX_N, FP_MAX_N, PERIOD_S
from traction.model.tissue import get_law
from traction.mpc.qp import Limits
from traction.settings import SettingsError, param, renamed_fields, validate

#: the MPC's QP solvers (MPCSettings.solver)
SOLVERS = ("auto", "osqp", "generated")
STATUS_OK = 0
STATUS_SOLVER_FALLBACK = 1
STATUS_ESTIMATE_FALLBACK = 2
#: OSQP's own answer, used after a check made it re-solve: its polishing had failed or it sat
#: beyond a constraint row by more than ``residual_tol`` (not a fallback: the command is the
#: QP's solution, to the tighter tolerance)
STATUS_RESOLVED = 3


@renamed_fields({"u1_max_mm_s": "v1_max_mm_s", "u2_max_mm_s": "v2_max_mm_s"})  # until 0.x
@dataclasses.dataclass(frozen=True)
class MPCSettings:
    """Horizon, weights, limits and solver settings. Limits default to the simulated drivers'.

    The drivers' and the forces' limits share their names with the run's limits
    (:class:`~traction.supervisor.SupervisorSettings`): a run's MPC plans inside those (see
    :func:`traction.registry.mpc_overrides`)."""

    horizon: int = param(20, lo=1, hi=400, doc="prediction steps N")
    period_s: float = param(PERIOD_S, lo=0.0, lo_open=True, hi=1.0, unit="s")
    prediction_dt_s: float = param(
        0.0, lo=0.0, hi=1.0, unit="s", doc="prediction interval; 0 = the loop period"
    )
    q_Fg: float = param(4.0e4, lo=0.0, unit="1/N^2", doc="F_g tracking weight")
    q_Fp: float = param(1.0e4, lo=0.0, unit="1/N^2", doc="F_p tracking weight")
    # move weights 30x the first round's (20, 50): on the hard bench (driver backlash, the
    # gauge's low-pass) those drove a 4 Hz limit cycle that set off the supervisor (true F_p
    # RMS 0.42-0.52 N on the traction profile); 30x is stable there and still damped with the
    # tissue's k_t off by -50 % (100x was not), see issue 13's note
    r_du1: float = param(600.0, lo=0.0, unit="(s/mm)^2", doc="lower driver move weight")
    r_du2: float = param(1500.0, lo=0.0, unit="(s/mm)^2", doc="upper driver move weight")
    w_u: float = param(1e-4, lo=0.0, unit="(s/mm)^2", doc="input weight")
    # the exact penalty must exceed the constraints' multipliers, which grow with the move
    # weights: 1e4 let F_g overshoot a 0.3 N soft limit by 0.048 N once r_du was raised
    rho1: float = param(2e5, lo=0.0, lo_open=True, doc="exact (L1) penalty on slacks")
    # a quadratic slack weight keeps targets on a soft bound (F_g* = 0) from being a
    # degenerate L1 corner for OSQP; exactness rests on rho1 alone
    rho2: float = param(1e4, lo=0.0, lo_open=True, doc="quadratic penalty on slacks")
    v1_max_mm_s: float = param(25.0, lo=0.0, lo_open=True, unit="mm/s")
    v2_max_mm_s: float = param(5.0, lo=0.0, lo_open=True, unit="mm/s")
    a1_max_mm_s2: float = param(
        400.0, lo=0.0, lo_open=True, unit="mm/s^2", doc="move limit per step = a_max * period"
    )
    a2_max_mm_s2: float = param(400.0, lo=0.0, lo_open=True, unit="mm/s^2")
    Fg_max_N: float = param(FG_MAX_N, lo=0.0, lo_open=True, unit="N", doc="tissue break")
    Fp_max_N: float = param(FP_MAX_N, lo=0.0, lo_open=True, unit="N", doc="tissue split")
    Fs_min_N: float = param(0.0, unit="N", doc="spring sensing range")
    Fs_max_N: float = param(5.0, unit="N")
    dp_inc_max_mm: float = param(20.0, lo=0.0, lo_open=True, unit="mm")
    dp_tot_max_mm: float = param(30.0, lo=0.0, lo_open=True, unit="mm")
    dist_q_N2: float = param(
        1e-4, lo=0.0, lo_open=True, unit="N^2", doc="disturbance random-walk variance per step"
    )
    dist_r_N2: float = param(
        1e-5, lo=0.0, lo_open=True, unit="N^2", doc="force-estimate noise variance"
    )
    tissue_law: str = "kelvin_voigt"
    actuator_tau_s: float = param(
        0.02, lo=0.0, unit="s", doc="drivers' velocity lag in the model; 0 = not modelled"
    )
    # the drivers' dead band, crossed by a backlash inverse (traction/control/backlash.py);
    # 0 = none; make_controller(plant=...) takes the plant's nominal
    backlash_lower_mm: float = param(0.0, lo=0.0, hi=1.0, unit="mm")
    backlash_upper_mm: float = param(0.0, lo=0.0, hi=1.0, unit="mm")
    max_iter: int = param(20000, lo=1, hi=10**6)  # 4000 fell short at the cold start
    eps_abs: float = param(1e-4, lo=0.0, lo_open=True, doc="OSQP tolerance (then polished)")
    eps_rel: float = param(1e-4, lo=0.0, lo_open=True)
    polish: bool = True
    # grasp mode: False = F_p held at its value on entering the mode; True = the lower driver
    # locked and F_p not weighted (for a grasp whose F_p estimate is poor while the jaws close)
    grasp_lock_lower: bool = False
    # the grasp before the pull: until the F_g estimate first reaches this, the jaws are
    # still closing (F_p's estimate means nothing yet): F_p unweighted, the lower driver held;
    # 0 = no gate. On chicken the MPC pulled while the jaws closed and slipped the tissue
    contact_Fg_N: float = param(
        0.05, lo=0.0, unit="N", doc="F_g estimate that marks contact; before it, no pull"
    )
    # "auto": the generated C step (built once into the cache) where a C compiler is, else
    # osqp; "osqp" (Python package, sparse form); "generated" (compiled C: generated_dir, or
    # the cache when it is empty). auto is the default: the same first move as osqp to 1e-5
    # mm/s at 1/24 of its time (benchmarks/solvers.py)
    solver: str = "auto"
    generated_dir: str = ""  # where `traction codegen` wrote the library ("" = the cache)
    # OSQP's eps_abs: an unpolished solution may sit that far beyond a bound
    limit_tol: float = param(1e-4, lo=0.0, unit="mm/s", doc="solver tolerance on hard limits")
    # OSQP at eps 1e-8 meets its rows to ~2e-6 (its criterion is scaled); the unchecked
    # answers at eps 1e-4 were off by up to 4e-4 mm/s
    residual_tol: float = param(
        1e-5,
        lo=0.0,
        doc="an OSQP answer beyond any constraint row by more (mm/s, N, mm) is re-solved",
    )

    def __post_init__(self) -> None:
        validate(self)
        if isinstance(self.horizon, float) or isinstance(self.max_iter, float):
            raise SettingsError("MPCSettings.horizon and max_iter must be integers")
        if not self.Fs_min_N < self.Fs_max_N:
            raise SettingsError(
                f"MPCSettings: Fs_min_N = {self.Fs_min_N} must be below Fs_max_N = {self.Fs_max_N}"
            )
        get_law(self.tissue_law)
        if self.solver not in SOLVERS:
            raise SettingsError(
                f"MPCSettings.solver = {self.solver!r}: choose one of {', '.join(SOLVERS)}"
            )
        if self.prediction_dt_s and self.prediction_dt_s < self.period_s:
            raise SettingsError(
                f"MPCSettings.prediction_dt_s = {self.prediction_dt_s} must be 0 (the loop "
                f"period) or at least period_s = {self.period_s}"
            )

    @property
    def dt_pred_s(self) -> float:
        """The prediction interval (the loop period unless set coarser)."""
        return self.prediction_dt_s or self.period_s

    @property
    def u_max(self) -> np.ndarray:
        return np.array([self.v1_max_mm_s, self.v2_max_mm_s])

    @property
    def du_max(self) -> np.ndarray:
        return np.array([self.a1_max_mm_s2, self.a2_max_mm_s2]) * self.period_s

    def limits(self) -> Limits:
        return Limits(
            self.u_max,
            self.du_max,
            self.Fg_max_N,
            self.Fp_max_N,
            self.Fs_min_N,
            self.Fs_max_N,
            self.dp_inc_max_mm,
            self.dp_tot_max_mm,
        )

    def disturbance_gain(self) -> float:
        q, r = self.dist_q_N2, self.dist_r_N2
        prior = (q + math.sqrt(q * q + 4 * q * r)) / 2
        return prior / (prior + r)
