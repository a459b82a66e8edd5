"""The safety supervisor between the controller and the plant, for every controller and plant.

Each control period it checks the inputs (measurement, estimate, the controller's output and
compute time) and shapes the command. Every condition is an event in the run log when it
starts (with its cause and the reaction) and when it clears. Reactions, in priority order:

- **stop** (latched for the run): the controller raised ``latch_after`` times in a row; the
  grasp was lost (F_p collapsed while pulling, or a pull met no force); the sensors disagree
  (the cable relation between camera, upper encoder and gauge moved); the device's clock or
  sequence went backwards (it restarted); the drivers execute a command this host did not
  send; a driver is at its travel end. These need the operator. The drivers decelerate to
  zero within the move limits.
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
  direction is kept) to the speed limits, then by the **force filter** (so the forces
  predicted at the drivers' stop stay inside the limits), with each driver's change limited
  to its move limit and a driver stopped before its travel end. Every reaction obeys the same
  speed, move and travel limits.

A measurement whose device time is implausible (more than ``time_jump_s`` ahead) is refused
by :meth:`Supervisor.admit` before the estimator or the controller sees it (a hold).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections import deque
from collections.abc import Callable
from typing import Any

from traction.estimation.paper import Estimate
from traction.io.interface import Command, Event, Flags, Measurement, as_real
from traction.settings import SettingsError, param, to_dict, validate

INF = math.inf
#: what the loop passes as the controller's command for a measurement the supervisor refused
NOT_ADMITTED = object()

_MEAS_REALS = (
    "time_s",
    "Fd_N",
    "ts_mm",
    "cam_time_s",
    "dl_mm",
    "du_mm",
    "Fg_ref_N",
    "Fp_ref_N",
    "u1_applied_mm_s",
    "u2_applied_mm_s",
)
_MEAS_WHOLE = {"seq": 0, "cam_frame_id": -1, "flags": 0}
_EST_REALS = (
    "time_s",
    "Fg_N",
    "Fp_N",
    "Fs_N",
    "Fd_N",
    "dp_mm",
    "ds_mm",
    "ts_mm",
    "kt_N_per_mm",
    "ct_N_s_per_mm",
    "camera_age_s",
    "du_mm",
)


def _whole(v: Any) -> int | None:
    if isinstance(v, bool):
        return None
    if isinstance(v, numbers.Integral):
        return int(v)
    f = as_real(v)
    return int(f) if f is not None and math.isfinite(f) and f == int(f) else None


def _reals(obj: Any, names: tuple[str, ...], bad: list[str], prefix: str = "") -> dict:
    """The fields ``names`` of ``obj`` that are not plain floats, as floats (NaN where not
    a number at all; those are added to ``bad``)."""
    fix: dict[str, float] = {}
    for name in names:
        v = getattr(obj, name)
        if type(v) is not float:
            f = as_real(v)
            if f is None:
                bad.append(prefix + name)
            fix[name] = math.nan if f is None else f
    return fix


def sanitize_measurement(m: Measurement) -> tuple[Measurement, list[str]]:
    """A copy whose numeric fields are plain floats and ints, whatever a plant put there: a
    field that is not a number becomes NaN (an int field its neutral value) and is named in
    the list returned."""
    bad: list[str] = []
    fix: dict[str, Any] = _reals(m, _MEAS_REALS, bad)
    for name, neutral in _MEAS_WHOLE.items():
        v = getattr(m, name)
        if type(v) is not int:
            w = _whole(v)
            if w is None:
                bad.append(name)
            fix[name] = neutral if w is None else w
    return (dataclasses.replace(m, **fix) if fix else m), bad


def sanitize_estimate(est: Estimate) -> tuple[Estimate, list[str]]:
    """As :func:`sanitize_measurement`, for an estimate (a ``healthy`` that is not a bool is
    False)."""
    bad: list[str] = []
    fix: dict[str, Any] = _reals(est, _EST_REALS, bad, "estimate.")
    if not isinstance(est.healthy, bool):
        bad.append("estimate.healthy")
        fix["healthy"] = False
    return (dataclasses.replace(est, **fix) if fix else est), bad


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
    time_jump_s: float = param(
        0.5, lo=0.0, lo_open=True, unit="s", doc="a frame this far ahead of the last: implausible"
    )
    command_tol_mm_s: float = param(
        0.05,
        lo=0.0,
        unit="mm/s",
        doc="applied velocity this far from every recent command: someone else drives",
    )
    command_window_s: float = param(
        0.1, lo=0.0, unit="s", doc="commands this recent (and the one before) may be executing"
    )
    travel_margin_mm: float = param(0.05, lo=0.0, unit="mm", doc="this near a travel end: stop")
    cable_mm_per_N: float = param(
        0.025, lo=0.0, unit="mm/N", doc="the cable's compliance, upper driver to spring (nominal)"
    )
    # 0.06 stopped a nominal chicken resection (0.061 mm over a cut: the scissors' bite
    # closes the jaws 0.03 mm and the grasp loop follows); a camera drifting 0.1 mm/s moves
    # it 0.2 mm in the window
    cable_residual_mm: float = param(
        0.1,
        lo=0.0,
        lo_open=True,
        unit="mm",
        doc="d_u - t_s - c F_d changing this much in cable_window_s: the sensors disagree",
    )
    cable_window_s: float = param(2.0, lo=0.2, hi=10.0, unit="s")
    cable_dF_N: float = param(
        1.0, lo=0.0, lo_open=True, unit="N", doc="... while F_d changed less than this"
    )
    cable_arm_N: float = param(
        0.1, lo=0.0, unit="N", doc="the cable check runs while F_d stays above this (jaws closed)"
    )
    pull_slack_mm: float = param(
        3.0,
        lo=0.0,
        lo_open=True,
        unit="mm",
        doc="pulled this far in 1 s with F_p never above pull_slack_N: the tissue is not held",
    )
    pull_slack_N: float = param(0.1, lo=0.0, unit="N")
    force_filter: bool = True
    stiffening_per_mm: float = param(
        0.5,
        lo=0.0,
        unit="1/mm",
        doc="the fastest a tissue's tangent stiffens per mm pulled (exponential law's b)",
    )
    filter_margin: float = param(
        0.03, lo=0.0, hi=0.5, doc="the filter keeps the predicted forces this fraction inside"
    )
    stop_lag_s: float = param(
        0.1,
        lo=0.0,
        unit="s",
        doc="before a deceleration shows: the drivers' lag and the estimate's (camera) latency",
    )

    def __post_init__(self) -> None:
        validate(self)
        pairs = (("dl_min_mm", "dl_max_mm"), ("du_min_mm", "du_max_mm"), ("Fs_min_N", "Fs_max_N"))
        for lo, hi in pairs:
            if not getattr(self, lo) < getattr(self, hi):
                raise SettingsError(
                    f"SupervisorSettings.{lo} = {getattr(self, lo)} must be below "
                    f"{hi} = {getattr(self, hi)}"
                )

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
                "cable_mm_per_N": _cable_compliance(settings),
                **overrides,
            }
        )


def _cable_compliance(settings) -> float:
    """The simulated instrument's cable compliance between the upper driver and the spring
    (what a calibration of the real one measures): mm/N."""
    d = settings.departures
    c = 1.0 / d.cable_k_N_per_mm if d.series_compliance else 0.0
    if d.sheath_friction:
        c += 1.0 / d.sheath_k_N_per_mm
    return c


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
    "pull_without_force": "stop",
    "sensor_inconsistent": "stop",
    "time_backwards": "stop",
    "sequence_restart": "stop",
    "command_mismatch": "stop",
    "travel_end": "stop",
    "time_jump": "hold",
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
    "force_bound": "log",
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
        self._t_last: float | None = None  # the last admitted measurement's time and seq
        self._seq_last: int | None = None
        self._ahead: list[float] = []  # times of consecutive frames ahead of the clock
        # recent commands (time, u1, u2), the resting state first: a device reports the
        # command it executes with the link's latency
        self._sent: deque[tuple[float, float, float]] = deque([(-INF, 0.0, 0.0)])
        self._cam_key: tuple[int, float] | None = None  # (frame id, capture time)
        self._cam_odd = 0  # frames whose capture time moved without the id, or the reverse
        self._uf: deque[tuple[float, float, float]] = deque()  # (t, d_u, F_d) for the cable
        self._cable: deque[tuple[float, float, float]] = deque()  # (capture time, r, F_d)
        self._pull: deque[tuple[float, float, float]] = deque()  # (t, x, F_p)
        self._k_obs = 0.0  # observed tangent stiffness dF_p/dx while pulling
        self.limited = False  # the last command was overridden (see step)
        self._garbage: list[str] = []
        self._admitted: tuple[Measurement, Measurement, list[str]] | None = None
        self._overrode = False
        self.t_admitted = 0.0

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
            self._set(t if ok_t else 0.0, "time_jump", not ok, lambda: f"device time {t!r}")
            return ok
        tl = self._t_last
        now = t if ok_t else tl
        te = tl + self.T  # events at the host's best guess of the time
        back = ok_t and t < tl - 1e-9
        restart = m.seq < self._seq_last
        self._set(
            te, "time_backwards", back, lambda: f"device time went back {tl:.3f} -> {t:.3f} s"
        )
        self._set(
            te,
            "sequence_restart",
            restart,
            lambda: f"sensor sequence restarted {self._seq_last} -> {m.seq}",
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
            lambda: f"device time jumped {tl:.3f} -> {t!r} s (more than {s.time_jump_s} s)",
        )
        if jump or back or restart:
            return False
        self._t_last, self._seq_last = float(now), m.seq
        return True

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
            bool(bad or rng or self._garbage or not est.healthy),
            lambda: (
                f"not numbers {self._garbage}"
                if self._garbage
                else f"non-finite {bad}"
                if bad
                else f"out of range {rng}"
                if rng
                else est.problem
            ),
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
        # a frame's id and capture time advance together: a capture time that moves with
        # the id kept (a camera repeating one frame's content with fresh stamps) or an id
        # that moves with the time kept is not a camera working
        key = (m.cam_frame_id, m.cam_time_s)
        if self._cam_key is not None and m.cam_frame_id >= 0 and key != self._cam_key:
            odd = (key[0] == self._cam_key[0]) != (key[1] == self._cam_key[1])
            self._cam_odd = self._cam_odd + 1 if odd else 0
        self._cam_key = key
        self._set(
            t,
            "camera_frozen",
            self._same_ts >= s.camera_frozen_frames or self._cam_odd >= 3,
            lambda: (
                f"{self._same_ts} new frames with t_s = {m.ts_mm}"
                if self._same_ts >= s.camera_frozen_frames
                else f"camera frame {m.cam_frame_id}: its id and capture time do not advance "
                "together"
            ),
        )
        self._check_applied(t, m)
        self._check_travel(t, m)
        self._check_cable(t, m)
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

    _NOT_OWN = (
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
            lambda: (
                f"drivers execute ({m.u1_applied_mm_s:.3f}, {m.u2_applied_mm_s:.3f}) mm/s, "
                f"this host sent ({self._sent[-1][1]:.3f}, {self._sent[-1][2]:.3f})"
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
        self._set(t, "travel_end", bool(at), lambda: f"{' and '.join(at)} driver at its travel end")

    def _check_cable(self, t: float, m: Measurement) -> None:
        """Camera, upper encoder and gauge against each other: the cable between the upper
        driver and the spring stretches with F_d, so r = d_u - t_s - c F_d (at each frame's
        capture time) stays put while the jaws are closed. A camera or encoder drifting, or
        a gauge drifting fast, moves it; the check runs while F_d has stayed above
        ``cable_arm_N`` over the window (an opening or closing jaw moves r by its travel)."""
        s = self.settings
        if not (math.isfinite(m.du_mm) and math.isfinite(m.Fd_N)):
            return
        self._uf.append((t, m.du_mm, m.Fd_N))
        while self._uf and self._uf[0][0] < t - 1.0:
            self._uf.popleft()
        armed = m.Fd_N > s.cable_arm_N
        prev = self._last_meas
        new = prev is not None and m.cam_frame_id >= 0 and m.cam_frame_id != prev.cam_frame_id
        if not armed:
            self._cable.clear()
        elif new and math.isfinite(m.ts_mm) and math.isfinite(m.cam_time_s):
            c = m.cam_time_s
            near = min(self._uf, key=lambda x: abs(x[0] - c))  # the period the frame saw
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
            moved = sum(r[-5:]) / 5 - sum(r[:5]) / 5
        self._set(
            t,
            "sensor_inconsistent",
            abs(moved) > s.cable_residual_mm,
            lambda: (
                f"d_u - t_s - c F_d moved {moved:+.3f} mm in {s.cable_window_s} s with the jaws "
                "closed: the camera, the upper encoder or the gauge is wrong"
            ),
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
            lambda: (
                f"pulled {dx:.2f} mm in {t - t0:.2f} s with F_p at most {fmax:.3f} N: the "
                "tissue is not held (slipped) or a force sensor is wrong"
            ),
        )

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
        if self._admitted is not None and self._admitted[0] is m:
            m, bad_m = self._admitted[1], self._admitted[2]  # admit() sanitized it
        else:
            m, bad_m = sanitize_measurement(m)
        self._admitted = None
        est, bad_e = sanitize_estimate(est)
        self._garbage = bad_m + bad_e
        t = as_real(t)
        t = t if t is not None and math.isfinite(t) else m.time_s
        if not math.isfinite(t):
            t = self.t_admitted
        self.t_admitted = t
        self._check_inputs(t, m, est)
        self._check_forces(t, est)
        self._check_pull(t, m, est, pulls_tissue)
        if cmd is NOT_ADMITTED:
            cmd = None
        elif isinstance(cmd, BaseException):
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
            controller_status not in (0, 3),  # 3: the MPC's own answer, re-solved (not a fallback)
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
            u = self._shape(t, m, est, cmd)
            self.limited = self._overrode
        else:
            u = self._reaction(t, m, self.mode)
            self.limited = True
        self.u_prev = u
        self._sent.append((t, u[0], u[1]))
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
        return a * (-lag + math.sqrt(lag * lag + 2.0 * d / a))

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
            norm = math.hypot(*n)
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
            lambda: (
                f"command ({u1:.3f}, {u2:.3f}) mm/s filtered to ({v[0]:.3f}, {v[1]:.3f}): "
                "the forces at a stop would pass the limits"
            ),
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
        self._set(
            t, "travel_guard", bool(guard), lambda: f"driver(s) {guard} stopped at travel end"
        )
        if 0 in guard:
            w1 = self._toward((0.0, w2))[0]
        if 1 in guard:
            w2 = self._toward((w1, 0.0))[1]
        return w1, w2

    def _shape(self, t: float, m: Measurement, est: Estimate, cmd: Command) -> tuple[float, float]:
        s = self.settings
        u1, u2 = cmd.u1_mm_s, cmd.u2_mm_s
        scale = max(abs(u1) / s.v1_max_mm_s, abs(u2) / s.v2_max_mm_s, 1.0)
        self._set(
            t,
            "speed_scaled",
            scale > 1.0,
            lambda: f"command ({u1:.3f}, {u2:.3f}) mm/s scaled by 1/{scale:.3f}",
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
            lambda: (
                f"change of command limited to {s.a1_max_mm_s2 * self.T:.2f}, "
                f"{s.a2_max_mm_s2 * self.T:.2f} mm/s per period"
            ),
        )
        g1, g2 = self._guard(t, m, w1, w2)
        self._overrode = overrode or (g1, g2) != (w1, w2)
        return g1, g2
