"""The operator's controls: actions from any source (the console page, the terminal) queued
for the loop, and :class:`Operated`, the controller wrapper that carries them out in the loop
thread: cut done, cut off yes/no, pause and resume, abort, new targets.

Every action is an event in the run log (source ``operator``, its origin in ``data["by"]``):
``operator_<action>`` when done, ``operator_refused`` with the reason when not. The queue is
the only thing the other threads touch (a :class:`collections.deque`: appends and pops are
atomic), so the loop never waits on a socket or a keyboard.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from typing import Any

from traction.contracts import PERIOD_S, Command, Estimate, Event
from traction.settings import param, validate

#: what an operator can ask, and what each one means
ACTIONS = {
    "cut_done": "a cut has been made (the resection's hold)",
    "cut_off": "the piece is cut off: yes (value true) or no (the resection's check)",
    "pause": "hold still (the supervisor's hold) until resume",
    "resume": "go on after a pause",
    "abort": "the supervisor's safe release, then the move out; the run ends 'aborted'",
    "set_targets": "new F_g* and/or F_p* (value {'Fg_N': x, 'Fp_N': y}) within the limits",
}


#: the phases of an abort (an action then is refused; the run's own stop waits)
ABORTING = ("release", "move_out", "ease", "aborted")


@dataclasses.dataclass(frozen=True)
class Action:
    """One operator action: ``kind`` (see :data:`ACTIONS`), ``by`` (``console:3``,
    ``terminal``), ``value`` (``cut_off``: bool; ``set_targets``: a mapping)."""

    kind: str
    by: str
    value: Any = None


@dataclasses.dataclass(frozen=True)
class OperatorSettings:
    """The abort's sequence: release until F_g stays below ``released_Fg_N`` for
    ``released_s``, or the jaws opened ``release_open_mm`` (the upper driver's commands), or
    the spring is within ``spring_margin_N`` of the bottom of its sensing range (opening on
    would leave it: the supervisor would hold); at most ``release_max_s`` (then the run
    stops where it is). Then move
    out ``move_out_mm`` at ``move_out_mm_s`` (the lower driver backwards, jaws open), counted
    from the commands the supervisor let through (at most ``move_out_max_s``: a supervisor
    that holds the drivers ends it where it is, and says so).

    The move out watches the forces all the way (issue 32: on a sample that cannot slip the
    cable closed the jaws again and the move out pulled it to the F_p limit): F_p more than
    ``let_go_rise_N`` above its lowest since the move out began (or above zero), or F_g above
    ``regrip_Fg_N``, means the jaws did not let go. Then it stops and eases the pull (the
    lower driver forwards at ``move_out_mm_s`` until F_p is at most ``eased_Fp_N``, at most
    ``ease_mm`` beyond where the move out began); if the spring has room to open (F_s above
    the release's floor) it opens the jaws ``retry_open_mm`` further (the supervisor's
    release again) and tries again, at most ``retries`` times; else, or after that, the run
    ends held still, eased, and says so (``abort_held``: a sample that cannot slip, as on the
    bench, must be freed by hand)."""

    released_Fg_N: float = param(0.03, lo=0.0, lo_open=True, unit="N")
    released_s: float = param(0.05, lo=0.0, unit="s")
    release_open_mm: float = param(2.0, lo=0.0, lo_open=True, unit="mm")
    spring_margin_N: float = param(0.1, lo=0.0, unit="N")
    release_max_s: float = param(15.0, lo=0.0, lo_open=True, unit="s")
    move_out_mm: float = param(5.0, lo=0.0, unit="mm")
    move_out_mm_s: float = param(2.0, lo=0.0, lo_open=True, unit="mm/s")
    move_out_max_s: float = param(10.0, lo=0.0, lo_open=True, unit="s")
    let_go_rise_N: float = param(0.1, lo=0.0, lo_open=True, unit="N")
    regrip_Fg_N: float = param(0.1, lo=0.0, lo_open=True, unit="N")
    eased_Fp_N: float = param(0.1, lo=0.0, unit="N")
    ease_mm: float = param(5.0, lo=0.0, unit="mm")
    retry_open_mm: float = param(1.0, lo=0.0, lo_open=True, unit="mm")
    retries: int = param(2, lo=0, doc="tries to open further when the jaws did not let go")
    poll_s: float = param(0.02, lo=0.0, unit="s", doc="polled sources (the terminal) read")

    def __post_init__(self) -> None:
        validate(self)


class Controls:
    """The queue between the operator's sources and the loop. :meth:`submit` from any thread;
    :meth:`refused` records a refusal decided outside the loop (no token, another client
    holds control); the loop's :class:`Operated` takes both."""

    def __init__(self) -> None:
        self._actions: deque[Action] = deque()
        self._refusals: deque[tuple[Action, str]] = deque()
        self.sources: list[Any] = []  # polled by the loop every poll_s (a terminal)

    def submit(self, action: Action) -> None:
        self._actions.append(action)

    def refused(self, action: Action, reason: str) -> None:
        self._refusals.append((action, reason))

    def take(self) -> tuple[list[Action], list[tuple[Action, str]]]:
        acts, refs = [], []
        while self._actions:
            acts.append(self._actions.popleft())
        while self._refusals:
            refs.append(self._refusals.popleft())
        return acts, refs


class ActionOperator:
    """The resection's operator (:class:`traction.resection.Operator`) answering from the
    actions :class:`Operated` accepted. On a simulated bridge (``plant.begin_cut``) a "cut
    done" makes the plant's cut and counts once the cut is through."""

    def __init__(self, plant: Any = None) -> None:
        self.plant = plant if hasattr(plant, "begin_cut") else None
        self.cut_pending = False
        self.cut_off: bool | None = None
        self._cutting = False

    @property
    def busy(self) -> bool:
        """A cut reported and not yet counted (the simulated plant still cutting)."""
        return self.cut_pending or self._cutting

    def cut(self, t: float, machine: Any) -> bool:
        if self._cutting:
            if self.plant.cutting:
                return False
            self._cutting = False
            return True
        if not self.cut_pending:
            return False
        self.cut_pending = False
        if self.plant is not None and not self.plant.cut_off:
            self.plant.begin_cut()
            self._cutting = True
            return False
        return True

    def is_cut_off(self, t: float, machine: Any) -> bool | None:
        ans, self.cut_off = self.cut_off, None
        return ans


class SteeredReference:
    """A reference whose F_g* or F_p* the operator may set (constant from then on); the
    other follows the profile. Duck-types :class:`traction.contracts.Reference`."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.duration_s = inner.duration_s
        self.Fg_N: float | None = None
        self.Fp_N: float | None = None

    def at(self, t: float) -> tuple[float, float]:
        fg, fp = self.inner.at(t)
        return (fg if self.Fg_N is None else self.Fg_N, fp if self.Fp_N is None else self.Fp_N)

    def preview(self, times_s):
        out = self.inner.preview(times_s)
        if self.Fg_N is not None or self.Fp_N is not None:
            out = out.copy()
            if self.Fg_N is not None:
                out[:, 0] = self.Fg_N
            if self.Fp_N is not None:
                out[:, 1] = self.Fp_N
        return out

    def describe(self) -> dict:
        return {**self.inner.describe(), "steered_by": "operator"}


class Operated:
    """Carries out the operator's actions around ``inner`` (a controller, or the resection
    machine): see :data:`ACTIONS`. ``supervisor`` does the pause (condition
    ``operator_pause``: hold) and the abort's release (``operator_abort``: release);
    ``limits`` (``Fg_max_N``, ``Fp_max_N``) bound new targets. ``phase`` is ``run``,
    ``paused``, ``release``, ``move_out`` or ``aborted``; :attr:`ended` is ``"aborted"`` once
    the abort's move out is done (the rig's stop condition)."""

    name = "operated"

    def __init__(
        self,
        inner: Any,
        controls: Controls,
        supervisor: Any,
        limits: Any,
        operator: ActionOperator | None = None,
        settings: OperatorSettings | None = None,
        period_s: float = PERIOD_S,
    ) -> None:
        self.inner, self.controls, self.sup, self.limits = inner, controls, supervisor, limits
        self.operator, self.T = operator, period_s
        self.settings = settings or OperatorSettings()
        self.moved_mm = 0.0  # the abort's move out so far, from the commands sent
        self.opened_mm = 0.0  # the abort's release so far (the upper driver opening)
        self.tries = 0  # the abort's releases retried because the jaws did not let go
        self._open_to_mm = 0.0  # a retried release opens at least this far
        self._Fp_low = math.inf  # the lowest F_p since the move out began
        self.machine = inner if hasattr(inner, "target_Fp") else None  # a resection
        self.phase = "run"
        self._events: list[Event] = []
        self.said: deque[Event] = deque(maxlen=64)  # the operator's recent events (the terminal)
        self._since = 0.0
        self._low_since: float | None = None
        self._next_poll = -math.inf

    def __getattr__(self, name: str) -> Any:  # the inner controller's other attributes
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    # ------------------------------------------------------------- Controller
    def reset(self) -> None:
        self.inner.reset()
        self.phase, self._low_since, self._next_poll = "run", None, -math.inf

    def describe(self) -> dict[str, Any]:
        return {**self.inner.describe(), "operated": dataclasses.asdict(self.settings)}

    def pop_events(self) -> list[Event]:
        ev, self._events = self._events + self.inner.pop_events(), []
        return ev

    @property
    def status(self) -> int:
        return getattr(self.inner, "status", 0)

    @property
    def pulls_tissue(self) -> bool:
        return self.phase in ("run", "paused") and getattr(self.inner, "pulls_tissue", True)

    @property
    def ended(self) -> str | None:
        return "aborted" if self.phase == "aborted" else None

    def command_sent(self, cmd: Command, limited: bool) -> None:
        if self.phase in ("move_out", "ease"):
            self.moved_mm += cmd.u1_mm_s * self.T
        elif self.phase == "release":
            self.opened_mm -= cmd.u2_mm_s * self.T
        hook = getattr(self.inner, "command_sent", None)
        if hook is not None and self.phase == "run":
            hook(cmd, limited)

    # ------------------------------------------------------------- actions
    def _note(self, t: float, kind: str, message: str, **data: Any) -> None:
        """An operator event: for the run log and for the terminal (:attr:`said`)."""
        e = Event(t, "operator", kind, message, data)
        self._events.append(e)
        self.said.append(e)

    def _event(self, t: float, kind: str, message: str, action: Action, **data: Any) -> None:
        self._note(t, kind, message, by=action.by, action=action.kind, **data)

    def _refuse(self, t: float, action: Action, reason: str) -> None:
        self._event(t, "operator_refused", f"{action.kind} from {action.by}: {reason}", action)

    def _apply(self, t: float, a: Action, est: Estimate, ref: Any) -> None:
        state = getattr(self.machine, "state", None)
        if a.kind not in ACTIONS:
            return self._refuse(t, a, f"unknown action; known: {sorted(ACTIONS)}")
        if self.phase in ABORTING:
            return self._refuse(t, a, f"the run is aborting ({self.phase})")
        if a.kind == "abort":
            if self.phase == "paused":  # the abort overrides the pause: release, move out
                self.sup.request(t, "operator_pause", False)
            self.phase, self._since, self._low_since, self.opened_mm = "release", t, None, 0.0
            self.tries, self._open_to_mm = 0, 0.0
            self.sup.request(t, "operator_abort", True, f"abort by {a.by}")
            return self._event(t, "operator_abort", f"abort by {a.by}: release, then move out", a)
        if a.kind == "pause":
            if self.phase == "paused":
                return self._refuse(t, a, "already paused")
            self.phase = "paused"
            self.sup.request(t, "operator_pause", True, f"pause by {a.by}")
            return self._event(t, "operator_pause", f"paused by {a.by}: holding still", a)
        if a.kind == "resume":
            if self.phase != "paused":
                return self._refuse(t, a, "not paused")
            self.phase = "run"
            self.sup.request(t, "operator_pause", False)
            return self._event(t, "operator_resume", f"resumed by {a.by}", a)
        if a.kind == "set_targets":
            return self._targets(t, a, ref)
        if self.machine is None or self.operator is None:
            return self._refuse(t, a, "no resection in this run")
        if a.kind == "cut_done":
            if state != "hold":
                return self._refuse(t, a, f"not holding for a cut (state {state})")
            if self.operator.busy:
                return self._refuse(t, a, "the cut reported is still being made")
            self.operator.cut_pending = True
            return self._event(t, "operator_cut_done", f"cut done ({a.by})", a)
        if state != "check":  # cut_off
            return self._refuse(t, a, f"no cut-off check now (state {state})")
        if not isinstance(a.value, bool):
            return self._refuse(t, a, f"cut_off takes true or false, not {a.value!r}"[:120])
        self.operator.cut_off = a.value
        yes = "yes" if a.value else "no"
        return self._event(t, "operator_cut_off", f"cut off: {yes} ({a.by})", a, value=a.value)

    def _targets(self, t: float, a: Action, ref: Any) -> None:
        v = a.value if isinstance(a.value, dict) else {}
        new = {}
        for key, limit in (("Fg_N", self.limits.Fg_max_N), ("Fp_N", self.limits.Fp_max_N)):
            if key not in v or v[key] is None:
                continue
            x = v[key]
            try:
                ok = not isinstance(x, bool) and isinstance(x, int | float)
                x = float(x) if ok else math.nan
            except OverflowError:  # an integer beyond any float
                x = math.inf
            if not math.isfinite(x):
                return self._refuse(t, a, f"{key} = {str(v[key])[:40]!r} is not a number")
            if not 0.0 <= x <= limit:
                return self._refuse(t, a, f"{key} = {x:g} outside [0, {limit:g}] N")
            if key == "Fg_N" and x == 0.0 and self.machine is not None:
                return self._refuse(
                    t, a, "F_g* = 0 in a resection would drop the tissue: abort releases it"
                )
            new[key] = x
        if not new or set(v) - {"Fg_N", "Fp_N"}:
            return self._refuse(t, a, f"set_targets takes Fg_N and/or Fp_N, got {v!r}"[:120])
        if self.machine is not None:
            if "Fg_N" in new:
                self.machine.Fg_target = new["Fg_N"]
            if "Fp_N" in new:
                self.machine.target_Fp = new["Fp_N"]
        else:
            ref = ref if isinstance(ref, SteeredReference) else None
            if ref is None:
                return self._refuse(t, a, "this run's reference cannot be steered")
            ref.Fg_N, ref.Fp_N = new.get("Fg_N", ref.Fg_N), new.get("Fp_N", ref.Fp_N)
        text = ", ".join(f"{k[:2]}* = {x:g} N" for k, x in new.items())
        self._event(t, "operator_set_targets", f"{text} ({a.by})", a, **new)

    # ------------------------------------------------------------- the step
    def __call__(self, t: float, est: Estimate, ref: Any) -> Command:
        if self.controls.sources and t >= self._next_poll:
            self._next_poll = t + self.settings.poll_s
            for src in self.controls.sources:
                src.poll(t, self)
        acts, refusals = self.controls.take()
        for a, reason in refusals:
            self._refuse(t, a, reason)
        for a in acts:
            try:
                self._apply(t, a, est, ref)
            except Exception as exc:  # a malformed action never reaches the controller's step
                self._refuse(t, a, f"malformed ({type(exc).__name__}: {str(exc)[:80]})")
        s = self.settings
        if self.phase == "release":  # operator_abort is on since the abort (see _apply)
            low = math.isfinite(est.Fg_N) and est.Fg_N < s.released_Fg_N
            self._low_since = (
                (self._low_since if self._low_since is not None else t) if low else None
            )
            floor = self._spring_floor()
            why = None
            retry = self.tries > 0  # F_g was low before and the jaws held: open further
            if not retry and self._low_since is not None and t - self._low_since >= s.released_s:
                why = f"F_g {est.Fg_N:.3f} N below {s.released_Fg_N} N"
            elif self.opened_mm >= (self._open_to_mm if retry else s.release_open_mm):
                why = f"jaws opened {self.opened_mm:.2f} mm"
            elif math.isfinite(est.Fs_N) and est.Fs_N <= floor:
                why = f"F_s {est.Fs_N:.3f} N near the bottom of its sensing range"
            latched = sorted(getattr(self.sup, "latched", ()))
            if latched:  # the supervisor has stopped the run: the drivers stay where they are
                why = f"the supervisor has stopped the drivers ({', '.join(latched)}): no release"
            released = why is not None and not latched
            if why is not None or t - self._since >= s.release_max_s:
                self.sup.request(t, "operator_abort", False)
                why = why or f"not released within {s.release_max_s} s: stopping where it is"
                self.phase, self._since = ("move_out" if released else "aborted"), t
                self.moved_mm, self._Fp_low = 0.0, math.inf
                self._note(t, "abort_released", why, tries=self.tries)
            return Command(0.0, 0.0)
        if self.phase == "ease":
            return self._ease(t, est)
        if self.phase == "move_out":
            held = self._held(est)
            if held is not None:
                self._note(t, "abort_not_let_go", held, moved_mm=self.moved_mm, tries=self.tries)
                self.phase, self._since = "ease", t
                return self._ease(t, est)
            late = t - self._since >= s.move_out_max_s
            if self.moved_mm >= s.move_out_mm or late:
                self.phase = "aborted"
                why = (
                    f"moved out {self.moved_mm:.2f} mm"
                    if not late
                    else f"moved out only {self.moved_mm:.2f} of {s.move_out_mm} mm in "
                    f"{s.move_out_max_s} s (the supervisor held the drivers: "
                    f"{', '.join(sorted(getattr(self.sup, 'active', {}))) or 'limits'}): "
                    "stopped there"
                )
                self._note(t, "abort_done", why, moved_mm=self.moved_mm)
                return Command(0.0, 0.0)
            return Command(s.move_out_mm_s, 0.0)
        if self.phase in ("paused", "aborted"):
            return Command(0.0, 0.0)
        return self.inner(t, est, ref)

    def _spring_floor(self) -> float:
        """F_s below which opening on would leave the spring's sensing range."""
        return getattr(self.limits, "Fs_min_N", -math.inf) + self.settings.spring_margin_N

    def _held(self, est: Estimate) -> str | None:
        """Why the jaws did not let go (F_p rising from its lowest, or F_g back), or None.
        A missing estimate is no evidence either way."""
        s = self.settings
        if math.isfinite(est.Fp_N):
            self._Fp_low = min(self._Fp_low, est.Fp_N)
            if est.Fp_N > max(self._Fp_low, 0.0) + s.let_go_rise_N:  # a push easing is no pull
                return (
                    f"the jaws did not let go: F_p rose to {est.Fp_N:.3f} N from "
                    f"{self._Fp_low:.3f} N after {self.moved_mm:.2f} mm of the move out"
                )
        if math.isfinite(est.Fg_N) and est.Fg_N > s.regrip_Fg_N:
            return (
                f"the jaws did not let go: F_g back to {est.Fg_N:.3f} N after "
                f"{self.moved_mm:.2f} mm of the move out"
            )
        return None

    def _ease(self, t: float, est: Estimate) -> Command:
        """The pull eased after the jaws held: the lower driver forwards until F_p is at most
        ``eased_Fp_N`` (or ``ease_mm`` past where the move out began, or ``move_out_max_s``);
        then a release that opens further if the spring has room, or the end held still."""
        s = self.settings
        eased = math.isfinite(est.Fp_N) and est.Fp_N <= s.eased_Fp_N
        back = self.moved_mm <= -s.ease_mm
        if not (eased or back or t - self._since >= s.move_out_max_s):
            return Command(-s.move_out_mm_s, 0.0)
        fp = f"F_p {est.Fp_N:.3f} N" if math.isfinite(est.Fp_N) else "F_p unknown"
        floor = self._spring_floor()
        room = math.isfinite(est.Fs_N) and est.Fs_N > floor
        if self.tries < s.retries and room:
            self.tries += 1
            self._open_to_mm = self.opened_mm + s.retry_open_mm
            self.phase, self._since, self._low_since = "release", t, None
            self.sup.request(t, "operator_abort", True, f"abort: opening further, try {self.tries}")
            self._note(
                t,
                "abort_retry",
                f"eased to {fp}; opening the jaws {s.retry_open_mm} mm further "
                f"(try {self.tries} of {s.retries})",
                tries=self.tries,
            )
        else:
            self.phase = "aborted"
            why = (
                f"after {self.tries} tries to open further"
                if room
                else "with the jaws open as far as the spring's sensing range allows"
            )
            self._note(
                t,
                "abort_held",
                f"the jaws did not let go {why}: held still, eased to {fp}; free the tissue "
                "by hand",
                tries=self.tries,
                moved_mm=self.moved_mm,
            )
        return Command(0.0, 0.0)
