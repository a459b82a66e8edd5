"""The lab settings file (traction.lab) and repeating a run from its log (--from)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from traction.cli import main
from traction.lab import load, spec
from traction.runlog import RunLog
from traction.settings import SettingsError

DOCS_LAB = Path(__file__).resolve().parents[1] / "docs" / "lab.toml"


def one_error_line(capsys, rc) -> str:
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.startswith("traction: error:")]
    assert len(lines) == 1, err
    return lines[0]


def test_the_example_lab_file_loads_runs_and_repeats_bit_for_bit(tmp_path, capsys):
    """docs/lab.toml runs; every table reaches its part; the log's meta.json repeats it."""
    first, again = tmp_path / "lab", tmp_path / "again"
    assert (
        main(["simulate", "--config", str(DOCS_LAB), "--duration", "2", "--out", str(first)]) == 0
    )
    meta = json.loads((first / "meta.json").read_text())
    lab = load(DOCS_LAB)
    assert meta["seed"] == lab["run"]["seed"] == 3
    assert meta["controller"]["controller"] == "mpc"
    mpc = meta["controller"]["settings"]
    # the MPC plans inside the supervisor's limits: one owner
    assert (
        (mpc["Fg_max_N"], mpc["Fp_max_N"])
        == (0.8, 2.5)
        == (
            lab["supervisor"]["Fg_max_N"],
            lab["supervisor"]["Fp_max_N"],
        )
    )
    assert mpc["horizon"] == lab["mpc"]["horizon"]
    assert meta["rig"]["estimator_settings"] == {"r_mm2": lab["estimator"]["r_mm2"]}
    assert meta["reference"]["name"] == "lab-pull"
    assert meta["rig"]["plant"]["forceps"]["theta_deg"] == 30.0
    capsys.readouterr()
    assert main(["run", "--from", str(first), "--out", str(again)]) == 0
    a, b = RunLog.load(first), RunLog.load(again)
    assert len(a) == len(b) == 200
    for col in ("Fg_true_N", "Fp_true_N", "Fg_est_N", "Fp_est_N", "u1_mm_s", "u2_mm_s"):
        np.testing.assert_array_equal(a[col], b[col], err_msg=col)
    # a flag given wins over the repeated run's settings, and changes the run
    other = tmp_path / "other"
    assert main(["run", "--from", str(first), "--seed", "4", "--out", str(other)]) == 0
    assert not np.array_equal(RunLog.load(other)["Fd_N"], a["Fd_N"])


