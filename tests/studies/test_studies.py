"""The paper's experiments as studies: calibration, trends, summaries, reproducibility."""

import dataclasses
import json
import pathlib
import re
from pathlib import Path

import numpy as np
import pytest

from traction.cli import main
from traction.metrics import run_metrics
from traction.runlog import RunLog
from traction.studies import StudyResult, run_study
from traction.studies.compare import compare, targets_table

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
    # the first round's calibration, on the bench it was made for (bench_ideal); the hard
    # bench's figures are the calibration study's (tests/studies/test_calibration.py)
    s = run_study("step", "pid", tmp_path, workers=1, progress=False, preset="bench_ideal")
    check_schema(s, "step")
    paper = {"Fg": (1.5, 1.6), "Fp": (0.5, 4.0)}
    for ch, (rise, disp) in paper.items():
        assert s["step"][ch]["rise_s"] == pytest.approx(rise, rel=0.25)
        assert s["step"][ch]["displacement_mm"] == pytest.approx(disp, rel=0.25)
    # the docs' step table (docs/bench.md) is this study's output, not a retyped estimate
    readme = (Path(__file__).resolve().parents[2] / "docs" / "bench.md").read_text()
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
    # the typed result: summary.json byte for byte, its rows as a table, its figure
    assert isinstance(one, StudyResult) and (one.study, one.controller) == ("traction", "pid")
    assert one.to_json() == (tmp_path / "a" / "summary.json").read_text()
    assert one.to_dict() == json.loads(one.to_json()) and dict(one) == one.summary
    # the dict run_study returned before, still: equal to the file's, JSON as it was
    assert one == json.loads((tmp_path / "a" / "summary.json").read_text())
    assert json.loads(json.dumps(one)) == one.to_dict()
    df = one.to_pandas()
    assert len(df) == len(one.rows) == 2 and list(df["theta_deg"]) == [10.0, 30.0]
    assert list(df["Fp.tracking.rms"]) == [r["Fp"]["tracking"]["rms"] for r in one.rows]
    fig = one.plot(tmp_path / "one.png")
    assert (tmp_path / "one.png").stat().st_size > 0
    (ax,) = fig.axes
    bars = [b.get_width() for b in ax.patches]
    want = [r[f]["tracking_true"]["rms"] for f in ("Fg", "Fp") for r in one.rows]
    assert bars == pytest.approx(want)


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
    argv = ["study", "step", "--out", str(tmp_path), "--quiet", "--workers", "1"]
    assert main([*argv, "--preset", "bench_ideal"]) == 0  # the first round's calibration
    out = capsys.readouterr().out
    assert len(re.findall(r"paper [0-9.]+ +(?:s|mm)", out)) == 4 and "OUTSIDE" not in out


def test_cli_rejects_bad_study_and_workers(capsys):
    with pytest.raises(SystemExit):
        main(["study", "nope"])
    with pytest.raises(SystemExit):
        main(["compare", "--workers", "0"])


