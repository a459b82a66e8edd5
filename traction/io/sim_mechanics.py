"""The simulated plant's mechanics: its drivers and its head's force balance.

The parts of :class:`~traction.io.simulated.SimulatedPlant` that advance the truth (the
physics is stated in :mod:`traction.io.simulated`'s docstring): the drivers' lag,
acceleration and travel limits and backlash (:class:`_Driver`); the spring, the cable and
jaws, the tissue and its relaxation, the sheath's friction solved by safeguarded Newton
(:class:`_HeadMechanics`, a mixin whose state lives on the plant); the grasp's break, split
and slip. A solver that fails raises :class:`SimulationError`.
"""

from __future__ import annotations

import dataclasses
import math

from traction.io.sim_settings import DriverSettings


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


class _HeadMechanics:
    """The head's force balance and the grasp's failures, mixed into
    :class:`~traction.io.simulated.SimulatedPlant` (its settings, state and ``_event``);
    ``_tissue_force``, ``_relax_coeffs`` and ``_grip_limits`` are hooks a subclass overrides."""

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
