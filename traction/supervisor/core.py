"""The safety supervisor (see :mod:`traction.supervisor`): its state, the conditions' events,
the admission of a measurement and the step that returns the command to send."""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Callable
from typing import Any

from traction.contracts import Command, Estimate, Event, Measurement, as_real
from traction.settings import to_dict
from traction.supervisor.causes import cleared, started, why
from traction.supervisor.checks import ConditionChecks
from traction.supervisor.sanitize import sanitize_estimate, sanitize_measurement
from traction.supervisor.settings import (
    CONDITIONS,
    INF,
    PRIORITY,
    SupervisorSettings,
)
from traction.supervisor.shaping import CommandShaping

#: what the loop passes as the controller's command for a measurement the supervisor refused
NOT_ADMITTED = object()


def checked_model(period_s: Any, ks: Any, kt: Any) -> tuple[float, float, float]:
    """The supervisor's period (> 0), spring stiffness (> 0) and tissue stiffness (>= 0) as
    floats, or a ValueError naming the one that is not such a number."""
    out = []
    for name, v, strict in (
        ("period_s", period_s, True),
        ("ks_N_per_mm", ks, True),
        ("kt_N_per_mm", kt, False),
    ):
        f = as_real(v)
        if f is None or not math.isfinite(f) or f < 0 or (strict and f == 0):
            raise ValueError(
                f"Supervisor {name} = {v!r}: expected a finite number {'>' if strict else '>='} 0"
            )
        out.append(f)
    return out[0], out[1], out[2]


