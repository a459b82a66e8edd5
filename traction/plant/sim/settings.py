"""Settings of the simulated plant and its tissue presets ``bench``, ``chicken``, ``beef``.

The truth departs from the controller's (paper's) model in stated, switchable ways, listed in
:class:`Departures`. With all of them off and a Kelvin-Voigt tissue the plant *is* the paper's
state space (eqs. 5-9), which ``tests/io/test_simulated.py`` checks against its closed form.
The numbers are the project's choices (the paper gives few); issue 3 calibrates ``bench``.
"""

from __future__ import annotations

import dataclasses
import math

from traction.contracts import PERIOD_S
from traction.model.params import ModelParams
from traction.model.tissue import LAWS
from traction.settings import SettingsError, param, renamed_fields, validate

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

    def __post_init__(self) -> None:
        validate(self)


@dataclasses.dataclass(frozen=True)
class GaugeSettings:
    """Proximal driving-force gauge F_d, sampled every control period."""

    noise_N: float = param(0.003, lo=0.0, unit="N")
    resolution_N: float = param(0.001, lo=0.0, unit="N", doc="quantization step; 0 = none")
    range_N: float = param(20.0, lo=0.0, lo_open=True, unit="N", doc="saturates at +-range")

    def __post_init__(self) -> None:
        validate(self)


@dataclasses.dataclass(frozen=True)
class EncoderSettings:
    resolution_mm: float = param(0.0005, lo=0.0, unit="mm", doc="quantization; 0 = none")

    def __post_init__(self) -> None:
        validate(self)


