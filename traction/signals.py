"""SIGTERM as an exception: :class:`Terminated` and its handler, in a module of their own that
imports nothing, so the command line can install the handler before anything else loads (a
handler that imported the run loop, called during another import, broke it)."""

from __future__ import annotations


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised by a handler (the CLI's) so the run ends like Ctrl-C: the log closed
    with status ``terminated``, the plant closed (a device gets its STOP)."""


def sigterm_handler(signum, frame) -> None:
    """A SIGTERM handler that ends a run like Ctrl-C (:class:`Terminated`), once: a second
    SIGTERM during the clean-up is ignored."""
    import signal

    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise Terminated("SIGTERM")
