"""Algorithm 1's settings (:class:`ResectionSettings`, the paper's defaults) and the
strategies compared (:data:`STRATEGIES`: the controller and its modes in pull and hold)."""

from __future__ import annotations

import dataclasses

from traction.settings import SettingsError, param, validate

STATES = ("tare", "approach", "grasp", "pull", "hold", "check", "move_out", "done", "failed")


@dataclasses.dataclass(frozen=True)
class ResectionSettings:
    """Algorithm 1's parameters; defaults are the paper's (chicken). :meth:`beef` is the
    paper's variant for tougher tissue."""

    tare_s: float = param(
        0.5, lo=0.0, hi=10.0, unit="s",
        doc="still with the jaws open before the approach: the gauge's zero (0 = none)",
    )  # fmt: skip
    touch_Fp_N: float = param(-0.05, hi=0.0, unit="N", doc="touch threshold (pushing < 0)")
    Fg_target_N: float = param(0.3, lo=0.0, lo_open=True, unit="N")
    Fp0_N: float = param(0.25, lo=0.0, lo_open=True, unit="N", doc="first pull target")
    rho: float = param(0.8, lo=0.0, lo_open=True, hi=1.0, hi_open=True, doc="target reduction")
    dp_inc_max_mm: float = param(20.0, lo=0.0, lo_open=True, unit="mm")
    dp_tot_max_mm: float = param(30.0, lo=0.0, lo_open=True, unit="mm")
    cutoff_Fp_N: float = param(0.05, lo=0.0, lo_open=True, unit="N")
    reach_tol: float = param(0.05, lo=0.0, hi=0.5, doc="a force reached within this fraction")
    limit_tol_mm: float = param(0.1, lo=0.0, hi=5.0, unit="mm", doc="a pull limit reached within")
    approach_mm_s: float = param(1.0, lo=0.0, lo_open=True, unit="mm/s")
    approach_max_mm: float = param(10.0, lo=0.0, lo_open=True, unit="mm", doc="give up after")
    distance_per_cut_mm: float = param(10.0, lo=0.0, lo_open=True, unit="mm")
    distance_mm_s: float = param(4.0, lo=0.0, lo_open=True, unit="mm/s")
    max_extra_cuts: int = param(3, lo=0, hi=100)
    move_out_mm: float = param(5.0, lo=0.0, unit="mm")
    move_out_mm_s: float = param(2.0, lo=0.0, lo_open=True, unit="mm/s")

    def __post_init__(self) -> None:
        validate(self)
        if self.cutoff_Fp_N >= self.Fp0_N:
            raise SettingsError(
                f"ResectionSettings: cutoff_Fp_N = {self.cutoff_Fp_N} must be below "
                f"Fp0_N = {self.Fp0_N}"
            )
        if self.dp_inc_max_mm > self.dp_tot_max_mm:
            raise SettingsError("ResectionSettings: dp_inc_max_mm exceeds dp_tot_max_mm")

    @staticmethod
    def beef() -> ResectionSettings:
        return ResectionSettings(Fp0_N=0.3, rho=0.9, Fg_target_N=0.35)

    @staticmethod
    def for_tissue(name: str) -> ResectionSettings:
        return ResectionSettings.beef() if name == "beef" else ResectionSettings()


@dataclasses.dataclass(frozen=True)
class Strategy:
    controller: str  # make_controller name
    pull_mode: str  # the controller's mode while pulling
    # while holding for a cut: "still" (both drivers stopped), "grasp" (Mode I; the lower
    # driver compensates, so the jaws stay put) or "follow" (joint mode with the F_p target
    # following the estimate: F_g kept, F_p not restored, so the MPC does not pull on)
    hold_mode: str
    by_distance: bool = False


#: The strategies compared: the paper's three variants and the two MPCs.
STRATEGIES = {
    "distance": Strategy("pid", "grasp", "grasp", by_distance=True),
    "pid-locked": Strategy("pid", "pull", "still"),
    "pid-decoupled": Strategy("pid", "joint", "grasp"),
    "mpc": Strategy("mpc", "joint", "follow"),
    "mpc-adaptive": Strategy("mpc-adaptive", "joint", "follow"),
}
