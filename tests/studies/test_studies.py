"""The paper's experiments as studies: calibration, trends, summaries, reproducibility."""

import json
import re
from pathlib import Path

import numpy as np
import pytest

from traction.cli import main
from traction.io.runlog import RunLog
from traction.metrics import run_metrics
from traction.studies import run_study
from traction.studies.compare import compare

WORST_KEYS = {"tracking", "estimation", "tracking_true"}


def check_schema(summary, study):
    assert summary["study"] == study and summary["controller"] == "pid"
    for f in ("Fg", "Fp"):
        assert set(summary["worst"][f]) == WORST_KEYS
        for k in WORST_KEYS:
            assert set(summary["worst"][f][k]) == {"mean", "rms", "max"}
    for r in summary["runs"]:
        assert {"theta_deg", "seed", "Fg", "Fp"} <= set(r)


def test_step_study_at_its_defaults_is_within_25_percent_of_the_paper(tmp_path):
    s = run_study("step", "pid", tmp_path, workers=1, progress=False)
    check_schema(s, "step")
    paper = {"Fg": (1.5, 1.6), "Fp": (0.5, 4.0)}
    for ch, (rise, disp) in paper.items():
        assert s["step"][ch]["rise_s"] == pytest.approx(rise, rel=0.25)
        assert s["step"][ch]["displacement_mm"] == pytest.approx(disp, rel=0.25)
    # the README's calibration table is this study's output, not a retyped estimate
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    rows = re.findall(
        r"\| F_(g|p) step [^|]+\| ([0-9.]+) (?:s|mm) \| ([0-9.]+) (?:s|mm) \|", readme
    )
    got = {
        ("g", 0): s["step"]["Fg"]["rise_s"],
        ("g", 1): s["step"]["Fg"]["displacement_mm"],
        ("p", 0): s["step"]["Fp"]["rise_s"],
        ("p", 1): s["step"]["Fp"]["displacement_mm"],
    }
    assert len(rows) == 4
    for i, (ch, sim, _) in enumerate(rows):
        assert float(sim) == pytest.approx(got[(ch, i % 2)], abs=0.006)
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["step"]["Fg"]["rise_s"] == s["step"]["Fg"]["rise_s"]
    assert (tmp_path / "step_responses.png").stat().st_size > 0
    assert "within 25 %" in (tmp_path / "table.md").read_text()


def test_grasp_tracking_error_grows_with_frequency(tmp_path):
    s = run_study("grasp", "pid", tmp_path, workers=2, progress=False, thetas=(30.0,), periods=1.0)
    check_schema(s, "grasp")
    rms = [e for _, e in s["Fg_tracking_rms_by_freq"]["30"]]
    assert len(rms) == 3 and rms[0] < rms[1] < rms[2]
    assert all(r["freq_hz"] > 0 for r in s["runs"])
    for name in ("grasp_forces.png", "grasp_errors.png", "table.md", "summary.json"):
        assert (tmp_path / name).exists()


def test_pull_study_reports_coupling_drift_from_its_logs(tmp_path):
    s = run_study(
        "pull",
        "pid",
        tmp_path,
        workers=1,
        progress=False,
        thetas=(10.0, 50.0),
        freqs=(0.1,),
        periods=1.0,
    )
    check_schema(s, "pull")
    for r in s["runs"]:
        log = RunLog.load(tmp_path / "runs" / r["label"])  # independent recompute from disk
        t, fg = log["t_s"], log["Fg_true_N"]
        pull = t >= 5.0
        assert r["coupling_drift_N"] == pytest.approx(np.abs(fg[pull] - fg[pull][0]).max())
        m = run_metrics(log.columns, 5.0, None)
        assert r["Fp"]["tracking"]["rms"] == pytest.approx(m["Fp"]["tracking"]["rms"])
        assert np.all(log["u2_applied_mm_s"][pull] == 0.0)  # upper driver locked
    # F_g = G F_d: the same pull drifts the grasp more where G is larger
    d = {r["theta_deg"]: r["coupling_drift_N"] for r in s["runs"]}
    assert d[50.0] > 1.5 * d[10.0] > 0
    assert s["worst_coupling_drift_N"] == max(d.values())


def test_traction_study_repeats_differ_by_seed_and_worst_is_the_max(tmp_path):
    s = run_study(
        "traction", "pid", tmp_path, workers=1, progress=False, thetas=(30.0,), seeds=(1, 2)
    )
    check_schema(s, "traction")
    a, b = (r["Fp"]["tracking"]["rms"] for r in s["runs"])
    assert a != b
    assert s["worst"]["Fp"]["tracking"]["rms"] == max(a, b)
    assert s["window_s"] == [8.0, 25.0]