@pytest.mark.usefixtures("generated_mpc")  # a property of the MPC's design, not its solver
def test_mismatch_study_is_offset_free_for_the_mpc(tmp_path):
    s = run_study(
        "mismatch",
        "mpc",
        tmp_path,
        workers=2,
        progress=False,
        thetas=(30.0,),
        levels=(-0.5, 0.5),
        preset="bench_ideal",  # offset-free is a property on a plant without play (backlash)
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


def _worst(fp_rms, fg_max, est=None):
    """A summary's worst case: true-force errors, and (default: the same) estimate-based."""
    true = {"Fp": {"rms": fp_rms}, "Fg": {"max": fg_max}}
    tr = {"Fp": {"rms": est[0]}, "Fg": {"max": est[1]}} if est else true
    return {f: {"tracking_true": true[f], "tracking": tr[f]} for f in ("Fp", "Fg")}


LIM = {"input_limit_violations": 0, "move_limit_violations": 0}


def _grasp(m10, m30):
    runs = [(10.0, m10), (30.0, m30)]
    return {
        "runs": [
            {"theta_deg": th, "freq_hz": 0.1, "Fg": {"tracking": {"max": m}}} for th, m in runs
        ],
        "limits": LIM,
    }


def test_targets_are_computed_from_the_summaries_bare_names_resolve_to_pairs():
    from traction.studies.compare import targets

    # an old script's keys: pid = pid+paper, mpc = mpc+observer; the estimate-based errors
    # differ from the true ones, and the traction targets read the true ones
    summaries = {
        "traction": {
            "pid": {"worst": _worst(0.04, 0.02, est=(1.0, 1.0)), "limits": LIM},
            "mpc": {
                "worst": _worst(0.01, 0.011, est=(1e-9, 1e-9)),
                "limits": {**LIM, "move_limit_violations": 2},
            },
        },
        "grasp": {"pid": _grasp(0.04, 0.05), "mpc": _grasp(0.004, 0.015)},
    }
    rows = targets(summaries)
    vals = [(r["value"], r["met"]) for r in rows]
    assert vals[0] == (pytest.approx(0.25), True)  # true F_p RMS 0.01 / 0.04 <= 0.3
    assert vals[1] == (None, None)  # no pid+observer: said so, not a crash
    assert rows[1]["missing"] == ["pid+observer"] and "pid+observer" in rows[1]["target"]
    assert vals[2] == (pytest.approx(0.55), False)  # true F_g max 0.011 / 0.02 > 0.5
    assert vals[3] == (pytest.approx(0.3), False)  # grasp, worst theta: 0.015 / 0.05
    assert vals[4] == (2, False)  # any violation fails
    assert len(vals) == 5
    assert "not measured: no pid+observer" in targets_table(rows)


def test_targets_and_contributions_on_pair_keys():
    from traction.studies.compare import contributions, contributions_table, targets

    summaries = {
        "traction": {
            "pid+paper": {"worst": _worst(0.08, 0.04), "limits": LIM},
            "pid+observer": {"worst": _worst(0.04, 0.03), "limits": LIM},
            "mpc+observer": {"worst": _worst(0.016, 0.01), "limits": LIM},
        }
    }
    rows = targets(summaries)
    assert [r["limit"] for r in rows[:3]] == [0.3, 0.5, 0.5]
    assert [r["value"] for r in rows[:3]] == pytest.approx([0.2, 0.4, 0.25])
    assert all(r["met"] for r in rows)
    est, ctrl, both = contributions(summaries)
    assert (est["from"], est["to"]) == ("pid+paper", "pid+observer")
    assert est["Fp_rms_true_N"]["ratio"] == pytest.approx(0.5)  # the estimator's part
    assert ctrl["Fp_rms_true_N"]["ratio"] == pytest.approx(0.4)  # the controller's part
    assert both["Fg_max_true_N"]["ratio"] == pytest.approx(0.25)
    del summaries["traction"]["pid+observer"]
    est, ctrl, both = contributions(summaries)
    assert est["missing"] == ["pid+observer"] and "missing" not in both
    assert "not compared: no pid+observer" in contributions_table([est, ctrl, both])


def test_compare_keys_follow_the_names_given_and_pairs_run_their_estimator(tmp_path, monkeypatch):
    from tests.studies.test_figures import capture_figures, check_figure

    figures = capture_figures(monkeypatch)
    s = compare(tmp_path, ["pid+paper", "pid+observer"], ["step"], workers=1, progress=False)
    assert figures  # the step study's figures, each checked
    for path, fig in figures:
        check_figure(fig, path)
    assert list(s["step"]) == ["pid+paper", "pid+observer"]
    saved = json.loads((tmp_path / "summary.json").read_text())["summaries"]
    for name, est in (("pid+paper", "paper"), ("pid+observer", "observer")):
        assert (saved["step"][name]["controller"], saved["step"][name]["estimator"]) == (
            "pid",
            est,
        )
        run = tmp_path / name / "step" / "runs" / "step_Fg"
        assert RunLog.load(run).meta["estimator"] == est  # what really ran
    report = (tmp_path / "report.md").read_text()
    assert "| pid+observer |" in report and "Controller x estimator pairs" in report
    # the run time, wall and CPU, in the report and the summary (4 runs: 2 steps x 2 pairs)
    timing = json.loads((tmp_path / "summary.json").read_text())["timing"]
    assert timing["runs"] == 4 and timing["workers"] == 1
    assert timing["wall_s"] > 0 and timing["cpu_s"] > 0
    assert "## Run time" in report and "CPU-minutes" in report


def test_compare_resection_strategies_follow_the_pairs_controllers():
    from traction.studies import REGISTRY

    def resection_strategies(pairs):  # what compare's resection runs for these pairs
        return {s.strategy for s in REGISTRY["resection"].specs(None, None, controllers=pairs)}

    assert resection_strategies(["pid+observer"]) == resection_strategies(["pid"])
    assert set(resection_strategies(["pid+paper", "mpc+observer"])) == {
        "distance",
        "pid-locked",
        "pid-decoupled",
        "mpc",
    }


@pytest.mark.parametrize(
    "bad, says",
    [
        ("pid+nope", "unknown estimator 'nope'"),
        ("pid,nope+paper", "unknown controller 'nope'"),
        ("pid+paper+observer", "expected CONTROLLER[+ESTIMATOR]"),
        ("pid,pid", "given twice"),
    ],
)
def test_cli_compare_rejects_a_bad_pair_in_one_line(bad, says, tmp_path, capsys):
    out = tmp_path / "cmp"
    assert main(["compare", "--controllers", bad, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert says in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not out.exists()  # nothing ran


def test_cli_compare_default_is_the_pairs():
    from traction.cli import build_parser

    ns = build_parser().parse_args(["compare"])
    assert ns.controllers == "pid+paper,pid+observer,mpc+observer,mpc-adaptive+observer"


def test_fault_campaign_runs_a_pair_on_its_estimator(tmp_path):
    from traction.studies import faults
    from traction.studies.base import execute

    assert "solver_failure_burst" in [s.label for s in faults.specs("mpc+observer")]
    (spec,) = faults.specs("pid+observer", str(tmp_path), ["camera_loss_20pct"], short=True)
    row = execute(spec)["scenario_row"]
    assert row["controller"] == "pid+observer" and row["detected"]
    assert RunLog.load(tmp_path / "runs" / "camera_loss_20pct").meta["estimator"] == "observer"


def test_a_run_that_loses_the_tissue_is_counted_and_fails_the_outcome_target():
    """The step study's 1 N pull at a 0.2 N grasp is beyond chicken's grip (0.1 + 2 F_g =
    0.5 N): the plant's slip must show in the run's entry, the summary and the targets."""
    from traction.studies.base import run_specs
    from traction.studies.compare import targets
    from traction.studies.step import STUDY as STEP
    from traction.studies.summary import base_summary, run_entry

    spec = dataclasses.replace(
        [s for s in STEP.specs("pid") if s.label == "step_Fp"][0], preset="chicken"
    )
    (res,) = run_specs([spec], 1, False)
    assert res["limits"]["slips"] == 1 and res["limits"]["splits"] == 0
    # the supervisor sees the lost grasp too: its reactions are counted beside the slip
    assert res["limits"]["supervisor_reactions"] >= 1
    lim = base_summary("step", "pid", [run_entry(res)])["limits"]
    assert (lim["runs"], lim["runs_tissue_lost"], lim["slips"]) == (1, 1, 1)
    ok = {**lim, "runs_tissue_lost": 0, "slips": 0}
    rows = targets({"step": {"pid": {"limits": lim}, "mpc": {"limits": ok}}})
    lost = next(r for r in rows if "lost the tissue" in r["target"])
    assert (lost["value"], lost["met"]) == (1, False)  # one pair's slip fails every pair's row


def test_the_report_shows_the_studies_own_tables_and_figures(tmp_path, monkeypatch):
    """The estimator comparison and the identification table were only in per-pair
    table.md files; the report now carries them, and links every figure a study wrote;
    every figure the two studies drew has data in each panel, units and a legend."""
    from tests.studies.test_figures import capture_figures, check_figure

    figures = capture_figures(monkeypatch)
    # the cases the rows below are read from (the bench cases are the same code on another plant)
    options = {"identification": {"cases": ("chicken", "beef")}, "estimation": {"thetas": (30.0,)}}
    compare(
        tmp_path,
        ["pid"],
        ["identification", "estimation"],
        workers=1,
        progress=False,
        options=options,
    )
    names = {pathlib.Path(path).name for path, _ in figures}
    assert {"identification_kt.png", "estimation_Fp.png"} <= names
    for path, fig in figures:
        check_figure(fig, path)
    report = (tmp_path / "report.md").read_text()
    assert "| chicken | viscoelastic | estimate |" in report
    assert "| beef | kelvin_voigt | truth |" in report
    assert "![identification pid identification_kt](pid/identification/identification_kt.png)" in (
        report
    )
    for link in re.findall(r"\]\(([^)]+\.png)\)", report):
        assert (tmp_path / link).exists(), link  # every figure linked exists
    # the estimators side by side, one row per pair, their numbers the study's own
    est = json.loads((tmp_path / "pid" / "estimation" / "summary.json").read_text())
    assert "## Estimators side by side" in report
    section = report.split("## Estimators side by side", 1)[1]
    row = next(ln for ln in section.splitlines() if ln.startswith("| pid | "))
    assert f"{est['estimators']['observer']['Fp']['rms']:.4f}" in row
    assert f"{est['observer_over_paper_Fp_rms']:.3f}" in row


def test_a_step_scaled_to_a_tissues_grip_is_not_judged_against_the_paper(tmp_path, capsys):
    assert main(["study", "step", "--preset", "chicken", "--out", str(tmp_path), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "F_p* scaled to the tissue's grip" in out and "scaled by as little as 0.250" in out
    step_lines = [ln for ln in out.splitlines() if "paper" in ln and "rise" in ln]
    assert step_lines and not any(ln.rstrip().endswith(("ok", "OUTSIDE 25 %")) for ln in step_lines)
