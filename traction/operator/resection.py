"""The operators Algorithm 1 asks: :class:`SimulatedOperator` (the surgeon in simulation,
from the plant's truth) and :class:`TerminalOperator` (a person at the terminal). Each is a
:class:`traction.resection.Operator`; ``machine`` is the asking
:class:`traction.resection.Resection` (the operator side needs no import of it)."""

from __future__ import annotations

import select
import sys
from typing import Any

from traction.operator.terminal import StatusLine


class SimulatedOperator:
    """The surgeon in simulation: starts a cut ``reaction_s`` after the hold begins, reports
    it when the plant's cut ends, and judges 'cut off' from the plant's truth."""

    def __init__(self, plant, reaction_s: float = 0.8) -> None:
        self.plant, self.reaction_s = plant, reaction_s
        self._started = False

    def cut(self, t: float, machine: Any) -> bool:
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

    def is_cut_off(self, t: float, machine: Any) -> bool | None:
        return bool(self.plant.cut_off)


class TerminalOperator:
    """A person at the terminal. Standing alone (the :class:`Operator` calls): Enter after each
    cut, y/n at the check, stdin polled without blocking so the loop keeps its period.

    As a source of a run's controls (``controls.sources``, polled by
    :class:`traction.operator.controls.Operated` every ``poll_s``), it reads whole lines:
    Enter = cut done (in hold), ``y``/``n`` = cut off (in check), ``p`` pause, ``r`` resume,
    ``a`` abort, ``fg X`` / ``fp X`` new targets in N; the prompts and the answers go through
    the terminal's :class:`~traction.operator.terminal.StatusLine`, above the progress line."""

    HELP = "Enter: cut done, y/n: cut off, p: pause, r: resume, a: abort, fg/fp X: targets"

    def __init__(self, stream=None, out=None) -> None:
        self.stream = stream or sys.stdin
        self.out = out or sys.stderr
        self.line = StatusLine.of(self.out)
        self._prompted: str | None = None
        self.eof = False

    def _line(self) -> str | None:
        """A typed line (stripped, lower case), or None: nothing typed, or the stream ended
        (then it is not read again: an ended stdin reads as ready for ever)."""
        if self.eof:
            return None
        ready, _, _ = select.select([self.stream], [], [], 0.0)
        if not ready:
            return None
        raw = self.stream.readline()
        if raw == "":
            self.eof = True
            self.line.say("the terminal's input ended: the page (if any) operates from now")
            return None
        return raw.strip().lower()

    def _prompt(self, key: str, text: str) -> None:
        if self._prompted != key:
            self.line.say(text)
            self._prompted = key

    def cut(self, t: float, machine: Any) -> bool:
        self._prompt(f"cut{machine.cuts}", f"[t={t:.1f} s] holding: cut, then press Enter")
        if self._line() is None:
            return False
        self._prompted = None
        return True

    def is_cut_off(self, t: float, machine: Any) -> bool | None:
        self._prompt(f"check{machine.cuts}", f"[t={t:.1f} s] F_p below cutoff: cut off? [y/n]")
        ans = self._line()
        if ans is None:
            return None
        self._prompted = None
        return ans.startswith("y")

    # ------------------------------------------------------------- as a source
    def poll(self, t: float, operated) -> None:
        """Prompt for the machine's state and turn each typed line into an action."""
        from traction.operator.controls import Action

        self.tell(operated)
        m = operated.machine
        state = getattr(m, "state", None)
        if state == "hold":
            self._prompt(f"cut{m.cuts}{m.extra_cuts}", f"[t={t:.1f} s] holding: cut, then Enter")
        elif state == "check":
            self._prompt(f"check{m.cuts}", f"[t={t:.1f} s] F_p below cutoff: cut off? [y/n]")
        while (text := self._line()) is not None:
            words = text.split()
            word = words[0] if words else ""
            if word in ("", "c") and state == "hold":
                act = Action("cut_done", "terminal")
            elif word in ("y", "yes", "n", "no"):
                act = Action("cut_off", "terminal", word.startswith("y"))
            elif word in ("p", "pause", "r", "resume", "a", "abort"):
                kind = {"p": "pause", "r": "resume", "a": "abort"}.get(word, word)
                act = Action(kind, "terminal")
            elif word in ("fg", "fp") and len(words) == 2:
                try:
                    value = float(words[1])
                except ValueError:
                    self.line.say(f"not a force: {words[1]!r} (N)")
                    continue
                act = Action("set_targets", "terminal", {f"F{word[1]}_N": value})
            else:
                self.line.say(f"? {text!r}: {self.HELP}")
                continue
            operated.controls.submit(act)

    def tell(self, operated) -> None:
        """The operator's events since the last call, on the terminal (taken or refused)."""
        said = getattr(operated, "said", ())
        while said:
            e = said.popleft()
            self.line.say(f"[t={e.time_s:.1f} s] {e.kind}: {e.message}")
