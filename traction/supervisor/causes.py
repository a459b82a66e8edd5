"""The text of each supervisor condition's cause, from its numbers: one place for both
engines (the Python reference formats its values here; the compiled one the values its C
reports with the condition), so the events say the same whichever ran.

``text(name, sup, *values)``: ``sup`` is the supervisor (its settings, period and, for the
controller's and the estimate's conditions, the step's ``_why_ctx``: the garbage fields, the
estimate, the controller's output and status).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from traction.contracts import Event
from traction.supervisor.settings import CONDITIONS, REACTIONS

_FORMATS: dict[str, Callable[..., str]] = {
    "time_jump": lambda x, first, tl, t: (
        f"device time {t!r}"
        if first
        else f"device time jumped {tl:.3f} -> {t!r} s (more than {x.settings.time_jump_s} s)"
    ),
    "time_backwards": lambda x, tl, t: f"device time went back {tl:.3f} -> {t:.3f} s",
    "sequence_restart": lambda x, a, b: f"sensor sequence restarted {int(a)} -> {int(b)}",
    "sensor_invalid": lambda x, bad, rng: (
        f"not numbers {x._why_ctx['garbage']}"
        if x._why_ctx["garbage"]
        else f"non-finite {bad}"
        if bad
        else f"out of range {rng}"
        if rng
        else x._why_ctx["est"].problem or "the estimate's F_g or F_p is not a number"
    ),
    "gauge_saturated": lambda x, Fd: f"gauge at {Fd:.3f} N (range {x.settings.gauge_range_N})",
    "camera_stale": lambda x, age: f"newest camera frame {age:.3f} s old",
    "camera_out_of_order": lambda x, f, before: f"camera frame {int(f)} after frame {int(before)}",
    "camera_degraded": lambda x, frac: f"{100 * frac:.0f} % of camera frames missing over 1 s",
    "gauge_stuck": lambda x, Fd, n: f"gauge at {Fd} N for {int(n)} periods while the drivers move",
    "gauge_noisy": lambda x, rms: f"gauge noise {rms:.4f} N (limit {x.settings.gauge_noise_N})",
    "camera_frozen": lambda x, same, n, ts, f: (
        f"{int(n)} new frames with t_s = {ts}"
        if same
        else f"camera frame {int(f)}: its id and capture time do not advance together"
    ),
    "command_mismatch": lambda x, a1, a2, s1, s2: (
        f"drivers execute ({a1:.3f}, {a2:.3f}) mm/s, this host sent ({s1:.3f}, {s2:.3f})"
    ),
    "travel_end": lambda x, at: f"{' and '.join(at)} driver at its travel end",
    "sensor_inconsistent": lambda x, moved: (
        f"d_u - t_s - c F_d moved {moved:+.3f} mm in {x.settings.cable_window_s} s with the "
        "jaws closed: the camera, the upper encoder or the gauge is wrong"
    ),
    "frame_gap": lambda x, n: f"sensor frames lost ({int(n)} gaps in 1 s)",
    "frames_lost": lambda x: "no fresh sensor frame within the host's timeout",
    "Fg_over_limit": lambda x, F: f"F_g {F:.3f} N > {x.settings.Fg_max_N} N",
    "Fp_over_limit": lambda x, F: f"F_p {F:.3f} N > {x.settings.Fp_max_N} N",
    "spring_over_range": lambda x, F: (
        f"F_s {F:.3f} N above the sensing range ({x.settings.Fs_max_N} N)"
    ),
    "spring_under_range": lambda x, F: (
        f"F_s {F:.3f} N below the sensing range ({x.settings.Fs_min_N} N)"
    ),
    "force_jump": lambda x, dF, dt, explained: (
        f"F_p rose {dF:+.3f} N in {dt:.2f} s, the motion explains {explained:+.3f} N"
    ),
    "grasp_lost": lambda x, fp0, Fp, dt: (
        f"F_p fell {fp0:.3f} -> {Fp:.3f} N in {dt:.2f} s while pulling"
    ),
    "pull_without_force": lambda x, dx, dt, fmax: (
        f"pulled {dx:.2f} mm in {dt:.2f} s with F_p at most {fmax:.3f} N: the tissue is not "
        "held (slipped) or a force sensor is wrong"
    ),
    "controller_error": lambda x: f"{type(x._why_ctx['cmd']).__name__}: {x._why_ctx['cmd']}",
    "controller_repeated_errors": lambda x, n: f"{int(n)} controller exceptions in a row",
    "controller_garbage": lambda x: f"controller returned {x._why_ctx['cmd']!r}"[:200],
    "controller_fallback": lambda x: f"controller status {x._why_ctx['status']} (its own fallback)",
    "deadline_overrun": lambda x, c: f"step took {c * 1e3:.2f} ms",
    "deadline_overruns": lambda x, n: f"{int(n)} deadline overruns in a row",
    "speed_scaled": lambda x, u1, u2, scale: (
        f"command ({u1:.3f}, {u2:.3f}) mm/s scaled by 1/{scale:.3f}"
    ),
    "force_bound": lambda x, u1, u2, v1, v2: (
        f"command ({u1:.3f}, {u2:.3f}) mm/s filtered to ({v1:.3f}, {v2:.3f}): the forces at a "
        "stop would pass the limits"
    ),
    "move_limited": lambda x: (
        f"change of command limited to {x.settings.a1_max_mm_s2 * x.T:.2f}, "
        f"{x.settings.a2_max_mm_s2 * x.T:.2f} mm/s per period"
    ),
    "travel_guard": lambda x, guard: f"driver(s) {guard} stopped at travel end",
}


def text(name: str, sup: Any, *values: Any) -> str:
    """The cause of condition ``name`` from its values (see the module docstring)."""
    return _FORMATS[name](sup, *values)


def why(name: str, sup: Any, *values: Any) -> Callable[[], str]:
    """:func:`text`, deferred: the 1 kHz loop formats nothing until a condition starts."""
    return lambda: _FORMATS[name](sup, *values)


#: the conditions whose cause has a text of its own (the operator's requests bring theirs)
FORMATTED = frozenset(_FORMATS)


def started(t: float, name: str, cause: str) -> Event:
    """The event of condition ``name`` starting at ``t`` (its cause and reaction)."""
    reaction = CONDITIONS[name]
    return Event(
        t,
        "supervisor",
        name,
        f"{cause} -> {REACTIONS[reaction]}",
        {"reaction": reaction, "cause": cause},
    )


def cleared(t: float, name: str, since: float) -> Event:
    """The event of condition ``name``, on since ``since``, clearing at ``t``."""
    return Event(t, "supervisor", f"{name}_cleared", f"{name} cleared after {t - since:.3f} s", {})
