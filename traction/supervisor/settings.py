"""The supervisor's limits and thresholds (:class:`SupervisorSettings`, from a device's HELLO
or the simulated plant), and its conditions with their reactions."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from traction.contracts import FG_MAX_N, FP_MAX_N
from traction.deprecation import warn_deprecated
from traction.settings import SettingsError, param, validate

INF = math.inf


#: settings that no longer act, kept so that old files load (each said when set)
RETIRED = ("drift_rate_s", "drift_rate_jump", "drift_rate_floor_mm_s")

#: how far a limit or threshold may be loosened from its default before the supervisor is
#: called weakened (our choice: a tenfold margin is a different instrument or tissue, beyond
#: it a check no longer acts; a limit set to 1e300 switched the supervisor off unannounced)
WEAKEN_FACTOR = 10.0
#: the limits and thresholds whose larger value is the looser (the travel ends: the farther)
LOOSER_ABOVE = (
    "v1_max_mm_s v2_max_mm_s a1_max_mm_s2 a2_max_mm_s2 Fg_max_N Fp_max_N Fs_max_N gauge_range_N "
    "camera_stale_s camera_frozen_frames gauge_stuck_periods gauge_noise_N jump_N grasp_lost_N "
    "deadline_s overrun_latch latch_after time_jump_s command_tol_mm_s cable_residual_mm "
    "pull_slack_mm drift_creep_N drift_creep_back_N drift_creep_mm zero_budget_N"
).split()
LOOSER_FARTHER = "dl_min_mm dl_max_mm du_min_mm du_max_mm Fs_min_N".split()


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
    Fg_max_N: float = param(FG_MAX_N, lo=0.0, lo_open=True, unit="N", doc="tissue break")
    Fp_max_N: float = param(FP_MAX_N, lo=0.0, lo_open=True, unit="N", doc="tissue split")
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

    # the gauge's drift, watched from the tissue (traction.supervisor.drift, Python in both
    # engines); measured on the bench, chicken and beef (docs/safety.md)
    drift_settle_s: float = param(
        1.0, lo=0.0, unit="s", doc="F_p* steady this long before the creep is counted"
    )
    drift_settle_band_N: float = param(
        0.15, lo=0.0, lo_open=True, unit="N", doc="... and F_p this near it (an MPC's offset)"
    )
    drift_filter_s: float = param(
        0.25, lo=0.0, unit="s", doc="the low-pass of the jaws' position and F_p (an MPC's cycle)"
    )
    drift_creep_N: float = param(
        0.1,
        lo=0.0,
        lo_open=True,
        unit="N",
        doc="a tissue force a creep at a steady F_p* implies, unseen by the gauge: it drifts",
    )
    drift_creep_back_N: float = param(
        0.2, lo=0.0, lo_open=True, unit="N", doc="... the same, the jaws let back"
    )
    drift_creep_mm: float = param(
        1.0, lo=0.0, lo_open=True, unit="mm", doc="... or a creep on this far, whatever the tissue"
    )
    drift_k_min_N_per_mm: float = param(
        0.05, lo=0.0, lo_open=True, unit="N/mm", doc="the softest tissue's stiffness"
    )
    drift_k_max_N_per_mm: float = param(2.0, lo=0.0, lo_open=True, unit="N/mm")
    drift_seg_mm: float = param(
        0.5, lo=0.0, lo_open=True, unit="mm", doc="the new stretch of one secant in a steady ramp"
    )
    drift_soften: float = param(
        0.15,
        lo=0.0,
        lo_open=True,
        hi=1.0,
        doc="the secant below 1 - this times its highest in the ramp, two segments on end",
    )
    # RETIRED: the jaws' speed in a ramp, replaced by the secant above (it took a limit cycle
    # for a drift); accepted so that old files load, and said when set
    drift_rate_s: float = param(0.5, lo=0.0, unit="s", doc="retired: no effect")
    drift_rate_jump: float = param(1.3, lo=1.0, lo_open=True, doc="retired: no effect")
    drift_rate_floor_mm_s: float = param(0.2, lo=0.0, unit="mm/s", doc="retired: no effect")
    drift_ramp_arm_N: float = param(
        0.3, lo=0.0, unit="N", doc="F_p risen this much in a ramp before its speed is watched"
    )
    drift_grasp_Fg_N: float = param(
        0.05, lo=0.0, unit="N", doc="F_g above this: the jaws hold the tissue"
    )
    zero_budget_N: float = param(
        0.1, lo=0.0, lo_open=True, unit="N", doc="the gauge zero's error a run accepts"
    )
    zero_drift_N_per_s: float = param(
        0.0005, lo=0.0, unit="N/s", doc="a healthy gauge's drift (the calibration's bound)"
    )
    untared: str = "warn"  # a grasp with no tare or a zero past its budget: "warn" or "refuse"

    def __post_init__(self) -> None:
        validate(self)
        retired = [
            f"{f.name} = {getattr(self, f.name)!r}"
            for f in dataclasses.fields(self)
            if f.name in RETIRED and getattr(self, f.name) != f.default
        ]
        if retired:
            warn_deprecated(
                f"[supervisor] {', '.join(retired)}: retired, no effect (the drift monitor's "
                "ramp rule is now the tissue's secant: drift_seg_mm, drift_soften)"
            )
        if self.untared not in ("warn", "refuse"):
            raise SettingsError(
                f"SupervisorSettings.untared = {self.untared!r}: 'warn' or 'refuse'"
            )
        pairs = (("dl_min_mm", "dl_max_mm"), ("du_min_mm", "du_max_mm"), ("Fs_min_N", "Fs_max_N"))
        for lo, hi in pairs:
            if not getattr(self, lo) < getattr(self, hi):
                raise SettingsError(
                    f"SupervisorSettings.{lo} = {getattr(self, lo)} must be below "
                    f"{hi} = {getattr(self, hi)}"
                )

    def weakened(self) -> list[str]:
        """What these settings switch off or loosen beyond :data:`WEAKEN_FACTOR` times the
        default: each a phrase (empty: none). A run with any is announced (a banner, a
        ``supervisor_weakened`` event, ``meta.json``) and refused on a device."""
        base = SupervisorSettings()
        out = [] if self.force_filter else ["force_filter = false (the safety filter off)"]
        for name in LOOSER_ABOVE + LOOSER_FARTHER:
            v, d = getattr(self, name), getattr(base, name)
            if (
                (abs(v) > WEAKEN_FACTOR * abs(d))
                if name in LOOSER_FARTHER
                else v > WEAKEN_FACTOR * d
            ):
                out.append(f"{name} = {v:g} (default {d:g})")
        return out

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
    "operator_pause": "hold",  # the operator's (traction.operator.controls), not a fault
    "operator_abort": "release",
    "gauge_drift": "stop",  # the drift monitor's (traction.supervisor.drift)
    "zero_refused": "stop",
    "zero_untrusted": "log",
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
