"""The emulator's transports: a pseudo-terminal (a host opens its slave's path) or a real
serial port. Both have ``path``, ``read(timeout)``, ``write(data)``, ``close()`` and
``closed``; a pty drops, and counts, bytes no host reads (as a UART would)."""

from __future__ import annotations

import os
import select
import tty


class PtyTransport:
    """The master side of a pseudo-terminal; the slave's path is what a host opens."""

    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no echo, no line discipline: bytes pass as they are
        self.path = os.ttyname(self.slave)
        os.set_blocking(self.master, False)
        self.closed = False
        self.dropped_bytes = 0  # written while no host read them (the pty buffer full)

    def read(self, timeout: float) -> bytes:
        r, _, _ = select.select([self.master], [], [], max(0.0, timeout))
        if not r:
            return b""
        try:
            return os.read(self.master, 4096)
        except (BlockingIOError, OSError):
            return b""

    def write(self, data: bytes) -> None:
        """Send, waiting up to 2 ms for room; bytes no host reads in that time are dropped,
        as a UART's would be (and the device loop goes on, so it can still be stopped)."""
        view = memoryview(data)
        while view:
            try:
                n = os.write(self.master, view)
            except BlockingIOError:
                _, w, _ = select.select([], [self.master], [], 0.002)
                if not w:
                    self.dropped_bytes += len(view)
                    return
                continue
            view = view[n:]

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            for fd in (self.master, self.slave):
                try:
                    os.close(fd)
                except OSError:
                    pass


class SerialTransport:
    """A real serial port through pyserial."""

    def __init__(self, port: str, baudrate: int) -> None:
        import serial

        self.ser = serial.serial_for_url(port, baudrate=baudrate, timeout=0, exclusive=True)
        self.path = port
        self.closed = False

    def read(self, timeout: float) -> bytes:
        self.ser.timeout = max(0.0, timeout)
        return self.ser.read(max(1, self.ser.in_waiting))

    def write(self, data: bytes) -> None:
        self.ser.write(data)

    def close(self) -> None:
        self.closed = True
        self.ser.close()
