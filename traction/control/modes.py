"""Operating modes shared by the PID and the MPC, and a time schedule of them.

- ``grasp``: control F_g with the upper driver, the lower driver keeping the jaws still;
- ``pull``: control F_p with the lower driver, the upper driver locked;
- ``joint``: both at once (the paper's simultaneous, decoupled traction).
"""

from __future__ import annotations

from collections.abc import Sequence

MODES = ("grasp", "pull", "joint")


def check_mode(mode: str) -> str:
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}; known: {list(MODES)}")
    return mode


class ModeSchedule:
    """Piecewise-constant modes: ``[(t_start_s, mode), ...]`` with the first at t = 0."""

    def __init__(self, entries: Sequence[tuple[float, str]]) -> None:
        if not entries or entries[0][0] != 0.0:
            raise ValueError("a mode schedule must start at t = 0")
        times = [t for t, _ in entries]
        if any(b <= a for a, b in zip(times, times[1:], strict=False)):
            raise ValueError(f"mode schedule times must increase: {times}")
        self.entries = [(float(t), check_mode(m)) for t, m in entries]

    def at(self, t: float) -> str:
        mode = self.entries[0][1]
        for start, m in self.entries:
            if t + 1e-12 >= start:
                mode = m
        return mode

    def describe(self) -> list[list]:
        return [[t, m] for t, m in self.entries]

    @staticmethod
    def constant(mode: str) -> ModeSchedule:
        return ModeSchedule([(0.0, mode)])
