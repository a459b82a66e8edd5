"""The operators Algorithm 1 asks: :class:`SimulatedOperator` (the surgeon in simulation,
from the plant's truth) and :class:`TerminalOperator` (a person at the terminal)."""

from __future__ import annotations

import select
import sys

from traction.resection.machine import Resection


class SimulatedOperator:
    """The surgeon in simulation: starts a cut ``reaction_s`` after the hold begins, reports
    it when the plant's cut ends, and judges 'cut off' from the plant's truth."""

    def __init__(self, plant, reaction_s: float = 0.8) -> None:
        self.plant, self.reaction_s = plant, reaction_s
        self._started = False

    def cut(self, t: float, machine: Resection) -> bool:
        if not self._started and self.plant.cut_off:
            return True  # nothing left to cut: the surgeon says so at once
        if not self._started:
            if t - machine.state_since >= self.reaction_s and not self.plant.cut_off:
                self.plant.begin_cut()
                self._started = True
            return False
        if self.plant.cutting:
            return False
        self._started = False
        return True

    def is_cut_off(self, t: float, machine: Resection) -> bool | None:
        return bool(self.plant.cut_off)


class TerminalOperator:
    """A person at the terminal: Enter after each cut; y/n at the check. Polls stdin without
    blocking, so the loop keeps its period while waiting."""

    def __init__(self, stream=None, out=None) -> None:
        self.stream = stream or sys.stdin
        self.out = out or sys.stderr
        self._prompted: str | None = None

    def _line(self) -> str | None:
        ready, _, _ = select.select([self.stream], [], [], 0.0)
        return self.stream.readline().strip().lower() if ready else None

    def _prompt(self, key: str, text: str) -> None:
        if self._prompted != key:
            print(text, file=self.out, flush=True)
            self._prompted = key

    def cut(self, t: float, machine: Resection) -> bool:
        self._prompt(f"cut{machine.cuts}", f"[t={t:.1f} s] holding: cut, then press Enter")
        if self._line() is None:
            return False
        self._prompted = None
        return True

    def is_cut_off(self, t: float, machine: Resection) -> bool | None:
        self._prompt(f"check{machine.cuts}", f"[t={t:.1f} s] F_p below cutoff: cut off? [y/n]")
        ans = self._line()
        if ans is None:
            return None
        self._prompted = None
        return ans.startswith("y")
