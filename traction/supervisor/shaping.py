"""The command the supervisor sends: the controller's scaled to the speed limits and by the
force filter (the forces predicted at the drivers' stop kept inside the limits), or a
reaction's; either with each driver's change held to its move limit and stopped before its
travel end."""

from __future__ import annotations

import math

from traction.contracts import Command, Estimate, Measurement
from traction.supervisor.causes import text, why
from traction.supervisor.settings import INF, SupervisorSettings


class CommandShaping:
    """The command shaping of :class:`~traction.supervisor.core.Supervisor`, which this is
    mixed into (its state is made in ``Supervisor.reset``; conditions are set with
    ``Supervisor._set``)."""

    settings: SupervisorSettings
    T: float
    ks: float
    kt: float

    def _toward(self, target: tuple[float, float]) -> tuple[float, float]:
        """Move from the last command toward ``target`` within the move limits."""
        s = self.settings
        out = []
        for prev, goal, a in zip(
            self.u_prev, target, (s.a1_max_mm_s2, s.a2_max_mm_s2), strict=True
        ):
            d = a * self.T
            out.append(prev + max(-d, min(d, goal - prev)))
        return out[0], out[1]

    def _reaction(self, t: float, m: Measurement, mode: str) -> tuple[float, float]:
        """The reaction's command, within every limit a command obeys: the speed limits, the
        move limits and the travel ends (a release stops at the upper driver's end)."""
        s = self.settings
        if mode == "release":
            w = self._toward((0.0, -min(s.release_mm_s, s.v2_max_mm_s)))
        elif mode == "backoff":
            w = self._toward((-min(s.backoff_mm_s, s.v1_max_mm_s), 0.0))
        else:
            w = self._toward((0.0, 0.0))
        return self._guard(t, m, *w)

    def _rate_bound(self, F: float, F_lim: float, gain: float, a: float) -> float:
        """The largest rate r >= 0 (of a driver coordinate raising F at ``gain`` N/mm now)
        from which the drivers still stop, decelerating at ``a`` after ``T + stop_lag_s``,
        with F at most ``F_lim``. Over the stopping distance d = r (T + lag) + r^2 / 2a the
        tangent may stiffen as fast as ``stiffening_per_mm`` = b allows (dk/dx <= b k, the
        exponential law's), so F rises at most (gain / b)(e^{b d} - 1): d stays below
        ln(1 + b room / gain) / b."""
        room = F_lim - F
        if room <= 0.0:
            return 0.0
        if gain <= 0.0:
            return INF
        b = self.settings.stiffening_per_mm
        d = math.log1p(b * room / gain) / b if b > 0 else room / gain
        lag = self.T + self.settings.stop_lag_s
        # (never below 0: sqrt(lag * lag) may round an ulp under lag, and a rate of 0 would
        # then be divided by)
        return max(0.0, a * (-lag + math.sqrt(lag * lag + 2.0 * d / a)))

    def _filter(self, t: float, est: Estimate, u1: float, u2: float) -> tuple[float, float]:
        """The safety filter: the controller's command scaled (both drivers by one factor, so
        its direction is kept) so that the forces, predicted at the drivers' stop, stay
        inside the limits (less ``filter_margin``). The prediction is the paper's model:
        dF_p/dt = n_p . u with n_p = k (1, 1), dF_g/dt = n_g . u with n_g = G (k, k + k_s);
        k is the largest of the nominal, the estimate's and the tangent the tissue showed
        (remembered ~10 s), stiffening on the way (see ``_rate_bound``); F_p is the estimate
        plus its own rate over the estimate's latency. Each force's rate is bounded so that,
        decelerating after ``T + stop_lag_s``, it stops inside its limit. (At a limit a
        command raising that force is held to zero, whatever
        else it does: a pull while F_g sits at its limit waits for the grasp to ease.)"""
        s = self.settings
        if not (s.force_filter and math.isfinite(est.Fp_N) and math.isfinite(est.Fg_N)):
            return u1, u2
        kt = est.kt_N_per_mm if math.isfinite(est.kt_N_per_mm) else 0.0
        k = max(self.kt, kt, self._k_obs)
        G = est.Fg_N / est.Fd_N if est.Fd_N > 0.05 and est.Fg_N > 0 else 0.0
        a = min(s.a1_max_mm_s2, s.a2_max_mm_s2)
        # the estimate is a camera frame's latency old: where F_p is now, from its own rate
        Fp_now = est.Fp_N
        if len(self._pull) >= 6:
            t0, _, f0 = self._pull[-6]
            if t - t0 > 0:
                Fp_now += max(0.0, (est.Fp_N - f0) / (t - t0)) * s.stop_lag_s
        rows = []  # half-planes n . u <= rho
        for n, F, lim in (
            ((k, k), Fp_now, s.Fp_max_N),
            ((G * k, G * (k + self.ks)), est.Fg_N, s.Fg_max_N),
        ):
            norm = math.sqrt(n[0] * n[0] + n[1] * n[1])  # (as the C twin: not hypot's rounding)
            if norm > 0:
                rho = norm * self._rate_bound(F, (1 - s.filter_margin) * lim, norm, a)
                rows.append((n, rho))
        # one factor for both drivers (the direction kept: a nearest point off the
        # controller's direction opened the jaws at full speed to make room for a pull)
        lam = 1.0
        for n, rho in rows:
            rate = n[0] * u1 + n[1] * u2
            if rate > rho:
                lam = min(lam, rho / rate)
        v = (lam * u1, lam * u2)
        changed = lam < 1.0
        self._set(
            t,
            "force_bound",
            changed,
            lambda: text("force_bound", self, u1, u2, *v),
        )
        return v

    def _guard(self, t: float, m: Measurement, w1: float, w2: float) -> tuple[float, float]:
        """Decelerate a driver (within its move limit) that could not stop before its travel
        end (less twice ``travel_margin_mm``, so a guarded stop is not ``travel_end``) from
        the command ``w``: after this period and the drivers' lag, w^2 / 2a further."""
        s = self.settings
        e = 2.0 * s.travel_margin_mm
        lag = self.T + s.stop_lag_s
        guard = []
        for i, (w, x, lo, hi, a) in enumerate(
            (
                (w1, m.dl_mm, s.dl_min_mm, s.dl_max_mm, s.a1_max_mm_s2),
                (w2, m.du_mm, s.du_min_mm, s.du_max_mm, s.a2_max_mm_s2),
            )
        ):
            reach = x + w * lag + w * abs(w) / (2.0 * a)
            if (reach > hi - e and w > 0) or (reach < lo + e and w < 0):
                guard.append(i)
        self._set(t, "travel_guard", bool(guard), why("travel_guard", self, guard))
        if 0 in guard:
            w1 = self._toward((0.0, w2))[0]
        if 1 in guard:
            w2 = self._toward((w1, 0.0))[1]
        return w1, w2

    def _shape(self, t: float, m: Measurement, est: Estimate, cmd: Command) -> tuple[float, float]:
        s = self.settings
        # as doubles (a float32 or a Fraction computes otherwise; the C twin takes doubles)
        u1, u2 = float(cmd.u1_mm_s), float(cmd.u2_mm_s)
        scale = max(abs(u1) / s.v1_max_mm_s, abs(u2) / s.v2_max_mm_s, 1.0)
        self._set(
            t,
            "speed_scaled",
            scale > 1.0,
            why("speed_scaled", self, u1, u2, scale),
        )
        v1, v2 = self._filter(t, est, u1 / scale, u2 / scale)
        # the controller is told when the supervisor overrode its command (scaled, filtered,
        # stopped at a travel end), not for the move limit alone: the drivers' acceleration
        # is the plant's own, which the published PID was tuned with
        overrode = scale > 1.0 or (v1, v2) != (u1 / scale, u2 / scale)
        u1, u2 = v1, v2
        w1, w2 = self._toward((u1, u2))
        self._set(
            t,
            "move_limited",
            # a command on the limit may exceed it by rounding (1 ulp): not a limitation
            abs(w1 - u1) > 1e-9 or abs(w2 - u2) > 1e-9,
            why("move_limited", self),
        )
        g1, g2 = self._guard(t, m, w1, w2)
        self._overrode = overrode or (g1, g2) != (w1, w2)
        return g1, g2
