"""The CLI: bad input and unwritable output are one `traction: error:` line (no traceback,
nonzero exit); the supervisor's force limits come from the flags and the settings file."""

import json
import os

import pytest

from traction.cli import main
from traction.runlog import RunLog


def one_error_line(capsys, rc, *needles):
    err = capsys.readouterr().err
    assert rc != 0
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.startswith("traction: error:")]
    assert len(lines) == 1, err
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def test_out_under_a_file_is_a_clear_error(tmp_path, capsys):
    f = tmp_path / "a_file"
    f.write_text("")
    rc = main(["simulate", "--duration", "0.1", "--out", str(f / "sub")])
    one_error_line(capsys, rc, "--out", "is not a folder")
    rc = main(["codegen", "--out", str(f / "sub")])
    one_error_line(capsys, rc, "--out", "is not a folder")


def test_codegen_out_naming_a_file_is_a_clear_error(tmp_path, capsys):
    f = tmp_path / "a_file"
    f.write_text("")
    with pytest.raises(SystemExit) as exc:
        main(["codegen", "--out", str(f)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "traction: error: --out" in err and "Traceback" not in err


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_out_in_a_read_only_folder_is_a_clear_error(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        rc = main(["simulate", "--duration", "0.1", "--out", str(ro / "run")])
    finally:
        ro.chmod(0o755)
    one_error_line(capsys, rc, "--out", "permission denied")


def test_an_unknown_preset_in_the_settings_file_is_a_clear_error(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[plant]\npreset = "nonsense"\n')
    rc = main(["simulate", "--config", str(cfg), "--duration", "0.1", "--out", str(tmp_path / "x")])
    line = one_error_line(capsys, rc, "nonsense", "preset")
    for name in ("bench", "chicken", "beef"):
        assert name in line
    assert not (tmp_path / "x").exists()


def test_a_preset_in_the_settings_file_chooses_the_tissue(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[plant]\npreset = "chicken"\n')
    out = tmp_path / "x"
    assert main(["simulate", "--config", str(cfg), "--duration", "0.05", "--out", str(out)]) == 0
    meta = json.loads((out / "meta.json").read_text())
    assert '"preset": "chicken"' in json.dumps(meta["plant"])
    rc = main(["simulate", "--config", str(cfg), "--preset", "beef", "--out", str(out)])
    one_error_line(capsys, rc, "chicken", "beef")


def test_a_duration_shorter_than_one_period_is_a_clear_error(tmp_path, capsys):
    rc = main(["simulate", "--duration", "1e-6", "--out", str(tmp_path / "x")])
    one_error_line(capsys, rc, "--duration", "period")
    assert not (tmp_path / "x").exists()


def test_no_controllers_is_a_clear_error(tmp_path, capsys):
    for given in ("", ",", " , "):
        rc = main(["compare", "--controllers", given, "--out", str(tmp_path / "c")])
        line = one_error_line(capsys, rc, "no controllers")
        assert "max_workers" not in line


def test_a_negative_seed_names_the_option(tmp_path, capsys):
    for cmd in ("simulate", "run"):
        rc = main([cmd, "--seed", "-1", "--duration", "0.1", "--out", str(tmp_path / "x")])
        one_error_line(capsys, rc, "--seed -1")


def test_force_limits_from_the_flags_and_the_settings_file_reach_the_supervisor(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[supervisor]\nFg_max_N = 0.8\nFp_max_N = 2.0\njump_N = 0.7\n")
    out = tmp_path / "a"
    args = ["simulate", "--config", str(cfg), "--duration", "0.05", "--out", str(out)]
    assert main(args) == 0
    sup = RunLog.load(out).meta["supervisor"]["supervisor"]
    assert (sup["Fg_max_N"], sup["Fp_max_N"], sup["jump_N"]) == (0.8, 2.0, 0.7)
    out = tmp_path / "b"  # the flags win over the file
    args = ["run", "--config", str(cfg), "--Fp-max", "1.2", "--duration", "0.05", "--out", str(out)]
    assert main(args) == 0
    sup = RunLog.load(out).meta["supervisor"]["supervisor"]
    assert (sup["Fg_max_N"], sup["Fp_max_N"]) == (0.8, 1.2)


@pytest.mark.parametrize(
    "table, needle",
    [
        ("Fg_max_N = -1", "Fg_max_N"),
        ('Fp_max_N = "high"', "Fp_max_N"),
        ("bogus = 1", "bogus"),
    ],
)
def test_a_bad_supervisor_table_is_a_one_line_error(tmp_path, capsys, table, needle):
    cfg = tmp_path / "c.toml"
    cfg.write_text(f"[supervisor]\n{table}\n")
    rc = main(["simulate", "--config", str(cfg), "--duration", "0.1", "--out", str(tmp_path / "x")])
    one_error_line(capsys, rc, "supervisor", needle)


def test_a_bad_limit_flag_names_the_flag(tmp_path, capsys):
    rc = main(["simulate", "--Fg-max", "0", "--duration", "0.1", "--out", str(tmp_path / "x")])
    one_error_line(capsys, rc, "--Fg-max")


def test_a_figure_that_cannot_be_written_is_one_line_and_the_log_is_complete(tmp_path, capsys):
    """Writing fails after the run (run.png blocked: a folder in its place, which stops root
    too): one error line, exit 1, and the log on disk is complete with its final status."""
    out = tmp_path / "x"
    (out / "run.png").mkdir(parents=True)
    rc = main(["simulate", "--duration", "0.5", "--out", str(out)])
    one_error_line(capsys, rc, "complete")
    log = RunLog.load(out)
    assert log.meta["status"] == "complete" and len(log) == 50 and not log.truncated


def test_a_log_on_a_full_disk_stops_the_run_closes_the_plant_and_saves_the_tail(
    tmp_path, capsys, monkeypatch
):
    from traction.plant import SimulatedPlant

    closed = []
    monkeypatch.setattr(SimulatedPlant, "close", lambda self: closed.append(True))
    out = tmp_path / "x"
    out.mkdir()
    (out / "run.csv").symlink_to("/dev/full")  # ENOSPC on every write
    rc = main(["simulate", "--duration", "300", "--out", str(out)])
    line = one_error_line(capsys, rc, "No space", "saved to")
    assert rc == 1 and closed
    tail = RunLog.load(line.rsplit("saved to ", 1)[1].strip())
    assert 0 < len(tail) < 30000 and tail.events[-1].kind == "loop_error"
    assert json.loads((out / "meta.json").read_text())["status"].startswith("error")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_an_out_folder_made_read_only_mid_run_is_one_line(tmp_path, capsys, monkeypatch):
    from traction.plant import SimulatedPlant

    out = tmp_path / "x"
    calls = []
    read = SimulatedPlant.read

    def read_then_lock(self):
        calls.append(1)
        if len(calls) == 20:
            out.chmod(0o555)
        return read(self)

    monkeypatch.setattr(SimulatedPlant, "read", read_then_lock)
    try:
        rc = main(["simulate", "--duration", "0.5", "--out", str(out)])
    finally:
        out.chmod(0o755)
    one_error_line(capsys, rc)
    assert json.loads((out / "meta.json").read_text())["status"] == "complete"


def test_the_mpc_plans_inside_the_supervisors_limits_one_owner(tmp_path, capsys):
    """The MPC's force limits are the supervisor's (one owner); a lab file's [mpc] may plan
    tighter, never wider: that is a one-line error naming both values."""
    out = tmp_path / "lo"
    args = ["simulate", "--controller", "mpc", "--Fg-max", "0.8", "--Fp-max", "4"]
    assert main([*args, "--duration", "0.05", "--out", str(out)]) == 0
    meta = RunLog.load(out).meta
    assert meta["supervisor"]["supervisor"]["Fp_max_N"] == 4.0
    mpc = meta["controller"]["settings"]
    assert (mpc["Fg_max_N"], mpc["Fp_max_N"]) == (0.8, 4.0)
    lab = tmp_path / "lab.toml"
    lab.write_text("[mpc]\nFp_max_N = 3.0\n")
    out2 = tmp_path / "tight"
    assert main([*args, "--config", str(lab), "--duration", "0.05", "--out", str(out2)]) == 0
    mpc = RunLog.load(out2).meta["controller"]["settings"]
    assert (mpc["Fg_max_N"], mpc["Fp_max_N"]) == (0.8, 3.0)
    lab.write_text("[mpc]\nFp_max_N = 5.0\n")
    rc = main([*args, "--config", str(lab), "--duration", "0.05", "--out", str(tmp_path / "x")])
    msg = one_error_line(capsys, rc)
    assert "Fp_max_N = 5.0" in msg and "4.0" in msg


def test_a_run_ends_with_its_errors_per_phase_and_json_on_request(tmp_path, capsys):
    """The summary splits the profile at its knots (a step's 1 ms edge is not a phase), and
    --json makes stdout the summary alone, valid JSON (no NaN): the whole run's errors equal
    the log's own, each phase's the log's over its window."""
    from traction.metrics import run_metrics

    out = tmp_path / "step"
    args = ["simulate", "--profile", "step-pull", "--duration", "3", "--json", "--out", str(out)]
    assert main(args) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    assert "per phase" in captured.err
    assert [(p["phase"], p["t_from_s"], p["t_to_s"]) for p in summary["phases"]] == [
        ("hold", 0.0, 1.0),
        ("F_p* step response", 1.001, 3.0),
    ]
    log = RunLog.load(out)
    want = run_metrics(log.columns, 1.001, 3.0)["Fp"]["tracking_true"]["rms"]
    assert summary["phases"][1]["Fp"]["tracking_true"]["rms"] == pytest.approx(want, rel=1e-12)
    assert summary["Fp"]["tracking"]["rms"] == pytest.approx(log.metrics()["Fp"]["tracking"]["rms"])
    assert json.loads((out / "summary.json").read_text())["phases"] == summary["phases"]


def test_the_command_lines_names_are_the_registries():
    """traction.cli.names keeps plain copies (so that parsing imports nothing heavy): each is
    the registry's own list."""
    from traction.cli import names
    from traction.plant.sim.settings import PRESETS
    from traction.reference import PROFILES
    from traction.resection import STRATEGIES
    from traction.studies import REGISTRY, STUDIES
    from traction.studies.compare import DEFAULT_CONTROLLERS

    assert names.PRESETS == tuple(PRESETS)
    assert names.PROFILES == tuple(PROFILES)
    assert names.STUDIES == tuple(STUDIES)
    assert set(names.ONCE_STUDIES) == set(REGISTRY) - set(STUDIES)
    assert names.DEFAULT_CONTROLLERS == tuple(DEFAULT_CONTROLLERS)
    assert names.STRATEGIES == tuple(STRATEGIES)


def test_parsing_and_help_import_no_model_study_or_plotting_code():
    import subprocess
    import sys

    code = (
        "import sys; from traction.cli.parser import build_parser; "
        "build_parser().parse_args(['simulate', '--out', 'x']); "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in "
        "('casadi', 'matplotlib', 'scipy', 'osqp') or m.startswith(('traction.studies', "
        "'traction.model', 'traction.mpc', 'traction.resection'))))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_simulate_without_its_figure_writes_the_log_and_no_png(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", "--out", str(out), "--duration", "0.2", "--no-figure"]) == 0
    assert (out / "run.csv").is_file() and not (out / "run.png").exists()
    assert "run.png" not in capsys.readouterr().out


def test_a_pid_simulation_without_its_figure_imports_no_mpc_study_or_plotting(tmp_path):
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "traction", "simulate", "--duration", "0.05"]
        + ["--no-figure", "--out", str(tmp_path / "run")],
        capture_output=True,
        text=True,
        check=True,
    )
    loaded = {line.rsplit("|", 1)[-1].strip() for line in out.stderr.splitlines() if "|" in line}
    assert "traction.run.loop" in loaded and "casadi" in loaded  # the run's own (and the model's)
    unused = {"matplotlib", "traction.studies", "traction.plotting", "traction.mpc.controller"}
    unused |= {"osqp", "traction.mpc.codegen"}
    assert not unused & loaded, unused & loaded


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["simulate", "--preset", "pork"], "invalid choice: 'pork'"),
        (["simulat"], "invalid choice: 'simulat'"),
        (["export"], "required: RUN_DIR, --format"),
        (["simulate", "--duration", "soon"], "--duration: invalid float value"),
    ],
)
def test_an_argument_error_is_one_line_not_the_usage_block(capsys, argv, needle):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "usage:" not in err, err
    assert err.startswith("traction: error: ") and needle in err, err


