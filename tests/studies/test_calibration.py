"""The hard bench against the paper's hardware figures (``traction study calibration``)."""

import json

import pytest

from traction.cli import main
from traction.studies import calibration as cal
from traction.studies.base import run_specs

#: the figures the bench reproduces within tolerance on every one of the study's five drawn
#: forceps (docs/bench.md); pull_est_max_N and step_Fg_rise_s hold on the median only
#: (their spread over forceps crosses the tolerance), the rest are the known misses
REPRODUCED = ("drift_th10_N", "step_Fg_mm", "step_Fp_mm")


@pytest.fixture(scope="module")
def quick_summary(tmp_path_factory):
    out = tmp_path_factory.mktemp("cal")
    # the runs the tested figures come from: the steps, the 1/30 Hz pull at theta 10 (drift)
    # and the 1/10 Hz pull at theta 50 (its estimation error, against the ideal bench's)
    keep = ("step_", "pull_th10_f0.0333", "pull_th50_f0.1000")
    specs = [s for s in cal.specs(seeds=1, quick=True) if s.label.startswith(keep)]
    assert len(specs) == 4
    return cal.summarize(cal.PAIR, run_specs(specs, workers=2, progress=False), out)


def test_the_reproduced_hardware_figures_hold_on_a_drawn_forceps(quick_summary):
    """(One forceps, the headline runs only: the test's budget; the study runs five.)"""
    rows = {r["figure"]: r for r in quick_summary["table"]}
    assert set(rows) == {k for k, *_ in cal.FIGURES}
    for key in REPRODUCED:
        r = rows[key]
        assert r["ok"], f"{key}: bench {r['bench']:.3f} vs paper {r['paper']} ({r['ratio']:.2f})"
    # ok means within the tolerance of the paper's figure, and nothing else
    measured = [r for r in rows.values() if r["bench"] is not None]
    assert len(measured) >= 7
    for r in measured:
        assert r["ok"] == (abs(r["bench"] / r["paper"] - 1) <= r["tolerance"])


def test_the_hard_bench_is_harder_than_the_ideal_one(quick_summary):
    """The departures are what raises the pull's estimation error toward the hardware's: the
    same run on the first round's bench errs several times less."""
    spec = next(
        s
        for s in cal.specs(seeds=1, quick=True, preset="bench_ideal")
        if s.extra["kind"] == "pull" and s.theta_deg == 50.0 and s.freq_hz == cal.FAST
    )
    ideal = run_specs([spec], workers=1, progress=False)[0]["metrics"]["Fp"]["estimation"]["max"]
    hard = {r["figure"]: r["bench"] for r in quick_summary["table"]}["pull_est_max_N"]
    assert hard > 2.5 * ideal


def test_cli_prints_the_table_and_bad_input_is_one_line(tmp_path, capsys):
    assert main(["study", "calibration", "--seeds", "0", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "seeds" in err and "Traceback" not in err
    with pytest.raises(SystemExit):
        main(["study", "calibration", "--preset", "nope"])


def test_summary_json_round_trips(quick_summary, tmp_path):
    cal.write_outputs(tmp_path, quick_summary, cal.table(quick_summary), "t")
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert [r["figure"] for r in saved["table"]] == [k for k, *_ in cal.FIGURES]
    assert "| ok |" in (tmp_path / "table.md").read_text()
    cal.plot(quick_summary, tmp_path / "calibration.png")
    assert (tmp_path / "calibration.png").stat().st_size > 10_000


def test_no_figure_stands_on_a_troubled_run(quick_summary):
    """The figures come from runs with no fallback, no supervisor reaction, no tissue
    failure; a run with one is named in the summary and clears all_ok."""
    assert quick_summary["troubled_runs"] == {}
    clean = {"events": [(1.0, "camera_degraded", "")], "limits": {"fallback_steps": 0}}
    held = {"events": [(2.0, "gauge_noisy", "x")], "limits": {"fallback_steps": 3}}
    assert cal.troubles(clean) == []
    assert cal.troubles(held) == ["gauge_noisy", "3 fallback steps"]
    fake = dict(quick_summary, troubled_runs={"pull_x": ["gauge_noisy"]}, runs=4)
    assert "1 of 4 runs" in cal.table(fake) and "pull_x (gauge_noisy)" in cal.table(fake)


def test_out_naming_a_file_is_a_clear_error_before_any_run(tmp_path, capsys):
    f = tmp_path / "a_file"
    f.write_text("")
    with pytest.raises(SystemExit) as exc:
        main(["study", "calibration", "--quick", "--seeds", "1", "--out", str(f)])
    assert exc.value.code == 2
    assert "exists and is not a folder" in capsys.readouterr().err
