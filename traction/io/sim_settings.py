"""Settings of the simulated plant and its tissue presets ``bench``, ``chicken``, ``beef``.

The truth departs from the controller's (paper's) model in stated, switchable ways, listed in
:class:`Departures`. With all of them off and a Kelvin-Voigt tissue the plant *is* the paper's
state space (eqs. 5-9), which ``tests/io/test_simulated.py`` checks against its closed form.
The numbers are the project's choices (the paper gives few); issue 3 calibrates ``bench``.
"""

from __future__ import annotations

import dataclasses
import math

from traction.model.params import ModelParams
from traction.model.tissue import LAWS
from traction.settings import SettingsError, param, validate

INF = math.inf


@dataclasses.dataclass(frozen=True)
class DriverSettings:
    """One linear driver: speed, acceleration and travel limits, first-order velocity lag."""

    v_max_mm_s: float = param(25.0, lo=0.0, lo_open=True, unit="mm/s")
    a_max_mm_s2: float = param(400.0, lo=0.0, lo_open=True, allow_inf=True, unit="mm/s^2")
    tau_s: float = param(0.02, lo=0.0, unit="s", doc="velocity lag time constant; 0 = none")
    travel_min_mm: float = param(-40.0, unit="mm")
    travel_max_mm: float = param(40.0, unit="mm")

    def __post_init__(self) -> None:
        validate(self)
        if not self.travel_min_mm < 0.0 < self.travel_max_mm:
            raise SettingsError(
                f"DriverSettings: travel range [{self.travel_min_mm}, {self.travel_max_mm}] mm "
                "must contain the start position 0 strictly inside"
            )


@dataclasses.dataclass(frozen=True)
class CameraSettings:
    """Vision-based spring sensing: frames of t_s at ``rate_hz`` arriving ``latency_s`` late."""

    rate_hz: float = param(30.0, lo=1.0, hi=1000.0, unit="Hz")
    latency_s: float = param(0.05, lo=0.0, hi=1.0, unit="s")
    noise_mm: float = param(0.003, lo=0.0, unit="mm", doc="std of white noise on t_s")
    drop_prob: float = param(0.02, lo=0.0, hi=1.0, doc="probability a frame never arrives")


@dataclasses.dataclass(frozen=True)
class GaugeSettings:
    """Proximal driving-force gauge F_d, sampled every control period."""

    noise_N: float = param(0.003, lo=0.0, unit="N")
    resolution_N: float = param(0.001, lo=0.0, unit="N", doc="quantization step; 0 = none")
    range_N: float = param(20.0, lo=0.0, lo_open=True, unit="N", doc="saturates at +-range")


@dataclasses.dataclass(frozen=True)
class EncoderSettings:
    resolution_mm: float = param(0.0005, lo=0.0, unit="mm", doc="quantization; 0 = none")


@dataclasses.dataclass(frozen=True)
class ReferenceSensorSettings:
    """The bench's scoring sensors: jaw pressure sensor (F_g^r) and a pull gauge (F_p^r)."""

    enabled: bool = True
    Fg_resolution_N: float = param(0.01, lo=0.0, unit="N")
    Fg_max_N: float = param(0.6, lo=0.0, lo_open=True, unit="N", doc="linear range 0..max")
    Fp_noise_N: float = param(0.005, lo=0.0, unit="N")
    Fp_resolution_N: float = param(0.001, lo=0.0, unit="N")
    Fp_max_N: float = param(9.81, lo=0.0, lo_open=True, unit="N", doc="1 kg gauge")


