"""The robustness study: seeds per draw, summary structure and its invariants, the CLI's errors."""

import json
import statistics

import pytest

from traction.cli import main
from traction.studies import robustness as rb
from traction.supervisor import SupervisorSettings

SHORT = 9.0  # s: one second of the pulling phase is enough to score


def test_specs_pair_the_seeds_and_cycle_theta():
    sp = rb.specs(["pid", "mpc"], draws=4, base_seed=10, duration_s=SHORT)
    assert [s.controller for s in sp] == ["pid+paper"] * 4 + ["mpc+observer"] * 4
    assert [s.seed for s in sp] == [10, 11, 12, 13] * 2
    assert [s.theta_deg for s in sp[:4]] == [10.0, 30.0, 50.0, 10.0]
    assert sp[0].window == (8.0, SHORT) and sp[0].duration_s == SHORT
    assert rb.specs(draws=1)[0].duration_s == 25.0 and rb.specs(draws=1)[0].window == (8.0, 25.0)
    assert len({s.label for s in sp}) == len(sp)


@pytest.mark.parametrize(
    "kwargs",
    [{"draws": 0}, {"draws": "abc"}, {"pairs": ["pid+nope"]}, {"pairs": [" "]}, {"duration_s": 8}],
)
def test_bad_specs_are_value_errors(kwargs):
    with pytest.raises(ValueError):
        rb.specs(**kwargs)


def test_summary_structure_and_invariants(tmp_path):
    kw = dict(pairs=["pid+paper"], draws=3, base_seed=5, duration_s=SHORT, progress=False)
    s = rb.run(tmp_path / "a", workers=1, **kw)
    assert s["study"] == "robustness" and s["draws"] == 3 and s["seeds"] == [5, 6, 7]
    assert list(s["pairs"]) == ["pid+paper"] and len(s["runs"]) == 3
    lim = SupervisorSettings()
    assert s["limits"] == {"Fg_max_N": lim.Fg_max_N, "Fp_max_N": lim.Fp_max_N}
    p = s["pairs"]["pid+paper"]
    for k in rb.METRICS:
        d = p[k]
        assert set(d) == {"median", "p95", "worst"}
        assert d["median"] <= d["p95"] <= d["worst"]
        assert d["worst"] == max(r[k] for r in s["runs"])
    for k in rb.COUNTS:
        assert 0.0 <= p[k]["fraction"] <= 1.0
        assert p[k]["count"] == sum(1 for r in s["runs"] if r[k])
    for r in s["runs"]:
        kinds = [e[1] for e in r["tissue_events"]]
        for k in rb.TISSUE_EVENTS:
            assert r[k] == kinds.count(k)
        assert r["Fp_limit_exceeded"] == (r["Fp_true_peak_N"] > lim.Fp_max_N)
        assert r["Fg_limit_exceeded"] == (r["Fg_true_peak_N"] > lim.Fg_max_N)
    assert s["paired"] is None  # no challenger
    saved = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert {"study", "draws", "seeds", "pairs", "runs"} <= set(saved)
    table = (tmp_path / "a" / "table.md").read_text()
    assert "| pid+paper | 3 |" in table
    for fig in ("robustness_boxes.png", "robustness_ecdf.png"):
        assert (tmp_path / "a" / fig).stat().st_size > 0
    # the same seeds give the same summary in a process pool
    two = rb.run(tmp_path / "b", workers=2, **kw)
    assert two["pairs"] == s["pairs"] and two["runs"] == s["runs"]


def test_paired_ratio_and_counts_from_scripted_runs():
    runs = [
        {"pair": pair, "seed": seed, "Fp_track_true_rms_N": v}
        for pair, vals in (("pid+paper", (0.2, 0.4)), ("mpc+observer", (0.1, 0.5)))
        for seed, v in zip((1, 2), vals, strict=True)
    ]
    pairs = {
        p: {
            "Fp_track_true_rms_N": rb.distribution(
                [r["Fp_track_true_rms_N"] for r in runs if r["pair"] == p]
            )
        }
        for p in ("pid+paper", "mpc+observer")
    }
    out = rb.paired(pairs, runs)
    # the p95 of each side by the standard library's own linear ("inclusive") quantiles,
    # another implementation than the study's (issue 32: it restated the arithmetic)
    p95 = {k: statistics.quantiles(v, n=20, method="inclusive")[18] for k, v in
           (("mpc", (0.1, 0.5)), ("pid", (0.2, 0.4)))}  # fmt: skip
    assert out["p95_ratio"] == pytest.approx(p95["mpc"] / p95["pid"])
    assert out["challenger_lower_draws"] == 1 and out["paired_draws"] == 2
    assert rb.distribution([None, 1.0]) == {"median": 1.0, "p95": 1.0, "worst": 1.0}


@pytest.mark.parametrize(
    "args",
    [["--draws", "0"], ["--draws", "abc"], ["--draws", "2", "--controllers", "pid+bogus"]],
)
def test_cli_bad_input_is_a_one_line_error(args, tmp_path, capsys):
    assert main(["study", "robustness", *args, "--out", str(tmp_path), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("traction: error:") and "\n" not in err
    assert not any(tmp_path.iterdir())


def test_cli_parses_the_study_options():
    from traction.cli import build_parser

    ns = build_parser().parse_args(
        ["study", "robustness", "--draws", "3", "--controllers", "pid,mpc", "--seed", "4"]
    )
    assert (ns.name, ns.draws, ns.controllers, ns.seed, ns.preset) == (
        "robustness",
        "3",
        "pid,mpc",
        "4",
        None,  # no --preset: the study's own (robustness: bench)
    )
    assert rb.parse_pairs(ns.controllers) == ["pid+paper", "mpc+observer"]
    assert rb.parse_pairs(None) == list(rb.DEFAULT_PAIRS)
