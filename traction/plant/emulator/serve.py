"""``traction emulate``: the emulator served on a pty or a port, as :class:`ServeSettings` say.

``traction emulate`` (:func:`serve`) checks its options before it opens anything: a sensor
rate of 1..65535 Hz (the HELLO's u16), a positive lockstep period, and a ``--link`` path in
an existing folder that is free or already a symlink (a file or folder there is refused,
never replaced); the link is removed on exit if it still points to this emulator's pty.

:class:`ServeSettings` holds what it serves (the CLI maps its flags onto it, and checks them
there first so its errors name the flags); :func:`serve` takes those and the plant's
:class:`~traction.plant.sim.settings.PlantSettings` (the CLI builds them as ``simulate`` and
``run`` do: ``--preset``, the ``--config`` file's ``[plant]`` table, ``--theta``). The
emulator's clock sets the plant's ``period_s`` (one tick: ``1 / rate_hz``, or the lockstep
period), so a configured ``period_s`` does not reach it; every other plant setting does.
"""

from __future__ import annotations

import dataclasses
import os
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TextIO

from traction.plant.emulator.device import MAX_RATE_HZ, Emulator, EmulatorFaults
from traction.plant.emulator.transport import PtyTransport, SerialTransport
from traction.plant.sim.settings import PlantSettings
from traction.settings import SettingsError, check_value, param, validate

#: the lockstep period's range (``None``: free-running); as :func:`check_rates` checks it
_LOCKSTEP_RANGE = {"lo": 0.0, "lo_open": True, "hi": None, "allow_inf": False, "unit": "s"}


@dataclasses.dataclass(frozen=True)
class ServeSettings:
    """What :func:`serve` serves, validated like every settings class (an error names the
    field, the value and its range).

    ``port``: a serial port to serve on (else a new pseudo-terminal); ``link``: a path made
    a symlink to the pty (its folder must exist; only a symlink there is replaced). An empty
    ``port`` or ``link`` is none, as an empty flag is.
    """

    rate_hz: float = param(
        1000.0, lo=1.0, hi=MAX_RATE_HZ, unit="Hz", doc="sensor frames per second (free-running)"
    )
    #: advance one period per command instead of the wall clock (None: free-running)
    lockstep_s: float | None = None
    seed: int = param(0, lo=0, hi=2**32 - 1, doc="the plant's seed until a host's START")
    port: str | None = None
    baud: int = param(921600, lo=1, doc="the serial port's baud rate (with port)")
    link: str | None = None
    faults: EmulatorFaults = dataclasses.field(default_factory=EmulatorFaults)

    def __post_init__(self) -> None:
        validate(self)
        if self.lockstep_s is not None:
            check_value(type(self).__name__, "lockstep_s", self.lockstep_s, _LOCKSTEP_RANGE)
        for name in ("port", "link"):
            v = getattr(self, name)
            if v is not None and not isinstance(v, str):
                raise SettingsError(f"ServeSettings.{name} = {v!r} must be a path (a string)")
        if not isinstance(self.faults, EmulatorFaults):
            raise SettingsError(f"ServeSettings.faults = {self.faults!r} must be EmulatorFaults")


def _check_link(link: Path) -> None:
    """Refuse a ``--link`` that cannot be made or would replace something: its folder must
    exist, and the path be free or a symlink (never a file or a folder)."""
    if not link.parent.is_dir():
        raise ValueError(f"--link {link}: folder {link.parent} does not exist")
    if link.is_symlink():
        return
    if link.exists():
        kind = "folder" if link.is_dir() else "file"
        raise ValueError(f"--link {link}: a {kind} exists there; only a symlink is replaced")


def _make_link(link: Path, target: str) -> None:
    """Point ``link`` at ``target`` atomically (a fresh temporary symlink renamed over it)."""
    for k in range(100):
        tmp = link.with_name(f".{link.name}.{os.getpid()}.{k}.tmp")
        try:
            tmp.symlink_to(target)
        except FileExistsError:
            continue
        except OSError as exc:
            raise ValueError(f"--link {link}: cannot make the symlink: {exc}") from None
        break
    else:
        raise ValueError(f"--link {link}: no free temporary name next to it")
    try:
        _check_link(link)  # again: something may have appeared since the first check
        os.replace(tmp, link)
    except (OSError, ValueError) as exc:
        tmp.unlink(missing_ok=True)
        if isinstance(exc, ValueError):
            raise
        raise ValueError(f"--link {link}: cannot make the symlink: {exc}") from None


