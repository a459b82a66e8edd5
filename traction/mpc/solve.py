"""The MPC's solve paths, mixed into :class:`~traction.mpc.controller.MPC`: OSQP with the check
of its answer and the interior-point re-solve, or the compiled library; the first move checked
against the hard limits, and the fallback (hold still within the move limits)."""

from __future__ import annotations

import math

import numpy as np
import osqp

from traction.contracts import Command, Event
from traction.mpc.layout import (
    CY_ACCEPT,
    CY_BEYOND,
    CY_DT,
    CY_FGMAX,
    CY_FPHOLD,
    CY_FPMAX,
    CY_GRASP,
    CY_KNOTS,
    CY_NKNOTS,
    CY_STATE,
    CY_T,
    CY_TOL,
    CY_U,
)
from traction.mpc.settings import STATUS_OK, STATUS_RESOLVED, STATUS_SOLVER_FALLBACK, MPCSettings
from traction.reference import PiecewiseLinear, Reference


class SolverSteps:
    """The solve paths of :class:`~traction.mpc.controller.MPC` (its state is made in
    ``MPC.__init__`` and ``MPC.reset``)."""

    settings: MPCSettings

    def _call_osqp(self, t: float, x0: np.ndarray, y_meas: np.ndarray, ref: Reference) -> Command:
        """The step by OSQP (the sparse QP from Python): filter, QP data, solve, and the
        answer checked (Clarabel re-solves one that fails)."""
        s = self.settings
        d_prev = None if self.d_hat is None else self.d_hat.copy()
        changed = self._linearize(x0)
        y_mod = self._y_model(x0, self.u_prev)
        d_meas = y_meas - y_mod
        self.d_hat = d_meas if self.d_hat is None else self.d_hat + self.L * (d_meas - self.d_hat)
        y_hat = y_mod + self.d_hat
        N = s.horizon
        refs = self._refs(t, ref)
        w = self.weights()
        du_bounds = self._du_bounds()
        u_bounds = self._u_bounds(du_bounds)
        #: the last QP's inputs, for inspection (tests rebuild the same problem from them)
        self.last_qp = {
            "y_hat": y_hat,
            "y_meas": y_meas,
            "d_prev": d_prev,
            "x0": x0,
            "u_prev": self.u_prev.copy(),
            "refs": refs,
            "u_bounds": u_bounds,
            "du_bounds": du_bounds,
            "weights": w,
            "model": self._model,
            "dp_origins": self.dp_origins,
            "p": self.model.param_vector(self.params, self.tissue),
            "L": self.L,
        }
        q, lo, hi = self.qp.vectors(
            self._model,
            w,
            self.limits,
            y_hat,
            x0,
            self.u_prev,
            refs,
            u_bounds,
            self.dp_origins,
            du_bounds,
        )
        if self._solver is None or changed or self._weights_dirty:
            P, A = self.qp.matrices(self._model, w)
            self._P, self._A = P, A
            if self._solver is None:
                self._solver = osqp.OSQP()
                self._solver.setup(
                    P,
                    q,
                    A,
                    lo,
                    hi,
                    verbose=False,
                    polishing=s.polish,
                    eps_abs=s.eps_abs,
                    eps_rel=s.eps_rel,
                    max_iter=s.max_iter,
                    warm_starting=True,
                )
            else:
                self._solver.update(Px=P.data, Ax=A.data, q=q, l=lo, u=hi)
            self._weights_dirty = False
        else:
            self._solver.update(q=q, l=lo, u=hi)
        if self.solution is not None:
            z, n = self.solution, self.model.nx
            U, X = z[: 2 * N], z[2 * N : (2 + n) * N]
            shifted = np.concatenate([U[2:], U[-2:], X[n:], X[-n:], z[(2 + n) * N :]])
            self._solver.warm_start(x=shifted)
        res = self._solver.solve(raise_error=False)
        self.iterations = res.info.iter
        z = np.asarray(res.x, dtype=float)
        if res.info.status_val != osqp.SolverStatus.OSQP_SOLVED:
            # the iteration limit or "solved inaccurate" (the cold start, a mode switch): the
            # same reaction as for an unchecked answer, the fallback only if Clarabel fails too
            problem = f"OSQP: {res.info.status}"
        else:
            problem = self._unchecked(res, z, lo, hi)
        if problem:
            # the stated reaction: the same QP solved again by an interior-point method
            # (Clarabel, exact to 1e-9; an OSQP re-solve to 1e-8 left first moves 1e-3 mm/s
            # off, a few 1e-6 inside a slack row's exact penalty), used if its rows are
            # within limit_tol, else the fallback
            self.resolves += 1
            x, status = self.resolver(self._P, q, self._A, lo, hi)
            viol = math.inf if x is None else self._row_violation(x, lo, hi)
            if viol > s.limit_tol:
                why = status if x is None else f"a row {viol:.2e} beyond its bound"
                return self._fallback(STATUS_SOLVER_FALLBACK, f"{problem}, Clarabel: {why}")
            z = x
        cmd = self._accept(
            t, z, u_bounds[0], du_bounds[0], lambda: self.predicted_outputs(z, y_hat, x0)
        )
        if problem and self.status == STATUS_OK:
            self.status, self.status_text = STATUS_RESOLVED, f"re-solved: {problem}"
        return cmd

    def _row_violation(self, z: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
        """How far ``z`` lies beyond its worst constraint row (0 inside them all)."""
        Az = self._A @ z
        return float(max(np.max(lo - Az), np.max(Az - hi), 0.0))

    def _unchecked(self, res, z, lo, hi) -> str:
        """Why OSQP's answer may not be taken as it is ('' if it may): its polishing failed,
        or it lies beyond a constraint row by more than ``residual_tol``."""
        s = self.settings
        if s.polish and res.info.status_polish != 1:
            return "polishing failed" if res.info.status_polish < 0 else "not polished"
        if not np.isfinite(z).all():
            return "non-finite"
        viol = self._row_violation(z, lo, hi)
        if viol > s.residual_tol:
            return f"a row {viol:.2e} beyond its bound"
        return ""

    def _call_generated(self, t: float, x0: np.ndarray, y_meas: np.ndarray, ref) -> Command:
        """The same step by the compiled library: filter, QP data, solve in one C call; for
        a reference of knots (PiecewiseLinear) the preview, the governor and the first move's
        check too (``traction_mpc_cycle``; the Python below is its reference, and runs for
        any other reference, or where the step's ``call`` was replaced: a fault injected, a
        timing probe)."""
        gen = self._gen
        if self._p is None:
            self._gen_ub = self._gen_dpo = None
            self._p = self.model.param_vector(self.params, self.tissue)
            gen.set("p", self._p)
            gen.set("L", self.L)
            gen.set("du_bounds", self._du_bounds())
        direct = "call" not in gen.__dict__ and math.isfinite(t)
        cyc = self._cycle_buffer(ref) if direct else None
        if cyc is None:
            refs = self._refs(t, ref)
        if self._weights_dirty:
            gen.set("Qw", self.weights().Q)
            self._weights_dirty = False
        du_bounds = self._du_bounds()
        u_bounds = self._u_bounds(du_bounds)
        if u_bounds is not self._gen_ub:  # (the unlocked bounds: one read-only array)
            gen.set("u_bounds", u_bounds)
            self._gen_ub = u_bounds if not u_bounds.flags.writeable else None
        first = self.d_hat is None
        d = (0.0, 0.0) if first else self.d_hat
        if self.dp_origins is not self._gen_dpo:  # (a tuple: replaced, never changed in place)
            gen.set("dp_origins", self.dp_origins)
            self._gen_dpo = self.dp_origins
        if cyc is not None:
            nx = len(x0)
            c = self._cyc
            c[CY_T] = t
            c[CY_GRASP] = self.mode == "grasp"
            c[CY_FPHOLD] = self.Fp_hold
            at = CY_STATE + nx
            c[CY_STATE:at] = x0
            c[at : at + 2] = self.u_prev
            c[at + 2 : at + 4] = y_meas
            c[at + 4 : at + 6] = d
            c[at + 6] = first
            rc = gen.cycle(cyc)
            self._governed(bool(c[CY_BEYOND]))
        else:
            gen.set("x0", x0)
            gen.set("u_prev", self.u_prev)
            gen.set("y_meas", y_meas)
            gen.set("d_prev", d)
            gen.set("first", float(first))
            gen.set("refs", refs)
            rc = gen.call()
        out = gen.out
        self.d_hat = out[4:6].copy()
        self.iterations = int(out[3])
        if rc != 0:
            from traction.mpc.codegen import STATUS_TEXT

            why = STATUS_TEXT.get(rc, f"error {rc}")
            return self._fallback(STATUS_SOLVER_FALLBACK, f"generated QP: {why}")
        N2 = 2 * self.settings.horizon
        z = out[8 + N2 :].copy()

        def y_pred():
            return out[8 : 8 + N2].reshape(-1, 2).copy()

        if cyc is None:
            return self._accept(t, z, u_bounds[0], du_bounds[0], y_pred)
        verdict = self._cyc[CY_ACCEPT]
        if verdict != 0:
            return self._refused(z, verdict == 1)
        return self._take(t, z, self._cyc[CY_U : CY_U + 2].copy(), y_pred)

    def _cycle_buffer(self, ref) -> int | None:
        """The address of the C cycle's buffer for ``ref`` (its knots copied once), or None
        where the cycle cannot preview it (not PiecewiseLinear)."""
        if type(ref) is not PiecewiseLinear:
            return None
        if self._cyc_ref is not ref:
            n, s, lim = len(ref.times_s), self.settings, self.limits
            c = np.zeros(CY_KNOTS + 3 * n)
            c[CY_FGMAX], c[CY_FPMAX], c[CY_NKNOTS] = lim.Fg_max, lim.Fp_max, n
            c[CY_DT], c[CY_TOL] = s.dt_pred_s, s.limit_tol
            c[CY_KNOTS:] = (*ref.times_s, *ref.Fg_N, *ref.Fp_N)
            self._cyc, self._cyc_ref, self._cyc_at = c, ref, c.ctypes.data
        return self._cyc_at

    def _accept(self, t, z, ub0, du0, y_pred) -> Command:
        """Check a solution's first move against the hard limits and send it, or fall back.
        (Plain floats for the two inputs: this runs in the 1 kHz loop.)"""
        if not np.isfinite(z).all():
            return self._refused(z, True)
        tol = self.settings.limit_tol
        u = [0.0, 0.0]
        for i in range(2):
            ui, up, b, d = float(z[i]), float(self.u_prev[i]), float(ub0[i]), float(du0[i])
            lo_i, hi_i = max(-b, up - d), min(b, up + d)
            if ui < lo_i - tol or ui > hi_i + tol:
                return self._refused(z, False)
            u[i] = min(max(ui, lo_i), hi_i)  # within solver tolerance of a limit: put it on it
        return self._take(t, z, np.array(u), y_pred)

    def _refused(self, z, not_finite: bool) -> Command:
        if not_finite:
            return self._fallback(STATUS_SOLVER_FALLBACK, "non-finite solution")
        return self._fallback(STATUS_SOLVER_FALLBACK, f"first move {z[:2]} outside the limits")

    def _take(self, t, z, u: np.ndarray, y_pred) -> Command:
        """Send a checked first move ``u``."""
        if self._in_fallback:
            self._events.append(Event(t, "mpc", "mpc_recovered", "MPC solves again", {}))
            self._in_fallback = False
        self.status, self.status_text = STATUS_OK, "solved"
        self.solution = z
        self.Y_pred = y_pred()
        self._applied(u)
        return Command(float(u[0]), float(u[1]))

    def _fallback(self, status: int, why: str) -> Command:
        du = self.limits.du_max
        u = self.u_prev - np.clip(self.u_prev, -du, du)
        self.status, self.status_text = status, why
        self.fallbacks += 1
        if not self._in_fallback:
            self._events.append(
                Event(self._t, "mpc", "mpc_fallback", f"MPC holds still: {why}", {"status": status})
            )
        self._in_fallback = True
        self._applied(u)
        self.solution = None
        return Command(float(u[0]), float(u[1]))
