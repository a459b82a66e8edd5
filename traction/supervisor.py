"""The safety supervisor between the controller and the plant, for every controller and plant.

Each control period it checks the inputs (measurement, estimate, the controller's output and
compute time) and shapes the command. Every condition is an event in the run log when it
starts (with its cause and the reaction) and when it clears. Reactions, in priority order:

- **stop** (latched for the run): the controller raised ``latch_after`` times in a row, or the
  grasp was lost (F_p collapsed while pulling): a controller that keeps failing, or a tissue
  no longer held, needs the operator. The drivers decelerate to zero within the move limits.
- **release** (F_g above F_g_max, or the spring beyond its sensing range): open the jaws
  slowly (u2 = -release speed) with the pull held (u1 = 0): F_g and F_s are raised only by
  the cable, so slackening it lowers them directly, and slowly so the tissue is not dropped.
  (Holding still would keep the spring where it is: out of range for good.)
- **back off** (F_p above F_p_max): ease the pull (u1 = -back-off speed) with the grasp held
  (u2 = 0): moving the instrument towards the tissue lowers F_p without loosening the grip.
- **hold still** (the forces cannot be trusted or the controller failed): a NaN or
  out-of-range sensor value, a saturated gauge, a stale or frozen camera, camera frames out
  of order (an id below the last), a gauge stuck or
  noisy beyond ``gauge_noise_N``, no fresh sensor frame (stale data), a spring force below
  its sensing range, a sudden force jump, the controller raising or returning
  garbage, or ``overrun_latch`` deadline overruns in a row: decelerate to zero within the
  move limits and wait until the cause has been gone for ``clear_s``. Moving on bad data is
  the danger; standing still is safe for the tissue.
- otherwise the controller's command, **scaled** (both drivers by one factor, so the
  direction is kept) to the speed limits, with each driver's change limited to its move
  limit and a driver stopped before its travel end.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Callable
from typing import Any

from traction.estimation.paper import Estimate
from traction.io.interface import Command, Event, Flags, Measurement
from traction.settings import param, to_dict, validate

INF = math.inf


@dataclasses.dataclass(frozen=True)
class SupervisorSettings:
    """Limits and thresholds of the supervisor (drivers' limits: the bench's by default)."""

    enabled: bool = True
    v1_max_mm_s: float = param(25.0, lo=0.0, lo_open=True, unit="mm/s")
    v2_max_mm_s: float = param(5.0, lo=0.0, lo_open=True, unit="mm/s")
    a1_max_mm_s2: float = param(400.0, lo=0.0, lo_open=True, unit="mm/s^2")
    a2_max_mm_s2: float = param(400.0, lo=0.0, lo_open=True, unit="mm/s^2")
    dl_min_mm: float = param(-40.0, unit="mm")
    dl_max_mm: float = param(40.0, unit="mm")
    du_min_mm: float = param(-5.0, unit="mm")
    du_max_mm: float = param(15.0, unit="mm")
    Fg_max_N: float = param(1.0, lo=0.0, lo_open=True, unit="N", doc="tissue break")
    Fp_max_N: float = param(3.0, lo=0.0, lo_open=True, unit="N", doc="tissue split")
    Fs_min_N: float = param(-0.5, unit="N", doc="spring sensing range, with noise margin")
    Fs_max_N: float = param(5.25, unit="N", doc="0-5 N plus the 5 % allowed on every limit")
    gauge_range_N: float = param(20.0, lo=0.0, lo_open=True, unit="N")
    release_mm_s: float = param(0.5, lo=0.0, lo_open=True, unit="mm/s")
    backoff_mm_s: float = param(1.0, lo=0.0, lo_open=True, unit="mm/s")
    camera_stale_s: float = param(0.2, lo=0.0, lo_open=True, unit="s")
    camera_frozen_frames: int = param(10, lo=2, doc="new frames with one identical value")
    gauge_stuck_periods: int = param(10, lo=2, doc="identical gauge values while moving")
    gauge_noise_N: float = param(
        0.02, lo=0.0, lo_open=True, unit="N", doc="RMS of the gauge's second difference over 0.5 s"
    )
    camera_drop_frac: float = param(
        0.15, lo=0.0, hi=1.0, doc="camera frames missing over 1 s that are logged"
    )
    jump_N: float = param(
        0.5,
        lo=0.0,
        lo_open=True,
        unit="N",
        doc="F_p change in 0.1 s beyond what the motion explains",
    )
    grasp_lost_N: float = param(
        0.3, lo=0.0, lo_open=True, unit="N", doc="an F_p drop this large while pulling: grasp lost"
    )
    grasp_lost_s: float = param(
        0.05,
        lo=0.0,
        hi=0.09,
        unit="s",
        doc="the drop must last this long (a lost grasp does not come back; a noisy dip does)",
    )
    deadline_s: float = param(
        INF,
        lo=0.0,
        lo_open=True,
        allow_inf=True,
        unit="s",
        doc="compute budget per step; inf = not checked (sim clock)",
    )
    overrun_latch: int = param(3, lo=1, doc="overruns in a row that make it hold")
    latch_after: int = param(3, lo=1, doc="controller exceptions in a row that stop the run")
    clear_s: float = param(0.5, lo=0.0, unit="s", doc="a cause gone this long: resume")

    def __post_init__(self) -> None:
        validate(self)

    @staticmethod
    def from_hello(hello, **overrides: Any) -> SupervisorSettings:
        """A device's limits from its HELLO, each capped by the configured one.

        The configured limits are ``overrides`` where given, else the defaults. Speeds,
        accelerations and the gauge range: the smaller of the device's and the configured;
        travel: the intersection of the two ranges. A device can narrow a limit, never
        widen it. A limit that is not finite and positive, an empty travel range, or one that
        does not overlap the configured range raises ``ValueError`` naming the field."""
        base = SupervisorSettings(**overrides)
        out: dict[str, float] = {}
        for name in ("v1_max_mm_s", "v2_max_mm_s", "a1_max_mm_s2", "a2_max_mm_s2", "gauge_range_N"):
            v = float(getattr(hello, name))
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"device HELLO: {name} = {v!r} must be finite and > 0")
            out[name] = min(v, getattr(base, name))
        for d in ("dl", "du"):
            lo, hi = float(getattr(hello, f"{d}_min_mm")), float(getattr(hello, f"{d}_max_mm"))
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(
                    f"device HELLO: travel {d}_min_mm..{d}_max_mm = {lo!r}..{hi!r} must be "
                    "finite with min < max"
                )
            c_lo, c_hi = getattr(base, f"{d}_min_mm"), getattr(base, f"{d}_max_mm")
            lo, hi = max(lo, c_lo), min(hi, c_hi)
            if not lo < hi:
                raise ValueError(
                    f"device HELLO: travel {d}_min_mm..{d}_max_mm does not overlap the "
                    f"configured {c_lo}..{c_hi} mm"
                )
            out[f"{d}_min_mm"], out[f"{d}_max_mm"] = lo, hi
        return dataclasses.replace(base, **out)

    @staticmethod
    def from_plant(settings, **overrides: Any) -> SupervisorSettings:
        """The simulated plant's own drivers, spring range and gauge as the limits."""
        lo, up = settings.lower, settings.upper
        return SupervisorSettings(
            **{
                "v1_max_mm_s": lo.v_max_mm_s,
                "v2_max_mm_s": up.v_max_mm_s,
                "a1_max_mm_s2": min(lo.a_max_mm_s2, 1e9),
                "a2_max_mm_s2": min(up.a_max_mm_s2, 1e9),
                "dl_min_mm": lo.travel_min_mm,
                "dl_max_mm": lo.travel_max_mm,
                "du_min_mm": up.travel_min_mm,
                "du_max_mm": up.travel_max_mm,
                "gauge_range_N": settings.gauge.range_N,
                **overrides,
            }
        )


