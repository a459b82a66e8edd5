"""A firmware emulator: the simulated plant behind the wire protocol, on a pty or a port.

The device (its clock, watchdog and injected faults) is :mod:`traction.io.emulator_device`,
its transports :mod:`traction.io.emulator_transport`, ``traction emulate``'s
:class:`ServeSettings` and :func:`serve` :mod:`traction.io.emulator_serve`; this module
keeps every name where it was first published.
"""

from traction.io.emulator_device import (
    MAX_RATE_HZ,
    Emulator,
    EmulatorFaults,
    check_rates,
)
from traction.io.emulator_serve import ServeSettings, serve
from traction.io.emulator_transport import PtyTransport, SerialTransport

__all__ = [
    "MAX_RATE_HZ",
    "Emulator",
    "EmulatorFaults",
    "PtyTransport",
    "SerialTransport",
    "ServeSettings",
    "check_rates",
    "serve",
]
