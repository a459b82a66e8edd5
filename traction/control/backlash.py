"""Backlash inverse: a controller wrapper that crosses the drivers' dead band on a reversal.

A lead-screw driver's output follows its motor through a play of width b (the hard bench's
``departures.backlash``; a datasheet figure on real drivers): after a reversal the motor
travels b before the output moves. The classic remedy (Tao and Kokotovic, *Adaptive Control
of Systems with Actuator and Sensor Nonlinearities*, 1996, ch. 5) is an inverse that makes the
motor cross the band at once. Here, per driver:

- the output is reconstructed from the encoder (the motor's position m, the estimate's
  ``ds_mm`` = d_l and ``du_mm`` = d_u) through the same play: y = clip(y, m - b/2, m + b/2);
- when the inner controller asks for a velocity v with |v| > ``v_min``, the motor is the gap
  g = (y + sign(v) b/2) - m behind where it must be to move the output, and the command is
  v + g / T, kept within the driver's speed limit and within its move limit of the last
  command (so the gap may take a few periods to close).

The inner controller (the MPC) plans for a driver without play; the wrapper leaves a command
alone when the band is already crossed, so with b = 0 it is the identity.
"""

from __future__ import annotations

import math
from typing import Any

from traction.contracts import Command, Estimate, _finite_real
from traction.control.base import Controller, Wrapper
from traction.reference import Reference


class BacklashInverse(Wrapper):
    """See the module docstring. ``backlash_mm``, ``u_max``, ``du_max`` are per driver
    (lower, upper), in mm, mm/s and mm/s per period."""

    def __init__(
        self,
        inner: Controller,
        backlash_mm: tuple[float, float],
        period_s: float,
        u_max: tuple[float, float],
        du_max: tuple[float, float],
        v_min_mm_s: float = 0.02,
    ) -> None:
        super().__init__(inner)
        if not all(math.isfinite(b) and b >= 0 for b in backlash_mm):
            raise ValueError(f"backlash {backlash_mm!r} mm must be finite and >= 0")
        if not period_s > 0:
            raise ValueError(f"period_s = {period_s!r} must be > 0")
        self.b = tuple(float(b) for b in backlash_mm)
        self.T = float(period_s)
        self.u_max = tuple(float(u) for u in u_max)
        self.du_max = tuple(float(d) for d in du_max)
        self.v_min = v_min_mm_s
        self.reset()

    def reset(self) -> None:
        super().reset()
        self.y: list[float | None] = [None, None]  # reconstructed outputs
        self.last = [0.0, 0.0]
        self.gap = [0.0, 0.0]

    #: the wrapper's own state; every other attribute is the inner controller's, read and
    #: written through (the resection sets the MPC's dp_origins through whatever wraps it)
    _OWN = frozenset(("inner", "name", "b", "T", "u_max", "du_max", "v_min", "y", "last", "gap"))

    def __getattr__(self, name: str) -> Any:  # the inner controller's attributes (last_qp...)
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    def __setattr__(self, name: str, value: Any) -> None:
        if name in self._OWN:
            object.__setattr__(self, name, value)
        else:
            setattr(self.inner, name, value)

    def __call__(self, t: float, est: Estimate, ref: Reference) -> Command:
        cmd = self.inner(t, est, ref)
        motors = (est.ds_mm, est.du_mm)
        v = [cmd.u1_mm_s, cmd.u2_mm_s]
        if not all(map(_finite_real, (*v, *motors))):
            # garbage, NaN or no encoder: the supervisor's to judge, untouched; the output
            # reconstruction restarts from the next good encoder reading
            self.y = [None, None]
            self.last = [float(x) if _finite_real(x) else 0.0 for x in v]
            return cmd
        out = []
        for i in range(2):
            m, b, vi = float(motors[i]), self.b[i], float(v[i])
            y = m if self.y[i] is None else self.y[i]
            y = min(max(y, m - 0.5 * b), m + 0.5 * b)
            self.y[i] = y
            self.gap[i] = 0.0
            if b > 0:
                if abs(vi) > self.v_min:
                    g = y + math.copysign(0.5 * b, vi) - m  # motor travel before the output
                    self.gap[i] = g
                    vi = vi + g / self.T
                # every command of a compensated driver keeps its move and speed limits,
                # measured from the last command sent (not the inner controller's)
                du, um = self.du_max[i], self.u_max[i]
                vi = min(max(vi, self.last[i] - du), self.last[i] + du)
                vi = min(max(vi, -um), um)
            out.append(vi)
        self.last = out
        return Command(out[0], out[1], seq=cmd.seq)

    def command_sent(self, cmd: Command, limited: bool) -> None:
        if limited and _finite_real(cmd.u1_mm_s) and _finite_real(cmd.u2_mm_s):
            self.last = [float(cmd.u1_mm_s), float(cmd.u2_mm_s)]  # move limits from what was sent
        self.inner.command_sent(cmd, limited)

    def describe(self) -> dict[str, Any]:
        d = dict(self.inner.describe())
        d["backlash_inverse_mm"] = list(self.b)
        return d
