"""The rig's calibration against the simulated instrument's truth (``plant.draws``), its file,
and the transmission-aware estimator's stated bound against the true forces."""

import dataclasses
import math
import os
from pathlib import Path

import numpy as np
import pytest

from traction.calibration import (
    ExcitationError,
    calibrate,
    check_instrument,
    read,
    rig_settings,
    write,
)
from traction.calibration.store import simulated_id
from traction.calibration.truth import truth_of
from traction.plant.sim.settings import preset
from traction.plant.sim.simulated import SimulatedPlant
from traction.settings import SettingsError

SEED = 3


@pytest.fixture(scope="module")
def calibrated():
    settings = preset("bench")
    plant = SimulatedPlant(rig_settings(settings), seed=SEED)
    cal, result, rec = calibrate(plant, settings.forceps, settings.forceps.theta_deg, seed=SEED)
    cal = dataclasses.replace(cal, instrument=simulated_id(settings, SEED))
    return settings, plant, cal, result, rec


def test_within_a_minute_of_plant_time(calibrated):
    rec = calibrated[4]
    assert rec.duration_s <= 60.0
    names = {n for n, _, _ in rec.segments}
    assert {"tare", "grasp_up", "grasp_down", "pull_up", "pull_down", "tare_end"} <= names


def test_identified_values_near_the_truth(calibrated):
    """Every identified value within three of its stated 95 % half-widths of the drawn truth
    (the coverage over many draws is the benchmark's; see docs/calibration.md for which values fall
    short of 95 % and why)."""
    _, plant, cal, _, _ = calibrated
    truth = truth_of(plant)
    p = cal.params
    assert len(p.identified) >= 10
    for n in p.identified:
        assert abs(p.values[n] - truth[n]) <= 3.0 * p.uncertainty[n], n
    # and the calibration is better than the drawings where the drawings are wrong
    assert abs(p["gauge_zero_N"] - truth["gauge_zero_N"]) < abs(truth["gauge_zero_N"])


def test_file_round_trip_and_instrument_check(calibrated, tmp_path):
    settings, _, cal, _, rec = calibrated
    path = write(tmp_path / "calibration.toml", cal, rec.data)
    back = read(path)
    assert back.params.values == cal.params.values
    assert back.params.uncertainty == cal.params.uncertainty
    assert back.params.identified == cal.params.identified
    assert (tmp_path / "calibration_data.csv").is_file()
    check_instrument(back, simulated_id(settings, SEED))  # the same instrument: accepted
    with pytest.raises(SettingsError, match="is for instrument"):
        check_instrument(back, simulated_id(settings, SEED + 1))


def test_bad_files_get_one_line(tmp_path):
    with pytest.raises(SettingsError, match="no such calibration file"):
        read(tmp_path / "missing.toml")
    os.mkfifo(tmp_path / "fifo.toml")  # a review's FIFO read as "no such calibration file"
    for odd in (tmp_path / "fifo.toml", Path("/dev/zero")):
        with pytest.raises(SettingsError, match="not a regular file"):
            read(odd)
    (tmp_path / "x.toml").write_text(
        "format = 1\n[instrument]\ntheta_deg = 30.0\n[values]\nG = 'a'\n"
    )
    with pytest.raises(SettingsError) as exc:
        read(tmp_path / "x.toml")
    assert "\n" not in str(exc.value)


def test_a_plant_without_reference_sensors_is_refused():
    s = preset("bench")
    s = dataclasses.replace(s, reference=dataclasses.replace(s.reference, enabled=False))
    with pytest.raises(ExcitationError, match="reference sensors"):
        calibrate(SimulatedPlant(s, seed=0), s.forceps)


def test_stated_bound_holds_the_true_force(calibrated):
    """pid+transmission on the calibrated instrument (the traction profile's first 12 s): the
    stated bounds contain the true F_g and F_p in at least 95 % of the samples in contact, and
    its F_p estimate is closer to the truth than the paper's estimator's on the same run."""
    from traction.run import RigSpec, assemble

    settings, _, cal, _, _ = calibrated
    spec = RigSpec(
        plant=settings,
        controller="pid+transmission",
        seed=SEED,
        duration_s=12.0,
        calibration=cal.to_meta(),
    )
    rig = assemble(spec)
    log = rig.run()
    t = np.asarray(log["t_s"])
    m = t > 8.0  # pulling
    for f in ("Fg", "Fp"):
        err = np.abs(np.asarray(log[f"{f}_est_N"]) - np.asarray(log[f"{f}_true_N"]))[m]
        bound = np.asarray(log[f"{f}_bound_N"])[m]
        assert np.all(np.isfinite(bound))
        assert np.mean(err <= bound) >= 0.95, f
    assert rig.meta()["calibration"]["values"] == cal.params.values
    # the same measurements through the paper's estimator (eqs. 1-4)
    ks = settings.forceps.ks_N_per_mm
    Fp_paper = np.asarray(log["Fd_N"]) - ks * np.asarray(log["ts_mm"])
    paper = np.sqrt(np.nanmean((Fp_paper - np.asarray(log["Fp_true_N"]))[m] ** 2))
    ours = np.sqrt(np.mean((np.asarray(log["Fp_est_N"]) - np.asarray(log["Fp_true_N"]))[m] ** 2))
    assert ours < 0.6 * paper
    assert math.isfinite(ours)


def test_cli_bad_calibration_input_is_one_line(tmp_path, capsys, calibrated):
    """A missing file, a file for another instrument, a lab file's bad [calibration]: one
    ``traction: error:`` line each, before any run."""
    from tests.test_cli_errors import one_error_line
    from traction.cli import main

    rc = main(
        ["simulate", "--calibration", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "r")]
    )
    one_error_line(capsys, rc, "no such calibration file")
    settings, _, cal, _, rec = calibrated
    path = write(tmp_path / "c" / "calibration.toml", cal, rec.data)
    args = ["simulate", "--controller", "pid+transmission", "--duration", "0.1"]
    rc = main(
        [*args, "--seed", str(SEED + 1), "--calibration", str(path), "--out", str(tmp_path / "r")]
    )
    one_error_line(capsys, rc, "is for instrument")
    rc = main(
        [
            *args,
            "--seed",
            str(SEED),
            "--theta",
            "50",
            "--calibration",
            str(path),
            "--out",
            str(tmp_path / "r"),
        ]
    )
    one_error_line(capsys, rc, "theta")
    lab = tmp_path / "lab.toml"
    lab.write_text('[calibration]\nfile = ""\n')
    rc = main(["simulate", "--config", str(lab), "--out", str(tmp_path / "r")])
    one_error_line(capsys, rc, "[calibration] file")
    # the same file, the same instrument: the run goes, and meta.json records the values
    rc = main(
        [
            *args,
            "--seed",
            str(SEED),
            "--calibration",
            str(path),
            "--no-figure",
            "--out",
            str(tmp_path / "ok"),
        ]
    )
    assert rc == 0, capsys.readouterr().err
    import json

    meta = json.loads((tmp_path / "ok" / "meta.json").read_text())
    assert meta["calibration"]["values"] == cal.params.values
    assert meta["calibration"]["instrument"] == cal.instrument