@renamed_fields({"Fg_max_N": "Fg_range_N", "Fp_max_N": "Fp_range_N"})  # until 0.x
@dataclasses.dataclass(frozen=True)
class ReferenceSensorSettings:
    """The bench's scoring sensors: jaw pressure sensor (F_g^r) and a pull gauge (F_p^r)."""

    enabled: bool = True
    Fg_resolution_N: float = param(0.01, lo=0.0, unit="N")
    Fg_range_N: float = param(0.6, lo=0.0, lo_open=True, unit="N", doc="linear range 0..max")
    Fp_noise_N: float = param(0.005, lo=0.0, unit="N")
    Fp_resolution_N: float = param(0.001, lo=0.0, unit="N")
    Fp_range_N: float = param(9.81, lo=0.0, lo_open=True, unit="N", doc="1 kg gauge: +-range")
    # the thin-film pressure sensor's own errors (applied with departures.calibration_error):
    # a per-run gain error uniform in +-Fg_gain_err and a hysteresis (play) of +-Fg_hyst_N,
    # the order of a FlexiForce-type datasheet (linearity +-3 %, hysteresis < 4.5 % FS)
    Fg_gain_err: float = param(0.03, lo=0.0, hi=0.5)
    Fg_hyst_N: float = param(0.01, lo=0.0, hi=0.1, unit="N")

    def __post_init__(self) -> None:
        validate(self)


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
    """Switchable ways the truth departs from the paper's model: the first round's are on by
    default, the instrument's (issue 13) off; :func:`hardware_departures` turns those on.

    Geometry and sensing of the head (the first round):

    - ``jaw_travel``: the cable travels ``jaw_travel_mm`` before the jaws touch the tissue,
      against a return spring ``jaw_return_N_per_mm``; until then F_g = 0 and t_s ~ 0.
    - ``series_compliance``: the cable and jaws stretch by F_d / ``cable_k_N_per_mm`` in series
      with the spring, so t_s is not exactly d_u.
    - ``tissue_nonlinear``: the tissue's own law and relaxation; off = Kelvin-Voigt with k0, c.
    - ``driver_lag``: first-order velocity lag and acceleration limit of the drivers.
    - ``sensor_imperfections``: noise, quantization, camera latency, dropped frames and the
      gauge amplifier's first-order low-pass ``gauge_tau_s``.

    The non-idealities of a cable-driven instrument (issue 13; values in
    :func:`hardware_departures`, reasons in docs/bench.md):

    - ``sheath_friction``: the cable slides in its sheath with capstan (belt) friction and a
      load-independent seal friction: the quasi-static tendon-sheath model of Kaneko, Yamashita
      and Tanie (1991) and Palli and Melchiorri (2006), lumped as in Do, Tjahjowidodo, Lau and
      Phee (2014): while the cable slides proximally (driver pulling) the gauge's proximal
      force is F_d = F_j e^{mu Theta} + F_c, while it slides distally F_d = F_j e^{-mu Theta}
      - F_c, and in between it sticks: the jaw-side force F_j stays put while F_d crosses the
      band (backlash-like hysteresis). ``sheath_k_N_per_mm`` is the cable's stiffness along the
      sheath (where it stretches while it sticks), in series with ``cable_k_N_per_mm``; with
      the switch off that segment goes too, so to remove the friction alone set
      ``sheath_mu_theta`` and ``sheath_coulomb_N`` to 0.
    - ``backlash``: a dead band (play) between each driver's motor, which its encoder reads,
      and its output: the nominal ``backlash_lower_mm`` / ``backlash_upper_mm`` times a
      per-run factor in 1 +- ``backlash_spread`` (the MPC's inverse knows the nominal only).
    - ``spring_hysteresis``: the sensing spring is not linear, F_s = k_s (t + n (t |t| - 3/4 T t))
      with T = ``spring_fit_range_mm``: the quadratic's residual after k_s is fitted by least
      squares over 0..T, as a calibration would; n is drawn per run, uniform in
      +-``spring_nonlinearity`` (its sign is not known either); plus a Prandtl
      elasto-plastic (stop) element of pre-sliding stiffness ``spring_hyst_k_N_per_mm`` and
      saturation ``spring_hyst_N`` (the spring guide's friction); the estimators assume
      k_s t_s.
    - ``calibration_error``: per run, drawn from the seed: camera scale error uniform in
      +-``camera_scale_err`` and offset in +-``camera_offset_mm`` (t_s read = (1 + s) t_s + o),
      gauge bias in +-``gauge_bias_N`` and a drift rate in +-``gauge_drift_N_per_s``.
    - ``forceps_mismatch``: per run, drawn from the seed: the truth's l2 and l3 differ from
      the nominal (what controllers and estimators are given) by a factor uniform in
      1 +- ``mismatch_rel`` (l3: ``mismatch_l3_rel``, the point where the grip acts on the
      jaw, a pad's width from the tip), k_s in 1 +- ``mismatch_ks_rel``, alpha0 by
      +-``mismatch_alpha0_deg`` and theta by +-``mismatch_theta_deg``.
    - ``scissors_grasp``: a cut's scissors push the tissue back into the jaws: each cut takes
      ``scissors_bite_mm`` of squeeze off the grasp (the jaws must close that much further for
      the same F_g), which an upper driver that is locked cannot make up (the resection's
      bridge plant; the plain plant has no cuts).
    """

    jaw_travel: bool = True
    jaw_travel_mm: float = param(0.1, lo=0.0, unit="mm")
    jaw_return_N_per_mm: float = param(0.05, lo=0.0, unit="N/mm")
    series_compliance: bool = True
    cable_k_N_per_mm: float = param(40.0, lo=0.0, lo_open=True, unit="N/mm")
    tissue_nonlinear: bool = True
    driver_lag: bool = True
    sensor_imperfections: bool = True
    gauge_tau_s: float = param(0.0, lo=0.0, hi=1.0, unit="s", doc="gauge low-pass; 0 = none")
    sheath_friction: bool = False
    sheath_mu_theta: float = param(0.01, lo=0.0, hi=1.0, doc="capstan exponent mu * Theta")
    sheath_coulomb_N: float = param(0.01, lo=0.0, unit="N", doc="seal friction")
    sheath_k_N_per_mm: float = param(50.0, lo=0.0, lo_open=True, unit="N/mm")
    backlash: bool = False
    backlash_lower_mm: float = param(0.02, lo=0.0, hi=1.0, unit="mm")
    backlash_upper_mm: float = param(0.02, lo=0.0, hi=1.0, unit="mm")
    backlash_spread: float = param(0.5, lo=0.0, hi=1.0, doc="per-run factor 1 +- this")
    spring_hysteresis: bool = False
    # |n| < 0.1: the spring's slope 1 + n (2|t| - 3/4 T) stays positive to |t| = 5.75 mm
    spring_nonlinearity: float = param(0.02, lo=0.0, hi=0.1, doc="|n| bound, per mm")
    spring_fit_range_mm: float = param(2.0, lo=0.0, lo_open=True, unit="mm", doc="k_s fitted over")
    spring_hyst_N: float = param(0.02, lo=0.0, unit="N")
    spring_hyst_k_N_per_mm: float = param(20.0, lo=0.0, lo_open=True, unit="N/mm")
    calibration_error: bool = False
    camera_scale_err: float = param(0.01, lo=0.0, hi=0.5)
    camera_offset_mm: float = param(0.005, lo=0.0, hi=1.0, unit="mm")
    gauge_bias_N: float = param(0.01, lo=0.0, hi=1.0, unit="N")
    gauge_drift_N_per_s: float = param(0.0005, lo=0.0, hi=0.1, unit="N/s")
    forceps_mismatch: bool = False
    mismatch_rel: float = param(0.03, lo=0.0, hi=0.3, doc="l2")
    mismatch_l3_rel: float = param(0.08, lo=0.0, hi=0.3, doc="where the grip acts on the jaw")
    mismatch_ks_rel: float = param(0.01, lo=0.0, hi=0.3)
    mismatch_alpha0_deg: float = param(1.0, lo=0.0, hi=10.0, unit="deg")
    mismatch_theta_deg: float = param(1.5, lo=0.0, hi=10.0, unit="deg")
    scissors_grasp: bool = False
    scissors_bite_mm: float = param(0.03, lo=0.0, hi=1.0, unit="mm")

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

    @property
    def hardware(self) -> bool:
        """Any of the cable-driven instrument's non-idealities on."""
        return any(
            (
                self.sheath_friction,
                self.backlash,
                self.spring_hysteresis,
                self.calibration_error,
                self.forceps_mismatch,
                self.scissors_grasp,
            )
        )


