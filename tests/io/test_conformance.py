"""Every plant passes the one conformance check."""

import pytest

from traction.io import Command, SimulatedPlant, preset
from traction.io.conformance import ConformanceError, check_plant


@pytest.mark.parametrize("name", ["bench", "chicken", "beef"])
def test_simulated_plant_conforms(name):
    with SimulatedPlant(name, seed=0) as plant:
        check_plant(plant)


def test_a_plant_that_executes_nan_fails_the_check():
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
