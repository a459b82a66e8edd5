"""The paper's PID controller (Liu et al. 2024, eqs. 10-14), kept as the baseline.

Discretization (the paper gives none; these are ours, and settings):

- period T = the loop's control period (10 ms in the studies);
- integral: forward rectangle, I_k = I_{k-1} + T e_k;
- derivative on the error, as published, e' ~ (e_k - e_{k-1}) / T, passed through a
  first-order low-pass with time constant ``derivative_filter_s`` (0.5 s by default, chosen by
  the step calibration: F_p^e changes only at the camera's 30 Hz, and a raw difference of that
  held signal brakes the pull in spikes; 0 = the raw difference):
  D_k = a D_{k-1} + (1 - a)(e_k - e_{k-1}) / T with a = tf / (tf + T);
- no anti-windup and no output limit: the paper states none, and the plant clips (and logs)
  what the drivers cannot do.

Modes:

- Mode I (``grasp``): u2 = f(theta) PID1(e_g), gains [20, 1, 1]; the lower driver compensates
  the spring so the jaws stay put: u1 = -(t_s / d_u) u2, with t_s from the latest camera
  frame and d_u from the encoder (``Estimate.du_mm``, whatever the estimator). Guard: where
  |d_u| < ``du_guard_mm`` or d_u is not finite the ratio is the paper model's value 1
  (t_s = d_u); elsewhere it is kept within [0, 1].
- Mode II (``pull``): u1 = PID2(e_p), gains [10, 2, 5]; upper driver locked, u2 = 0.
- simultaneous (``joint``): Mode II on the lower driver and Mode I on the upper at the same
  time; with ``joint_compensation`` (default) the lower driver also carries Mode I's spring
  compensation, u1 = PID2(e_p) - (t_s/d_u) u2. ``grasp_compensation = False`` switches the
  compensation off everywhere (an ablation, not the paper's controller).

A loop that becomes active after a mode switch starts from zero integral and derivative state.
An unhealthy estimate (no camera frame, a NaN) makes the controller hold still and keeps its
state frozen.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from traction.contracts import PERIOD_S, Command, Estimate
from traction.control.base import Controller
from traction.control.modes import ModeSchedule, check_mode
from traction.model.geometry import gain_schedule
from traction.model.params import ModelParams
from traction.reference import Reference
from traction.settings import SettingsError, param, to_dict, validate


@dataclasses.dataclass(frozen=True)
class PIDSettings:
    """Gains (mm/s per N, per N s, per N/s) and discretization of the paper's PID."""

    kp1: float = param(20.0, lo=0.0)
    ki1: float = param(1.0, lo=0.0)
    kd1: float = param(1.0, lo=0.0)
    kp2: float = param(10.0, lo=0.0)
    ki2: float = param(2.0, lo=0.0)
    kd2: float = param(5.0, lo=0.0)
    period_s: float = param(PERIOD_S, lo=0.0, hi=1.0, lo_open=True, unit="s")
    derivative_filter_s: float = param(0.5, lo=0.0, hi=10.0, unit="s")
    du_guard_mm: float = param(0.05, lo=0.0, lo_open=True, unit="mm")
    gain_scheduling: bool = True
    grasp_compensation: bool = True
    joint_compensation: bool = True

    def __post_init__(self) -> None:
        validate(self)