def hardware_departures(**changes) -> Departures:
    """The departures of the calibrated bench (see docs/bench.md for each value's
    reason): every non-ideality of the cable-driven instrument on."""
    base = dict(
        sheath_friction=True,
        backlash=True,
        spring_hysteresis=True,
        calibration_error=True,
        forceps_mismatch=True,
        scissors_grasp=True,
        gauge_tau_s=0.01,
        # the cable's compliance (40 N/mm in series) split: 50 N/mm along the sheath, where
        # it sticks, 200 N/mm in the jaws and the short distal end
        cable_k_N_per_mm=200.0,
        sheath_k_N_per_mm=50.0,
    )
    base.update(changes)
    return Departures(**base)


@dataclasses.dataclass(frozen=True)
class PlantSettings:
    """Everything the simulated plant needs. ``forceps`` gives its geometry and spring (its
    ``kt``/``ct`` are the controller's nominal tissue and are not used by the truth)."""

    preset: str = "custom"  # a name for the record; the presets set their own
    period_s: float = param(PERIOD_S, lo=0.0, hi=1.0, lo_open=True, unit="s", doc="control period")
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


def _bench_ideal() -> PlantSettings:
    # The paper's bench: a pressure sensor held by an elastic, no slip; reference sensors on.
    # The elastic stiffens with strain (F = 1 N at 4 mm, tangent 0.1 -> 0.5 N/mm): with the
    # published gains a linear elastic cannot give both the 0.5 s rise and the 4 mm of the
    # paper's F_p step (P alone rises 10-90 % in 2.2/(Kp k_t) = 0.88 s at 0.25 N/mm).
    # The first round's bench: near-ideal sensing, forceps known exactly.
    return PlantSettings(
        preset="bench_ideal",
        tissue=TissueSettings(
            law="strain_stiffening", k0_N_per_mm=0.1, b_per_mm=0.4, ct_N_s_per_mm=0.005
        ),
    )


def _bench() -> PlantSettings:
    # The calibrated bench (issue 13): the same elastic with the cable-driven instrument's
    # non-idealities (sheath friction, backlash, spring hysteresis, calibration errors,
    # forceps mismatch); the values and their reasons are in docs/bench.md.
    return dataclasses.replace(_bench_ideal(), preset="bench", departures=hardware_departures())


def _chicken() -> PlantSettings:
    return PlantSettings(
        preset="chicken",
        departures=hardware_departures(),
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
        departures=hardware_departures(),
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


PRESETS = {"bench": _bench, "bench_ideal": _bench_ideal, "chicken": _chicken, "beef": _beef}


def preset(name: str) -> PlantSettings:
    """Plant settings of a named preset.

    Parameters
    ----------
    name : str
        One of :data:`PRESETS`: ``bench`` (the calibrated cable-driven bench),
        ``bench_ideal`` (the paper's model), ``chicken``, ``beef``.

    Returns
    -------
    PlantSettings

    Raises
    ------
    SettingsError
        An unknown name.
    """
    try:
        return PRESETS[name]()
    except KeyError:
        raise SettingsError(f"unknown plant preset {name!r}; known: {sorted(PRESETS)}") from None
