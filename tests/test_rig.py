"""The composition root: one spec -> one run; the limits and the period have one owner."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests import factories
from traction.control.modes import ModeSchedule
from traction.plant.sim.settings import preset
from traction.plant.sim.simulated import SimulatedPlant
from traction.reference import Scaled, Sinusoid, step, traction_profile
from traction.run import RigSpec, assemble
from traction.settings import SettingsError, override


@pytest.mark.parametrize(
    "spec",
    [
        RigSpec(),
        RigSpec(plant="chicken", controller="mpc+paper", reference=Scaled(step("Fp", 1.0), 0.25)),
        RigSpec(
            plant=override(preset("beef"), {"forceps": {"theta_deg": 12.5}}),
            controller="pid",
            reference=Sinusoid("Fg", 0.1, 1 / 30, offset_N=0.2, duration_s=5.0),
            schedule=ModeSchedule([(0.0, "grasp"), (2.0, "joint")]),
            model=preset("beef").forceps.with_(kt_N_per_mm=0.3),
            pid={"kp1": 12.0},
            supervisor={"Fg_max_N": 0.5},
            duration_s=1.5,
            seed=7,
        ),
        RigSpec(resection="mpc", plant="chicken", resection_settings={"rho": 0.7}),
    ],
    ids=["default", "pair-scaled", "everything", "resection"],
)
def test_a_spec_survives_json_exactly(spec):
    """What meta.json stores ("rig") rebuilds the same spec: every setting, exactly."""
    data = json.loads(json.dumps(spec.to_dict()))
    back = RigSpec.from_dict(data)
    assert back.to_dict() == spec.to_dict()
    assert back.plant_settings() == spec.plant_settings()
    if not isinstance(spec.reference, str):
        t = np.linspace(0.0, 5.0, 101)
        np.testing.assert_array_equal(back.reference.preview(t), spec.reference.preview(t))


def test_a_plant_with_another_period_is_refused_naming_both():
    plant = SimulatedPlant(override(preset("bench"), {"period_s": 0.002}))
    with pytest.raises(SettingsError, match=r"0\.002.*0\.01|0\.01.*0\.002"):
        assemble(RigSpec(plant="bench"), plant=plant)


@pytest.mark.usefixtures("generated_mpc")  # of the rig's limits, not the solver
def test_the_devices_hello_sets_the_mpcs_and_the_supervisors_limits():
    """A device narrower than the configured limits: the supervisor and the MPC both take the
    device's (capped), and a configured force limit reaches the MPC too."""
    hello = factories.hello(
        v1_max_mm_s=10.0,
        v2_max_mm_s=2.0,
        a1_max_mm_s2=100.0,
        a2_max_mm_s2=50.0,
        gauge_range_N=15.0,
        dl_min_mm=-20.0,
        dl_max_mm=20.0,
        du_min_mm=-2.0,
        du_max_mm=10.0,
    )

    class Device(SimulatedPlant):
        pass

    dev = Device(preset("bench_ideal"))
    dev.hello = hello
    rig = assemble(
        RigSpec(plant="bench_ideal", controller="mpc", supervisor={"Fp_max_N": 2.0}), dev
    )
    s, lim = rig.controller.settings, rig.supervisor.settings
    assert (lim.v1_max_mm_s, lim.v2_max_mm_s, lim.a2_max_mm_s2) == (10.0, 2.0, 50.0)
    assert (s.v1_max_mm_s, s.v2_max_mm_s, s.a1_max_mm_s2, s.a2_max_mm_s2) == (
        10.0,
        2.0,
        100.0,
        50.0,
    )
    assert s.Fp_max_N == lim.Fp_max_N == 2.0
    assert lim.deadline_s == rig.settings.period_s  # on the wall clock a step fits its period
    # and the run obeys them: no command beyond the device's limits
    with rig.plant:
        log = rig.run()
    assert np.max(np.abs(log["u2_mm_s"])) <= 2.0 + 1e-9


def test_one_assembly_for_a_study_run_and_a_cli_run(tmp_path):
    """The study's runner and `traction simulate` assemble the same run from the same spec:
    the same forces, bit for bit (the studies once got another supervisor than the CLI)."""
    from traction.cli import main
    from traction.runlog import RunLog
    from traction.studies.base import RunSpec

    ref = traction_profile()
    rs = RunSpec("x", "pid", "x", 30.0, 2, ref, ModeSchedule.constant("joint"), 3.0)
    study = rs.run()
    out = tmp_path / "cli"
    args = ["simulate", "--controller", "pid", "--theta", "30", "--seed", "2"]
    assert main([*args, "--duration", "3", "--out", str(out)]) == 0
    cli = RunLog.load(out)
    np.testing.assert_array_equal(study["trace"]["Fg_true_N"], cli["Fg_true_N"])
    np.testing.assert_array_equal(study["trace"]["u2_mm_s"], cli["u2_mm_s"])


def test_a_configured_limit_narrows_the_simulated_drivers_never_widens_them():
    rig = assemble(RigSpec(controller="mpc", supervisor={"v1_max_mm_s": 1e300, "v2_max_mm_s": 2.0}))
    own = preset("bench")
    assert rig.supervisor.settings.v1_max_mm_s == own.lower.v_max_mm_s  # the plant's 25 mm/s
    assert rig.controller.inner.settings.v1_max_mm_s == own.lower.v_max_mm_s
    assert rig.supervisor.settings.v2_max_mm_s == rig.controller.inner.settings.v2_max_mm_s == 2.0
    # the spring's range: the MPC's inside the supervisor's
    rig = assemble(RigSpec(controller="mpc", supervisor={"Fs_max_N": 3.0}))
    assert rig.controller.inner.settings.Fs_max_N == 3.0


@pytest.mark.parametrize(
    "fields, needle",
    [
        ({"plant": 3}, "RigSpec.plant = 3"),
        ({"reference": 42}, "RigSpec.reference = 42"),
        ({"schedule": "joint"}, "RigSpec.schedule"),
        ({"model": 5}, "RigSpec.model = 5"),
        ({"pid": 5}, "RigSpec.pid = 5"),
        ({"seed": -1}, "RigSpec.seed = -1"),
        ({"duration_s": "5"}, "RigSpec.duration_s = '5'"),
        ({"controller": 5}, "RigSpec.controller = 5"),
        ({"controller": "mpc+paper", "estimator": "observer"}, "give it once"),
    ],
)
def test_a_bad_spec_is_a_one_line_settings_error(fields, needle):
    with pytest.raises(SettingsError, match=None) as exc:
        RigSpec(**fields)
    assert needle in str(exc.value) and "\n" not in str(exc.value)


def test_the_parts_each_take_their_own_table():
    """A resection's PID takes [pid] (and no [mpc]: a lab file holds both); a pair on the
    command line wins over a file's estimator; assemble refuses what is not a spec."""
    spec = RigSpec(plant="chicken", resection="pid-locked", pid={"kp1": 7.0}, mpc={"horizon": 10})
    assert assemble(spec).controller.inner.settings.kp1 == 7.0
    with pytest.raises(TypeError, match="takes a RigSpec"):
        assemble("bench")
    with pytest.raises(SettingsError, match="kp1"):
        assemble(RigSpec(controller="mpc", pid={"kp1": float("nan")}))
