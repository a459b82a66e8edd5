"""The calibration's fit: the transmission model (:mod:`traction.model.transmission`) against
the rig's recording (:mod:`traction.calibration.excitation`).

Three fits, each against what measures it best (the project's design):

1. **Gauge, spring and sheath** by nonlinear least squares (``scipy.optimize.least_squares``,
   trust-region reflective, bounded). The recording drives the model: the camera's spring
   reading (each frame at its own capture time, smoothed by a zero-phase Savitzky-Golay
   filter) and the reference pull gauge F_p^r give the jaw-side force ``F_j = F_s(t) + F_p``;
   the upper encoder, through the driver's play, moves the cable's proximal end; the sheath's
   stick band holds the proximal force (a play operator in force: the proximal segment's
   stiffness ``sheath_k_N_per_mm`` while stuck, clamped to the band while sliding); the
   gauge's amplifier low-passes it (``gauge_tau_s``); the gauge reads
   ``zero + gain F_prox``. The residual is the gauge's reading. Fitted: ``gauge_zero_N``,
   ``gauge_gain``, ``ks_N_per_mm``, ``spring_n_per_mm``, ``sheath_mu_theta``,
   ``sheath_coulomb_N``, ``backlash_upper_mm`` and the amplifier's time constant.
2. **The grasp ratio G** by linear least squares of the pressure sensor's F_g^r on the fitted
   F_j, in contact and inside the sensor's linear range.
3. **The lower driver's play** by a profile over its width: F_p^r against the jaws' travel
   ``play(d_l) + t`` (a cubic elastic with damping, linear in its coefficients).

What the sensors cannot tell apart, stated rather than guessed: the spring guide's friction
and the sheath's seal friction flip nearly together (the guide with the spring's motion, the
seal with the cable's in the sheath), so the fit is made under two hypotheses (A: all of it at
the seal, B: all of it at the guide, whose stop follows the camera's smoothed reading); the
values are the midpoint of the two fits, half their difference is a systematic term on each
uncertainty, ``sheath_coulomb_N`` is the friction's sum and ``spring_hyst_N`` stays 0 (the
estimator splits the sum, ``TransmissionSettings.guide_share``). The camera's scale and the
spring's constant are one quotient (the model's camera millimetres). The fit leaves out the
segments where its model of the jaws on the rig does not hold (:data:`EXCLUDED_SEGMENTS`).

Uncertainties are 95 % half-widths: twice the standard error from the Jacobian, with the
residual variance and a heteroskedasticity-and-autocorrelation-consistent (Newey-West)
sandwich, since the smoothed camera makes neighbouring residuals correlated; plus, for G, the
rig's pressure sensor's own stated accuracy (``Fg_ref_tolerance``), which no fit can remove.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from traction.calibration.excitation import Recording
from traction.model.transmission import TransmissionParams, spring_elastic
from traction.settings import param, validate

#: the gauge-side fit's parameters, with their start, bounds and scale
_GAUGE = (
    # name, start (None: from the data or the nominal), lo, hi, scale
    ("gauge_zero_N", None, -1.0, 1.0, 0.01),
    ("gauge_drift_N_per_s", 0.0, -0.1, 0.1, 0.0005),
    ("gauge_gain", 1.0, 0.5, 1.5, 0.01),
    ("ks_N_per_mm", None, 0.05, 50.0, 0.05),
    ("spring_n_per_mm", 0.0, -0.2, 0.2, 0.01),
    ("sheath_mu_theta", 0.005, 0.0, 0.5, 0.01),
    ("sheath_coulomb_N", 0.005, 0.0, 0.5, 0.01),
    ("backlash_upper_mm", 0.01, 0.0, 0.5, 0.01),
    ("gauge_tau_s", 0.01, 0.0, 0.2, 0.01),
    ("spring_hyst_N", 0.005, 0.0, 0.5, 0.01),
)


#: fitted but not claimed against a truth: the friction's split between the seal and the spring
#: guide (the file states their sum as ``sheath_coulomb_N``; see the module docstring)
EFFECTIVE = ("spring_hyst_N",)

#: segments the gauge's fit leaves out (the model of the jaws on the rig does not hold there)
EXCLUDED_SEGMENTS = ("close", "release", "tare_end")

#: held at their nominal values in the fit (the stiffnesses of the stick phases: a few
#: micrometres of travel, below the camera's resolution)
FIXED = ("sheath_k_N_per_mm",)


class CalibrationError(RuntimeError):
    """The fit could not be made (one line: what, and why)."""


@dataclasses.dataclass(frozen=True)
class FitSettings:
    """How the calibration fits."""

    gauge_noise_N: float = param(0.003, lo=0.0, lo_open=True, unit="N", doc="residual scale")
    camera_window: int = param(9, lo=3, hi=61, doc="Savitzky-Golay frames (odd)")
    ref_window: int = param(21, lo=3, hi=201, doc="Savitzky-Golay samples of F_p^r (odd)")
    Fg_ref_tolerance: float = param(0.03, lo=0.0, hi=0.5, doc="pressure sensor's accuracy")
    Fg_ref_min_N: float = param(0.03, lo=0.0, unit="N")
    Fg_ref_max_N: float = param(0.55, lo=0.0, lo_open=True, unit="N")
    max_nfev: int = param(200, lo=5)
    # hypothesis B's stop runs on the camera's smoothed reading: its pre-sliding travel
    # (H / k) must stand above the reading's noise (a few micrometres), or the noise flips it
    guide_k_N_per_mm: float = param(5.0, lo=0.1, unit="N/mm", doc="guide stop, hypothesis B")
    max_residual_sigma: float = param(5.0, lo=1.0, doc="a fit worse than this did not converge")

    def __post_init__(self) -> None:
        validate(self)


@dataclasses.dataclass
class FitResult:
    """A calibration: the parameters, the fit's residuals and the data it came from."""

    params: TransmissionParams
    residual_rms: dict[str, float]
    nfev: int
    series: dict[str, np.ndarray]  # time, measured and fitted signals, for the figure
    segment_names: tuple[str, ...] = ()


