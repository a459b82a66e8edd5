"""One conformance suite for every plant: simulated presets and the serial plant on a pty."""

import contextlib

import pytest

from traction.plant import Command, SimulatedPlant, preset
from traction.plant.conformance import ConformanceError, check_plant
from traction.plant.emulator import Emulator, PtyTransport
from traction.plant.serial.plant import SerialPlant


@contextlib.contextmanager
def serial_plant():
    tr = PtyTransport()
    emu = Emulator(tr, preset("bench"), lockstep_s=0.01).start()
    try:
        with SerialPlant(tr.path, lockstep=True) as plant:
            yield plant
    finally:
        emu.stop()


@contextlib.contextmanager
def simulated(name):
    with SimulatedPlant(name, seed=0) as plant:
        yield plant


PLANTS = {
    "simulated-bench": lambda: simulated("bench"),
    "simulated-chicken": lambda: simulated("chicken"),
    "simulated-beef": lambda: simulated("beef"),
    "serial-pty": serial_plant,
}


@pytest.mark.parametrize("name", list(PLANTS))
def test_plant_conforms(name):
    with PLANTS[name]() as plant:
        check_plant(plant)


def test_a_plant_that_hides_a_bad_command_fails_the_check():
    class Careless(SimulatedPlant):
        def write(self, cmd):
            super().write(cmd)
            self.pop_events()  # hides the bad_command event

    with pytest.raises(ConformanceError, match="bad_command"):
        check_plant(Careless(preset("bench")))


def test_context_manager_closes():
    closed = []

    class Tracked(SimulatedPlant):
        def close(self):
            closed.append(True)

    with Tracked("bench") as p:
        p.write(Command.hold())
    assert closed == [True]
