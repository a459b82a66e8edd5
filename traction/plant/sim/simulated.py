"""The simulated plant: a richer truth than the controller's model, at a fixed 1 ms step.

Mechanics (quasi-static, massless forceps head), per internal step h:

- drivers: the velocity command (clipped to the speed limit by the plant, logged) passes a
  first-order lag and an acceleration limit; positions stop at the travel limits (logged);
- the spring deformation t_s solves the head's force balance
  ``Phi(d_u - t_s) = k_s t_s + F_tissue(d_l + t_s, rate) + F_relax``, where ``Phi`` is the
  cable-and-jaw force for a cable travel q relative to the head (jaw travel before contact,
  series compliance); the damper is integrated by backward Euler, the relaxation branch
  exactly; the scalar equation is monotone and solved by safeguarded Newton;
- F_d = Phi(q), F_p = F_tissue + F_relax, F_g = G(theta) (F_d - jaw return force) in contact;
- grasp events: break (F_g > limit), split (F_p > limit; stiffness falls), slip
  (F_p > F0 + mu F_g): each logged and changing the plant from then on;
- sensors: gauge every period, camera frames at 30 Hz with latency, noise and drops, encoders,
  reference sensors that saturate.

All randomness comes from one ``numpy.random.Generator`` seeded at ``reset``: the same seed
gives the same run, bit for bit.

Engines: the internal steps run in C (``engine="compiled"``, :mod:`traction.plant.sim.compiled`,
built on first use) or in Python (``"python"``, this module's mechanics, the
readable reference). ``"auto"``, the default, takes the compiled one where a C compiler is
and the plant's physics is what C knows (this class's, or the resection's bridge's: a
subclass that overrides a physics hook runs in Python); ``$TRACTION_PLANT_ENGINE=python``
makes it the reference everywhere. The two agree to 1e-9 in every quantity, with the same
events, on the same seed and commands (``tests/io/test_sim_compiled.py``).
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from typing import Any

import numpy as np

from traction.buildcache import env_asks_for, warn_once
from traction.contracts import Command, Event, Flags, Measurement, Plant, Truth
from traction.model.geometry import grasp_ratio
from traction.model.tissue import get_law
from traction.plant.sim import compiled as sim_compiled
from traction.plant.sim.compiled import CompiledStep, EngineUnavailable, P
from traction.plant.sim.settings import DriverSettings, PlantSettings, preset
from traction.settings import to_dict

__all__ = ["SimulatedPlant", "SimulationError"]


class SimulationError(RuntimeError):
    """The truth model could not be advanced (a solver failure): never silently ignored."""


@dataclasses.dataclass
class _Driver:
    cfg: DriverSettings
    name: str
    lag: bool
    pos: float = 0.0  # the motor's position (what the encoder reads)
    vel: float = 0.0
    at_limit: int = 0  # -1 at min, +1 at max, 0 free
    backlash_mm: float = 0.0
    out: float = 0.0  # the output's position: the motor's through a play of backlash_mm

    def step(self, cmd: float, h: float) -> tuple[float, int]:
        """Advance one internal step; returns (average velocity, newly hit limit or 0)."""
        c = self.cfg
        v0, x0 = self.vel, self.pos
        if self.lag:
            if c.tau_s > 0:
                a = math.exp(-h / c.tau_s)
                v1 = cmd + (v0 - cmd) * a
                dx = cmd * h + (v0 - cmd) * c.tau_s * (1.0 - a)
            else:
                v1, dx = cmd, cmd * h
            dv_max = c.a_max_mm_s2 * h
            if abs(v1 - v0) > dv_max:
                v1 = v0 + math.copysign(dv_max, v1 - v0)
                dx = 0.5 * (v0 + v1) * h
        else:
            v1, dx = cmd, cmd * h
        x1 = x0 + dx
        if x1 > c.travel_max_mm:
            x1, v1 = c.travel_max_mm, min(v1, 0.0)
        elif x1 < c.travel_min_mm:
            x1, v1 = c.travel_min_mm, max(v1, 0.0)
        lim = 1 if x1 >= c.travel_max_mm else (-1 if x1 <= c.travel_min_mm else 0)
        new_hit = lim if lim and lim != self.at_limit else 0
        self.at_limit = lim
        self.pos, self.vel = x1, v1
        b = 0.5 * self.backlash_mm
        self.out = min(max(self.out, x1 - b), x1 + b)  # play operator (dead band)
        return (x1 - x0) / h, new_hit


class SimulatedPlant(Plant):
    """Simulated forceps on a tissue preset; see the module docstring for the physics.

    Parameters
    ----------
    settings : PlantSettings, or the name of a preset (``bench``, ``chicken``, ``beef``).
    seed : seed used by :meth:`reset` when it is given none.
    record_internal : keep every internal step's ``(t, d_l, d_u, v_l, v_u, t_s, F_p, F_g)``
        in :attr:`internal` (for tests and plots; runs the Python engine).
    engine : ``"auto"``, ``"compiled"`` or ``"python"`` (see the module docstring); default
        ``"auto"``, or ``"python"`` where ``$TRACTION_PLANT_ENGINE=python``. ``"compiled"``
        where it cannot run raises :class:`~traction.plant.sim.compiled.EngineUnavailable`.
        :attr:`engine` says which runs.
    """

    #: the physics hooks the compiled engine reproduces: a subclass overriding one runs Python
    _PHYSICS = (
        "_step",
        "_solve",
        "_head",
        "_spring",
        "_commit",
        "_newton",
        "_tissue_force",
        "_tissue_params",
        "_relax_coeffs",
        "_grip_limits",
        "_jaw",
        "_check_grasp",
    )
    #: the class whose physics C reproduces (this one; the resection's bridge sets its own)
    _PHYSICS_BASE: type

    def __init__(
        self,
        settings: PlantSettings | str = "bench",
        seed: int = 0,
        record_internal: bool = False,
        engine: str | None = None,
    ) -> None:
        if isinstance(settings, str):
            settings = preset(settings)
        self.settings = settings
        self.period_s = settings.period_s
        self.seed = seed
        self.record_internal = record_internal
        if engine is None:  # the environment's choice; only "python" is strict there
            python = env_asks_for("TRACTION_PLANT_ENGINE", sim_compiled.ENGINES, "python")
            engine = "python" if python else "auto"
        if engine not in sim_compiled.ENGINES:
            raise ValueError(f"engine = {engine!r}: expected one of {sim_compiled.ENGINES}")
        self.engine_requested = engine
        self._compiled: sim_compiled.CompiledStep | None = None
        self.engine = "python"
        self._law = get_law(
            settings.tissue.law if settings.departures.tissue_nonlinear else "kelvin_voigt"
        )
        self.reset(seed)

    # ----------------------------------------------------------------- life cycle
    def reset(self, seed: int | None = None) -> Measurement:
        if seed is not None:
            self.seed = seed
        s = self.settings
        d = s.departures
        self.rng = np.random.default_rng(self.seed)
        self._draw_departures()
        self._k = 0  # internal step counter; time = k * h exactly
        self._seq = 0
        self._h = s.internal_step_s
        self._drivers = (
            _Driver(s.lower, "lower", d.driver_lag, backlash_mm=self._backlash[0]),
            _Driver(s.upper, "upper", d.driver_lag, backlash_mm=self._backlash[1]),
        )
        self._x = 0.0  # the cable's jaw-side end relative to the lower driver (sheath model)
        self._Fprox = 0.0  # the cable force at the gauge (proximal end)
        self._h_spring = 0.0  # the spring's elasto-plastic (guide friction) force
        self._Fd_filt = 0.0  # the gauge amplifier's low-passed force
        tau = d.gauge_tau_s if d.sensor_imperfections else 0.0
        self._gauge_a = math.exp(-self._h / tau) if tau > 0 else 0.0  # its decay per step
        self._ref_play = 0.0  # the jaw pressure sensor's hysteresis state
        self._bite = 0.0  # squeeze the scissors took off the grasp (mm)
        self._applied = (0.0, 0.0)
        self._clipping = [0, 0]  # steps of the current clipping episode per driver
        self._flags_cmd = 0
        self._ts = 0.0
        self._p = 0.0
        self._Fm = 0.0
        self._Fd = self._Fp = self._Fs = self._Fg = 0.0
        self._contact = not d.jaw_travel
        self._tissue_state = "intact"
        self._attached = True
        self._scale = 1.0
        self._events: list[Event] = []
        self.internal: list[tuple[float, ...]] = []
        self.stats = {"clipped_periods": 0, "newton_iterations_max": 0, "python_periods": 0}
        self._choose_engine()
        # camera: frames captured at n / rate; frames before t = 0 saw the rest state
        cam = s.camera
        self._cam_latency = cam.latency_s if d.sensor_imperfections else 0.0
        self._cam_pending: deque[tuple[float, int, float, float]] = deque()
        n_pre = math.ceil(self._cam_latency * cam.rate_hz) + 1
        self._cam_n0 = -n_pre  # frame id = n - n0 >= 0
        self._cam_latest: tuple[int, float, float] | None = None
        self._cam_next_n = -n_pre
        while self._cam_next_n / cam.rate_hz <= 1e-12:
            self._capture(self._cam_next_n / cam.rate_hz, 0.0)
        self._deliver(0.0)
        self._meas = self._sample()
        return self._meas

    def read(self) -> Measurement:
        return self._meas

    def write(self, cmd: Command) -> None:
        s = self.settings
        self._flags_cmd = 0
        if not cmd.is_finite():
            self._event("bad_command", f"non-finite command {cmd}; drivers stopped", cmd=str(cmd))
            applied = [0.0, 0.0]
            self._flags_cmd |= Flags.BAD_COMMAND
        else:
            applied = [cmd.u1_mm_s, cmd.u2_mm_s]
        for i, drv in enumerate(self._drivers):
            vmax = drv.cfg.v_max_mm_s
            req = applied[i]
            if abs(req) > vmax:
                applied[i] = math.copysign(vmax, req)
                self._flags_cmd |= Flags.COMMAND_CLIPPED
                if self._clipping[i] == 0:
                    self._event(
                        "command_clipped",
                        f"{drv.name} driver command {req:.4g} mm/s clipped to {applied[i]:.4g}",
                        driver=drv.name,
                        requested_mm_s=req,
                        applied_mm_s=applied[i],
                    )
                self._clipping[i] += 1
            elif self._clipping[i]:
                self._event(
                    "command_clip_end",
                    f"{drv.name} driver back within its speed limit after "
                    f"{self._clipping[i]} clipped period(s)",
                    driver=drv.name,
                    periods=self._clipping[i],
                )
                self._clipping[i] = 0
        if self._flags_cmd & Flags.COMMAND_CLIPPED:
            self.stats["clipped_periods"] += 1
        self._applied = (applied[0], applied[1])
        self._advance(s.substeps)
        self._seq += 1
        self._deliver(self._k * self._h)
        self._meas = self._sample()

    def pop_events(self) -> list[Event]:
        ev, self._events = self._events, []
        return ev

    def scale_stiffness(self, factor: float) -> None:
        """Fault injection: the tissue's stiffness (and relaxation) times ``factor`` from now."""
        if not (math.isfinite(factor) and factor > 0):
            raise ValueError(f"stiffness factor {factor!r} must be > 0")
        self._scale *= factor
        self._event("stiffness_changed", f"tissue stiffness x{factor:g} (injected)", factor=factor)

    def force_slip(self) -> None:
        """Fault injection: the tissue slips out of the jaws now."""
        if self._attached:
            self._attached, self._tissue_state = False, "slipped"
            self._event("slip", "tissue slipped (injected)", Fp_N=self._Fp, Fg_N=self._Fg)

    def stop_now(self) -> None:
        """Command both drivers to zero at once (a device's stop); the measurement shows it."""
        self._applied = (0.0, 0.0)
        self._meas = dataclasses.replace(self._meas, u1_applied_mm_s=0.0, u2_applied_mm_s=0.0)

    def truth(self) -> Truth:
        dl, du = self._drivers
        return Truth(
            time_s=self._k * self._h,
            Fg_N=self._Fg,
            Fp_N=self._Fp,
            Fd_N=self._Fd,
            Fs_N=self._Fs,
            ts_mm=self._ts,
            dp_mm=self._p,
            dl_mm=dl.out,
            du_mm=du.out,
            vl_mm_s=dl.vel,
            vu_mm_s=du.vel,
            contact=self._contact,
            tissue_state=self._tissue_state,
        )

    def describe(self) -> dict[str, Any]:
        return {
            "plant": "SimulatedPlant",
            "seed": self.seed,
            "settings": to_dict(self.settings),
            "draws": dict(self.draws),
            "engine": self.engine,
        }

    def _draw_departures(self) -> None:
        """The per-run departures (forceps mismatch, calibration errors), drawn from the seed
        on a stream of their own (the sensor noise does not shift them); always drawn, applied
        only where switched on, so switching one off leaves the others' draws unchanged."""
        s, d = self.settings, self.settings.departures
        nom = s.forceps
        u = [float(v) for v in np.random.default_rng([int(self.seed), 13013]).uniform(-1, 1, 13)]
        draws: dict[str, float] = {}
        truth = nom
        if d.forceps_mismatch:
            r = d.mismatch_rel
            lo, hi = nom.theta_min_deg, nom.theta_max_deg
            truth = nom.with_(
                l2_mm=nom.l2_mm * (1 + r * u[0]),
                l3_mm=nom.l3_mm * (1 + d.mismatch_l3_rel * u[1]),
                ks_N_per_mm=nom.ks_N_per_mm * (1 + d.mismatch_ks_rel * u[2]),
                alpha0_deg=nom.alpha0_deg + d.mismatch_alpha0_deg * u[3],
                theta_deg=min(max(nom.theta_deg + d.mismatch_theta_deg * u[4], lo), hi),
            )
            for k in ("l2_mm", "l3_mm", "ks_N_per_mm", "alpha0_deg", "theta_deg"):
                draws[f"truth_{k}"] = getattr(truth, k)
        self.truth_params = truth
        self._G = grasp_ratio(truth)
        self._ks = truth.ks_N_per_mm
        cal = d.calibration_error
        self._cam_scale = 1.0 + (d.camera_scale_err * u[5] if cal else 0.0)
        self._cam_offset = d.camera_offset_mm * u[6] if cal else 0.0
        self._gauge_bias = d.gauge_bias_N * u[7] if cal else 0.0
        self._gauge_drift = d.gauge_drift_N_per_s * u[8] if cal else 0.0
        ref = s.reference
        self._ref_gain = 1.0 + (ref.Fg_gain_err * u[9] if cal else 0.0)
        self._ref_hyst = ref.Fg_hyst_N if cal else 0.0
        if cal:
            draws.update(
                camera_scale=self._cam_scale,
                camera_offset_mm=self._cam_offset,
                gauge_bias_N=self._gauge_bias,
                gauge_drift_N_per_s=self._gauge_drift,
                Fg_ref_gain=self._ref_gain,
            )
        # the spring's residual nonlinearity after its calibration: sign and size unknown
        self._spring_n = d.spring_nonlinearity * u[10]
        if d.spring_hysteresis:
            draws["spring_nonlinearity"] = self._spring_n
        # the drivers' dead band: the nominal (what a datasheet, and the MPC's inverse, say)
        # times a per-run factor in 1 +- backlash_spread
        sp = d.backlash_spread
        self._backlash = (
            (d.backlash_lower_mm * (1 + sp * u[11]), d.backlash_upper_mm * (1 + sp * u[12]))
            if d.backlash
            else (0.0, 0.0)
        )
        if d.backlash:
            draws.update(backlash_lower_mm=self._backlash[0], backlash_upper_mm=self._backlash[1])
        self.draws = draws

    def scissors_push(self) -> None:
        """A cut's scissors push the tissue into the jaws: the grasp loses
        ``scissors_bite_mm`` of squeeze (if ``departures.scissors_grasp``)."""
        d = self.settings.departures
        if d.scissors_grasp and d.jaw_travel:
            self._bite += d.scissors_bite_mm

    # ----------------------------------------------------------------- internals
    def _event(self, kind: str, message: str, **data: Any) -> None:
        self._events.append(Event(self._k * self._h, "plant", kind, message, data))

    def _step(self) -> None:
        h = self._h
        dl_drv, du_drv = self._drivers
        for drv, u in zip(self._drivers, self._applied, strict=True):
            _, hit = drv.step(u, h)
            if hit:
                self._event(
                    "travel_limit",
                    f"{drv.name} driver reached its travel {'max' if hit > 0 else 'min'} "
                    f"at {drv.pos:.3f} mm",
                    driver=drv.name,
                    position_mm=drv.pos,
                )
        ts_old = self._ts
        self._solve(dl_drv.out, du_drv.out)
        self._Fd_filt = self._Fprox + (self._Fd_filt - self._Fprox) * self._gauge_a
        self._k += 1
        self._check_grasp()
        if self.record_internal:
            self.internal.append(
                (
                    self._k * h,
                    dl_drv.out,
                    du_drv.out,
                    dl_drv.vel,
                    du_drv.vel,
                    self._ts,
                    self._Fp,
                    self._Fg,
                )
            )
        self._capture_frames(self._k, ts_old, self._ts)

    def _capture_frames(self, k: int, ts_old: float, ts_new: float) -> None:
        """The camera's frames captured during internal step ``k`` (ending at ``k h``), each
        seeing t_s interpolated between the step's start and end."""
        h = self._h
        rate = self.settings.camera.rate_hz
        t0, t1 = (k - 1) * h, k * h
        while self._cam_next_n / rate <= t1 + 1e-12:
            c = self._cam_next_n / rate
            self._capture(c, ts_old + (ts_new - ts_old) * (c - t0) / h)

    # --- the head's mechanics: the force balance, the sheath's friction, the grasp's failures
    # (``_tissue_force``, ``_relax_coeffs`` and ``_grip_limits`` are hooks a subclass overrides)

    def _tissue_params(self) -> list[float]:
        t = self.settings.tissue
        k = t.k0_N_per_mm * self._scale
        if self._law.name == "strain_stiffening":
            return [k, t.b_per_mm, t.ct_N_s_per_mm]
        return [k, t.ct_N_s_per_mm]

    def _relax_coeffs(self) -> tuple[float, float]:
        """F_m,new = a F_m + b (p_new - p_old), exact for constant rate over the step."""
        t = self.settings.tissue
        if not self.settings.departures.tissue_nonlinear or t.relax_k_N_per_mm == 0.0:
            return 0.0, 0.0
        a = math.exp(-self._h / t.relax_tau_s)
        return a, t.relax_k_N_per_mm * self._scale * t.relax_tau_s * (1.0 - a) / self._h

    def _solve(self, dl: float, du: float) -> None:
        """Solve the head's force balance for t_s (and the cable's stick or slide in its
        sheath) and set the forces."""
        dep = self.settings.departures
        if not dep.sheath_friction:
            t, Rv, contact, _ = self._head(dl, du)
            self._commit(dl, t, Rv, contact)
            self._Fprox = Rv[0]
            return
        # the lumped tendon-sheath element: the proximal segment (stiffness k1) from the upper
        # driver to the friction point x, the jaw-side cable force F_j(x) from the head
        k1 = dep.sheath_k_N_per_mm
        e = math.exp(dep.sheath_mu_theta)
        Fc = dep.sheath_coulomb_N
        x = self._x
        t, Rv, contact, K = self._head(dl, x)
        Fprox = k1 * (du - x)

        def bound(F: float, sg: int) -> tuple[float, float]:
            """The gauge's force when sliding in direction sg, and its slope in F_j: the
            capstan law on |F_j| (a cable pushed, F_j < 0, rubs as hard as one pulled)."""
            c = (e - 1.0) if sg > 0 else (1.0 - 1.0 / e)
            sgn = 1.0 if F >= 0 else -1.0
            return F + sg * (c * abs(F) + Fc), 1.0 + sg * c * sgn

        Fj = Rv[0]
        sigma = 1 if Fprox > bound(Fj, 1)[0] else (-1 if Fprox < bound(Fj, -1)[0] else 0)
        if sigma:  # slides: x from k1 (du - x) = bound(F_j(x)), a bracketed Newton in x
            heads = {x: (t, Rv, contact, K)}

            def h(xv: float) -> tuple[float, float]:
                """bound(F_j(x)) - k1 (du - x): increasing in x, and its slope."""
                if xv not in heads:
                    heads.clear()
                    heads[xv] = self._head(dl, xv)
                _, Rx, _, Kx = heads[xv]
                Fb, dFb = bound(Rx[0], sigma)
                return Fb - k1 * (du - xv), dFb * Kx + k1

            x, _ = _root_increasing(h, x, 1e-10, "sheath friction", self._k * self._h)
            t, Rv, contact, K = heads[x] if x in heads else self._head(dl, x)
            Fprox = bound(Rv[0], sigma)[0]
        self._x, self._Fprox = x, Fprox
        self._commit(dl, t, Rv, contact)

    def _spring(self, t: float) -> tuple[float, float]:
        """The sensing spring's force at deformation t and its slope: k_s t, or with
        ``spring_hysteresis`` k_s (t + n (t |t| - 3/4 T t)) plus the stop element from its
        last committed state."""
        ks = self._ks
        dep = self.settings.departures
        if not dep.spring_hysteresis:
            return ks * t, ks
        n, c = self._spring_n, 0.75 * dep.spring_fit_range_mm
        F = ks * (t + n * (t * abs(t) - c * t))
        dF = max(ks * (1.0 + n * (2.0 * abs(t) - c)), 0.1 * ks)
        H, kh = dep.spring_hyst_N, dep.spring_hyst_k_N_per_mm
        hs = self._h_spring + kh * (t - self._ts)
        if hs > H:
            return F + H, dF
        if hs < -H:
            return F - H, dF
        return F + hs, dF + kh

    def _head(self, dl: float, du: float):
        """The head's balance for a cable end at ``du`` (relative to the lower driver):
        (t_s, (resisting force, slope, tissue force, relaxation force), contact,
        dF/d du: the cable force's slope in the cable end's position)."""
        s = self.settings
        dep = s.departures
        h = self._h
        p_old, Fm_old = self._p, self._Fm
        attached = self._attached
        tp = self._tissue_params()
        am, bm = self._relax_coeffs()
        gap, kr = self._jaw()
        spring = self._spring

        def R(t: float) -> tuple[float, float, float, float]:
            """(resisting force, its slope, tissue force, relaxation force) at t_s = t."""
            Fs, dFs = spring(t)
            p = dl + t
            if attached:
                F, dFd, dFv = self._tissue_force(p, (p - p_old) / h, tp)
                Fm = am * Fm_old + bm * (p - p_old)
                return Fs + F + Fm, dFs + dFd + dFv / h + bm, F, Fm
            return Fs, dFs, 0.0, 0.0

        kc = dep.cable_k_N_per_mm

        def phi(q: float) -> tuple[float, float]:
            """Cable-and-jaw force at cable travel q relative to the head, and its slope."""
            if not dep.jaw_travel:
                return kc * q, kc
            if q < gap:
                return kr * q, kr
            return kr * gap + kc * (q - gap), kc

        if not dep.series_compliance:
            t = du - gap  # rigid cable with the jaws closed on the tissue
            Rv = R(t)
            if not dep.jaw_travel or Rv[0] >= kr * gap:
                contact, K = True, Rv[1]
            else:  # jaws not yet closed: the return spring alone holds the head
                contact = False
                t, Rv = self._newton(lambda x: _diff(R(x), (kr * (du - x), kr)), self._ts, R)
                K = kr * Rv[1] / (kr + Rv[1])
        else:
            t, Rv = self._newton(lambda x: _diff(R(x), phi(du - x)), self._ts, R)
            contact = (not dep.jaw_travel) or (du - t) >= gap
            kp = phi(du - t)[1]
            K = kp * Rv[1] / (kp + Rv[1])
        return t, Rv, contact, K

    def _jaw(self) -> tuple[float, float]:
        """(cable travel before the jaws squeeze, the scissors' bite included; the jaws'
        return spring), both 0 without ``jaw_travel``."""
        dep = self.settings.departures
        if not dep.jaw_travel:
            return 0.0, 0.0
        return dep.jaw_travel_mm + self._bite, dep.jaw_return_N_per_mm

    def _commit(self, dl: float, t: float, Rv, contact: bool) -> None:
        dep = self.settings.departures
        gap, kr = self._jaw()
        Rt, _, Ft, Fm = Rv
        Fs = self._spring(t)[0]
        if dep.spring_hysteresis:
            H = dep.spring_hyst_N
            self._h_spring = min(
                max(self._h_spring + dep.spring_hyst_k_N_per_mm * (t - self._ts), -H), H
            )
        self._ts, self._p, self._Fm = t, dl + t, Fm
        self._Fs = Fs
        self._Fp = Ft + Fm
        self._Fd = Rt
        self._contact = contact
        if not contact or not self._attached:
            self._Fg = 0.0
        else:
            self._Fg = self._G * (Rt - kr * gap)

    def _newton(self, g, t0: float, R) -> tuple[float, tuple[float, float, float, float]]:
        """Root of an increasing function g(t) -> (value, slope): Newton kept in a bracket."""
        t, it = _root_increasing(g, t0, 1e-13, "spring balance", self._k * self._h)
        if it > self.stats["newton_iterations_max"]:
            self.stats["newton_iterations_max"] = it
        return t, R(t)

    def _tissue_force(self, p: float, v: float, tp: list[float]) -> tuple[float, float, float]:
        """(F_p, dF/dp, dF/dv) of the held tissue at jaw displacement p, rate v (a hook: the
        resection's bridge overrides it)."""
        return self._law.numeric(p, v, tp)

    def _grip_limits(self):
        """The grasp's failure limits now (a hook: a thinning bridge is weaker)."""
        return self.settings.tissue

    def _check_grasp(self) -> None:
        if not self._attached:
            return
        tis = self._grip_limits()
        Fg, Fp = self._Fg, self._Fp
        if Fg > tis.break_Fg_N:
            self._attached, self._tissue_state = False, "broken"
            self._event(
                "break",
                f"tissue broke: F_g {Fg:.3f} N > {tis.break_Fg_N} N",
                Fg_N=Fg,
                limit_N=tis.break_Fg_N,
            )
        elif Fp > tis.split_Fp_N and self._tissue_state == "intact":
            self._tissue_state = "split"
            self._scale *= tis.split_residual
            self._event(
                "split",
                f"tissue split: F_p {Fp:.3f} N > {tis.split_Fp_N} N",
                Fp_N=Fp,
                limit_N=tis.split_Fp_N,
            )
        elif Fp > tis.slip_F0_N + tis.slip_mu * Fg:
            limit = tis.slip_F0_N + tis.slip_mu * Fg
            self._attached, self._tissue_state = False, "slipped"
            self._event(
                "slip",
                f"tissue slipped: F_p {Fp:.3f} N > grip {limit:.3f} N",
                Fp_N=Fp,
                Fg_N=Fg,
                limit_N=limit,
            )

    # --- the sensors: the camera's frames, the gauge, the encoders, the reference sensors -----

    def _capture(self, c: float, ts: float) -> None:
        cam = self.settings.camera
        n = self._cam_next_n
        self._cam_next_n += 1
        ts = self._cam_scale * ts + self._cam_offset  # calibration error (1 and 0 if off)
        if self.settings.departures.sensor_imperfections:
            ts = ts + cam.noise_mm * self.rng.standard_normal()
            if self.rng.random() < cam.drop_prob:
                return
        self._cam_pending.append((c + self._cam_latency, n - self._cam_n0, c, ts))

    def _deliver(self, now: float) -> None:
        while self._cam_pending and self._cam_pending[0][0] <= now + 1e-12:
            _, fid, c, ts = self._cam_pending.popleft()
            self._cam_latest = (fid, c, ts)

    def _sample(self) -> Measurement:
        s = self.settings
        imperf = s.departures.sensor_imperfections
        rng = self.rng
        flags = self._flags_cmd
        # the gauge reads the proximal cable force (sheath friction), low-passed, biased
        Fd = self._Fd_filt + self._gauge_bias + self._gauge_drift * self._k * self._h
        if imperf:
            Fd = _quantize(Fd + s.gauge.noise_N * rng.standard_normal(), s.gauge.resolution_N)
        if abs(Fd) >= s.gauge.range_N:
            Fd = math.copysign(s.gauge.range_N, Fd)
            flags |= Flags.GAUGE_SATURATED
        dl, du = (d.pos for d in self._drivers)
        if imperf:
            dl = _quantize(dl, s.encoder.resolution_mm)
            du = _quantize(du, s.encoder.resolution_mm)
        for drv, bit in zip(
            self._drivers, (Flags.LOWER_AT_TRAVEL_LIMIT, Flags.UPPER_AT_TRAVEL_LIMIT), strict=True
        ):
            if drv.at_limit:
                flags |= bit
        Fg_r = Fp_r = math.nan
        ref = s.reference
        if ref.enabled:
            b = self._ref_hyst
            self._ref_play = min(max(self._ref_play, self._Fg - b), self._Fg + b)
            Fg_r = self._ref_gain * self._ref_play
            Fg_r = _quantize(Fg_r, ref.Fg_resolution_N) if imperf else Fg_r
            if not 0.0 <= Fg_r <= ref.Fg_range_N:
                Fg_r = min(max(Fg_r, 0.0), ref.Fg_range_N)
                flags |= Flags.FG_REF_SATURATED
            Fp_r = self._Fp
            if imperf:
                Fp_r = _quantize(Fp_r + ref.Fp_noise_N * rng.standard_normal(), ref.Fp_resolution_N)
            if abs(Fp_r) > ref.Fp_range_N:
                Fp_r = math.copysign(ref.Fp_range_N, Fp_r)
                flags |= Flags.FP_REF_SATURATED
        if self._cam_latest is None:
            fid, ct, ts = -1, math.nan, math.nan
            flags |= Flags.CAMERA_NO_FRAME
        else:
            fid, ct, ts = self._cam_latest
        return Measurement(
            time_s=self._k * self._h,
            seq=self._seq,
            Fd_N=Fd,
            ts_mm=ts,
            cam_frame_id=fid,
            cam_time_s=ct,
            dl_mm=dl,
            du_mm=du,
            Fg_ref_N=Fg_r,
            Fp_ref_N=Fp_r,
            u1_applied_mm_s=self._applied[0],
            u2_applied_mm_s=self._applied[1],
            flags=int(flags),
        )

    # --- the engines: the choice, the period's advance in C or in Python ----------------------

    def __getstate__(self) -> dict:
        """For copy and pickle: the C step's buffers are made again, not copied."""
        state = dict(self.__dict__)
        state["_compiled"] = None
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        if self.engine == "compiled":
            self._compiled = CompiledStep(self.settings.substeps)
            self._compiled.set_constants(self)

    def _compiled_inputs(self, p) -> float:
        """Fill a subclass's own inputs of the C step (the bridge's); returns the state's
        ``w`` (the bridge's cross-section; 1 for the plain plant)."""
        p[P["bridge"]] = 0.0
        return 1.0

    def _compiled_outputs(self, w: float) -> None:
        """Take back a subclass's own state after a period in C (the bridge's ``w``)."""

    def _choose_engine(self) -> None:
        want = self.engine_requested
        self.engine_fallback: str | None = None
        own = all(getattr(type(self), n) is getattr(self._PHYSICS_BASE, n) for n in self._PHYSICS)
        why = None
        if want == "python":
            why = "asked for"
        elif self.record_internal:
            why = "record_internal"
        elif not own:
            why = f"{type(self).__name__} has physics of its own"
        if why is None:
            try:
                if self._compiled is None:
                    self._compiled = CompiledStep(self.settings.substeps)
                self._compiled.set_constants(self)
                self.engine = "compiled"
                return
            except EngineUnavailable as exc:
                if want == "compiled":
                    raise
                self.engine_fallback = f"the simulated plant runs its Python engine: {exc}"
                warn_once(self.engine_fallback)
        elif want == "compiled":
            raise EngineUnavailable(f"engine = 'compiled' is not available: {why}")
        self._compiled = None
        self.engine = "python"

    def _advance(self, n: int) -> None:
        """``n`` internal steps: in C where the engine is compiled and the period raises no
        event; else (and then from the same state) by the Python reference."""
        c = self._compiled
        if c is None or not c.advance(self):
            if c is not None:
                self.stats["python_periods"] += 1
            for _ in range(n):
                self._step()
            return
        h = self._h
        k0 = self._k
        self._k = k0 + n
        rate = self.settings.camera.rate_hz
        if self._cam_next_n / rate > self._k * h + 1e-12:
            return  # no frame captured in this period
        ts = c.ts
        prev = c.ts_start
        for i in range(n):
            self._capture_frames(k0 + i + 1, prev, ts[i])
            prev = ts[i]


