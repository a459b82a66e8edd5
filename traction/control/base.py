"""The Controller interface shared by the trivial controllers, the PID and the MPC."""

from __future__ import annotations

import abc
from typing import Any

from traction.estimation.paper import Estimate
from traction.io.interface import Command, Event
from traction.reference import Reference


class Controller(abc.ABC):
    """``controller(t, estimate, reference) -> Command``; ``reset()`` before a run."""

    name: str = "controller"
    #: 0 when the last command is the controller's own; nonzero codes mean a fallback
    status: int = 0

    @abc.abstractmethod
    def __call__(self, t: float, est: Estimate, ref: Reference) -> Command: ...

    def reset(self) -> None:  # noqa: B027 - optional hook
        """Forget any internal state (integrators, warm starts)."""

    def pop_events(self) -> list[Event]:
        """Events since the last call (fallbacks, recoveries)."""
        return []

    def command_sent(self, cmd: Command, limited: bool) -> None:  # noqa: B027 - optional hook
        """After each call: the command the supervisor sent, and whether it differs from this
        controller's (scaled, filtered, or a reaction while it held). For anti-windup: an
        integrator should not wind up on an error the command it asked for did not act on."""

    def describe(self) -> dict[str, Any]:
        return {"controller": self.name}


class Wrapper(Controller):
    """A controller around ``inner`` (timing, recording, fault injection): everything but the
    call is the inner controller's. Subclasses override ``__call__``."""

    def __init__(self, inner: Controller) -> None:
        self.inner = inner
        self.name = inner.name

    def __call__(self, t: float, est: Estimate, ref: Reference) -> Command:
        return self.inner(t, est, ref)

    @property
    def status(self) -> int:  # type: ignore[override]
        return getattr(self.inner, "status", 0)

    def reset(self) -> None:
        self.inner.reset()

    def pop_events(self) -> list[Event]:
        return self.inner.pop_events()

    def command_sent(self, cmd: Command, limited: bool) -> None:
        self.inner.command_sent(cmd, limited)

    @property
    def pulls_tissue(self) -> bool:
        return getattr(self.inner, "pulls_tissue", True)

    def describe(self) -> dict[str, Any]:
        return self.inner.describe()
