"""The instrument between the motors and the jaws: sheath, spring, play, sensors, geometry.

The paper's model (eqs. 1-9) stops at the spring: the gauge reads the jaws' cable force, the
camera reads the spring's deformation, the spring is linear and the drivers have no play.
A real cable-driven instrument (and the simulated bench, :mod:`traction.plant.sim.settings`'s
``Departures``) has, between the motors and the jaws:

- the **sheath**: the cable slides in it with capstan and seal friction (Kaneko, Yamashita and
  Tanie 1991; Palli and Melchiorri 2006; lumped as in Do, Tjahjowidodo, Lau and Phee 2014).
  With ``e = exp(mu_theta)`` and the jaw-side cable force ``F_j``, the proximal (gauge) force
  while the cable slides proximally is ``F_j + (e - 1)|F_j| + F_c``, while it slides distally
  ``F_j - (1 - 1/e)|F_j| - F_c``, and in between the cable sticks: the proximal force lies in
  that band, wherever the history left it (a hybrid mode ``sigma`` in {-1, 0, +1});
- the **spring's** nonlinearity and hysteresis: ``F_s = k_s (t + n (t|t| - 3/4 T t)) + h``,
  ``|h| <= H`` (a Prandtl stop of pre-sliding stiffness ``k_h``: the spring guide's friction);
- each **driver's play**: a dead band of width ``b`` between the motor (the encoder) and its
  output;
- the **sensors' calibration**: gauge ``F_d = zero + drift t + gain F_prox``, camera
  ``t_read = (1 + s) t + o``;
- the **geometry** as parameters: ``F_g = G (F_j - k_r gap)`` in contact, ``G`` the linkage's
  ratio at the calibrated theta (:mod:`traction.model.geometry`).

The camera's scale ``s`` and the spring's ``k_s`` act only as one quotient on every force the
toolkit forms (``F_s`` from the camera's reading), so the parameters are stated in the camera's
own millimetres: ``ks_N_per_mm`` is the spring's constant per millimetre *the camera reads*,
``spring_n_per_mm`` its nonlinearity in the same unit (the truth's ``k_s / (1 + s)`` and
``n / (1 + s)``). That is what a calibration can identify and what an estimator needs.

:data:`PARAMETERS` lists every parameter with its nominal value (the drawings: with those, the
model *is* the paper's, which ``tests/model/test_transmission.py`` checks exactly) and its
nominal uncertainty (a 95 % half-width: what is known before a calibration). The CasADi forms:
:func:`transmission_functions` gives the hybrid maps (mode ``sigma`` an input), their smooth
counterparts (``sigma = tanh(v / v_eps)``, for a gradient-based estimator or an NMPC) and the
linearization of the smooth output map in the jaw-side force and the spring's deformation.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from typing import Any

import casadi as ca

from traction.model.geometry import grasp_ratio
from traction.model.params import ModelParams
from traction.settings import SettingsError

#: the range over which the spring's constant was fitted on its own (the nonlinearity's
#: residual is orthogonal to the line over 0..T), mm
SPRING_FIT_RANGE_MM = 2.0


@dataclasses.dataclass(frozen=True)
class Parameter:
    """One parameter of the transmission: its nominal value, the nominal uncertainty (a 95 %
    half-width before any calibration), unit and meaning."""

    name: str
    nominal: float
    uncertainty: float
    unit: str
    doc: str
    lo: float = -math.inf
    hi: float = math.inf


def _P(name, nominal, uncertainty, unit, doc, lo=-math.inf, hi=math.inf) -> Parameter:
    return Parameter(name, nominal, uncertainty, unit, doc, lo, hi)


#: every parameter, in the order of the CasADi parameter vector. The nominal values are the
#: drawings (the paper's model); ``G`` and ``ks_N_per_mm`` take the forceps' drawn values
#: (:meth:`TransmissionParams.nominal`). The uncertainties are the project's statement of what
#: is known before calibration: the datasheet-order ranges the bench draws from (docs/bench.md,
#: "The bench").
PARAMETERS: tuple[Parameter, ...] = (
    _P("G", 0.0, 0.0, "1", "grasp ratio l2 sin(alpha) / (2 l3) at the calibrated theta", 1e-4, 1.0),
    _P("ks_N_per_mm", 0.0, 0.0, "N/mm", "spring constant per camera millimetre", 1e-3, 100.0),
    _P("spring_n_per_mm", 0.0, 0.03, "1/mm", "spring nonlinearity (camera mm)", -0.2, 0.2),
    _P("spring_hyst_N", 0.0, 0.03, "N", "spring guide's friction H (stop saturation)", 0.0),
    _P("spring_hyst_k_N_per_mm", 20.0, 10.0, "N/mm", "stop's pre-sliding stiffness", 0.1),
    _P("sheath_mu_theta", 0.0, 0.02, "1", "capstan exponent mu * Theta", 0.0, 0.6),
    _P("sheath_coulomb_N", 0.0, 0.02, "N", "seal friction F_c", 0.0),
    _P("sheath_k_N_per_mm", 50.0, 25.0, "N/mm", "cable stiffness along the sheath", 0.1),
    _P("backlash_upper_mm", 0.0, 0.03, "mm", "upper driver's play", 0.0, 1.0),
    _P("backlash_lower_mm", 0.0, 0.03, "mm", "lower driver's play", 0.0, 1.0),
    _P("gauge_zero_N", 0.0, 0.01, "N", "gauge reading at no load", -1.0, 1.0),
    _P("gauge_drift_N_per_s", 0.0, 0.0005, "N/s", "gauge zero's drift rate", -0.1, 0.1),
    _P("gauge_gain", 1.0, 0.01, "1", "gauge reading per newton", 0.5, 1.5),
    _P("gauge_tau_s", 0.0, 0.02, "s", "gauge amplifier's time constant", 0.0, 1.0),
    _P("camera_offset_mm", 0.0, 0.005, "mm", "camera reading at the spring's rest", -1.0, 1.0),
    _P("jaw_gap_mm", 0.0, 0.1, "mm", "cable travel before the jaws close", 0.0, 1.0),
    _P("jaw_return_N_per_mm", 0.0, 0.05, "N/mm", "jaws' return spring", 0.0),
)

NAMES: tuple[str, ...] = tuple(p.name for p in PARAMETERS)
BY_NAME: dict[str, Parameter] = {p.name: p for p in PARAMETERS}


@dataclasses.dataclass(frozen=True)
class TransmissionParams:
    """Values of :data:`PARAMETERS` with their uncertainties (95 % half-widths), for one
    instrument at one grasping angle ``theta_deg``.

    ``values`` and ``uncertainty`` map every name of :data:`NAMES`. ``identified`` names the
    values a calibration measured (the others are nominal, with their nominal uncertainty).
    """

    values: Mapping[str, float]
    uncertainty: Mapping[str, float]
    theta_deg: float
    identified: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        th = self.theta_deg
        if isinstance(th, bool) or not isinstance(th, int | float) or not 0.0 <= th <= 90.0:
            raise SettingsError(f"transmission theta_deg = {th!r}: expected degrees in [0, 90]")
        bad_names = [n for n in self.identified if n not in NAMES]
        if not isinstance(self.identified, tuple) or bad_names:
            raise SettingsError(
                f"transmission identified: unknown {bad_names}; known: {list(NAMES)}"
            )
        for what in ("values", "uncertainty"):
            got = getattr(self, what)
            if not isinstance(got, Mapping):
                raise SettingsError(f"transmission {what}: expected a table of numbers")
            missing = [n for n in NAMES if n not in got]
            extra = sorted(set(got) - set(NAMES))
            if missing or extra:
                raise SettingsError(
                    f"transmission {what}: missing {missing}, unknown {extra}; known: {list(NAMES)}"
                )
            for n in NAMES:
                v = got[n]
                if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                    raise SettingsError(
                        f"transmission {what}.{n} = {v!r}: expected a finite number"
                    )
        for n in NAMES:
            p = BY_NAME[n]
            v = self.values[n]
            if not p.lo <= v <= p.hi:
                raise SettingsError(
                    f"transmission values.{n} = {v!r} is outside [{p.lo}, {p.hi}] {p.unit}"
                )
            if self.uncertainty[n] < 0:
                raise SettingsError(f"transmission uncertainty.{n} = {self.uncertainty[n]!r} < 0")
        object.__setattr__(self, "values", {n: float(self.values[n]) for n in NAMES})
        object.__setattr__(self, "uncertainty", {n: float(self.uncertainty[n]) for n in NAMES})

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    @staticmethod
    def nominal(forceps: ModelParams, theta_deg: float | None = None) -> TransmissionParams:
        """The drawings: the paper's model (no friction, play or hysteresis, ideal sensors),
        with the nominal uncertainties; ``G`` and ``k_s`` from ``forceps`` (their uncertainty:
        the drawings' tolerances the bench draws from, l3's 8 % and theta's 1.5 deg dominate)."""
        th = forceps.theta_deg if theta_deg is None else theta_deg
        G = grasp_ratio(forceps, th)
        values = {p.name: p.nominal for p in PARAMETERS}
        unc = {p.name: p.uncertainty for p in PARAMETERS}
        values.update(G=G, ks_N_per_mm=forceps.ks_N_per_mm)
        unc.update(G=0.15 * G, ks_N_per_mm=0.03 * forceps.ks_N_per_mm)
        return TransmissionParams(values, unc, float(th))

    def replace(self, values: Mapping[str, float] | None = None, **kw: Any) -> TransmissionParams:
        v = dict(self.values)
        v.update(values or {})
        return dataclasses.replace(self, values=v, **kw)

    def vector(self) -> list[float]:
        """The values in :data:`NAMES` order (the CasADi functions' ``p``)."""
        return [self.values[n] for n in NAMES]

    def band(self, F_prox: float) -> tuple[float, float]:
        """The jaw-side cable forces (lo, hi) consistent with the proximal force ``F_prox``
        (the gauge's reading with its zero, drift and gain removed) under the sheath's
        friction: the inverse of :func:`proximal_band`."""
        return jaw_band(F_prox, self.values["sheath_mu_theta"], self.values["sheath_coulomb_N"])


def proximal_band(F_j: float, mu_theta: float, Fc: float) -> tuple[float, float]:
    """The proximal cable forces (sliding distally, sliding proximally) at jaw-side force
    ``F_j``: the sheath's stick band (numbers; the symbolic form is in
    :func:`transmission_functions`)."""
    e = math.exp(mu_theta)
    a = abs(F_j)
    return F_j - (1.0 - 1.0 / e) * a - Fc, F_j + (e - 1.0) * a + Fc


def jaw_band(F_prox: float, mu_theta: float, Fc: float) -> tuple[float, float]:
    """The jaw-side forces whose stick band contains ``F_prox``: (lo, hi), lo <= hi.

    Both band edges are increasing, piecewise linear in F_j (the capstan law on |F_j|: the
    sliding-proximally edge has slope e for F_j > 0 and 2 - e below, the sliding-distally edge
    1/e and 2 - 1/e), so each inverts in closed form (increasing while mu_theta < ln 2)."""
    e = math.exp(mu_theta)

    def inv_up(y: float) -> float:  # F_j + (e - 1)|F_j| + Fc = y
        z = y - Fc
        return z / e if z >= 0 else z / (2.0 - e)

    def inv_down(y: float) -> float:  # F_j - (1 - 1/e)|F_j| - Fc = y
        z = y + Fc
        return z * e if z >= 0 else z / (2.0 - 1.0 / e)

    return inv_up(F_prox), inv_down(F_prox)


def spring_elastic(t, ks: float, n: float):
    """The spring's elastic force at deformation ``t`` (mm; a number or a numpy array):
    ``k_s (t + n (t|t| - 3/4 T t))``, T = :data:`SPRING_FIT_RANGE_MM`."""
    return ks * (t + n * (t * abs(t) - 0.75 * SPRING_FIT_RANGE_MM * t))


@functools.cache
def transmission_functions() -> dict[str, ca.Function]:
    """The transmission's symbolic maps (CasADi ``Function`` s, built once).

    - ``gauge(F_j, sigma, time, p) -> F_d``: the gauge's reading of a cable sliding in
      direction ``sigma`` (+1 proximally, -1 distally; 0 gives the band's middle, the
      no-friction reading), the hybrid form;
    - ``spring(t_read, h, p) -> F_s``: the spring's force at the camera's reading;
    - ``grasp(F_j, p) -> F_g``: the jaws' force in contact;
    - ``outputs(t_read, F_p, sigma, h, time, p) -> [F_d, F_g, F_s]``: the sensors and the jaws
      for a spring reading and a tissue force (F_j = F_s + F_p);
    - ``outputs_smooth(t_read, F_p, v, h, time, p, v_eps)``: the same with
      ``sigma = tanh(v / v_eps)`` (v the cable's sliding velocity);
    - ``jacobian(t_read, F_p, v, h, time, p, v_eps)``: d[F_d, F_g, F_s]/d[t_read, F_p], the
      smooth map's linearization.

    ``p`` is the parameter vector in :data:`NAMES` order."""
    p = ca.SX.sym("p", len(NAMES))
    P = {n: p[i] for i, n in enumerate(NAMES)}
    Fj, sigma, time, t_read, h, Fp, v, v_eps = (
        ca.SX.sym(n) for n in ("F_j", "sigma", "time", "t_read", "h", "F_p", "v", "v_eps")
    )

    def gauge_expr(Fj, sigma, time):
        e = ca.exp(P["sheath_mu_theta"])
        up = Fj + (e - 1) * ca.fabs(Fj) + P["sheath_coulomb_N"]
        down = Fj - (1 - 1 / e) * ca.fabs(Fj) - P["sheath_coulomb_N"]
        # sigma in [-1, 1] blends the band's edges: +1 up, -1 down, 0 their mean
        prox = 0.5 * (1 + sigma) * up + 0.5 * (1 - sigma) * down
        # the band's middle at sigma = 0 is F_j + ((e - 1) - (1 - 1/e))|F_j| / 2: zero when
        # mu_theta = 0 (the paper's model exactly)
        return P["gauge_zero_N"] + P["gauge_drift_N_per_s"] * time + P["gauge_gain"] * prox

    def spring_expr(t_read, h):
        t = t_read - P["camera_offset_mm"]
        n = P["spring_n_per_mm"]
        return P["ks_N_per_mm"] * (t + n * (t * ca.fabs(t) - 0.75 * SPRING_FIT_RANGE_MM * t)) + h

    def grasp_expr(Fj):
        return P["G"] * (Fj - P["jaw_return_N_per_mm"] * P["jaw_gap_mm"])

    Fs = spring_expr(t_read, h)
    Fj_of = Fs + Fp
    out = ca.vertcat(gauge_expr(Fj_of, sigma, time), grasp_expr(Fj_of), Fs)
    out_s = ca.vertcat(gauge_expr(Fj_of, ca.tanh(v / v_eps), time), grasp_expr(Fj_of), Fs)
    J = ca.jacobian(out_s, ca.vertcat(t_read, Fp))
    return {
        "gauge": ca.Function("gauge", [Fj, sigma, time, p], [gauge_expr(Fj, sigma, time)]),
        "spring": ca.Function("spring", [t_read, h, p], [spring_expr(t_read, h)]),
        "grasp": ca.Function("grasp", [Fj, p], [grasp_expr(Fj)]),
        "outputs": ca.Function("outputs", [t_read, Fp, sigma, h, time, p], [out]),
        "outputs_smooth": ca.Function(
            "outputs_smooth", [t_read, Fp, v, h, time, p, v_eps], [out_s]
        ),
        "jacobian": ca.Function("jacobian", [t_read, Fp, v, h, time, p, v_eps], [J]),
    }
