"""The safety supervisor (see :mod:`traction.supervisor`), one class: its state, the admission
of a measurement, the conditions checked on it and their events, the shaping of the command
(the reactions, the force filter, the guards) and the step that returns the command to send."""

from __future__ import annotations

import bisect
import dataclasses
import math
from collections import deque
from collections.abc import Callable
from typing import Any

from traction.contracts import PERIOD_S, Command, Estimate, Event, Flags, Measurement, as_real
from traction.settings import to_dict
from traction.supervisor.causes import cleared, started, text, why
from traction.supervisor.drift import CONDITIONS as DRIFT_CONDITIONS
from traction.supervisor.drift import DriftMonitor
from traction.supervisor.sanitize import sanitize_estimate, sanitize_measurement
from traction.supervisor.settings import (
    CONDITIONS,
    INF,
    PRIORITY,
    SupervisorSettings,
)

_GAUGE_SATURATED = int(Flags.GAUGE_SATURATED)
_SEQ_GAP = int(Flags.SEQ_GAP)
_STALE = int(Flags.STALE)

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


class Supervisor:
    """See :mod:`traction.supervisor`. ``step`` returns the command to send."""

    def __init__(
        self,
        settings: SupervisorSettings | None = None,
        period_s: float = PERIOD_S,
        ks_N_per_mm: float = 2.5,
        kt_N_per_mm: float = 0.25,
    ) -> None:
        self.settings = settings or SupervisorSettings()
        self.T, self.ks, self.kt = checked_model(period_s, ks_N_per_mm, kt_N_per_mm)
        #: the gauge's zero and drift, from the tissue (the loop calls its update)
        self.drift = DriftMonitor(self.settings, self.T)
        self._prepare()
        self.reset()

    def _prepare(self) -> None:
        """Anything an engine makes once from the settings (the compiled one: its C state)."""

    def reset(self) -> None:
        self.drift.reset()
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

    #: the conditions set from outside the checks (:meth:`request`): the operator's (none of
    #: them a fault) and the drift monitor's (:mod:`traction.supervisor.drift`)
    REQUESTS = ("operator_pause", "operator_abort", *DRIFT_CONDITIONS)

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
            raise ValueError(f"{name!r} is not a request; known: {self.REQUESTS}")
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

    # --- the conditions: each checked on every admitted measurement ------------------

    def _check_inputs(self, t: float, m: Measurement, est: Estimate) -> None:
        s = self.settings
        vals = {"F_d": m.Fd_N, "d_l": m.dl_mm, "d_u": m.du_mm}
        if m.cam_frame_id >= 0:
            vals["t_s"] = m.ts_mm
        bad = [k for k, v in vals.items() if not math.isfinite(v)]
        rng = [
            k
            for k, v, lo, hi in (
                ("d_l", m.dl_mm, s.dl_min_mm - 1, s.dl_max_mm + 1),
                ("d_u", m.du_mm, s.du_min_mm - 1, s.du_max_mm + 1),
            )
            if math.isfinite(v) and not lo <= v <= hi
        ]
        self._set(
            t,
            "sensor_invalid",
            # (an estimate called healthy whose forces are not numbers is not: the force
            # limits and the filter skip what is not a number)
            bool(bad or rng or self._garbage or not est.healthy or not _forces_finite(est)),
            why("sensor_invalid", self, bad, rng),
        )
        sat = bool(m.flags & _GAUGE_SATURATED) or (
            math.isfinite(m.Fd_N) and abs(m.Fd_N) >= s.gauge_range_N
        )
        self._set(t, "gauge_saturated", sat, why("gauge_saturated", self, m.Fd_N))
        age = m.camera_age_s
        self._set(
            t,
            "camera_stale",
            math.isfinite(age) and age > s.camera_stale_s,
            why("camera_stale", self, age),
        )
        prev = self._last_meas
        backwards = False
        if prev is not None and m.cam_frame_id != prev.cam_frame_id:
            self._same_ts = self._same_ts + 1 if m.ts_mm == prev.ts_mm else 0
            backwards = bool(self._frames) and m.cam_frame_id < self._frames[-1][0]
            self._frames.append((m.cam_frame_id, t))
            self._frames_frac = None
        self._set(
            t,
            "camera_out_of_order",
            backwards,
            lambda: text("camera_out_of_order", self, m.cam_frame_id, self._frames[-2][0]),
        )
        while self._frames and self._frames[0][1] < t - 2.0:
            self._frames.popleft()
            self._frames_frac = None
        if len(self._frames) >= 2:
            if self._frames_frac is None:  # (the window changes with a frame, not a period)
                # missing ids over the window's id range (ids out of order count once each)
                ids = {f for f, _ in self._frames}
                span = max(ids) - min(ids) + 1
                self._frames_frac = min(max(1.0 - len(ids) / span, 0.0), 1.0)
            frac = self._frames_frac
        else:
            frac = 0.0 if age <= s.camera_stale_s else 1.0
        self._set(
            t,
            "camera_degraded",
            frac > s.camera_drop_frac,
            why("camera_degraded", self, frac),
        )
        moving = max(abs(m.u1_applied_mm_s), abs(m.u2_applied_mm_s)) > 0.05
        if prev is not None:
            # identical readings count whatever the drivers do; the run of them is evidence of
            # a stuck gauge only if the drivers moved meanwhile. It clears only when the gauge
            # reads something new (holding still must not make a stuck gauge look fine)
            if m.Fd_N == prev.Fd_N:
                self._same_fd += 1
                self._moved_same = self._moved_same or moving
            else:
                self._same_fd, self._moved_same = 0, moving
        self._set(
            t,
            "gauge_stuck",
            self._same_fd >= s.gauge_stuck_periods and self._moved_same,
            why("gauge_stuck", self, m.Fd_N, self._same_fd),
        )
        f = self._fd
        if math.isfinite(m.Fd_N):
            f.append(m.Fd_N)
            if len(f) >= 3:  # the window's second differences, kept beside it (same order)
                self._d2.append(f[-1] - 2 * f[-2] + f[-3])
        # at least 30 readings: over 10 (8 second differences) a white gauge at half the limit
        # read above it once in a few thousand windows (a hypothesis test found one)
        if len(f) >= 30:
            d2 = self._d2
            rms = math.sqrt(_plain_sum(x * x for x in d2) / len(d2) / 6.0)  # white noise std
            self._set(
                t,
                "gauge_noisy",
                rms > s.gauge_noise_N,
                why("gauge_noisy", self, rms),
            )
        # a frame's id and capture time advance together: a capture time that moves with
        # the id kept (a camera repeating one frame's content with fresh stamps) or an id
        # that moves with the time kept is not a camera working
        # (a capture time that is not a number is the same as the last one that was not)
        key = (m.cam_frame_id, m.cam_time_s)
        if self._cam_key is not None and m.cam_frame_id >= 0:
            same_id = key[0] == self._cam_key[0]
            same_t = _same_time(key[1], self._cam_key[1])
            if not (same_id and same_t):
                self._cam_odd = self._cam_odd + 1 if same_id != same_t else 0
        self._cam_key = key
        self._set(
            t,
            "camera_frozen",
            self._same_ts >= s.camera_frozen_frames or self._cam_odd >= 3,
            why(
                "camera_frozen",
                self,
                self._same_ts >= s.camera_frozen_frames,
                self._same_ts,
                m.ts_mm,
                m.cam_frame_id,
            ),
        )
        self._check_applied(t, m)
        self._check_travel(t, m)
        self._check_cable(t, m)
        gap = bool(m.flags & _SEQ_GAP)
        stale = bool(m.flags & _STALE)
        if gap:
            self._gaps.append(t)
        while self._gaps and self._gaps[0] < t - 1.0:
            self._gaps.popleft()
        self._set(t, "frame_gap", gap, why("frame_gap", self, len(self._gaps)))
        self._set(t, "frames_lost", stale, why("frames_lost", self))
        self._last_meas = m

    _NOT_OWN = int(
        Flags.COMMAND_CLIPPED
        | Flags.LOWER_AT_TRAVEL_LIMIT
        | Flags.UPPER_AT_TRAVEL_LIMIT
        | Flags.BAD_COMMAND
        | Flags.WATCHDOG_TRIPPED
        | Flags.STALE
    )

    def _check_applied(self, t: float, m: Measurement) -> None:
        """The drivers execute what this host sent: the applied velocity the device reports
        lies within ``command_tol_mm_s`` of the range of the last few commands (the device
        may not have the newest yet). Not while the device says it changed the command
        itself (clipped, at a travel end, a bad command, its watchdog)."""
        s = self.settings
        bad = False
        while len(self._sent) > 1 and self._sent[1][0] < t - s.command_window_s:
            self._sent.popleft()  # keep the newest command older than the window, too
        if not (m.flags & self._NOT_OWN):
            for i, a in enumerate((m.u1_applied_mm_s, m.u2_applied_mm_s)):
                sent = [u[i + 1] for u in self._sent]
                if not (
                    math.isfinite(a)
                    and min(sent) - s.command_tol_mm_s <= a <= max(sent) + s.command_tol_mm_s
                ):
                    bad = True
        self._set(
            t,
            "command_mismatch",
            bad,
            why(
                "command_mismatch", self, m.u1_applied_mm_s, m.u2_applied_mm_s, *self._sent[-1][1:]
            ),
        )

    def _check_travel(self, t: float, m: Measurement) -> None:
        s, e = self.settings, self.settings.travel_margin_mm
        at = [
            name
            for name, x, lo, hi in (
                ("lower", m.dl_mm, s.dl_min_mm, s.dl_max_mm),
                ("upper", m.du_mm, s.du_min_mm, s.du_max_mm),
            )
            # beyond the range by more than 1 mm the encoder is wrong (sensor_invalid)
            if math.isfinite(x) and (lo - 1 <= x <= lo + e or hi - e <= x <= hi + 1)
        ]
        self._set(t, "travel_end", bool(at), why("travel_end", self, at))

    def _check_cable(self, t: float, m: Measurement) -> None:
        """Camera, upper encoder and gauge against each other: the cable between the upper
        driver and the spring stretches with F_d, so r = d_u - t_s - c F_d (at each frame's
        capture time) stays put while the jaws are closed. A camera or encoder drifting, or
        a gauge drifting fast, moves it; the check runs while F_d has stayed above
        ``cable_arm_N`` over the window (an opening or closing jaw moves r by its travel)."""
        s = self.settings
        if not (math.isfinite(m.du_mm) and math.isfinite(m.Fd_N)):
            return
        if self._uf and t < self._uf[-1][0]:
            self._uf_ordered = False  # (never, from an admitted clock; then the plain scan)
        self._uf.append((t, m.du_mm, m.Fd_N))
        while self._uf and self._uf[0][0] < t - 1.0:
            self._uf.popleft()
        if len(self._uf) == 1:
            self._uf_ordered = True
        armed = m.Fd_N > s.cable_arm_N
        prev = self._last_meas
        new = prev is not None and m.cam_frame_id >= 0 and m.cam_frame_id != prev.cam_frame_id
        if not armed:
            self._cable.clear()
        elif new and math.isfinite(m.ts_mm) and math.isfinite(m.cam_time_s):
            c = m.cam_time_s
            near = _nearest(self._uf, c, self._uf_ordered)  # the period the frame saw
            self._cable.append((c, near[1] - m.ts_mm - s.cable_mm_per_N * near[2], near[2]))
        while self._cable and self._cable[0][0] < t - s.cable_window_s:
            self._cable.popleft()
        moved = 0.0
        if (
            len(self._cable) >= 10
            and self._cable[-1][0] - self._cable[0][0] > 0.5 * s.cable_window_s
            and abs(self._cable[-1][2] - self._cable[0][2]) < s.cable_dF_N
        ):
            # while F_d stays put (a compliance known only roughly then cancels)
            r = [x for _, x, _ in self._cable]
            moved = _plain_sum(r[-5:]) / 5 - _plain_sum(r[:5]) / 5
        self._set(
            t,
            "sensor_inconsistent",
            abs(moved) > s.cable_residual_mm,
            why("sensor_inconsistent", self, moved),
        )

    def _check_pull(self, t: float, m: Measurement, est: Estimate, pulls: bool) -> None:
        """A tissue that is held resists a pull: the jaws (x = d_l + t_s) pulled
        ``pull_slack_mm`` further within 1 s while F_p never rose above ``pull_slack_N`` means
        the tissue is not held (it slipped before the pull built up, which ``grasp_lost``
        cannot see) or a force sensor is wrong. (Measured on the hard bench: chicken's first
        pull from a pushed-in touch moves 1.5 mm in 1 s for +0.05 N, and a cut lets the pull
        follow 2 mm in 1 s at F_p ~ 0.2 N; neither is a lost grasp.) ``pulls`` is False
        while the controller moves without a tissue load (moving a cut-off piece out)."""
        s = self.settings
        x = m.dl_mm + est.ts_mm
        if not (pulls and math.isfinite(x) and math.isfinite(est.Fp_N)):
            self._pull.clear()
            return
        self._pull.append((t, x, est.Fp_N))
        while self._pull and self._pull[0][0] < t - 1.0 - 1e-9:
            self._pull.popleft()
        t0, x0, f0 = self._pull[0]
        dx, df = x - x0, est.Fp_N - f0
        # the tangent the tissue shows, for the force filter: remembered for ~10 s (a fast
        # move makes the estimate lag, and the tangent look small, just when it matters)
        self._k_obs *= math.exp(-self.T / 10.0)
        if dx > 0.2 and df > 0:
            self._k_obs = max(self._k_obs, min(df / dx, 5.0))
        fmax = max(f for _, _, f in self._pull) if dx > s.pull_slack_mm else INF
        self._set(
            t,
            "pull_without_force",
            fmax <= s.pull_slack_N,
            why("pull_without_force", self, dx, t - t0, fmax),
        )

    def _check_forces(self, t: float, est: Estimate) -> None:
        s = self.settings
        if not _forces_finite(est):
            return
        self._set(
            t,
            "Fg_over_limit",
            est.Fg_N > s.Fg_max_N,
            why("Fg_over_limit", self, est.Fg_N),
        )
        self._set(
            t,
            "Fp_over_limit",
            est.Fp_N > s.Fp_max_N,
            why("Fp_over_limit", self, est.Fp_N),
        )
        self._set(
            t,
            "spring_over_range",
            est.Fs_N > s.Fs_max_N,
            why("spring_over_range", self, est.Fs_N),
        )
        self._set(
            t,
            "spring_under_range",
            est.Fs_N < s.Fs_min_N,
            why("spring_under_range", self, est.Fs_N),
        )
        self._hist.append((t, est.Fp_N, est.dp_mm))
        while self._hist and self._hist[0][0] < t - 0.1 - 1e-9:
            self._hist.popleft()
        t0, fp0, dp0 = self._hist[0]
        unexplained = (est.Fp_N - fp0) - self.kt * (est.dp_mm - dp0)
        self._set(
            t,
            "force_jump",
            abs(unexplained) > s.jump_N and (est.Fp_N - fp0) > 0,
            lambda: text("force_jump", self, est.Fp_N - fp0, t - t0, self.kt * (est.dp_mm - dp0)),
        )
        # only a pull can be lost, and only as much of it as there was: a pull of at least
        # grasp_lost_N that collapses (a push into the tissue, the touch, or an estimate
        # swinging negative while the jaws close is not a lost grasp), and stays collapsed for
        # grasp_lost_s (measured on the hard bench: the observer's F_p dips by 0.26 N for
        # 20-30 ms at theta 10 while the backlash inverse works; the truth does not)
        collapsed = (
            fp0 > s.grasp_lost_N
            and fp0 - est.Fp_N > s.grasp_lost_N
            and est.Fp_N < 0.5 * fp0
            and est.dp_mm >= dp0 - 0.05
        )
        collapsed = collapsed and not self.letting_go  # an abort lets the tissue go
        if not collapsed:
            self._collapse_since = None
        elif self._collapse_since is None:
            self._collapse_since = t
        self._set(
            t,
            "grasp_lost",
            collapsed and t - self._collapse_since >= s.grasp_lost_s - 1e-9,
            lambda: text("grasp_lost", self, fp0, est.Fp_N, t - t0),
        )

    # --- command shaping: the reactions, the force filter, the guards ------------------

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
        plus its own rate (over its last five periods) times ``stop_lag_s`` (the drivers' lag
        and the estimate's camera latency). Each force's rate is bounded so that,
        decelerating after ``T + stop_lag_s``, it stops inside its limit. (At a limit a
        command raising that force is held to zero, whatever
        else it does: a pull while F_g sits at its limit waits for the grasp to ease.)"""
        s = self.settings
        if not (s.force_filter and _forces_finite(est)):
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


def _nearest(window, c: float, ordered: bool):
    """``min(window, key=lambda x: abs(x[0] - c))`` (the first of equals), by bisection
    where the window's times are in order (they are, from an admitted clock), else by the
    scan: a 1 s window at 1 kHz is a thousand entries, searched at every camera frame.

    In order, the computed distance |t - c| never rises towards c from the left (rounding
    is monotone), so the entries at the least distance left of c are the last ones before
    it: the first of them is found by a second bisection. (Different times can be at one
    distance once rounded: 0 and 2.6e-44 are both 1.0 from 1.0.)"""
    n = len(window)
    if n < 2 or not ordered or not math.isfinite(c):
        return min(window, key=lambda x: abs(x[0] - c))
    j = bisect.bisect_left(window, c, key=_time)
    if j == 0:
        return window[0]
    d_left = abs(window[j - 1][0] - c)
    if j < n and abs(window[j][0] - c) < d_left:
        return window[j]
    i = bisect.bisect_left(window, -d_left, 0, j, key=lambda x: -abs(x[0] - c))
    return window[i]


def _time(x) -> float:
    return x[0]


def _plain_sum(values) -> float:
    """Left to right in doubles, as the C twin adds (and as ``sum`` did before Python 3.12,
    whose ``sum`` of floats compensates its rounding)."""
    total = 0.0
    for v in values:
        total += v
    return total


def _forces_finite(est) -> bool:
    """Both forces numbers: what the force limits and the filter need, and (with ``healthy``)
    what makes an estimate valid."""
    return math.isfinite(est.Fg_N) and math.isfinite(est.Fp_N)


def _same_time(a: float, b: float) -> bool:
    """Equal capture times, two that are not numbers counting as equal (a tuple's ``==``
    said so only for the same NaN object)."""
    return a == b or (a != a and b != b)