class PID:
    """One discrete PID term set: ``step(e) -> u`` (see the module docstring)."""

    def __init__(self, kp: float, ki: float, kd: float, period_s: float, filter_s: float):
        if not period_s > 0:
            raise SettingsError(f"PID period_s = {period_s} must be > 0")
        self.kp, self.ki, self.kd, self.T = kp, ki, kd, period_s
        self.a = filter_s / (filter_s + period_s)
        self.reset()

    def reset(self) -> None:
        self.integral = 0.0
        self.derivative = 0.0
        self.e_prev: float | None = None
        self.terms = (0.0, 0.0, 0.0)
        self.last_increment = 0.0

    def unwind(self) -> None:
        """Take back the last step's integration (its command was not applied as asked)."""
        self.integral -= self.last_increment
        self.last_increment = 0.0

    def step(self, e: float) -> float:
        self.integral += self.T * e
        self.last_increment = self.T * e
        raw = 0.0 if self.e_prev is None else (e - self.e_prev) / self.T
        self.derivative = self.a * self.derivative + (1.0 - self.a) * raw
        self.e_prev = e
        self.terms = (self.kp * e, self.ki * self.integral, self.kd * self.derivative)
        return sum(self.terms)


class PaperPID(Controller):
    """Mode I / Mode II / simultaneous PID over a mode schedule (default: ``joint``)."""

    name = "pid"

    def __init__(
        self,
        params: ModelParams,
        settings: PIDSettings | None = None,
        schedule: ModeSchedule | None = None,
    ) -> None:
        self.params = params
        self.settings = s = settings or PIDSettings()
        self.schedule = schedule or ModeSchedule.constant("joint")
        self.f_theta = gain_schedule(params) if s.gain_scheduling else 1.0
        self.pid1 = PID(s.kp1, s.ki1, s.kd1, s.period_s, s.derivative_filter_s)
        self.pid2 = PID(s.kp2, s.ki2, s.kd2, s.period_s, s.derivative_filter_s)
        self.reset()

    def reset(self) -> None:
        self.pid1.reset()
        self.pid2.reset()
        self.mode: str | None = None
        self.ratio = 1.0

    def set_mode(self, mode: str) -> None:
        """Switch mode now; a loop that becomes active starts from a clean state."""
        mode = check_mode(mode)
        if mode == self.mode:
            return
        was = self.mode or ""
        if mode in ("grasp", "joint") and was not in ("grasp", "joint"):
            self.pid1.reset()
        if mode in ("pull", "joint") and was not in ("pull", "joint"):
            self.pid2.reset()
        self.mode = mode

    def compensation_ratio(self, est: Estimate) -> float:
        """t_s / d_u, guarded (see the module docstring). d_u is the encoder's
        (``est.du_mm``), not d_p - d_s: that equals d_u only under the paper's estimator
        (under the observer it is t_s, and the ratio would always be 1). A non-finite d_u
        gets the guard value 1."""
        du = est.du_mm
        if not math.isfinite(du) or abs(du) < self.settings.du_guard_mm:
            return 1.0
        return min(max(est.ts_mm / du, 0.0), 1.0)

    def __call__(self, t: float, est: Estimate, ref: Reference) -> Command:
        self.set_mode(self.schedule.at(t))
        if not est.healthy:
            return Command.hold()
        fg, fp = ref.at(t)
        u1 = u2 = 0.0
        if self.mode in ("grasp", "joint"):
            u2 = self.f_theta * self.pid1.step(fg - est.Fg_N)
            self.ratio = self.compensation_ratio(est)
            comp = self.settings.joint_compensation if self.mode == "joint" else True
            if comp and self.settings.grasp_compensation:
                u1 = -self.ratio * u2
        if self.mode in ("pull", "joint"):
            u1 += self.pid2.step(fp - est.Fp_N)
        return Command(u1, u2)

    def command_sent(self, cmd: Command, limited: bool) -> None:
        """Anti-windup by conditional integration: a period whose command the supervisor
        changed (scaled, filtered, held) does not integrate (a period it held without
        calling this controller integrated nothing to take back)."""
        if limited:
            self.pid1.unwind()
            self.pid2.unwind()
        self.pid1.last_increment = self.pid2.last_increment = 0.0

    def describe(self) -> dict[str, Any]:
        return {
            "controller": self.name,
            "settings": to_dict(self.settings),
            "schedule": self.schedule.describe(),
            "f_theta": self.f_theta,
        }
