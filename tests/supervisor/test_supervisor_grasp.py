"""A lost grasp and a force jump at their edges, in both engines. Over the last 0.1 s:

- ``grasp_lost``: a pull of more than ``grasp_lost_N`` that drops by more than ``grasp_lost_N``
  to under half of itself while the jaws do not retreat, and stays so ``grasp_lost_s``;
- ``force_jump``: F_p rising more than ``jump_N`` beyond what the motion explains (kt dp).
"""

import os
import shutil

import pytest

from tests.supervisor.test_supervisor import HOLD, T, est, meas
from traction.supervisor import SupervisorSettings, make_supervisor

HAVE_CC = shutil.which(os.environ.get("CC", "cc").split()[0]) is not None
ENGINES = [
    "python",
    pytest.param("compiled", marks=pytest.mark.skipif(not HAVE_CC, reason="no C compiler")),
]


def fired(engine, Fp, dp=lambda t: 2.0, n=60, kt=0.0, abort_at=None, **kw):
    """{condition: first time} of ``grasp_lost`` and ``force_jump`` over ``n`` periods of
    F_p(t) and d_p(t)."""
    sup = make_supervisor(SupervisorSettings(**kw), T, kt_N_per_mm=kt, engine=engine)
    out = {}
    for k in range(n):
        t = k * T
        if abort_at is not None and abs(t - abort_at) < T / 2:
            sup.request(t, "operator_abort", True, "the test's")
        sup.step(t, meas(t), est(t, Fp_N=Fp(t), dp_mm=dp(t)), HOLD)
        for ev in sup.pop_events():
            if ev.kind in ("grasp_lost", "force_jump"):
                out.setdefault(ev.kind, ev.time_s)
    return out


def drop(before, after, at=0.3):
    return lambda t: before if t < at - 1e-9 else after


@pytest.mark.parametrize("engine", ENGINES)
def test_only_a_pull_above_the_threshold_can_be_lost(engine):
    assert "grasp_lost" in fired(engine, drop(0.31, 0.0))
    assert "grasp_lost" not in fired(engine, drop(0.3, 0.0))  # at grasp_lost_N: not above
    assert "grasp_lost" not in fired(engine, drop(0.31, 0.0), grasp_lost_N=0.4)
    # an estimate swinging below zero: a pull of grasp_lost_N exactly is still not one
    assert "grasp_lost" not in fired(engine, drop(0.3, -0.1))
    assert "grasp_lost" in fired(engine, drop(0.31, -0.1))


@pytest.mark.parametrize("engine", ENGINES)
def test_the_drop_must_exceed_the_threshold_and_halve_the_pull(engine):
    # 2 N falling to 0.95 N: under half and 1.05 N down, lost; to 1.05 N: not under half
    assert "grasp_lost" in fired(engine, drop(2.0, 0.95))
    assert "grasp_lost" not in fired(engine, drop(2.0, 1.05))
    # 0.5 N falling to 0.21 N (under half, but only 0.29 N down, within grasp_lost_N)
    assert "grasp_lost" not in fired(engine, drop(0.5, 0.21))
    assert "grasp_lost" in fired(engine, drop(0.5, 0.19))
    assert "grasp_lost" not in fired(engine, drop(0.5, 0.2))  # 0.3 N down exactly: not more


@pytest.mark.parametrize("engine", ENGINES)
def test_a_drop_is_lost_after_grasp_lost_s_and_not_when_it_comes_back(engine):
    got = fired(engine, drop(1.0, 0.0))
    assert got["grasp_lost"] == pytest.approx(0.3 + 0.05, abs=1e-9)
    got = fired(engine, drop(1.0, 0.0), grasp_lost_s=0.08)
    assert got["grasp_lost"] == pytest.approx(0.3 + 0.08, abs=1e-9)
    # 40 ms down, then back: a dip
    dip = lambda t: 0.0 if 0.3 - 1e-9 <= t < 0.34 else 1.0  # noqa: E731
    assert "grasp_lost" not in fired(engine, dip)


@pytest.mark.parametrize("engine", ENGINES)
def test_jaws_that_retreat_let_the_pull_go_on_purpose(engine):
    # the pull falling while the jaws go back 0.1 mm (a controlled let-go): not lost;
    # 0.04 mm back (within 0.05 mm) is no retreat
    for back, lost in ((0.1, False), (0.04, True)):
        dp = drop(2.0, 2.0 - back)
        assert ("grasp_lost" in fired(engine, drop(1.0, 0.0), dp=dp)) is lost, back


@pytest.mark.parametrize("engine", ENGINES)
def test_after_an_abort_the_tissue_leaving_is_no_lost_grasp(engine):
    assert "grasp_lost" not in fired(engine, drop(1.0, 0.0), abort_at=0.25)


@pytest.mark.parametrize("engine", ENGINES)
def test_a_jump_is_a_rise_past_jump_n_within_a_tenth_of_a_second(engine):
    assert fired(engine, drop(0.5, 1.01))["force_jump"] == pytest.approx(0.3, abs=1e-9)
    assert "force_jump" not in fired(engine, drop(0.5, 0.99))  # 0.49 N: within jump_N
    assert "force_jump" not in fired(engine, drop(0.5, 1.0))  # 0.5 N exactly: not beyond
    assert "force_jump" in fired(engine, drop(0.5, 0.99), jump_N=0.4)
    # a fall of the same size is no jump (a collapse is grasp_lost's)
    assert "force_jump" not in fired(engine, drop(1.01, 0.5))
    # 0.6 N over 0.15 s (4 N/s): only 0.4 N of it within any 0.1 s, no jump
    ramp = lambda t: 0.5 + 4.0 * min(max(t - 0.3, 0.0), 0.15)  # noqa: E731
    assert "force_jump" not in fired(engine, ramp)


@pytest.mark.parametrize("engine", ENGINES)
def test_a_rise_the_tissue_stiffness_explains_is_no_jump(engine):
    # 0.6 N with the jaws 2.4 mm further on a 0.25 N/mm tissue: explained
    dp = drop(2.0, 4.4)
    assert "force_jump" not in fired(engine, drop(0.5, 1.1), dp=dp, kt=0.25)
    # the same rise, the jaws still: unexplained
    assert "force_jump" in fired(engine, drop(0.5, 1.1), kt=0.25)
    # on a stiffness the supervisor does not know (kt 0), the jaws' move explains nothing
    assert "force_jump" in fired(engine, drop(0.5, 1.1), dp=dp, kt=0.0)
