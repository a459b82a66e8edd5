"""The serial link's reader thread and its error, for
:class:`~traction.plant.serial.plant.SerialPlant` (which opens the port, reads, handshakes and
reconnects; the behaviour is stated in :mod:`traction.plant.serial.plant`'s docstring): a
``serial.threaded.ReaderThread`` (:class:`_Reader`) feeding the plant's decoder, and the
:class:`SerialLinkError` a failed link ends in.
"""

from __future__ import annotations

from typing import Any

import serial
import serial.threaded


class SerialLinkError(RuntimeError):
    """The device cannot be reached or talked to; the message says why."""


class _Reader(serial.threaded.ReaderThread):
    """pyserial's reader thread, ending cleanly when the port goes away: a hung-up pty or
    an unplugged adapter can raise a bare ``OSError`` (EIO from the ``in_waiting`` ioctl)
    that pyserial's loop does not catch; here it becomes the lost connection's cause."""

    def run(self) -> None:
        if not hasattr(self.serial, "cancel_read"):
            self.serial.timeout = 1
        self.protocol = self.protocol_factory()
        try:
            self.protocol.connection_made(self)
        except Exception as exc:  # noqa: BLE001 - as pyserial's own loop
            self.alive = False
            self.protocol.connection_lost(exc)
            self._connection_made.set()
            return
        error: BaseException | None = None
        self._connection_made.set()
        while self.alive and self.serial.is_open:
            try:
                data = self.serial.read(self.serial.in_waiting or 1)
            except (serial.SerialException, OSError) as exc:
                error = exc
                break
            if data:
                try:
                    self.protocol.data_received(data)
                except Exception as exc:  # noqa: BLE001 - reported as the loss's cause
                    error = exc
                    break
        self.alive = False
        self.protocol.connection_lost(error)
        self.protocol = None


class _Link(serial.threaded.Protocol):
    """Runs in the reader thread: bytes -> messages -> shared state."""

    def __init__(self, owner: Any) -> None:  # the SerialPlant
        self.owner = owner

    def data_received(self, data: bytes) -> None:
        self.owner._on_bytes(data)

    def connection_lost(self, exc: BaseException | None) -> None:
        self.owner._on_lost(exc)