@pytest.mark.parametrize(
    "text, needles",
    [
        ("[pidd]\nkp1 = 1.0\n", ["unknown table", "pidd"]),
        ("[pid]\nkp9 = 1.0\n", ["pid", "kp9", "known"]),
        ("[pid]\nkp1 = -1.0\n", ["pid", "kp1 = -1.0", ">= 0.0"]),
        ("[mpc]\nhorizon = 0\n", ["mpc", "horizon = 0", ">= 1"]),
        ("[mpc]\nq_Fg = 'big'\n", ["mpc", "q_Fg", "'big'", "number"]),
        ("[run]\nseed = -2\n", ["run", "seed = -2", "whole number from 0"]),
        ("[run]\nseed = 99999999999999999\n", ["run", "seed = 99999999999999999"]),
        ("[run]\nduration_s = 1e300\n", ["run", "duration_s", "a week"]),
        ("[reference.profile]\nx = 1\n", ["reference", "profile", "expected a string"]),
        ("[reference]\ncsv = 5\n", ["reference", "csv = 5", "expected a string"]),
        ("[reference]\ntimes_s = [0, 1]\nFg_N = [0, 1e300]\nFp_N = [0, 0]\n", ["Fg_N", "1e+300"]),
        ("[reference]\ntimes_s = [0, 1]\nFg_N = [0, -5]\nFp_N = [0, 0]\n", ["Fg_N", "-5"]),
        ("[run]\nduration_s = 0\n", ["run", "duration_s = 0"]),
        ("[run]\ncontroller = 'lqr'\n", ["lqr", "known"]),
        ("[plant]\npreset = 'pork'\n", ["plant", "pork", "known"]),
        ("[plant]\nforceps.theta_deg = 99.0\n", ["plant", "theta_deg"]),
        ("[supervisor]\nFg_max_N = 0.0\n", ["supervisor", "Fg_max_N = 0.0", "> 0.0"]),
        ("[estimator]\nr_mm2 = 1.0\n", ["estimator", "name"]),
        ("[estimator]\nname = 'observer'\nr_mm3 = 1.0\n", ["estimator", "r_mm3"]),
        ("[estimator]\nname = 'kalman'\n", ["estimator", "kalman"]),
        ("[resection]\nstrategy = 'laser'\n", ["resection", "laser"]),
        ("[resection]\nrho = 1.5\n", ["resection", "rho = 1.5", "< 1"]),
        ("[reference]\nprofile = 'traction'\ncsv = 'x.csv'\n", ["reference", "one of"]),
        ("[reference]\ntimes_s = [0, 1]\nFg_N = [0]\nFp_N = [0, 0]\n", ["same length"]),
        ("[reference]\ntimes_s = [0, 1]\nFg_N = [0, 'a']\nFp_N = [0, 0]\n", ["Fg_N"]),
        ("[reference]\ntimes_s = [1, 0]\nFg_N = [0, 0]\nFp_N = [0, 0]\n", ["increase"]),
        ("[reference]\ncsv = 'missing.csv'\n", ["missing.csv"]),
        ("plant = 3\n", ["[plant] must be a table"]),
        ("[realtime]\nenabled = 1\n", ["realtime", "enabled = 1", "true or false"]),
        ("[realtime]\nrate_hz = 500.0\n", ["realtime", "rate_hz", "period_s"]),
        ("[realtime]\nfifo_priority = 120\n", ["realtime", "fifo_priority = 120", "<= 99"]),
        ("[serial]\nbaud = 'fast'\n", ["serial", "baud = 'fast'", "whole number"]),
        ("[serial]\nparity = 'E'\n", ["serial", "parity", "known"]),
        ("[pid\n", ["not valid TOML"]),
    ],
)
def test_a_bad_lab_file_is_one_line_naming_file_table_field_value(tmp_path, capsys, text, needles):
    cfg = tmp_path / "lab.toml"
    cfg.write_text(text)
    with pytest.raises(SettingsError) as exc:
        load(cfg)
    msg = str(exc.value)
    assert str(cfg) in msg and "\n" not in msg
    for n in needles:
        assert n in msg, (n, msg)
    rc = main(["simulate", "--config", str(cfg), "--out", str(tmp_path / "x")])
    assert one_error_line(capsys, rc) == f"traction: error: {msg}"
    assert not (tmp_path / "x" / "run.csv").exists()


def test_the_real_time_runner_from_the_file_flags_winning(tmp_path):
    cfg = tmp_path / "lab.toml"
    cfg.write_text("[plant]\nperiod_s = 0.002\n[realtime]\nenabled = true\nclock = 'sim'\n")
    out = tmp_path / "rt"
    assert main(["run", "--config", str(cfg), "--duration", "0.2", "--out", str(out)]) == 0
    timing = json.loads((out / "timing.json").read_text())
    assert (timing["rate_hz"], timing["clock"], timing["cycles"]) == (500.0, "sim", 100)
    assert json.loads((out / "meta.json").read_text())["realtime"]["clock"] == "sim"
    off = tmp_path / "off"  # simulate runs on the plant's own clock: [realtime] is run's
    assert main(["simulate", "--config", str(cfg), "--duration", "0.2", "--out", str(off)]) == 0
    assert not (off / "timing.json").exists()


def test_a_period_other_than_the_plants_is_an_error_naming_both(tmp_path, capsys):
    cfg = tmp_path / "lab.toml"
    cfg.write_text("[plant]\nperiod_s = 0.01\n[pid]\nperiod_s = 0.02\n")
    rc = main(["simulate", "--config", str(cfg), "--out", str(tmp_path / "x")])
    msg = one_error_line(capsys, rc)
    assert "0.02" in msg and "0.01" in msg and "period" in msg


