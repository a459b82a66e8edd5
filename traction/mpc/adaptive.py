"""The adaptive MPC: the MPC fed with the tissue identified online (``mpc-adaptive``).

Each step the :class:`~traction.estimation.tissue_id.TissueID` (the viscoelastic
regression, its prior the nominal tissue) is updated from the estimate; when it is confident,
the stiffness the horizon sees becomes the MPC's k_t: the elastic tangent at the present
displacement (the strain-stiffening law relinearized where the jaws are) plus the relaxation
branch's k_r (the horizon, 0.2 s, is short against the branch's 2.5 s: there it acts as a
spring), and the identified c_t. Both are kept within [``lo``, ``hi``] times the nominal
values and changed only when k_t moved by more than ``min_change``: only the QP's data
change, its structure does not (the OSQP and the generated paths alike).
"""

from __future__ import annotations

from typing import Any

from traction.contracts import Command, Estimate
from traction.control.base import Controller
from traction.control.modes import ModeSchedule
from traction.estimation.tissue_id import TissueID, TissueIDSettings
from traction.model.params import ModelParams
from traction.mpc.controller import MPC, MPCSettings
from traction.reference import Reference


class AdaptiveMPC(Controller):
    name = "mpc-adaptive"

    def __init__(
        self,
        params: ModelParams,
        settings: MPCSettings | None = None,
        schedule: ModeSchedule | None = None,
        lo: float = 0.25,
        hi: float = 4.0,
        min_change: float = 0.05,
    ) -> None:
        self.params = params
        self.mpc = MPC(params, settings, schedule)
        self.tid = TissueID(
            TissueIDSettings(
                kt_init=params.kt_N_per_mm,
                ct_init=params.ct_N_s_per_mm,
                period_s=self.mpc.settings.period_s,
            )
        )
        self.lo, self.hi, self.min_change = lo, hi, min_change
        self.reset()

    @property
    def status(self) -> int:
        return self.mpc.status

    def reset(self) -> None:
        self.mpc.reset()
        self.tid.reset()
        self.mpc.tissue = None
        self.updates = 0
        self._used = (self.params.kt_N_per_mm, self.params.ct_N_s_per_mm)

    def pop_events(self):
        return self.mpc.pop_events()

    @property
    def engine_fallback(self) -> str | None:
        """Why its MPC runs osqp where the generated step was asked for (the loop's
        ``engine_fallback`` event; it was said for the plain MPC only)."""
        return self.mpc.engine_fallback

    def __call__(self, t: float, est: Estimate, ref: Reference) -> Command:
        v = self.mpc.v_hat.sum() if self.mpc.model.nx == 4 else self.mpc.u_prev.sum()
        self.tid.update(est, float(v))
        if self.tid.confident:
            kt0, ct0 = self.params.kt_N_per_mm, self.params.ct_N_s_per_mm
            kt = min(max(self.tid.kt_short, self.lo * kt0), self.hi * kt0)
            ct = min(max(self.tid.ct, 0.0), self.hi * ct0)
            if abs(kt - self._used[0]) > self.min_change * self._used[0]:
                self.mpc.set_tissue((kt, ct))
                self._used = (kt, ct)
                self.updates += 1
        return self.mpc(t, est, ref)

    def describe(self) -> dict[str, Any]:
        return {
            **self.mpc.describe(),
            "controller": self.name,
            "adaptive": {"lo": self.lo, "hi": self.hi, "min_change": self.min_change},
        }