REACTIONS = {
    "stop": "stop: drivers to zero within the move limits, latched for the run",
    "release": "release: jaws opened slowly, pull held",
    "backoff": "back off: pull eased, grasp held",
    "hold": "hold still within the move limits until the cause is gone",
    "log": "logged only",
}

#: condition -> reaction
CONDITIONS = {
    "controller_repeated_errors": "stop",
    "grasp_lost": "stop",
    "Fg_over_limit": "release",
    "Fp_over_limit": "backoff",
    "sensor_invalid": "hold",
    "gauge_saturated": "hold",
    "camera_stale": "hold",
    "camera_frozen": "hold",
    "gauge_stuck": "hold",
    "gauge_noisy": "hold",
    "frames_lost": "hold",
    "spring_over_range": "release",
    "spring_under_range": "hold",
    "force_jump": "hold",
    "controller_error": "hold",
    "controller_garbage": "hold",
    "camera_out_of_order": "hold",
    "deadline_overruns": "hold",
    "controller_fallback": "log",
    "frame_gap": "log",
    "camera_degraded": "log",
    "deadline_overrun": "log",
    "speed_scaled": "log",
    "move_limited": "log",
    "travel_guard": "log",
}
PRIORITY = ("stop", "release", "backoff", "hold")
MODE_CODES = {"normal": 0, "hold": 1, "backoff": 2, "release": 3, "stop": 4}