@dataclasses.dataclass(frozen=True)
class TissueSettings:
    """Truth tissue: a law, its parameters, stress relaxation and the grasp's failure limits.

    ``law`` is ``kelvin_voigt`` (F = k0 d + c v) or ``strain_stiffening`` (see
    :class:`traction.model.tissue.StrainStiffening`). A Maxwell branch (stiffness
    ``relax_k``, time constant ``relax_tau``) adds stress relaxation when ``relax_k > 0``.
    Slip: F_p > slip_F0_N + slip_mu * F_g. Break: F_g > break_Fg_N. Split: F_p > split_Fp_N,
    after which the stiffness falls to ``split_residual`` of its value. ``inf`` = never.
    """

    law: str = "kelvin_voigt"
    k0_N_per_mm: float = param(0.25, lo=0.0, lo_open=True, unit="N/mm")
    b_per_mm: float = param(0.05, lo=0.0, lo_open=True, unit="1/mm", doc="stiffening rate")
    ct_N_s_per_mm: float = param(0.01, lo=0.0, unit="N s/mm")
    relax_k_N_per_mm: float = param(0.0, lo=0.0, unit="N/mm")
    relax_tau_s: float = param(2.0, lo=0.0, lo_open=True, unit="s")
    slip_F0_N: float = param(INF, lo=0.0, allow_inf=True, unit="N")
    slip_mu: float = param(0.0, lo=0.0, doc="grip limit growth per N of F_g")
    break_Fg_N: float = param(INF, lo=0.0, lo_open=True, allow_inf=True, unit="N")
    split_Fp_N: float = param(INF, lo=0.0, lo_open=True, allow_inf=True, unit="N")
    split_residual: float = param(0.3, lo=0.0, hi=1.0, doc="stiffness fraction after a split")

    def __post_init__(self) -> None:
        validate(self)
        if self.law not in LAWS:
            raise SettingsError(f"TissueSettings.law = {self.law!r}; known: {sorted(LAWS)}")


@dataclasses.dataclass(frozen=True)
class Departures:
    """Switchable ways the truth departs from the paper's model (all on by default).

    - ``jaw_travel``: the cable travels ``jaw_travel_mm`` before the jaws touch the tissue,
      against a return spring ``jaw_return_N_per_mm``; until then F_g = 0 and t_s ~ 0.
    - ``series_compliance``: the cable and jaws stretch by F_d / ``cable_k_N_per_mm`` in series
      with the spring, so t_s is not exactly d_u.
    - ``tissue_nonlinear``: the tissue's own law and relaxation; off = Kelvin-Voigt with k0, c.
    - ``driver_lag``: first-order velocity lag and acceleration limit of the drivers.
    - ``sensor_imperfections``: noise, quantization, camera latency and dropped frames.
    """

    jaw_travel: bool = True
    jaw_travel_mm: float = param(0.1, lo=0.0, unit="mm")
    jaw_return_N_per_mm: float = param(0.05, lo=0.0, unit="N/mm")
    series_compliance: bool = True
    cable_k_N_per_mm: float = param(40.0, lo=0.0, lo_open=True, unit="N/mm")
    tissue_nonlinear: bool = True
    driver_lag: bool = True
    sensor_imperfections: bool = True

    def __post_init__(self) -> None:
        validate(self)

    @staticmethod
    def none() -> Departures:
        """Every departure off: the plant is the paper's model."""
        return Departures(
            jaw_travel=False,
            series_compliance=False,
            tissue_nonlinear=False,
            driver_lag=False,
            sensor_imperfections=False,
        )


