"""Parameters of the controller's model: the forceps' linkage, its spring, a nominal tissue."""

from __future__ import annotations

import dataclasses
import math

from traction.settings import SettingsError, param, validate


@dataclasses.dataclass(frozen=True)
class ModelParams:
    """Forceps geometry, sensing spring and Kelvin-Voigt tissue (the paper's model, eqs. 1-9).

    The paper gives no linkage lengths; these defaults are plausible for a 4 mm forceps with
    the bench's extension jaws (l3' = 8.8 mm) and are the project's choice, calibrated by
    ``traction study step``. ``alpha = alpha0 + theta`` (SPEC); alpha0 + theta_max must stay
    below 90 deg so that G grows with theta over the jaw's range. Two constraints fix the
    linkage: holding F_g* = 0.2 N while pulling F_p* = 2 N needs F_d = F_g/G >= F_p (spring
    force >= 0), so G(50 deg) <= 0.1; and F_g* = 0.2 N at theta = 10 deg must keep
    F_s ~ F_d <= 5 N (the sensing range), so G(10 deg) >= 0.04. Together they need
    alpha0 >~ 11 deg. G(10, 30, 50 deg) = 0.041, 0.079, 0.099. The nominal k_t is the bench
    elastic's secant stiffness at 1 N.
    """

    l1_mm: float = param(1.2, lo=0.0, lo_open=True, unit="mm", doc="jaw tail link")
    l2_mm: float = param(2.0, lo=0.0, lo_open=True, unit="mm", doc="driving link")
    l3_mm: float = param(8.8, lo=0.0, lo_open=True, unit="mm", doc="extension jaw length l3'")
    alpha0_deg: float = param(11.0, lo=0.0, hi=90.0, lo_open=True, hi_open=True, unit="deg")
    theta_deg: float = param(30.0, unit="deg", doc="grasping angle")
    theta_min_deg: float = param(0.0, lo=0.0, hi=90.0, unit="deg", doc="jaw's range, closed")
    theta_max_deg: float = param(60.0, lo=0.0, hi=90.0, unit="deg", doc="jaw's range, open")
    ks_N_per_mm: float = param(2.5, lo=0.0, lo_open=True, unit="N/mm", doc="sensing spring")
    kt_N_per_mm: float = param(0.25, lo=0.0, lo_open=True, unit="N/mm", doc="tissue stiffness")
    ct_N_s_per_mm: float = param(0.005, lo=0.0, lo_open=True, unit="N s/mm", doc="tissue damping")

    def __post_init__(self) -> None:
        validate(self)
        if not self.theta_min_deg < self.theta_max_deg:
            raise SettingsError(
                f"ModelParams.theta_min_deg = {self.theta_min_deg} must be below "
                f"theta_max_deg = {self.theta_max_deg}"
            )
        if not self.theta_min_deg <= self.theta_deg <= self.theta_max_deg:
            raise SettingsError(
                f"ModelParams.theta_deg = {self.theta_deg} is outside the jaw's range "
                f"[{self.theta_min_deg}, {self.theta_max_deg}] deg"
            )
        if self.alpha0_deg + self.theta_max_deg >= 90.0:
            raise SettingsError(
                f"ModelParams.alpha0_deg + theta_max_deg = "
                f"{self.alpha0_deg + self.theta_max_deg} must be < 90 deg "
                "(G must grow with theta over the jaw's range)"
            )

    @property
    def theta_rad(self) -> float:
        return math.radians(self.theta_deg)

    @property
    def alpha0_rad(self) -> float:
        return math.radians(self.alpha0_deg)

    def with_(self, **changes: float) -> ModelParams:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)