class Supervisor:
    """See the module docstring. ``step`` returns the command to send."""

    def __init__(
        self,
        settings: SupervisorSettings | None = None,
        period_s: float = 0.01,
        ks_N_per_mm: float = 2.5,
        kt_N_per_mm: float = 0.25,
    ) -> None:
        self.settings = settings or SupervisorSettings()
        self.T = period_s
        self.ks, self.kt = ks_N_per_mm, kt_N_per_mm
        self.reset()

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
        self._gaps: deque[float] = deque()
        self._hist: deque[tuple[float, float, float]] = deque()  # (t, F_p, d_p)
        self._collapse_since: float | None = None  # since when F_p has looked collapsed

    def describe(self) -> dict[str, Any]:
        return {"supervisor": to_dict(self.settings)}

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
                reaction = CONDITIONS[name]
                self.events.append(
                    Event(
                        t,
                        "supervisor",
                        name,
                        f"{cause} -> {REACTIONS[reaction]}",
                        {"reaction": reaction, "cause": cause},
                    )
                )
                if reaction == "stop":
                    self.latched.add(name)
        elif name in self.active and name not in self.latched:
            # a logged-only condition is one episode while it recurs within a second
            if t - self.last_seen.get(name, t) >= (
                self.settings.clear_s if CONDITIONS[name] != "log" else 1.0
            ):
                since = self.active.pop(name)
                self.events.append(
                    Event(
                        t,
                        "supervisor",
                        f"{name}_cleared",
                        f"{name} cleared after {t - since:.3f} s",
                        {},
                    )
                )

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
            bool(bad or rng or not est.healthy),
            lambda: f"non-finite {bad}" if bad else f"out of range {rng}" if rng else est.problem,
        )
        sat = bool(m.flags & Flags.GAUGE_SATURATED) or (
            math.isfinite(m.Fd_N) and abs(m.Fd_N) >= s.gauge_range_N
        )
        self._set(
            t, "gauge_saturated", sat, lambda: f"gauge at {m.Fd_N:.3f} N (range {s.gauge_range_N})"
        )
        age = m.camera_age_s
        self._set(
            t,
            "camera_stale",
            math.isfinite(age) and age > s.camera_stale_s,
            lambda: f"newest camera frame {age:.3f} s old",
        )
        prev = self._last_meas
        backwards = False
        if prev is not None and m.cam_frame_id != prev.cam_frame_id:
            self._same_ts = self._same_ts + 1 if m.ts_mm == prev.ts_mm else 0
            backwards = bool(self._frames) and m.cam_frame_id < self._frames[-1][0]
            self._frames.append((m.cam_frame_id, t))
        self._set(
            t,
            "camera_out_of_order",
            backwards,
            lambda: f"camera frame {m.cam_frame_id} after frame {self._frames[-2][0]}",
        )
        while self._frames and self._frames[0][1] < t - 2.0:
            self._frames.popleft()
        if len(self._frames) >= 2:
            # missing ids over the window's id range (ids out of order count once each)
            ids = {f for f, _ in self._frames}
            span = max(ids) - min(ids) + 1
            frac = min(max(1.0 - len(ids) / span, 0.0), 1.0)
        else:
            frac = 0.0 if age <= s.camera_stale_s else 1.0
        self._set(
            t,
            "camera_degraded",
            frac > s.camera_drop_frac,
            lambda: f"{100 * frac:.0f} % of camera frames missing over 1 s",
        )
        self._set(
            t,
            "camera_frozen",
            self._same_ts >= s.camera_frozen_frames,
            lambda: f"{self._same_ts} new frames with t_s = {m.ts_mm}",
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
            lambda: f"gauge at {m.Fd_N} N for {self._same_fd} periods while the drivers move",
        )
        if math.isfinite(m.Fd_N):
            self._fd.append(m.Fd_N)
        # at least 30 readings: over 10 (8 second differences) a white gauge at half the limit
        # read above it once in a few thousand windows (a hypothesis test found one)
        if len(self._fd) >= 30:
            f = list(self._fd)
            d2 = [f[i + 1] - 2 * f[i] + f[i - 1] for i in range(1, len(f) - 1)]
            rms = math.sqrt(sum(x * x for x in d2) / len(d2) / 6.0)  # std of white noise
            self._set(
                t,
                "gauge_noisy",
                rms > s.gauge_noise_N,
                lambda: f"gauge noise {rms:.4f} N (limit {s.gauge_noise_N})",
            )
        gap = bool(m.flags & Flags.SEQ_GAP)
        stale = bool(m.flags & Flags.STALE)
        if gap:
            self._gaps.append(t)
        while self._gaps and self._gaps[0] < t - 1.0:
            self._gaps.popleft()
        self._set(
            t, "frame_gap", gap, lambda: f"sensor frames lost ({len(self._gaps)} gaps in 1 s)"
        )
        self._set(t, "frames_lost", stale, "no fresh sensor frame within the host's timeout")
        self._last_meas = m

    def _check_forces(self, t: float, est: Estimate) -> None:
        s = self.settings
        if not (math.isfinite(est.Fg_N) and math.isfinite(est.Fp_N)):
            return
        self._set(
            t,
            "Fg_over_limit",
            est.Fg_N > s.Fg_max_N,
            lambda: f"F_g {est.Fg_N:.3f} N > {s.Fg_max_N} N",
        )
        self._set(
            t,
            "Fp_over_limit",
            est.Fp_N > s.Fp_max_N,
            lambda: f"F_p {est.Fp_N:.3f} N > {s.Fp_max_N} N",
        )
        self._set(
            t,
            "spring_over_range",
            est.Fs_N > s.Fs_max_N,
            lambda: f"F_s {est.Fs_N:.3f} N above the sensing range ({s.Fs_max_N} N)",
        )
        self._set(
            t,
            "spring_under_range",
            est.Fs_N < s.Fs_min_N,
            lambda: f"F_s {est.Fs_N:.3f} N below the sensing range ({s.Fs_min_N} N)",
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
            lambda: (
                f"F_p rose {est.Fp_N - fp0:+.3f} N in {t - t0:.2f} s, the motion explains "
                f"{self.kt * (est.dp_mm - dp0):+.3f} N"
            ),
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
        if not collapsed:
            self._collapse_since = None
        elif self._collapse_since is None:
            self._collapse_since = t
        self._set(
            t,
            "grasp_lost",
            collapsed and t - self._collapse_since >= s.grasp_lost_s - 1e-9,
            lambda: f"F_p fell {fp0:.3f} -> {est.Fp_N:.3f} N in {t - t0:.2f} s while pulling",
        )

    # ---------------------------------------------------------------- the step
    def step(
        self,
        t: float,
        m: Measurement,
        est: Estimate,
        cmd: Command | BaseException | Any,
        compute_s: float = 0.0,
        controller_status: int = 0,
    ) -> Command:
        s = self.settings
        if not s.enabled:
            return cmd if isinstance(cmd, Command) else Command.hold()
        self._check_inputs(t, m, est)
        self._check_forces(t, est)
        if isinstance(cmd, BaseException):
            self._exc_run += 1
            self._set(t, "controller_error", True, lambda: f"{type(cmd).__name__}: {cmd}")
            self._set(
                t,
                "controller_repeated_errors",
                self._exc_run >= s.latch_after,
                lambda: f"{self._exc_run} controller exceptions in a row",
            )
            cmd = None
        else:
            self._exc_run = 0
            self._set(t, "controller_error", False)
            garbage = not isinstance(cmd, Command) or not cmd.is_finite()
            self._set(
                t, "controller_garbage", garbage, lambda: f"controller returned {cmd!r}"[:200]
            )
            if garbage:
                cmd = None
        self._set(
            t,
            "controller_fallback",
            controller_status != 0,
            lambda: f"controller status {controller_status} (its own fallback)",
        )
        over = compute_s > s.deadline_s
        self._overrun_run = self._overrun_run + 1 if over else 0
        self._set(t, "deadline_overrun", over, lambda: f"step took {compute_s * 1e3:.2f} ms")
        self._set(
            t,
            "deadline_overruns",
            self._overrun_run >= s.overrun_latch,
            lambda: f"{self._overrun_run} deadline overruns in a row",
        )
        reactions = {CONDITIONS[c] for c in self.active}
        self.mode = next((r for r in PRIORITY if r in reactions), "normal")
        if self.mode == "normal" and cmd is not None:
            u = self._shape(t, m, cmd)
        else:
            u = self._reaction(self.mode)
        self.u_prev = u
        return Command(u[0], u[1])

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

    def _reaction(self, mode: str) -> tuple[float, float]:
        s = self.settings
        if mode == "release":
            return self._toward((0.0, -s.release_mm_s))
        if mode == "backoff":
            return self._toward((-s.backoff_mm_s, 0.0))
        return self._toward((0.0, 0.0))

    def _shape(self, t: float, m: Measurement, cmd: Command) -> tuple[float, float]:
        s = self.settings
        u1, u2 = cmd.u1_mm_s, cmd.u2_mm_s
        scale = max(abs(u1) / s.v1_max_mm_s, abs(u2) / s.v2_max_mm_s, 1.0)
        self._set(
            t,
            "speed_scaled",
            scale > 1.0,
            lambda: f"command ({u1:.3f}, {u2:.3f}) mm/s scaled by 1/{scale:.3f}",
        )
        u1, u2 = u1 / scale, u2 / scale
        w1, w2 = self._toward((u1, u2))
        self._set(
            t,
            "move_limited",
            # a command on the limit may exceed it by rounding (1 ulp): not a limitation
            abs(w1 - u1) > 1e-9 or abs(w2 - u2) > 1e-9,
            lambda: (
                f"change of command limited to {s.a1_max_mm_s2 * self.T:.2f}, "
                f"{s.a2_max_mm_s2 * self.T:.2f} mm/s per period"
            ),
        )
        guard = []
        for i, (w, x, lo, hi) in enumerate(
            ((w1, m.dl_mm, s.dl_min_mm, s.dl_max_mm), (w2, m.du_mm, s.du_min_mm, s.du_max_mm))
        ):
            nxt = x + w * 2 * self.T
            if (nxt > hi and w > 0) or (nxt < lo and w < 0):
                guard.append(i)
        self._set(
            t, "travel_guard", bool(guard), lambda: f"driver(s) {guard} stopped at travel end"
        )
        if 0 in guard:
            w1 = self._toward((0.0, w2))[0]
        if 1 in guard:
            w2 = self._toward((w1, 0.0))[1]
        return w1, w2
