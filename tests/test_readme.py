"""The README's two commands are what CI and the CLI actually run."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def readme_commands():
    text = (ROOT / "README.md").read_text()
    head = text.split("---")[0]  # the first screen
    return re.findall(r"```sh\n(.+?)\n```", head)


def test_ci_runs_the_readme_test_command_verbatim():
    cmds = readme_commands()
    assert len(cmds) == 2
    ci_lines = [
        ln
        for ln in (ROOT / ".ci" / "run").read_text().splitlines()
        if ln and not ln.startswith("#")
    ]
    assert ci_lines[-1] == cmds[1]
    assert "pytest" in cmds[1]


def test_readme_main_command_uses_existing_cli_options():
    from traction.cli import build_parser

    main_cmd = readme_commands()[0]
    args = main_cmd.split("&& traction ")[1].split()
    ns = build_parser().parse_args(args)
    assert ns.command == "compare" and ns.out == "runs/compare"


@pytest.mark.usefixtures("generated_mpc")  # as a reader runs it: the default solver
def test_the_from_python_quickstart_runs_verbatim(tmp_path, monkeypatch, capsys):
    """The README's "From Python" block, as written, in at most 15 lines: it simulates the
    PID and the MPC, compares them, plots, and assembles a spec whose limit reaches the MPC."""
    text = (ROOT / "README.md").read_text()
    section = text.split("## From Python", 1)[1]
    code = re.search(r"```python\n(.+?)\n```", section, re.S).group(1)
    assert len(code.splitlines()) <= 15
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md", "exec"), {})
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("pid: true F_p error rms") and out[1].startswith("mpc:")
    assert out[2] == "2.5 300"
    assert (tmp_path / "mpc.png").stat().st_size > 10_000
