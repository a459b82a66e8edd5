"""Algorithm 1's state machine (:class:`Resection`, a controller over the strategy's) with the
schedule and reference it sets, the operator it asks (:class:`Operator`), and :func:`build`."""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol

import numpy as np

from traction.contracts import Command, Estimate, Event
from traction.control.base import Controller
from traction.control.modes import check_mode
from traction.reference import Reference
from traction.resection.settings import STRATEGIES, ResectionSettings, Strategy
from traction.settings import to_dict


class LiveSchedule:
    """A mode schedule the state machine sets (duck-types :class:`ModeSchedule`)."""

    def __init__(self, mode: str = "grasp") -> None:
        self.mode = check_mode(mode)

    def at(self, t: float) -> str:
        return self.mode

    def describe(self) -> list[list]:
        return [[0.0, "set by the resection state machine"]]


class LiveReference(Reference):
    """Constant targets the state machine sets; the preview is flat (no anticipation)."""

    def __init__(self) -> None:
        self.Fg_N = 0.0
        self.Fp_N = 0.0
        self.duration_s = float("inf")

    def preview(self, times_s: np.ndarray) -> np.ndarray:
        n = len(np.atleast_1d(times_s))
        out = np.empty((n, 2))
        out[:, 0], out[:, 1] = self.Fg_N, self.Fp_N
        return out

    def describe(self) -> dict:
        return {"type": "LiveReference", "set_by": "resection"}


class Operator(Protocol):
    def cut(self, t: float, machine: Resection) -> bool:
        """Called every period in ``hold``; True once a cut has been made."""

    def is_cut_off(self, t: float, machine: Resection) -> bool | None:
        """Called every period in ``check``: True/False when decided, None while asking."""