class Supervisor(ConditionChecks, CommandShaping):
    """See :mod:`traction.supervisor`. ``step`` returns the command to send."""

    def __init__(
        self,
        settings: SupervisorSettings | None = None,
        period_s: float = 0.01,
        ks_N_per_mm: float = 2.5,
        kt_N_per_mm: float = 0.25,
    ) -> None:
        self.settings = settings or SupervisorSettings()
        self.T, self.ks, self.kt = checked_model(period_s, ks_N_per_mm, kt_N_per_mm)
        self._prepare()
        self.reset()

    def _prepare(self) -> None:
        """Anything an engine makes once from the settings (the compiled one: its C state)."""

    def reset(self) -> None:
        self.u_prev = (0.0, 0.0)
        self.active: dict[str, float] = {}  # condition -> since
        self.last_seen: dict[str, float] = {}  # condition -> last time it held
        self.latched: set[str] = set()
        self.events: list[Event] = []
        self.mode = "normal"
        self._exc_run = 0
        self._overrun_run = 0
        self._last_meas: Measurement | None = None
        self._frames: deque[tuple[int, float]] = deque(maxlen=128)
        self._same_ts = 0
        self._same_fd = 0
        self._moved_same = False
        self._fd = deque(maxlen=50)
        self._d2: deque[float] = deque(maxlen=48)  # the gauge's second differences over _fd
        self._frames_frac: float | None = None  # missing frames over _frames (None: stale)
        # the time windows, each bounded at twice its span in periods (never reached while
        # the clock advances; a device clock standing still must not grow them for ever)
        cap = self._window_cap
        self._gaps: deque[float] = deque(maxlen=cap(1.0))
        self._hist: deque[tuple[float, float, float]] = deque(maxlen=cap(0.1))  # (t, F_p, d_p)
        self._collapse_since: float | None = None  # since when F_p has looked collapsed
        self._t_last: float | None = None  # the last admitted measurement's time and seq
        self._seq_last: int | None = None
        self._ahead: list[float] = []  # times of consecutive frames ahead of the clock
        # recent commands (time, u1, u2), the resting state first: a device reports the
        # command it executes with the link's latency
        self._sent: deque[tuple[float, float, float]] = deque(
            [(-INF, 0.0, 0.0)], maxlen=cap(self.settings.command_window_s)
        )
        self._cam_key: tuple[int, float] | None = None  # (frame id, capture time)
        self._cam_odd = 0  # frames whose capture time moved without the id, or the reverse
        self._uf: deque[tuple[float, float, float]] = deque(maxlen=cap(1.0))  # (t, d_u, F_d)
        self._uf_ordered = True  # its times never went back (the nearest by bisection)
        self._cable: deque[tuple[float, float, float]] = deque(
            maxlen=cap(self.settings.cable_window_s)
        )  # (capture time, r, F_d)
        self._pull: deque[tuple[float, float, float]] = deque(maxlen=cap(1.0))  # (t, x, F_p)
        self._k_obs = 0.0  # observed tangent stiffness dF_p/dx while pulling
        self.limited = False  # the last command was overridden (see step)
        self.letting_go = False  # the operator aborted: the grasp released on purpose
        self._garbage: list[str] = []
        self._why_ctx: dict[str, Any] = {}
        self._admitted: tuple[Measurement, Measurement, list[str]] | None = None
        self._overrode = False
        self.t_admitted = 0.0

    #: where its per-cycle work runs (:mod:`traction.supervisor.compiled`: "compiled")
    engine = "python"

    def _window_cap(self, span_s: float) -> int:
        """The most entries a window of ``span_s`` keeps: twice its periods, and 16 (the C
        twin bounds its windows alike)."""
        return int(min(2 * span_s / self.T, 1e8)) + 16

    def describe(self) -> dict[str, Any]:
        return {"supervisor": to_dict(self.settings), "engine": self.engine}

    def pop_events(self) -> list[Event]:
        ev, self.events = self.events, []
        return ev

    # ---------------------------------------------------------------- conditions
    def _set(self, t: float, name: str, on: bool, cause: str | Callable[[], str] = "") -> None:
        """Condition ``name`` on or off at ``t``; ``cause`` (or a callable making it, so the
        1 kHz loop formats nothing until a condition starts) goes into the event."""
        if on:
            self.last_seen[name] = t
            if name not in self.active:
                if callable(cause):
                    cause = cause()
                self.active[name] = t
                self.events.append(started(t, name, cause))
                if CONDITIONS[name] == "stop":
                    self.latched.add(name)
        elif name in self.active and name not in self.latched:
            # a logged-only condition is one episode while it recurs within a second
            if t - self.last_seen.get(name, t) >= (
                self.settings.clear_s if CONDITIONS[name] != "log" else 1.0
            ):
                self.events.append(cleared(t, name, self.active.pop(name)))

    #: the conditions an operator sets (:meth:`request`); none of them is a fault
    REQUESTS = ("operator_pause", "operator_abort")

    def request(self, t: float, name: str, on: bool, cause: str = "") -> None:
        """An operator's request as a condition with its reaction: ``operator_pause``
        (hold still) or ``operator_abort`` (release). On until called with ``on=False``,
        which clears it at once (no ``clear_s``: the operator has decided). From an abort on,
        the tissue leaving the jaws is no lost grasp (:attr:`letting_go`, for the run)."""
        t = self._request_time(t, name)
        if on and name == "operator_abort":
            self.letting_go = True
        if on:
            self._set(t, name, True, cause or name)
        elif name in self.active:
            self.events.append(cleared(t, name, self.active.pop(name)))

    def _request_time(self, t, name: str) -> float:
        """A request's name and time checked (both engines): a ValueError naming the bad one."""
        if name not in self.REQUESTS:
            raise ValueError(f"{name!r} is not an operator request; known: {self.REQUESTS}")
        f = as_real(t)
        if f is None or not math.isfinite(f):
            raise ValueError(f"operator request {name!r} at t = {t!r}: expected a finite time")
        return f

    def admit(self, m: Measurement) -> bool:
        """Check a measurement's clock and sequence before anything uses it: False when it
        must not reach the estimator or the controller (the loop then holds).

        A device whose time or sequence number goes backwards has restarted (its drivers,
        clock and profile with it) while the host's controller and estimator kept their
        state: stop, latched. A frame stamped more than ``time_jump_s`` ahead of the last is
        implausible (a corrupted clock, a CRC-valid garbage frame): it is not admitted and
        the drivers hold; three frames in a row that advance from each other on the new time
        are a real gap (the host stalled) and are taken as the new clock."""
        s = self.settings
        raw = m
        m, bad = sanitize_measurement(m)
        self._admitted = (raw, m, bad)  # step() reuses it for the same measurement
        if "seq" in bad and self._seq_last is not None:
            m = dataclasses.replace(m, seq=self._seq_last)  # no number: no restart either
        t = m.time_s
        ok_t = math.isfinite(t)
        if self._t_last is None:
            ok = ok_t
            if ok:
                self._t_last, self._seq_last = float(t), m.seq
            self._set(t if ok_t else 0.0, "time_jump", not ok, why("time_jump", self, True, 0.0, t))
            return ok
        tl = self._t_last
        now = t if ok_t else tl
        te = tl + self.T  # events at the host's best guess of the time
        back = ok_t and t < tl - 1e-9
        restart = m.seq < self._seq_last
        self._set(te, "time_backwards", back, why("time_backwards", self, tl, t))
        self._set(
            te,
            "sequence_restart",
            restart,
            why("sequence_restart", self, self._seq_last, m.seq),
        )
        jump = not ok_t or t - tl > s.time_jump_s
        if jump and ok_t:
            # a new clock counts when it advances: frames repeating one stamp do not
            if self._ahead and not 0.0 < t - self._ahead[-1] <= s.time_jump_s:
                self._ahead = []
            self._ahead.append(t)
            if len(self._ahead) >= 3:  # a consistent new clock: a real gap
                self._ahead, jump = [], False
        else:
            self._ahead = []
        self._set(
            te,
            "time_jump",
            jump,
            why("time_jump", self, False, tl, t),
        )
        if jump or back or restart:
            return False
        self._t_last, self._seq_last = float(now), m.seq
        return True

    def sanitized(self, m: Measurement) -> Measurement:
        """``m`` with every numeric field a plain number (NaN, or an int field's neutral
        value, where it held none): :meth:`admit`'s own copy for the measurement it just
        saw, else made now. What the estimator and the log take."""
        if self._admitted is not None and self._admitted[0] is m:
            return self._admitted[1]
        return sanitize_measurement(m)[0]

    # ---------------------------------------------------------------- the step
    def _inputs(self, t, m, est, cmd, controller_status) -> tuple[float, Measurement, Estimate]:
        """The step's inputs as numbers (both engines): the measurement sanitized (admit()'s
        copy where it is the one admitted), the estimate sanitized, the fields that were not
        numbers kept for ``sensor_invalid``, what the causes' texts read, and the step's time
        (the loop's, else the measurement's, else the last one)."""
        if self._admitted is not None and self._admitted[0] is m:
            m, bad_m = self._admitted[1], self._admitted[2]  # admit() sanitized it
        else:
            m, bad_m = sanitize_measurement(m)
        self._admitted = None
        est, bad_e = sanitize_estimate(est)
        self._garbage = bad_m + bad_e
        # what the causes' texts read (traction.supervisor.causes)
        self._why_ctx = {
            "garbage": self._garbage,
            "est": est,
            "cmd": cmd,
            "status": controller_status,
        }
        t = as_real(t)
        t = t if t is not None and math.isfinite(t) else m.time_s
        if not math.isfinite(t):
            t = self.t_admitted
        self.t_admitted = t
        return t, m, est

    def step(
        self,
        t: float,
        m: Measurement,
        est: Estimate,
        cmd: Command | BaseException | Any,
        compute_s: float = 0.0,
        controller_status: int = 0,
        pulls_tissue: bool = True,
    ) -> Command:
        """The command to send for ``cmd`` (the controller's output, its exception, or
        ``NOT_ADMITTED`` for a measurement :meth:`admit` refused). ``pulls_tissue`` is False
        while the controller moves with no tissue load to expect (see ``_check_pull``).
        Afterwards ``limited`` says whether the supervisor overrode the controller's command
        (a reaction, speed scaling, the force filter, a travel end; not the move limit alone):
        the loop tells the controller, for its anti-windup."""
        s = self.settings
        if not s.enabled:
            return cmd if isinstance(cmd, Command) else Command.hold()
        t, m, est = self._inputs(t, m, est, cmd, controller_status)
        self._check_inputs(t, m, est)
        self._check_forces(t, est)
        self._check_pull(t, m, est, pulls_tissue)
        if cmd is NOT_ADMITTED:
            cmd = None
        elif isinstance(cmd, BaseException):
            self._exc_run += 1
            self._set(t, "controller_error", True, why("controller_error", self))
            self._set(
                t,
                "controller_repeated_errors",
                self._exc_run >= s.latch_after,
                why("controller_repeated_errors", self, self._exc_run),
            )
            cmd = None
        else:
            self._exc_run = 0
            self._set(t, "controller_error", False)
            garbage = not isinstance(cmd, Command) or not cmd.is_finite()
            self._set(t, "controller_garbage", garbage, why("controller_garbage", self))
            if garbage:
                cmd = None
        self._set(
            t,
            "controller_fallback",
            controller_status not in (0, 3),  # 3: the MPC's own answer, re-solved (not a fallback)
            why("controller_fallback", self),
        )
        c = as_real(compute_s)  # (the loop's own clock: a number unless a caller errs)
        compute_s = math.nan if c is None else c
        over = compute_s > s.deadline_s
        self._overrun_run = self._overrun_run + 1 if over else 0
        self._set(t, "deadline_overrun", over, why("deadline_overrun", self, compute_s))
        self._set(
            t,
            "deadline_overruns",
            self._overrun_run >= s.overrun_latch,
            why("deadline_overruns", self, self._overrun_run),
        )
        reactions = {CONDITIONS[c] for c in self.active}
        self.mode = next((r for r in PRIORITY if r in reactions), "normal")
        if self.mode == "normal" and cmd is not None:
            u = self._shape(t, m, est, cmd)
            self.limited = self._overrode
        else:
            u = self._reaction(t, m, self.mode)
            self.limited = True
        self.u_prev = u
        self._sent.append((t, u[0], u[1]))
        return Command(u[0], u[1])