def _remove_link(link: Path, target: str) -> None:
    """Remove ``link`` if it is still our symlink (a newer emulator may have taken it)."""
    try:
        if link.is_symlink() and os.readlink(link) == target:
            link.unlink()
    except OSError:
        pass


#: where :func:`serve` reports: a callable given each line, or a text stream
Out = Callable[[str], object] | TextIO


def _emitter(out: Out | None) -> Callable[[str], object]:
    """A function writing one line to ``out`` (None: the standard output), flushed."""
    if out is None:
        return lambda line: print(line, flush=True)
    if hasattr(out, "write"):

        def emit(line: str) -> None:
            out.write(line + "\n")
            flush = getattr(out, "flush", None)
            if flush is not None:
                flush()

        return emit
    if callable(out):
        return out
    raise TypeError(f"out = {out!r}: give a callable taking a line, or a text stream")


def _handle_sigterm(emu: Emulator) -> Callable[[], None]:
    """From the main thread: SIGTERM stops ``emu`` (its loop ends as on a disconnect); returns
    the function restoring the previous handler. Elsewhere Python cannot install a handler:
    nothing is changed."""
    import signal

    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    previous = signal.signal(signal.SIGTERM, lambda *_: emu._stop.set())

    def restore() -> None:
        if previous is not None:  # None: not installed from Python, nothing to put back
            signal.signal(signal.SIGTERM, previous)

    return restore


def serve(settings: ServeSettings, plant: PlantSettings, out: Out | None = None) -> int:
    """``traction emulate``: serve ``plant`` behind the wire protocol as ``settings`` say,
    until interrupted, terminated or disconnected (``faults.disconnect_at_s``); returns 0.

    Before anything opens, a ``link`` that could not be made or would replace a file or a
    folder is refused (``ValueError``), as is a ``port`` that cannot be opened.

    ``out`` gets two lines: ``device: PATH`` once the device is open (a host may open PATH
    from then on: the link if one was asked for, else the pty's or the port's path), and
    ``emulator stopped: ...`` (its counters) at the end. A callable is given each line, a
    text stream has it written and flushed; by default the standard output (flushed).

    Signals: run from the main thread, serve handles SIGTERM while it runs (the handler is
    installed before the ``device:`` line, the previous one restored on return): SIGTERM,
    like Ctrl-C (``KeyboardInterrupt``), ends the emulator cleanly: the device's loop stops,
    the transport is closed, the link removed, the counters reported, 0 returned. Run from
    another thread, where Python cannot install handlers, serve leaves the signals alone.
    """
    if not isinstance(settings, ServeSettings):
        raise TypeError(f"serve: settings must be ServeSettings, not {type(settings).__name__}")
    if not isinstance(plant, PlantSettings):
        raise TypeError(f"serve: plant must be PlantSettings, not {type(plant).__name__}")
    emit = _emitter(out)
    link = Path(settings.link) if settings.link else None
    if link is not None:
        _check_link(link)
    if settings.port:
        try:
            transport = SerialTransport(settings.port, settings.baud)
        except (OSError, ValueError) as exc:  # serial.SerialException is an OSError
            raise ValueError(f"--port {settings.port}: cannot open: {exc}") from None
    else:
        transport = PtyTransport()
    try:
        if link is not None:
            _make_link(link, transport.path)
        emu = Emulator(
            transport,
            plant,
            rate_hz=settings.rate_hz,
            lockstep_s=settings.lockstep_s,
            faults=settings.faults,
            seed=settings.seed,
        )
    except BaseException:
        transport.close()
        if link is not None:
            _remove_link(link, transport.path)  # only if it is ours (made above)
        raise
    restore = _handle_sigterm(emu)
    try:
        emit(f"device: {settings.link or transport.path}")
        try:
            emu.run()
        except KeyboardInterrupt:
            pass
    finally:
        restore()
        transport.close()  # run() closed it; again if the line above failed (idempotent)
        if link is not None:
            _remove_link(link, transport.path)
    dropped = getattr(transport, "dropped_bytes", 0)
    emit(
        f"emulator stopped: {emu.stats}, decoder errors {emu.decoder.errors}, "
        f"{dropped} bytes dropped (nobody reading)"
    )
    return 0
