"""The study protocol: every study in the registry, ``run_study``, ``traction study`` and
``traction compare`` through it alone (a study they have never heard of runs and reports),
and the studies' imports (no command line, no cycle through the machinery)."""

import ast
import json
from pathlib import Path

import pytest

import traction.studies as studies
from traction.cli import main
from traction.studies import REGISTRY, STUDIES, get_study, run_study
from traction.studies.compare import compare
from traction.studies.protocol import RunStudy, Study

STUDIES_DIR = Path(studies.__file__).parent


def test_every_study_is_in_the_registry_under_its_name():
    assert all(isinstance(s, Study) for s in REGISTRY.values())
    assert all(name == s.name and s.title for name, s in REGISTRY.items())
    for name in ("resection", "faults", "robustness", "calibration"):
        assert name in REGISTRY
    assert STUDIES == {n: s for n, s in REGISTRY.items() if s.per_controller}
    # run once for all controllers: the resection (every strategy), robustness, calibration
    assert {n for n, s in REGISTRY.items() if not s.per_controller} == {
        "resection",
        "robustness",
        "calibration",
    }
    # compare's default: every study but the robustness and the calibration (as before)
    assert [n for n, s in REGISTRY.items() if s.in_compare] == [*STUDIES, "resection"]
    assert all(isinstance(s, RunStudy) for s in STUDIES.values())


def test_an_unknown_study_and_a_preset_where_it_does_not_apply_are_one_line_errors(
    tmp_path, capsys
):
    with pytest.raises(ValueError, match="unknown study 'nope'"):
        get_study("nope")
    with pytest.raises(ValueError, match="runs its own presets"):
        get_study("identification").specs("pid", None, preset="bench")
    out = tmp_path / "id"
    assert main(["study", "identification", "--preset", "bench", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "does not apply" in err and err.count("\n") == 1
    assert not out.exists()  # nothing ran


class _Run:
    """A spec that runs itself: no plant, one number from its seed."""

    def __init__(self, who: str, seed: int) -> None:
        self.who, self.seed = who, seed

    def run(self) -> dict:
        return {"who": self.who, "value": 10 * self.seed}


class _Toy(Study):
    """A study nothing in compare or the command line knows by name."""

    name = "toy"
    title = "A toy study"
    per_controller = False
    in_compare = False
    report_order = 0  # before every other study's own section

    def specs(self, controller, out_dir=None, controllers=None, seeds=2):
        return [_Run(c, s) for c in controllers or ["pid"] for s in range(seeds)]

    def summarize(self, controller, results, out_dir):
        summary = {"runs": results, "total": sum(r["value"] for r in results)}
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        (Path(out_dir) / "summary.json").write_text(json.dumps(summary))
        return summary

    def report(self, summary, out):
        return f"## {self.title}\n\ntotal {summary['total']}\n"

    def cli_options(self, args):
        return {} if args.seeds is None else {"seeds": args.seeds}


@pytest.fixture
def toy(monkeypatch):
    monkeypatch.setitem(REGISTRY, "toy", _Toy())
    return REGISTRY["toy"]


def test_run_study_and_compare_take_a_new_study_through_the_protocol(toy, tmp_path):
    s = run_study("toy", "ignored", tmp_path / "one", workers=1, progress=False, seeds=3)
    assert s["total"] == 30 and [r["who"] for r in s["runs"]] == ["pid"] * 3
    assert (tmp_path / "one" / "summary.json").exists()
    summaries = compare(tmp_path / "cmp", ["pid", "mpc"], ["toy"], workers=1, progress=False)
    # once for all controllers: given them, one summary under the study's name
    assert summaries["toy"]["total"] == 20
    assert [r["who"] for r in summaries["toy"]["runs"]] == ["pid", "pid", "mpc", "mpc"]
    report = (tmp_path / "cmp" / "report.md").read_text()
    assert "## A toy study\n\ntotal 20" in report
    saved = json.loads((tmp_path / "cmp" / "summary.json").read_text())
    assert saved["summaries"]["toy"]["total"] == 20 and saved["targets"] == []
    # its own section stands where its report_order puts it, after the limits
    assert report.index("## Limits") < report.index("## A toy study") < report.index("## Run time")


def test_traction_study_dispatches_through_the_registry(toy, tmp_path, monkeypatch, capsys):
    from traction import cli

    parser = cli.build_parser()
    argv = ["study", "step", "--seeds", "4", "--out", str(tmp_path), "--quiet", "--workers", "1"]
    args = parser.parse_args(argv)
    args.name = "toy"  # the parser's choices are its own: the dispatch is the registry's
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert out == f"study toy: 4 runs -> {tmp_path / 'summary.json'}\n"


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names}
    return out


@pytest.mark.parametrize("path", sorted(STUDIES_DIR.glob("*.py")), ids=lambda p: p.stem)
def test_no_study_module_imports_the_command_line(path):
    assert not {m for m in _imports(path) if m == "traction.cli" or m.startswith("traction.cli.")}


def test_the_machinery_imports_no_study():
    """The runner, the summaries and the protocol import no study (a study imports them)."""
    studies_of = {f"traction.studies.{n}" for n in ("faults", "resection", "compare", "targets")}
    studies_of |= {"traction.studies"}  # the package: the registry of every study
    for name in ("base", "summary", "protocol"):
        assert not (_imports(STUDIES_DIR / f"{name}.py") & studies_of), name


def test_every_studys_runs_are_one_spec_family_each_a_rig_spec():
    """Issue 28: one spec family. Every study's runs are StudyRuns, and what each runs is a
    RigSpec the composition root takes (built here, not run)."""
    from traction.run import RigSpec
    from traction.studies.base import StudyRun

    options = {"robustness": {"draws": 2}, "calibration": {"seeds": 1}}
    for name, study in REGISTRY.items():
        controller = "pid" if study.per_controller else None
        runs = study.specs(controller, None, **options.get(name, {}))
        assert runs, name
        for r in runs:
            assert isinstance(r, StudyRun), (name, type(r))
            assert isinstance(r.rig_spec(), RigSpec), (name, r.label)
            assert isinstance(r.label, str) and r.label