def test_a_run_without_out_goes_to_runs_command_time(tmp_path, monkeypatch, capsys):
    """As the docs show them: `simulate --config`, then `run --from` that folder."""
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "--duration", "0.2", "--no-figure"]) == 0
    (first,) = (tmp_path / "runs").glob("simulate-*")
    assert (first / "meta.json").exists()
    assert main(["run", "--from", str(first), "--no-figure"]) == 0
    (again,) = (tmp_path / "runs").glob("run-*")
    assert RunLog.load(again)["Fp_true_N"].tolist() == RunLog.load(first)["Fp_true_N"].tolist()
    # a run refused after its arguments parsed (a duration under one period) leaves no folder
    capsys.readouterr()
    assert main(["simulate", "--duration", "0"]) == 2
    assert "traction: error:" in capsys.readouterr().err
    assert len(list((tmp_path / "runs").glob("simulate-*"))) == 1
    # within the same second, a second folder beside the first, not over it
    assert main(["simulate", "--duration", "0.2", "--no-figure"]) == 0
    assert main(["simulate", "--duration", "0.2", "--no-figure"]) == 0
    assert len(list((tmp_path / "runs").glob("simulate-*"))) == 3


def test_default_run_folders_are_claimed_when_made_and_an_empty_out_is_refused(
    tmp_path, monkeypatch, capsys
):
    """Runs started together (in parallel) each get their own folder: the name is claimed by
    making it, not by checking that it is free."""
    from concurrent.futures import ThreadPoolExecutor

    from traction.cli import _new_run_folder

    monkeypatch.chdir(tmp_path)
    with ThreadPoolExecutor(8) as pool:
        made = list(pool.map(lambda _: _new_run_folder("simulate"), range(8)))
    assert len(set(made)) == 8 and all((tmp_path / m).is_dir() for m in made)
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--out", "", "--duration", "0.1"])
    assert exc.value.code == 2
    assert capsys.readouterr().err == "traction: error: --out: an empty name (give a folder)\n"
    assert not (tmp_path / "run.csv").exists()


