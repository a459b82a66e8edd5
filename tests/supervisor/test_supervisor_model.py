"""The supervisor's model numbers (its period, the spring's and the tissue's stiffness): what
it accepts, what it refuses in one line naming the number, and that each lands where it is
used. The mutation run found none of this tested."""

import math

import pytest

from traction.plant.sim.settings import preset
from traction.supervisor.core import Supervisor


def test_the_defaults_are_the_bench_forceps_spring_and_the_factorys():
    from traction.supervisor import make_supervisor

    bench = preset("bench")
    sup, made = Supervisor(), make_supervisor(engine="python")
    assert sup.ks == bench.forceps.ks_N_per_mm  # the spring the bench's forceps carry
    assert sup.T == bench.period_s
    assert (sup.T, sup.ks, sup.kt) == (made.T, made.ks, made.kt)  # the class and its factory


def test_each_number_lands_in_its_own_place():
    sup = Supervisor(period_s=1.0, ks_N_per_mm=3.0, kt_N_per_mm=0.4)  # a period of exactly 1 s
    assert (sup.T, sup.ks, sup.kt) == (1.0, 3.0, 0.4)
    assert all(type(v) is float for v in (sup.T, sup.ks, sup.kt))
    assert Supervisor(kt_N_per_mm=0).kt == 0.0  # no tissue yet: allowed
    assert Supervisor(period_s=2, ks_N_per_mm=1).T == 2.0  # whole numbers are numbers


@pytest.mark.parametrize(
    "kw, said",
    [
        ({"period_s": 0.0}, "Supervisor period_s = 0.0: expected a finite number > 0"),
        ({"period_s": -0.01}, "Supervisor period_s = -0.01: expected a finite number > 0"),
        ({"period_s": math.nan}, "Supervisor period_s = nan: expected a finite number > 0"),
        ({"period_s": "0.01"}, "Supervisor period_s = '0.01': expected a finite number > 0"),
        ({"ks_N_per_mm": 0}, "Supervisor ks_N_per_mm = 0: expected a finite number > 0"),
        ({"ks_N_per_mm": math.inf}, "Supervisor ks_N_per_mm = inf: expected a finite number > 0"),
        ({"kt_N_per_mm": -0.1}, "Supervisor kt_N_per_mm = -0.1: expected a finite number >= 0"),
        ({"kt_N_per_mm": None}, "Supervisor kt_N_per_mm = None: expected a finite number >= 0"),
        (
            {"kt_N_per_mm": -math.inf},
            "Supervisor kt_N_per_mm = -inf: expected a finite number >= 0",
        ),
    ],
)
def test_a_number_that_cannot_be_is_refused_by_name(kw, said):
    with pytest.raises(ValueError) as exc:
        Supervisor(**kw)
    assert str(exc.value) == said


@pytest.mark.parametrize(
    "name, reaction",  # docs/safety.md's table: a condition's reaction
    [("gauge_drift", "stop"), ("Fp_over_limit", "backoff"), ("camera_degraded", "log")],
)
def test_a_conditions_event_carries_its_reaction_and_cause_for_the_campaign(name, reaction):
    """The fault campaign reads an event's ``data["reaction"]`` to name what happened."""
    from traction.supervisor.causes import started

    e = started(2.5, name, "the cause")
    assert (e.time_s, e.source, e.kind) == (2.5, "supervisor", name)
    assert e.data == {"reaction": reaction, "cause": "the cause"}
    assert e.message.startswith(f"the cause -> {reaction.replace('backoff', 'back off')}")
