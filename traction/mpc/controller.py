"""Linear MPC tracking F_g and F_p jointly, solved by OSQP.

Model: the symbolic traction model (any tissue law) with the drivers' first-order velocity
lag (``actuator_tau_s``; the drivers' velocities are propagated from the commands sent),
linearized with CasADi at the current state estimate and tissue parameters, discretized with
the exact ZOH at the control period.
For the Kelvin-Voigt law the linearization is constant and computed once; for a nonlinear law
it is redone every step and only the QP's values change (the pattern is fixed).

Offset-free tracking: an output disturbance d (y = C x + D u_prev + d), a random walk per
force, estimated by a steady-state Kalman filter from the estimator's forces; the predicted
outputs start from the filtered estimate, so a constant reference is reached with zero
steady-state error when the truth tissue differs from the model (the disturbance absorbs the
mismatch, as integral action would).

Each step: build q, l, u (and P, A values when the model or the mode changed), warm-start
from the shifted previous solution, solve, and check the answer: OSQP's status (the
iteration limit and "solved inaccurate" fail it), its polish and every constraint row within
``residual_tol``. An answer that fails is solved again by Clarabel (interior point) and used
if its rows are within ``limit_tol`` (status 3, counted as ``resolved_steps``). A failed
re-solve, a non-finite solution, or a first move outside the hard
limits by more than ``limit_tol`` triggers the fallback: **hold still** as fast as the move
limits allow (u_k = u_{k-1} - clip(u_{k-1}, +-du_max)), never a command outside the limits;
the step's status is set and an event is logged. A solution within ``limit_tol`` of a limit
is put exactly on it (solver tolerance, not a hidden clip).

Targets beyond the force limits (F_g* > F_g_max, F_p* > F_p_max, F_g* < 0) are tracked at
the limit, and the fact is logged (``reference_limited``): the soft limits then meet only the
dynamics' overshoot, for which the exact penalty ``rho1`` is large enough.

Modes: ``joint`` tracks both forces; ``grasp`` tracks F_g and holds F_p at its value on
entering the mode (the jaws kept still in force terms); ``pull`` tracks F_p with the upper
driver locked (u2 brought to 0 within the move limits, F_g not weighted). With
``grasp_lock_lower`` the ``grasp`` mode locks the lower driver instead and leaves F_p
unweighted (the resection's grasp: F_p's estimate is poor while the jaws close).

The grasp before the pull (every mode but ``pull``): until the F_g estimate first reaches
``contact_Fg_N`` the jaws are still closing, so F_p is unweighted and the lower driver held
(event ``mpc_contact`` when they hold); the MPC never pulls on jaws that hold nothing.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import osqp

from traction.buildcache import env_asks_for, warn_once
from traction.contracts import Command, Estimate, Event
from traction.control.base import Controller
from traction.control.modes import ModeSchedule, check_mode
from traction.model.geometry import grasp_ratio
from traction.model.params import ModelParams
from traction.model.statespace import TractionModel
from traction.model.tissue import KelvinVoigt, get_law
from traction.mpc.layout import (
    CY_ACCEPT,
    CY_BEYOND,
    CY_DT,
    CY_FG_MAX_N,
    CY_FP_MAX_N,
    CY_FPHOLD,
    CY_GRASP,
    CY_KNOTS,
    CY_NKNOTS,
    CY_STATE,
    CY_T,
    CY_TOL,
    CY_U,
)
from traction.mpc.qp import SparseQP, Weights, solve_interior_point
from traction.mpc.settings import (
    SOLVERS,
    STATUS_ESTIMATE_FALLBACK,
    STATUS_OK,
    STATUS_RESOLVED,
    STATUS_SOLVER_FALLBACK,
    MPCSettings,
)
from traction.reference import PiecewiseLinear, Reference
from traction.settings import to_dict

__all__ = [
    "MPC",
    "STATUS_ESTIMATE_FALLBACK",
    "STATUS_OK",
    "STATUS_RESOLVED",
    "STATUS_SOLVER_FALLBACK",
    "MPCSettings",
]


class MPC(Controller):
    """See the module docstring. ``tissue`` overrides the law's parameters (default: the
    params' k_t, c_t for Kelvin-Voigt)."""

    name = "mpc"

    def __init__(
        self,
        params: ModelParams,
        settings: MPCSettings | None = None,
        schedule: ModeSchedule | None = None,
        tissue: tuple[float, ...] | None = None,
    ) -> None:
        self.params = params
        self.settings = s = settings or MPCSettings()
        self.schedule = schedule or ModeSchedule.constant("joint")
        self.model = TractionModel(get_law(s.tissue_law), s.actuator_tau_s or None)
        self.lag_a = math.exp(-s.period_s / s.actuator_tau_s) if s.actuator_tau_s else 0.0
        self.linear_law = isinstance(self.model.law, KelvinVoigt)
        self.tissue = tissue
        #: the re-solve of an answer that failed its check (an injection point for faults)
        self.resolver = solve_interior_point
        self.G = grasp_ratio(params)
        self.qp = SparseQP(s.horizon, self.G, nx=self.model.nx)
        self.limits = s.limits()
        self.L = s.disturbance_gain()
        self._solver: osqp.OSQP | None = None
        self._gen = None
        self._dub = self._ub = None
        self._gov_bounds: tuple[np.ndarray, np.ndarray] | None = None
        self._offsets: np.ndarray | None = None
        self._cyc_ref = None  # the reference whose knots the C cycle's buffer holds
        #: the solver that runs: "osqp" or "generated" (``solver = "auto"`` resolved)
        self.solver = "osqp"
        self.engine_fallback: str | None = None  # why "auto" runs osqp, if it had to
        choice = s.solver
        if choice == "auto" and env_asks_for("TRACTION_MPC_SOLVER", SOLVERS, "osqp"):
            choice = "osqp"  # $TRACTION_MPC_SOLVER=osqp keeps auto on osqp (the test suite)
        if choice in ("generated", "auto"):
            from traction.mpc.cache import cached
            from traction.mpc.codegen import CodegenError, GeneratedStep

            try:
                self._gen = GeneratedStep.load(s.generated_dir or cached(s), s)
                self.solver = "generated"
            except CodegenError as exc:
                if s.solver == "generated":
                    raise
                self.engine_fallback = f"the MPC runs osqp (solver 'auto'): {exc}"
                warn_once(self.engine_fallback)
        self.reset()

    # ----------------------------------------------------------------- life cycle
    def reset(self) -> None:
        self.mode: str | None = None
        self.u_prev = np.zeros(2)
        self.v_hat = np.zeros(2)  # the drivers' velocities, propagated through the lag model
        self.d_hat: np.ndarray | None = None
        self.Fp_hold = 0.0
        self.contact = self.settings.contact_Fg_N == 0.0  # the jaws closed on the tissue
        self._told_no_contact = False
        self.dp_origins = (0.0, 0.0)
        self.status = STATUS_OK
        self.status_text = "not run"
        self.iterations = 0
        self.solution: np.ndarray | None = None
        self.Y_pred: np.ndarray | None = None
        self.fallbacks = 0
        self.resolves = 0  # OSQP answers that failed the check and were re-solved
        self._in_fallback = False
        self._governing = False
        self._events: list[Event] = []
        self._lin_key = None
        self._model = None
        self._weights_dirty = True
        self._solver = None
        self._p = None  # the model's parameter vector (generated solver)
        self._gen_ub = None  # the input bounds last given to the generated step
        self._gen_dpo = None  # and the pull-distance origins
        if self._gen is not None:
            self._gen.reset()

    def set_mode(self, mode: str, est: Estimate | None = None) -> None:
        mode = check_mode(mode)
        if mode == self.mode:
            return
        if mode == "grasp" and est is not None:
            self.Fp_hold = est.Fp_N
        self.mode = mode
        self._weights_dirty = True

    def mark_pull_start(self, dp_mm: float) -> None:
        """Set the origin of the incremental pull-distance limit (the resection calls this)."""
        self.dp_origins = (dp_mm, self.dp_origins[1])

    def set_tissue(self, tissue: tuple[float, ...]) -> None:
        """New tissue parameters for the model (e.g. identified online): data update only."""
        self.tissue = tuple(float(v) for v in tissue)
        self._lin_key = None
        self._p = None

    def pop_events(self) -> list[Event]:
        ev, self._events = self._events, []
        return ev

    def describe(self) -> dict[str, Any]:
        return {
            "controller": self.name,
            "settings": to_dict(self.settings),
            "solver": self.solver,
            "schedule": self.schedule.describe(),
            "tissue": self.tissue,
            "disturbance_gain": self.L,
        }

    # ----------------------------------------------------------------- internals
    def weights(self) -> Weights:
        s = self.settings
        q = np.array([s.q_Fg, s.q_Fp])
        if self.mode == "pull":
            q[0] = 0.0
        elif self._locks_lower():
            q[1] = 0.0
        return Weights(q, np.array([s.r_du1, s.r_du2]), np.full(2, s.w_u), s.rho1, s.rho2)

    def _linearize(self, x0: np.ndarray) -> bool:
        """Update the prediction matrices; True if they changed."""
        key = None if not self.linear_law else ("kv", self.tissue)
        if key is not None and key == self._lin_key:
            return False
        lin = self.model.linearize(self.params, self.tissue, x0=x0, u0=self.u_prev)
        disc = lin.discretize(self.settings.dt_pred_s)
        self._model = (disc.A, disc.B, lin.C, lin.D)
        self._y_model = lambda x, u: self.model.output(self.params, x, u, self.tissue)[0]
        self._lin_key = key
        return True

    def predicted_outputs(self, z: np.ndarray, y_hat: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """Forces (N, 2) predicted by a solution ``z`` of the QP."""
        _, _, C, D = self._model
        N = self.settings.horizon
        n = self.model.nx
        U = z[: 2 * N].reshape(N, 2)
        X = z[2 * N : (2 + n) * N].reshape(N, n)
        u_before = np.vstack([self.u_prev, U[:-1]])
        c = y_hat - C @ x0 - D @ self.u_prev
        return X @ C.T + u_before @ D.T + c

    def _govern(self, refs: np.ndarray) -> np.ndarray:
        """Targets beyond the force limits are tracked at the limit (logged once per episode):
        the soft limits then only meet the dynamics' overshoot, so the exact penalty holds."""
        lim = self.limits
        if self._gov_bounds is None:  # the limits are the run's: built once
            self._gov_bounds = (np.array([0.0, -np.inf]), np.array([lim.Fg_max_N, lim.Fp_max_N]))
        lo, hi = self._gov_bounds
        governed = np.clip(refs, lo, hi)
        self._governed(bool(np.any(governed != refs)))
        return governed

    def _governed(self, beyond: bool) -> None:
        """A preview with a target beyond the limits (or none): the event, once an episode."""
        lim = self.limits
        if beyond and not self._governing:
            self._events.append(
                Event(
                    self._t,
                    "mpc",
                    "reference_limited",
                    f"target beyond the force limits (F_g in [0, {lim.Fg_max_N}] N, "
                    f"F_p <= {lim.Fp_max_N} N) within the preview: tracking the limit",
                    {"Fg_max_N": lim.Fg_max_N, "Fp_max_N": lim.Fp_max_N},
                )
            )
        self._governing = beyond

    def _du_bounds(self) -> np.ndarray:
        """Move bounds per prediction step (N, 2): the first move is one loop period from the
        last command, the later ones a prediction interval apart."""
        if self._dub is None:
            s = self.settings
            a = np.array([s.a1_max_mm_s2, s.a2_max_mm_s2])
            b = np.tile(a * s.dt_pred_s, (s.horizon, 1))
            b[0] = a * s.period_s
            b.flags.writeable = False
            self._dub = b
        return self._dub

    def _u_bounds(self, du_bounds: np.ndarray | None = None) -> np.ndarray:
        N = self.settings.horizon
        lock = 1 if self.mode == "pull" else 0 if self._locks_lower() else None
        if lock is None:
            if self._ub is None:
                self._ub = np.tile(self.limits.u_max, (N, 1))
                self._ub.flags.writeable = False
            return self._ub
        # a locked driver is brought to 0 as fast as the move limit allows
        b = np.tile(self.limits.u_max, (N, 1))
        dub = self._du_bounds() if du_bounds is None else du_bounds
        b[:, lock] = np.maximum(0.0, abs(self.u_prev[lock]) - np.cumsum(dub[:, lock]))
        return b

    def _watch_contact(self, t: float, est: Estimate, ref: Reference) -> None:
        """Contact when the F_g estimate first reaches ``contact_Fg_N``; said once if a pull
        is asked for while there is none (the gate would otherwise hold it silently)."""
        s = self.settings
        if est.Fg_N >= s.contact_Fg_N:
            self.contact, self._weights_dirty = True, True
            self._events.append(
                Event(t, "mpc", "mpc_contact", f"F_g {est.Fg_N:.3f} N: the jaws hold", {})
            )
        elif not self._told_no_contact and (Fp_target := ref.at(t)[1]) > 0.0:
            self._told_no_contact = True
            self._events.append(
                Event(
                    t,
                    "mpc",
                    "mpc_no_contact",
                    f"F_p* {Fp_target:.3f} N asked, but F_g {est.Fg_N:.3f} N < "
                    f"contact_Fg_N {s.contact_Fg_N} N: the jaws hold nothing, no pull",
                    {"Fg_N": est.Fg_N},
                )
            )

    def _locks_lower(self) -> bool:
        if self.mode == "pull":
            return False
        return not self.contact or (self.mode == "grasp" and self.settings.grasp_lock_lower)

    def _applied(self, u: np.ndarray) -> None:
        """Remember the command sent, and propagate the drivers' velocities through the lag."""
        self._v_before = self.v_hat
        self._called = True
        self.u_prev = u
        self.v_hat = self.lag_a * self.v_hat + (1.0 - self.lag_a) * u

    def command_sent(self, cmd: Command, limited: bool) -> None:
        """The supervisor changed the command: plan the next move, and propagate the drivers'
        lag, from what was sent (its move limits and the disturbance filter then see what
        the drivers do, not what the MPC asked for)."""
        called, self._called = getattr(self, "_called", False), False
        if not (limited and math.isfinite(cmd.u1_mm_s) and math.isfinite(cmd.u2_mm_s)):
            return
        if called:  # undo this period's propagation of the MPC's own command
            self.v_hat = self._v_before
        # (not called: a period the supervisor held without asking the MPC; the drivers'
        # lag still moves on, with what was sent)
        self._applied(np.array([cmd.u1_mm_s, cmd.u2_mm_s], dtype=float))
        self._called = False

    def __call__(self, t: float, est: Estimate, ref: Reference) -> Command:
        self._t = t
        self.set_mode(self.schedule.at(t), est)
        if not est.healthy:
            return self._fallback(STATUS_ESTIMATE_FALLBACK, f"unhealthy estimate: {est.problem}")
        if not self.contact:
            self._watch_contact(t, est, ref)
        x0 = np.array([est.dp_mm, est.ds_mm])
        if self.model.nx == 4:
            x0 = np.concatenate([x0, self.v_hat])
        y_meas = np.array([est.Fg_N, est.Fp_N])
        if self._gen is not None:
            return self._call_generated(t, x0, y_meas, ref)
        return self._call_osqp(t, x0, y_meas, ref)

    def _refs(self, t: float, ref: Reference) -> np.ndarray:
        """The reference preview on the prediction grid, as the mode and the limits have it."""
        s = self.settings
        if self._offsets is None:  # the prediction grid's offsets from now: the run's own
            self._offsets = s.dt_pred_s * np.arange(1, s.horizon + 1)
        refs = ref.preview(t + self._offsets)
        if self.mode == "grasp":
            refs[:, 1] = self.Fp_hold
        return self._govern(refs)

    # --- the solve paths: OSQP (checked, re-solved by Clarabel), the generated step, the fallback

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
            c[CY_FG_MAX_N], c[CY_FP_MAX_N], c[CY_NKNOTS] = lim.Fg_max_N, lim.Fp_max_N, n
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