def test_a_csv_reference_relative_to_the_file(tmp_path):
    (tmp_path / "targets.csv").write_text("t_s,Fg_N,Fp_N\n0,0,0\n1,0.2,0\n2,0.2,0.5\n")
    cfg = tmp_path / "lab.toml"
    cfg.write_text("[run]\ncontroller = 'pid'\n[reference]\ncsv = 'targets.csv'\n")
    s = spec(load(cfg))
    assert s.reference.duration_s == 2.0
    np.testing.assert_allclose(s.reference.preview(np.array([0.5, 1.5])), [[0.1, 0.0], [0.2, 0.25]])
    out = tmp_path / "run"
    assert main(["simulate", "--config", str(cfg), "--out", str(out)]) == 0
    log = RunLog.load(out)
    assert len(log) == 200
    np.testing.assert_allclose(log["Fp_target_N"][150], 0.25)


def test_from_a_log_without_a_spec_is_refused(tmp_path, capsys):
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "meta.json").write_text(json.dumps({"seed": 0}))
    rc = main(["run", "--from", str(tmp_path / "old"), "--out", str(tmp_path / "x")])
    assert "records no run spec" in one_error_line(capsys, rc)
    rc = main(["run", "--from", str(tmp_path / "nothing"), "--out", str(tmp_path / "x")])
    assert "cannot read" in one_error_line(capsys, rc)


def test_codegen_builds_for_the_lab_files_limits(tmp_path, capsys):
    """One owner reaches the compiled library: built from the file's [supervisor] limit, it
    loads for a run with that file and is refused, naming both values, for a run without."""
    cfg = tmp_path / "lab.toml"
    cfg.write_text("[supervisor]\nFg_max_N = 0.8\n[mpc]\nhorizon = 10\n")
    gen = tmp_path / "gen"
    assert main(["codegen", "--config", str(cfg), "--out", str(gen)]) == 0
    assert json.loads((gen / "manifest.json").read_text())["settings"]["Fg_max_N"] == 0.8
    run = ["simulate", "--controller", "mpc", "--solver", "generated", "--generated", str(gen)]
    run += ["--duration", "0.5"]
    assert main([*run, "--config", str(cfg), "--out", str(tmp_path / "ok")]) == 0
    capsys.readouterr()
    rc = main([*run, "--horizon", "10", "--out", str(tmp_path / "no")])
    assert "Fg_max_N: built 0.8, asked 1.0" in one_error_line(capsys, rc)
    cfg.write_text("[plant]\nperiod_s = 0.01\n")
    rc = main(["codegen", "--config", str(cfg), "--period", "0.002", "--out", str(gen)])
    msg = one_error_line(capsys, rc)
    assert "0.002" in msg and "0.01" in msg


def test_a_lab_file_reaches_every_run_of_a_study_under_the_studys_own(tmp_path, capsys):
    """study|compare --config: the file's settings in every run, the study's own winning (its
    theta, its campaign limits); [run], [reference] and a [plant] preset do not apply."""
    from traction.run import assemble
    from traction.studies import get_study
    from traction.studies.base import with_lab
    from traction.studies.resection import specs as resection_specs

    cfg = tmp_path / "lab.toml"
    cfg.write_text(
        "[plant]\nforceps.theta_deg = 10.0\ncamera.latency_s = 0.05\n[pid]\nkp1 = 12.0\n"
        "[supervisor]\nFg_max_N = 0.9\n[estimator]\nname = 'observer'\nr_mm2 = 2.0e-5\n"
        "[resection]\nrho = 0.7\n"
    )
    from traction.lab import for_studies

    tables = for_studies(cfg)
    step = with_lab(get_study("step").specs("pid", str(tmp_path)), tables)
    rig = assemble(step[0].rig_spec())
    assert rig.controller.settings.kp1 == 12.0 and rig.supervisor.settings.Fg_max_N == 0.9
    assert rig.settings.camera.latency_s == 0.05
    assert rig.settings.forceps.theta_deg == step[0].theta_deg != 10.0  # the study's theta
    faults = with_lab(get_study("faults").specs("pid+observer", str(tmp_path)), tables)
    fs = faults[0].rig_spec()
    assert fs.estimator_settings == {"r_mm2": 2.0e-5} and fs.supervisor["Fg_max_N"] == 0.9
    res = with_lab(resection_specs(1, ("chicken",), ("mpc",)), tables)[0]
    assert res.lab["resection"] == {"rho": 0.7}
    from traction.lab import apply
    from traction.run import RigSpec

    machine = assemble(apply(RigSpec(plant="chicken", resection="mpc"), res.lab)).controller
    assert machine.settings.rho == 0.7 and machine.settings.Fp0_N == 0.25  # chicken's own
    notes = []
    cfg.write_text("[run]\nseed = 1\n[plant]\npreset = 'beef'\ncamera.latency_s = 0.05\n")
    assert for_studies(cfg, note=notes.append) == {"plant": {"camera": {"latency_s": 0.05}}}
    assert "[run], [plant] preset left out" in notes[0]
    assert set(for_studies(DOCS_LAB)) == {
        "calibration",
        "plant",
        "pid",
        "mpc",
        "estimator",
        "supervisor",
        "resection",
    }
    cfg.write_text("[pid]\nkp1 = -1.0\n")
    rc = main(["study", "step", "--config", str(cfg), "--out", str(tmp_path / "s")])
    assert "kp1 = -1.0" in one_error_line(capsys, rc)