class Resection(Controller):
    """Algorithm 1 over ``controller`` (built with ``schedule`` = this machine's
    :class:`LiveSchedule`, reading ``reference`` = its :class:`LiveReference`)."""

    name = "resection"

    def __init__(
        self,
        controller: Controller,
        schedule: LiveSchedule,
        reference: LiveReference,
        strategy: Strategy,
        operator: Operator,
        settings: ResectionSettings | None = None,
    ) -> None:
        self.inner, self.live, self.ref = controller, schedule, reference
        self.strategy, self.operator = strategy, operator
        self.settings = settings or ResectionSettings()
        #: the estimator that takes the tare (``tare_begin``/``tare_end``; ``assemble`` sets
        #: it), or None: the tare is then a still wait, and the drift monitor says the zero
        #: is not measured
        self.tarer: Any = None
        self.reset()

    def reset(self) -> None:
        self.inner.reset()
        self.state = "tare" if self.settings.tare_s > 0 else "approach"
        self.state_since = 0.0
        self._taring = False
        self.cuts = 0
        self.extra_cuts = 0
        self.target_Fp = self.settings.Fp0_N
        self.Fg_target = self.settings.Fg_target_N  # the operator may set it (and target_Fp)
        self.targets: list[float] = []  # F_p*(i) per pull phase
        #: jaw displacement where the approach, pull or move-out began (None: the approach
        #: with no tare begins where the first healthy estimate finds the jaws)
        self.dp_start: float | None = None
        self.dp_first_pull: float | None = None
        self.cut_times: list[float] = []
        self.limit_hit: str | None = None
        self._events: list[Event] = []
        self.live.mode = "grasp"
        self.ref.Fg_N, self.ref.Fp_N = 0.0, 0.0

    @property
    def finished(self) -> bool:
        return self.state in ("done", "failed")

    @property
    def status(self) -> int:
        return getattr(self.inner, "status", 0)

    def describe(self) -> dict[str, Any]:
        return {
            "controller": "resection",
            "strategy": dataclasses.asdict(self.strategy),
            "settings": to_dict(self.settings),
            "inner": self.inner.describe(),
        }

    def pop_events(self) -> list[Event]:
        ev, self._events = self._events + self.inner.pop_events(), []
        return ev

    @property
    def pulls_tissue(self) -> bool:
        """Whether a pull now should meet the tissue's resistance (the supervisor's lost-grasp
        check): in the grasp and the first pull. Not once a cut is made: a bridge cut through
        pulls free (F_p ~ 0) before the machine knows it is off, and its own pull-distance
        limits bound that pull; nor while approaching, moving a piece out, or done."""
        return self.state in ("grasp", "pull", "hold") and self.cuts == 0

    def command_sent(self, cmd: Command, limited: bool) -> None:
        self.inner.command_sent(cmd, limited)

    # ----------------------------------------------------------------- transitions
    def _go(self, t: float, state: str, why: str, est: Estimate, **data: Any) -> None:
        old, self.state, self.state_since = self.state, state, t
        self._events.append(
            Event(
                t,
                "resection",
                state,
                f"{old} -> {state}: {why}",
                {"from": old, "cuts": self.cuts, "Fg_N": est.Fg_N, "Fp_N": est.Fp_N, **data},
            )
        )
        if state in ("pull", "move_out", "approach"):
            self.dp_start = est.dp_mm

    def _reached(self, value: float, target: float) -> bool:
        return value >= (1.0 - self.settings.reach_tol) * target

    def _enter_pull(self, t: float, est: Estimate, why: str) -> None:
        self.targets.append(self.target_Fp)
        if self.dp_first_pull is None:
            self.dp_first_pull = est.dp_mm
        self._go(t, "pull", why, est, target_Fp_N=self.target_Fp)
        for c in (self.inner, getattr(self.inner, "mpc", None)):
            if c is not None and hasattr(c, "dp_origins"):
                c.dp_origins = (est.dp_mm, self.dp_first_pull)

    def _tare(self, t: float, est: Estimate) -> None:
        """Still, jaws open, for ``tare_s``: the estimator measures the gauge's zero."""
        if not self._taring:
            self._taring, self.state_since = True, t
            if self.tarer is not None:
                self.tarer.tare_begin(t)
            return
        if t - self.state_since < self.settings.tare_s - 1e-9:
            return
        self._taring = False
        if self.tarer is None:
            why = f"still {self.settings.tare_s:g} s (the estimator takes no tare)"
            self._go(t, "approach", why, est)
            return
        zero, n = self.tarer.tare_end(t)
        why = f"tared: the gauge's zero {zero:+.4f} N, the mean of {n} readings, jaws open"
        self._go(t, "approach", why, est, zero_N=zero, readings=n)

    def _step_state(self, t: float, est: Estimate) -> None:
        s, st = self.settings, self.strategy
        if self.state == "tare":  # the gauge reads a healthy estimate or not
            self._tare(t, est)
            return
        if not est.healthy:
            return  # no decisions on a bad estimate; the supervisor reacts to it
        if self.state == "approach":
            if self.dp_start is None:
                self.dp_start = est.dp_mm
            if est.Fp_N < s.touch_Fp_N:
                self._go(t, "grasp", f"touch: F_p {est.Fp_N:.3f} N < {s.touch_Fp_N} N", est)
            elif self.dp_start - est.dp_mm > s.approach_max_mm:
                self._go(t, "failed", f"no touch within {s.approach_max_mm} mm", est)
        elif self.state == "grasp":
            if self._reached(est.Fg_N, self.Fg_target):
                self._enter_pull(t, est, f"F_g {est.Fg_N:.3f} N reached {self.Fg_target} N")
        elif self.state == "pull":
            inc = est.dp_mm - self.dp_start
            tot = est.dp_mm - (self.dp_first_pull or 0.0)
            if st.by_distance:
                if inc >= s.distance_per_cut_mm:
                    self._go(t, "hold", f"pulled {inc:.1f} mm", est)
            elif self._reached(est.Fp_N, self.target_Fp):
                self._go(t, "hold", f"F_p {est.Fp_N:.3f} N reached {self.target_Fp:.3f} N", est)
            # a limit is reached within limit_tol_mm: the MPC keeps its own soft distance
            # limits at these values and stops just short of them (measured: on beef, after
            # the piece was cut off and F_p's estimate sat above the cutoff, the pull waited
            # at 19.99 mm for the rest of the run)
            inc_hit = inc >= s.dp_inc_max_mm - s.limit_tol_mm
            tot_hit = tot >= s.dp_tot_max_mm - s.limit_tol_mm
            if self.state == "pull" and (inc_hit or tot_hit):
                which = "incremental" if inc_hit else "total"
                self.limit_hit = which
                self._go(t, "hold", f"{which} pull limit ({inc:.1f} / {tot:.1f} mm)", est)
        elif self.state == "hold":
            if self.operator.cut(t, self):
                self.cuts += 1
                self.cut_times.append(t)
                self.target_Fp *= s.rho
                if est.Fp_N < s.cutoff_Fp_N:
                    self._go(t, "check", f"F_p {est.Fp_N:.3f} N < cutoff {s.cutoff_Fp_N} N", est)
                elif self.target_Fp < s.cutoff_Fp_N and not st.by_distance:
                    # the next pull target is itself below the cutoff: the loop's condition
                    # cannot be told from a biased F_p estimate any more (a hard bench's
                    # F_p reads ~0.1 N off; without this the machine cut on air for the rest
                    # of the run)
                    self._go(
                        t,
                        "check",
                        f"next F_p* {self.target_Fp:.3f} N < cutoff {s.cutoff_Fp_N} N",
                        est,
                    )
                else:
                    self._enter_pull(t, est, f"cut {self.cuts} made")
        elif self.state == "check":
            off = self.operator.is_cut_off(t, self)
            if off:
                self._go(t, "move_out", "the operator sees the piece cut off", est)
            elif off is not None:
                if self.extra_cuts >= s.max_extra_cuts:
                    self._go(t, "failed", f"not cut off after {self.extra_cuts} extra cuts", est)
                else:
                    self.extra_cuts += 1
                    self._go(t, "hold", "not cut off yet: one more cut", est)
        elif self.state == "move_out":
            if est.dp_mm - self.dp_start >= s.move_out_mm:
                self._go(t, "done", f"moved out {s.move_out_mm} mm", est)

    # ----------------------------------------------------------------- commands
    def __call__(self, t: float, est: Estimate, ref: Reference) -> Command:
        self._step_state(t, est)
        s, st = self.settings, self.strategy
        state = self.state
        if state in ("done", "failed", "tare"):
            return Command(0.0, 0.0)
        if state == "approach":
            return Command(-s.approach_mm_s, 0.0)
        Fg = self.Fg_target
        if state == "grasp":
            self.live.mode = "grasp"
            self.ref.Fg_N, self.ref.Fp_N = Fg, 0.0
            return self.inner(t, est, self.ref)
        if state == "pull":
            self.live.mode = st.pull_mode
            self.ref.Fg_N, self.ref.Fp_N = Fg, (0.0 if st.by_distance else self.target_Fp)
            cmd = self.inner(t, est, self.ref)
            if st.by_distance:  # the lower driver moves by distance, Mode I keeps F_g
                return Command(s.distance_mm_s, cmd.u2_mm_s)
            return cmd
        if state == "move_out":
            self.live.mode = "grasp"
            self.ref.Fg_N, self.ref.Fp_N = Fg, est.Fp_N
            cmd = self.inner(t, est, self.ref)
            return Command(s.move_out_mm_s, cmd.u2_mm_s)
        # hold, check: hold still for the cut
        if st.hold_mode == "still":
            return Command(0.0, 0.0)
        self.ref.Fg_N = Fg
        if st.hold_mode == "follow":
            self.live.mode = "joint"
            self.ref.Fp_N = est.Fp_N
        else:
            self.live.mode = st.hold_mode
        return self.inner(t, est, self.ref)


def build(
    strategy: str,
    params,
    period_s: float,
    operator: Operator,
    settings: ResectionSettings | None = None,
    plant=None,
    limits=None,
    mpc: dict | None = None,
    pid: dict | None = None,
) -> tuple[Resection, LiveReference]:
    """A resection machine for a named strategy; returns it and the reference it sets (pass
    that reference to the loop, so the log's targets are the machine's)."""
    from traction.registry import make_controller

    if strategy not in STRATEGIES:
        raise ValueError(f"unknown resection strategy {strategy!r}; known: {list(STRATEGIES)}")
    st = STRATEGIES[strategy]
    live, ref = LiveSchedule(), LiveReference()
    # the MPCs grasp with the lower driver locked: while the jaws close, F_p's estimate is
    # too poor to hold (measured: holding it pulled the tissue out of the jaws)
    if st.controller.startswith("mpc"):
        mpc = {"grasp_lock_lower": True, **(mpc or {})}
    elif mpc:
        raise ValueError(f"MPC settings {sorted(mpc)} given for the {strategy!r} resection")
    inner = make_controller(
        st.controller, params, period_s, live, mpc=mpc or None, plant=plant, limits=limits, pid=pid
    )
    return Resection(inner, live, ref, st, operator, settings), ref
