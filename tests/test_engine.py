"""The one engine setting (issue 28): ``--engine``/``$TRACTION_ENGINE`` picks the compiled
parts or every Python reference at once; a part's own variable still wins."""

import json
import os

import pytest

from traction.buildcache import env_asks_for
from traction.cli import main

CHOICES = ("auto", "compiled", "python")


def test_a_parts_own_variable_wins_and_auto_defers(monkeypatch):
    monkeypatch.delenv("TRACTION_ENGINE", raising=False)
    monkeypatch.delenv("X_PART", raising=False)
    assert env_asks_for("X_PART", CHOICES, "python") is False  # nothing set: compiled
    monkeypatch.setenv("TRACTION_ENGINE", "python")
    assert env_asks_for("X_PART", CHOICES, "python") is True
    monkeypatch.setenv("X_PART", "auto")  # no preference of its own: the engine setting's
    assert env_asks_for("X_PART", CHOICES, "python") is True
    monkeypatch.setenv("X_PART", "compiled")
    assert env_asks_for("X_PART", CHOICES, "python") is False
    monkeypatch.setenv("TRACTION_ENGINE", "gpu")
    monkeypatch.delenv("X_PART")
    with pytest.raises(ValueError, match="TRACTION_ENGINE = 'gpu'"):
        env_asks_for("X_PART", CHOICES, "python")


def test_engine_python_runs_every_reference_and_leaves_the_environment(tmp_path, monkeypatch):
    monkeypatch.delenv("TRACTION_ENGINE", raising=False)
    for var in ("TRACTION_MPC_SOLVER", "TRACTION_PLANT_ENGINE", "TRACTION_SUPERVISOR_ENGINE"):
        monkeypatch.setenv(var, "auto")
    out = tmp_path / "py"
    args = ["simulate", "--controller", "mpc", "--duration", "0.05", "--no-figure"]
    assert main(["--engine", "python", *args, "--out", str(out)]) == 0
    assert "TRACTION_ENGINE" not in os.environ
    meta = json.loads((out / "meta.json").read_text())
    text = json.dumps(meta)
    assert '"engine": "python"' in text and '"engine": "compiled"' not in text
    assert '"solver": "osqp"' in text
