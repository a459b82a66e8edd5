"""The one interface between controllers and plants: Plant, Measurement, Command, Event.

The types live in the leaf module :mod:`traction.contracts`; this module keeps the names where
they were first published (``from traction.io.interface import Command`` keeps working).
"""

from traction.contracts import (
    Command,
    Event,
    Flags,
    Measurement,
    Plant,
    Truth,
    _finite_real,
    as_real,
)

__all__ = ["Command", "Event", "Flags", "Measurement", "Plant", "Truth", "as_real", "_finite_real"]