def test_every_install_hint_names_an_extra_that_exists_and_one_form():
    """An install hint in the package is traction.extras.install_hint's (one form), and each
    extra it can name is pyproject's, with the packages it says."""
    import re
    import tomllib
    from pathlib import Path

    from traction.extras import EXTRAS, install_hint

    root = Path(__file__).resolve().parents[1]
    extras = tomllib.loads((root / "pyproject.toml").read_text())["project"][
        "optional-dependencies"
    ]
    assert set(EXTRAS) <= set(extras)
    assert any(d.startswith("pandas") for d in extras["export"])  # RunLog.to_pandas()
    for path in (root / "traction").rglob("*.py"):
        if path.name == "extras.py":
            continue
        text = path.read_text()
        assert not re.search(r"pip install ['\"]", text), path  # a hint written by hand
        assert "traction[" not in text, path
    assert install_hint("export") == "pip install '.[export]' (in traction's source folder)"
    with pytest.raises(ValueError, match="no extra"):
        install_hint("pork")


def test_a_log_to_pandas_and_without_pandas_the_extra_to_install(tmp_path, monkeypatch):
    import sys

    from traction.run import RigSpec, simulate

    log = simulate(RigSpec(plant="bench", controller="pid", duration_s=0.2))
    df = log.to_pandas()
    assert list(df.columns) == list(log.columns) and len(df) == 20
    assert df["Fp_true_N"].tolist() == log["Fp_true_N"].tolist()
    monkeypatch.setitem(sys.modules, "pandas", None)  # as if it were not installed
    with pytest.raises(ImportError, match=r"pip install '\.\[export\]'"):
        log.to_pandas()


@pytest.mark.parametrize(
    "flags, said",
    [
        (["--reconnect", "nan"], "reconnect_s = nan"),
        (["--reconnect", "-1"], "reconnect_s = -1.0"),
        (["--reconnect", "inf"], "reconnect_s = inf"),  # it retried forever inside the loop
        (["--baud", "0"], "baud = 0"),
        (["--watchdog-ms", "-5"], "watchdog_ms = -5"),
    ],
)
def test_serial_link_numbers_that_cannot_be_are_one_line_before_any_port(capsys, flags, said):
    """A review: these were taken silently."""
    rc = main(["run", "--plant", "serial", "--port", "/nonexistent/tty", *flags, "--duration", "1"])
    one_error_line(capsys, rc, said)