SimulatedPlant._PHYSICS_BASE = SimulatedPlant


def _root_increasing(g, x0: float, tol: float, what: str, now: float) -> tuple[float, int]:
    """Root of an increasing function g(x) -> (value, slope) from x0: Newton's steps, kept in
    the bracket the signs have shown (bisection where a step leaves it); (root, iterations).
    Raises :class:`SimulationError` after 100 iterations."""
    lo, hi = -math.inf, math.inf
    x = x0
    for it in range(1, 101):  # noqa: B007 - the count is returned
        val, slope = g(x)
        if abs(val) < tol:
            return x, it
        if val > 0:
            hi = x
        else:
            lo = x
        xn = x - val / slope
        if not lo < xn < hi:
            xn = 0.5 * (lo + hi) if math.isfinite(lo) and math.isfinite(hi) else xn
        if abs(xn - x) < 1e-14 * (1.0 + abs(x)):
            return xn, it
        x = xn
    raise SimulationError(f"{what} did not converge at t = {now}")


def _diff(a: tuple[float, ...], b: tuple[float, float]) -> tuple[float, float]:
    """g = R(t) - Phi(d_u - t): increasing in t, slope R' + Phi'."""
    return a[0] - b[0], a[1] + b[1]


def _quantize(x: float, step: float) -> float:
    return round(x / step) * step if step > 0 else x