def _savgol(x: np.ndarray, window: int) -> np.ndarray:
    from scipy.signal import savgol_filter

    w = min(window | 1, len(x) - (1 - len(x) % 2))
    if w < 3:
        return x.copy()
    return savgol_filter(x, w, 2)


def _frames(rec: Recording) -> tuple[np.ndarray, np.ndarray]:
    """The camera's distinct frames: (capture times, readings), in capture order."""
    d = rec.data
    ok = np.isfinite(d["ts_mm"]) & (d["cam_frame_id"] >= 0) & np.isfinite(d["cam_time_s"])
    if ok.sum() < 20:
        raise CalibrationError("calibration: fewer than 20 camera frames were recorded")
    _, idx = np.unique(d["cam_frame_id"][ok], return_index=True)
    ct, tc = d["cam_time_s"][ok][idx], d["ts_mm"][ok][idx]
    order = np.argsort(ct)
    return ct[order], tc[order]


def _newey_west_cov(J: np.ndarray, f: np.ndarray, lags: int) -> np.ndarray:
    """The sandwich covariance of least-squares estimates with autocorrelated residuals."""
    JtJ_inv = np.linalg.pinv(J.T @ J)
    g = J * f[:, None]
    S = g.T @ g
    for lag in range(1, lags + 1):
        w = 1.0 - lag / (lags + 1.0)
        G = g[lag:].T @ g[:-lag]
        S += w * (G + G.T)
    return JtJ_inv @ S @ JtJ_inv