@dataclasses.dataclass(frozen=True)
class PlantSettings:
    """Everything the simulated plant needs. ``forceps`` gives its geometry and spring (its
    ``kt``/``ct`` are the controller's nominal tissue and are not used by the truth)."""

    preset: str = "bench"
    period_s: float = param(0.01, lo=0.0, hi=1.0, lo_open=True, unit="s", doc="control period")
    internal_step_s: float = param(0.001, lo=0.0, hi=0.001, lo_open=True, unit="s")
    forceps: ModelParams = dataclasses.field(default_factory=ModelParams)
    lower: DriverSettings = dataclasses.field(default_factory=DriverSettings)
    upper: DriverSettings = dataclasses.field(
        default_factory=lambda: DriverSettings(
            v_max_mm_s=5.0, travel_min_mm=-5.0, travel_max_mm=15.0
        )
    )
    camera: CameraSettings = dataclasses.field(default_factory=CameraSettings)
    gauge: GaugeSettings = dataclasses.field(default_factory=GaugeSettings)
    encoder: EncoderSettings = dataclasses.field(default_factory=EncoderSettings)
    reference: ReferenceSensorSettings = dataclasses.field(default_factory=ReferenceSensorSettings)
    tissue: TissueSettings = dataclasses.field(default_factory=TissueSettings)
    departures: Departures = dataclasses.field(default_factory=Departures)

    def __post_init__(self) -> None:
        validate(self)
        n = self.period_s / self.internal_step_s
        if abs(n - round(n)) > 1e-9 or round(n) < 1:
            raise SettingsError(
                f"PlantSettings.period_s = {self.period_s} must be a whole multiple of "
                f"internal_step_s = {self.internal_step_s}"
            )

    @property
    def substeps(self) -> int:
        return round(self.period_s / self.internal_step_s)

    def paper_model(self) -> PlantSettings:
        """These settings with every departure off and a Kelvin-Voigt tissue (k0, c); the
        controller's nominal tissue (``forceps.kt/ct``) is set to that truth."""
        return dataclasses.replace(
            self,
            forceps=self.forceps.with_(
                kt_N_per_mm=self.tissue.k0_N_per_mm, ct_N_s_per_mm=self.tissue.ct_N_s_per_mm
            ),
            departures=Departures.none(),
            tissue=dataclasses.replace(self.tissue, law="kelvin_voigt", relax_k_N_per_mm=0.0),
        )


def _bench() -> PlantSettings:
    # The paper's bench: a pressure sensor held by an elastic, no slip; reference sensors on.
    # The elastic stiffens with strain (F = 1 N at 4 mm, tangent 0.1 -> 0.5 N/mm): with the
    # published gains a linear elastic cannot give both the 0.5 s rise and the 4 mm of the
    # paper's F_p step (P alone rises 10-90 % in 2.2/(Kp k_t) = 0.88 s at 0.25 N/mm).
    return PlantSettings(
        preset="bench",
        tissue=TissueSettings(
            law="strain_stiffening", k0_N_per_mm=0.1, b_per_mm=0.4, ct_N_s_per_mm=0.005
        ),
    )


def _chicken() -> PlantSettings:
    return PlantSettings(
        preset="chicken",
        forceps=ModelParams(kt_N_per_mm=0.08, ct_N_s_per_mm=0.02),
        reference=ReferenceSensorSettings(enabled=False),
        tissue=TissueSettings(
            law="strain_stiffening",
            k0_N_per_mm=0.08,
            b_per_mm=0.08,
            ct_N_s_per_mm=0.02,
            relax_k_N_per_mm=0.03,
            relax_tau_s=2.0,
            slip_F0_N=0.1,
            slip_mu=2.0,
            break_Fg_N=1.2,
            split_Fp_N=1.2,
        ),
    )


def _beef() -> PlantSettings:
    # tougher than chicken: stiffer, stronger, holds a firmer grasp (paper: F_g* = 0.35 N)
    return PlantSettings(
        preset="beef",
        forceps=ModelParams(kt_N_per_mm=0.15, ct_N_s_per_mm=0.04),
        reference=ReferenceSensorSettings(enabled=False),
        tissue=TissueSettings(
            law="strain_stiffening",
            k0_N_per_mm=0.15,
            b_per_mm=0.06,
            ct_N_s_per_mm=0.04,
            relax_k_N_per_mm=0.05,
            relax_tau_s=3.0,
            slip_F0_N=0.15,
            slip_mu=2.5,
            break_Fg_N=2.0,
            split_Fp_N=2.5,
        ),
    )


PRESETS = {"bench": _bench, "chicken": _chicken, "beef": _beef}


def preset(name: str) -> PlantSettings:
    """Plant settings of a named tissue preset."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise SettingsError(f"unknown plant preset {name!r}; known: {sorted(PRESETS)}") from None