def test_same_seeds_same_summary_whatever_the_worker_count(tmp_path):
    kw = dict(progress=False, thetas=(10.0, 30.0), seeds=(1,))
    one = run_study("traction", "pid", tmp_path / "a", workers=1, **kw)
    two = run_study("traction", "pid", tmp_path / "b", workers=2, **kw)
    assert one["runs"] == two["runs"] and one["worst"] == two["worst"]


def test_compare_writes_a_side_by_side_report(tmp_path):
    compare(
        tmp_path,
        ["pid"],
        ["step", "traction"],
        workers=2,
        progress=False,
        options={"traction": {"thetas": (30.0,), "seeds": (1,)}},
    )
    report = (tmp_path / "report.md").read_text()
    assert "## Headline: simultaneous traction" in report
    assert "| pid |" in report and "Fp step rise" in report
    assert (tmp_path / "pid" / "traction" / "summary.json").exists()
    for line in report.splitlines():
        if line.startswith("!["):
            assert (tmp_path / line.split("](")[1].rstrip(")")).exists()


def test_cli_study_prints_the_calibration(tmp_path, capsys):
    assert main(["study", "step", "--out", str(tmp_path), "--quiet", "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert out.count("paper") == 4 and "OUTSIDE" not in out


def test_cli_rejects_bad_study_and_workers(capsys):
    with pytest.raises(SystemExit):
        main(["study", "nope"])
    with pytest.raises(SystemExit):
        main(["compare", "--workers", "0"])


def test_mismatch_study_is_offset_free_for_the_mpc(tmp_path):
    s = run_study(
        "mismatch", "mpc", tmp_path, workers=2, progress=False, thetas=(30.0,), levels=(-0.5, 0.5)
    )
    assert set(s["steady_state_error_by_level_N"]) == {"-50%", "+50%"}
    for lv in s["steady_state_error_by_level_N"].values():
        assert lv["Fg"] < 0.01 and lv["Fp"] < 0.01
        assert lv["Fg_true"] < 0.01 and lv["Fp_true"] < 0.01
    assert s["limits"]["input_limit_violations"] == 0
    assert s["limits"]["move_limit_violations"] == 0
    # the controller really had the wrong model: it is in the run's metadata
    meta = json.loads((tmp_path / "runs" / "th30_kt-50pct" / "meta.json").read_text())
    assert meta["controller_model"]["kt_N_per_mm"] == pytest.approx(0.125)
    assert (tmp_path / "mismatch_steady_state.png").exists()


def test_targets_are_computed_from_the_summaries():
    from traction.studies.compare import targets

    def worst(fp_rms, fg_max):
        return {"Fp": {"tracking": {"rms": fp_rms}}, "Fg": {"tracking": {"max": fg_max}}}

    lim = {"input_limit_violations": 0, "move_limit_violations": 0}
    summaries = {
        "traction": {
            "pid": {"worst": worst(0.04, 0.02), "limits": lim},
            "mpc": {"worst": worst(0.006, 0.011), "limits": {**lim, "move_limit_violations": 2}},
        },
        "grasp": {
            "pid": {
                "runs": [
                    {"theta_deg": 10.0, "freq_hz": 0.1, "Fg": {"tracking": {"max": 0.04}}},
                    {"theta_deg": 30.0, "freq_hz": 0.1, "Fg": {"tracking": {"max": 0.05}}},
                ],
                "limits": lim,
            },
            "mpc": {
                "runs": [
                    {"theta_deg": 10.0, "freq_hz": 0.1, "Fg": {"tracking": {"max": 0.004}}},
                    {"theta_deg": 30.0, "freq_hz": 0.1, "Fg": {"tracking": {"max": 0.015}}},
                ],
                "limits": lim,
            },
        },
    }
    vals = [(r["value"], r["met"]) for r in targets(summaries)]
    assert vals[0] == (pytest.approx(0.15), True)  # 0.006 / 0.04 <= 0.2
    assert vals[1] == (pytest.approx(0.55), False)  # 0.011 / 0.02 > 0.5
    assert vals[2] == (pytest.approx(0.3), False)  # worst theta: 0.015 / 0.05
    assert vals[3] == (2, False)  # any violation fails
    assert len(vals) == 4
