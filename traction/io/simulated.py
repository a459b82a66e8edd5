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

Engines: the internal steps run in C (``engine="compiled"``, :mod:`traction.io.sim_compiled`,
built on first use) or in Python (``"python"``, :mod:`traction.io.sim_mechanics`, the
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

from traction.buildcache import env_asks_for
from traction.io import sim_compiled
from traction.io.interface import Command, Event, Flags, Measurement, Plant, Truth
from traction.io.sim_mechanics import SimulationError, _Driver, _HeadMechanics
from traction.io.sim_sensors import _SensorModel
from traction.io.sim_settings import PlantSettings, preset
from traction.model.geometry import grasp_ratio
from traction.model.tissue import get_law
from traction.settings import to_dict

__all__ = ["SimulatedPlant", "SimulationError"]


class SimulatedPlant(_HeadMechanics, _SensorModel, sim_compiled.Engines, Plant):
    """Simulated forceps on a tissue preset; see the module docstring for the physics.

    Parameters
    ----------
    settings : PlantSettings, or the name of a preset (``bench``, ``chicken``, ``beef``).
    seed : seed used by :meth:`reset` when it is given none.
    record_internal : keep every internal step's ``(t, d_l, d_u, v_l, v_u, t_s, F_p, F_g)``
        in :attr:`internal` (for tests and plots; runs the Python engine).
    engine : ``"auto"``, ``"compiled"`` or ``"python"`` (see the module docstring); default
        ``"auto"``, or ``"python"`` where ``$TRACTION_PLANT_ENGINE=python``. ``"compiled"``
        where it cannot run raises :class:`~traction.io.sim_compiled.EngineUnavailable`.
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


SimulatedPlant._PHYSICS_BASE = SimulatedPlant