@pytest.mark.parametrize(
    "rig, needle",
    [
        ({}, "no 'plant'"),
        ({"plant": 5, "controller": "pid"}, "RigSpec.plant = 5"),
        ({"plant": "bench", "controller": "pid", "pid": [1, 2]}, "RigSpec.pid"),
        ({"plant": "bench", "controller": "pid", "reference": 42}, "RigSpec.reference = 42"),
        ({"plant": "bench", "controller": "pid", "seed": "a"}, "RigSpec.seed = 'a'"),
        ({"plant": "bench", "controller": "pid", "seed": 2**70}, "RigSpec.seed"),
        ({"plant": "bench", "controller": "pid", "duration_s": "x"}, "RigSpec.duration_s"),
        (
            {"plant": "bench", "controller": "pid", "reference": {"type": "PiecewiseLinear"}},
            "'times_s'",
        ),
        ({"plant": "bench", "controller": "pid", "supervisor": "x"}, "RigSpec.supervisor"),
        ({"plant": "bench", "controller": "pid", "mpc": {"horizon": "x"}}, "horizon"),
        ({"plant": "bench", "controller": "pid", "color": 1}, "unknown key"),
    ],
)
def test_from_a_tampered_log_is_one_line(tmp_path, capsys, rig, needle):
    run = tmp_path / "run"
    run.mkdir()
    (run / "meta.json").write_text(json.dumps({"rig": rig}))
    rc = main(["simulate", "--from", str(run), "--out", str(tmp_path / "x")])
    assert needle in one_error_line(capsys, rc)


def test_from_is_refused_where_it_would_mislead(tmp_path, capsys):
    """A binary file, the log's own folder as --out, a fault-campaign log, a resection with a
    --controller: each one line, nothing run."""
    (tmp_path / "bin.toml").write_bytes(bytes(range(256)))
    rc = main(["simulate", "--config", str(tmp_path / "bin.toml"), "--out", str(tmp_path / "x")])
    assert "not a text file" in one_error_line(capsys, rc)
    first = tmp_path / "first"
    assert main(["simulate", "--duration", "0.1", "--out", str(first)]) == 0
    capsys.readouterr()
    rc = main(["simulate", "--from", str(first), "--out", str(first)])
    assert "overwrite" in one_error_line(capsys, rc)
    fault = tmp_path / "fault"
    fault.mkdir()
    (fault / "meta.json").write_text(json.dumps({"scenario": "gauge_stuck", "seed": 1}))
    rc = main(["simulate", "--from", str(fault), "--out", str(tmp_path / "y")])
    assert "traction study faults" in one_error_line(capsys, rc)
    rc = main(["run", "--resection", "mpc", "--controller", "pid", "--out", str(tmp_path / "z")])
    assert "--controller with a resection" in one_error_line(capsys, rc)
