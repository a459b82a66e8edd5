"""The Controller interface (defined in :mod:`traction.contracts`) and :class:`Wrapper`, the
base of controllers around another (timing, recording, fault injection)."""

from __future__ import annotations

from typing import Any

from traction.contracts import Command, Controller, Estimate, Event, Reference

__all__ = ["Controller", "Wrapper"]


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
