"""A firmware emulator: the simulated plant behind the wire protocol, on a pty or a port.

The device (its clock, watchdog and injected faults) is :mod:`traction.plant.emulator.device`,
its transports :mod:`traction.plant.emulator.transport`, ``traction emulate``'s
:class:`ServeSettings` and :func:`serve` :mod:`traction.plant.emulator.serve`; this module
keeps every name where it was first published.
"""

from traction.plant.emulator.device import (
    MAX_RATE_HZ,
    Emulator,
    EmulatorFaults,
    check_rates,
)
from traction.plant.emulator.serve import ServeSettings, serve
from traction.plant.emulator.transport import PtyTransport, SerialTransport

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