def gauge_model(
    x: dict[str, float],
    t_mm: np.ndarray,
    Fp_N: np.ndarray,
    du_mm: np.ndarray,
    period_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The gauge's reading and the jaw-side force along a recording (numbers): the spring with
    its guide's stop element, the sheath's stick band as a play operator in force, the upper
    driver's play, the amplifier's lag."""
    ks, n = x["ks_N_per_mm"], x["spring_n_per_mm"]
    H, kh, k1 = x["spring_hyst_N"], x["spring_hyst_k_N_per_mm"], x["sheath_k_N_per_mm"]
    e = math.exp(x["sheath_mu_theta"])
    cu, cd, Fc = e - 1.0, 1.0 - 1.0 / e, x["sheath_coulomb_N"]
    tau = x["gauge_tau_s"]
    a = math.exp(-period_s / tau) if tau > 0 else 0.0
    b2 = 0.5 * x["backlash_upper_mm"]
    Fel = (spring_elastic(t_mm, ks, n) + Fp_N).tolist()
    tl, ul = t_mm.tolist(), du_mm.tolist()
    out = [0.0] * len(tl)
    Fj_out = [0.0] * len(tl)
    uo = uprev = ul[0]
    hs, tprev = 0.0, tl[0]
    Fprox = Ff = Fel[0]
    for k in range(len(tl)):
        t = tl[k]
        hs = min(max(hs + kh * (t - tprev), -H), H)
        tprev = t
        F = Fel[k] + hs
        Fj_out[k] = F
        u = ul[k]
        uo = min(max(uo, u - b2), u + b2)
        Fprox += k1 * (uo - uprev)
        uprev = uo
        aF = F if F >= 0.0 else -F
        Fprox = min(max(Fprox, F - cd * aF - Fc), F + cu * aF + Fc)
        Ff = Fprox + (Ff - Fprox) * a
        out[k] = Ff
    drift = x["gauge_drift_N_per_s"] * period_s * np.arange(1, len(tl) + 1)
    return x["gauge_zero_N"] + drift + x["gauge_gain"] * np.asarray(out), np.asarray(Fj_out)


def fit(
    rec: Recording, nominal: TransmissionParams, settings: FitSettings | None = None
) -> FitResult:
    """Calibrate ``nominal`` on a recording.

    Parameters
    ----------
    rec : Recording
        :func:`traction.calibration.excitation.run_excitation`'s.
    nominal : TransmissionParams
        The drawings (start values, and the values the fit does not identify).
    settings : FitSettings, optional

    Returns
    -------
    FitResult

    Raises
    ------
    CalibrationError
        Too little data, or a fit that did not converge (its residual beyond
        ``max_residual_sigma`` times the gauge's noise).
    """
    from scipy.optimize import least_squares

    s = settings or FitSettings()
    d = rec.data
    T = d["time_s"]
    bad = [c for c in ("Fd_N", "dl_mm", "du_mm", "Fp_ref_N") if not np.all(np.isfinite(d[c]))]
    if bad:
        raise CalibrationError(f"calibration: the recording has non-finite {', '.join(bad)}")
    ct, tc = _frames(rec)
    tare_end = rec.segments[0][2]
    at_rest = ct <= tare_end
    if at_rest.sum() < 5:
        raise CalibrationError("calibration: fewer than 5 camera frames in the tare")
    offset = float(np.mean(tc[at_rest]))
    offset_unc = 2.0 * float(np.std(tc[at_rest], ddof=1)) / math.sqrt(at_rest.sum())
    t_mm = np.interp(T, ct, _savgol(tc, s.camera_window)) - offset
    Fp = _savgol(d["Fp_ref_N"], s.ref_window)
    Fd, du = d["Fd_N"], d["du_mm"]
    tare = rec.mask("tare")
    start = {
        "gauge_zero_N": float(np.mean(Fd[tare])),
        "ks_N_per_mm": nominal["ks_N_per_mm"],
    }
    names = [g[0] for g in _GAUGE]
    fixed = {n: nominal[n] for n in FIXED}
    fixed["spring_hyst_k_N_per_mm"] = s.guide_k_N_per_mm
    x0 = np.array(
        [start.get(n, g[1]) if g[1] is None else g[1] for n, g in zip(names, _GAUGE, strict=True)]
    )
    lo = np.array([g[2] for g in _GAUGE])
    hi = np.array([g[3] for g in _GAUGE])
    x0 = np.clip(x0, lo, hi)

    def model(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return gauge_model(
            {**fixed, **dict(zip(names, x, strict=True))}, t_mm, Fp, du, rec.period_s
        )

    # the fit's model holds with the jaws closed on the rig (and at rest in the tare): not
    # while they travel before contact (``close``) or let go of the sensor (``release``, and
    # the tare after it, where the pull gauge's elastic no longer acts through the jaws)
    used = ~rec.mask(*EXCLUDED_SEGMENTS)

    def residual(x: np.ndarray) -> np.ndarray:
        return ((Fd - model(x)[0]) / s.gauge_noise_N)[used]

    scale = np.array([g[4] for g in _GAUGE])
    # the play is not smooth in its width: first fit the rest with the width held at each of
    # a few candidates, then everything from the best of them. The friction that flips with
    # the cable's sliding sits, by hypothesis A, all at the sheath's seal (``spring_hyst_N``
    # held at 0); hypothesis B (below) puts it all at the spring guide
    ib = names.index("backlash_upper_mm")
    ih, ic = names.index("spring_hyst_N"), names.index("sheath_coulomb_N")

    def solve(x: np.ndarray, held: tuple[int, ...]):
        free = [i for i in range(len(names)) if i not in held]

        def res_free(z: np.ndarray) -> np.ndarray:
            xx = x.copy()
            xx[free] = z
            return residual(xx)

        sol = least_squares(
            res_free,
            x[free],
            bounds=(lo[free], hi[free]),
            x_scale=scale[free],
            diff_step=1e-4,
            max_nfev=s.max_nfev,
        )
        out = x.copy()
        out[free] = sol.x
        return sol, out, free

    x0[ih] = 0.0
    best = None
    for b in (0.005, 0.02, 0.05):
        xb = x0.copy()
        xb[ib] = b
        sb, xb, _ = solve(xb, (ib, ih))
        if best is None or sb.cost < best[0]:
            best = (sb.cost, xb)
    sol, xA, free = solve(best[1], (ih,))
    xB0 = xA.copy()
    xB0[ih], xB0[ic] = xA[ic], 0.0
    sB, xB, _ = solve(xB0, (ic,))
    if not np.all(np.isfinite(xB)) or sB.status <= 0:
        raise CalibrationError(
            "calibration: the fit with the friction at the spring guide did not converge "
            f"({sB.message})"
        )
    # what the two hypotheses disagree on is a systematic term on every shared value
    systematic = 0.5 * np.abs(xA - xB)
    systematic[[ih, ic]] = 0.0
    f = sol.fun
    rms_sigma = float(np.sqrt(np.mean(f**2)))
    if not np.all(np.isfinite(sol.x)) or rms_sigma > s.max_residual_sigma or sol.status <= 0:
        raise CalibrationError(
            f"calibration: the fit did not converge (gauge residual {rms_sigma:.2f} x its noise "
            f"{s.gauge_noise_N} N after {sol.nfev} evaluations; limit {s.max_residual_sigma})"
        )
    lags = max(1, int(round(0.3 / rec.period_s)))
    unc = np.zeros(len(names))
    unc[free] = 2.0 * np.sqrt(np.maximum(np.diag(_newey_west_cov(sol.jac, f, lags)), 0.0))
    unc = np.hypot(unc, systematic)
    # the friction's sum is what both hypotheses share; its split stays at the nominal's
    unc[ic] = math.hypot(unc[ic], 0.5 * abs(xB[ih] - xA[ic]))
    unc[ih] = nominal.uncertainty["spring_hyst_N"]
    # neither hypothesis is preferred: the values are their midpoint (the friction's sum too)
    xM = 0.5 * (xA + xB)
    xM[ic], xM[ih] = 0.5 * (xA[ic] + xB[ih]), 0.0
    fitted = dict(zip(names, (float(v) for v in xM), strict=True))
    fitted_unc = dict(zip(names, (float(v) for v in unc), strict=True))
    # what the samples can resolve, whatever the statistics say: a dead band to one sample's
    # travel of the driver, the amplifier's lag to one period; the zero carries the camera's
    # offset (held fixed in the fit) through the spring
    v_u = float(np.percentile(np.abs(np.diff(du)), 90)) if len(du) > 1 else 0.0
    fitted_unc["backlash_upper_mm"] = math.hypot(fitted_unc["backlash_upper_mm"], v_u)
    fitted_unc["gauge_tau_s"] = math.hypot(fitted_unc["gauge_tau_s"], rec.period_s)
    fitted_unc["gauge_zero_N"] = math.hypot(
        fitted_unc["gauge_zero_N"], fitted["gauge_gain"] * fitted["ks_N_per_mm"] * offset_unc
    )
    Fd_fit, Fj = model(xM)

    # 2. G from the pressure sensor, in contact and inside its linear range
    Fg_r = d["Fg_ref_N"]
    use = np.isfinite(Fg_r) & (Fg_r >= s.Fg_ref_min_N) & (Fg_r <= s.Fg_ref_max_N)
    if use.sum() < 20:
        raise CalibrationError(
            "calibration: fewer than 20 samples of the pressure sensor in its linear range"
        )
    A = np.column_stack([Fj[use], np.ones(use.sum())])
    coef, *_ = np.linalg.lstsq(A, Fg_r[use], rcond=None)
    rG = Fg_r[use] - A @ coef
    covG = _newey_west_cov(A, rG, lags)
    G = float(coef[0])
    G_unc = math.hypot(2.0 * math.sqrt(max(covG[0, 0], 0.0)), s.Fg_ref_tolerance * G)

    # 3. the lower driver's play: a profile over its width
    pull = rec.mask("pull_up", "pull_down")
    if pull.sum() < 20:
        raise CalibrationError("calibration: no pull segments were recorded")
    bl, bl_unc, rms_pull = _lower_play(d["dl_mm"], t_mm, Fp, pull, rec.period_s)

    values = dict(nominal.values)
    uncert = dict(nominal.uncertainty)
    for n in names:
        if n in values:
            values[n], uncert[n] = fitted[n], fitted_unc[n]
    values.update(G=G, camera_offset_mm=offset, backlash_lower_mm=bl)
    values["gauge_gain"] = min(max(values["gauge_gain"], 0.5), 1.5)
    uncert.update(G=G_unc, camera_offset_mm=offset_unc, backlash_lower_mm=bl_unc)
    identified = tuple(n for n in names if n not in EFFECTIVE) + (
        "G",
        "camera_offset_mm",
        "backlash_lower_mm",
    )
    params = TransmissionParams(values, uncert, nominal.theta_deg, identified)
    rms = {
        "gauge_N": float(np.sqrt(np.mean((Fd - Fd_fit) ** 2))),
        "Fg_ref_N": float(np.sqrt(np.mean(rG**2))),
        "Fp_ref_N": rms_pull,
    }
    series = {
        "time_s": T,
        "Fd_N": Fd,
        "Fd_fit_N": Fd_fit,
        "Fj_fit_N": Fj,
        "Fg_ref_N": Fg_r,
        "Fg_fit_N": G * Fj,  # as the estimator forms it (the intercept, ~mN, is dropped)
        "Fp_ref_N": d["Fp_ref_N"],
        "t_mm": t_mm,
        "segment": d["segment"],
    }
    return FitResult(params, rms, int(sol.nfev), series, tuple(n for n, _, _ in rec.segments))


def _play(x: np.ndarray, b: float) -> np.ndarray:
    out = np.empty_like(x)
    y = float(x[0])
    h = 0.5 * b
    for k, v in enumerate(x):
        y = min(max(y, v - h), v + h)
        out[k] = y
    return out


def _lower_play(
    dl: np.ndarray, t_mm: np.ndarray, Fp: np.ndarray, use: np.ndarray, period_s: float
) -> tuple[float, float, float]:
    """The lower driver's play width (mm), its 95 % half-width and the fit's rms (N): F_p^r
    against the jaws' travel play(d_l) + t, a cubic elastic plus damping, over a grid."""
    grid = np.concatenate([np.arange(0.0, 0.1, 0.0005), np.arange(0.1, 0.5 + 1e-12, 0.005)])
    sse = np.empty(len(grid))
    for i, b in enumerate(grid):
        p = _play(dl, b) + t_mm
        v = np.gradient(p, period_s)
        A = np.column_stack([np.ones(use.sum()), p[use], p[use] ** 2, p[use] ** 3, v[use]])
        coef, *_ = np.linalg.lstsq(A, Fp[use], rcond=None)
        sse[i] = float(np.sum((Fp[use] - A @ coef) ** 2))
    i = int(np.argmin(sse))
    if i == len(grid) - 1:
        raise CalibrationError(
            f"calibration: the lower driver's play is beyond {grid[-1]:g} mm (the profile's "
            "edge): check the driver"
        )
    n_eff = max(use.sum() * period_s / 0.3, 2.0)  # about one independent residual per 0.3 s
    sigma2 = sse[i] / use.sum()
    inside = grid[sse <= sse[i] + 4.0 * sigma2 * use.sum() / n_eff]
    half = max(float(inside.max() - grid[i]), float(grid[i] - inside.min()), 0.0005)
    return float(grid[i]), half, math.sqrt(sse[i] / use.sum())
