"""The real-time runner (deadlines, timing record, miss detection) and the MPC at 1 kHz with a
coarser prediction interval. Correctness only: no test asserts a wall-clock speed."""

import json
import shutil
import time

import numpy as np
import pytest

from traction.cli import main
from traction.control.base import Wrapper
from traction.mpc import MPCSettings
from traction.plant import preset
from traction.reference import step, traction_profile
from traction.run import RigSpec, assemble
from traction.run.realtime import PHASES, Pacer, RealtimeSettings
from traction.settings import SettingsError, override


def plant_at(rate_hz, theta=30.0):
    return override(preset("bench"), {"period_s": 1.0 / rate_hz, "forceps": {"theta_deg": theta}})


class SlowOnce(Wrapper):
    """A controller that stalls on one cycle (to check the miss detection)."""

    def __init__(self, inner, cycle, stall_s):
        super().__init__(inner)
        self.cycle, self.stall_s, self.k = cycle, stall_s, 0

    def __call__(self, t, est, ref):
        if self.k == self.cycle:
            time.sleep(self.stall_s)
        self.k += 1
        return self.inner(t, est, ref)

    def reset(self):
        self.k = 0
        self.inner.reset()


def test_wall_clock_deadlines_and_an_injected_overrun(tmp_path):
    s = plant_at(500)
    rig = assemble(RigSpec(s, "pid", reference=step("Fg", 0.3), duration_s=0.6, seed=1))
    rig.controller = SlowOnce(rig.controller, cycle=100, stall_s=0.006)
    pacer = Pacer(RealtimeSettings(rate_hz=500, lock_memory=False))
    t0 = time.perf_counter()
    rig.run(pacer=pacer)
    elapsed = time.perf_counter() - t0
    n = 300
    assert pacer.n_done == n
    # never woken before its deadline, and the grid holds: 300 cycles take >= 300 periods
    assert np.all(pacer.latency[:n] >= 0.0)
    assert elapsed >= (n - 1) * 0.002
    # the stalled cycle is a miss, and so is nothing that ran within its period
    assert pacer.miss[100]
    ends = pacer.start + np.arange(n) * 0.002 + pacer.latency + pacer.busy
    np.testing.assert_array_equal(pacer.miss[:n], ends > pacer.start + (np.arange(n) + 1) * 0.002)
    # the phases add up to the cycle's busy time
    total = sum(pacer.phase[p][:n] for p in PHASES)
    np.testing.assert_allclose(total, pacer.busy[:n], atol=1e-9)
    summary = pacer.write(tmp_path)
    assert summary["cycles"] == n and summary["deadline_misses"] >= 1
    assert summary["control"]["max_us"] >= 6000.0  # the stall is in the controller's phase
    assert json.loads((tmp_path / "timing.json").read_text())["cycles"] == n
    assert (tmp_path / "timing.png").stat().st_size > 0
    rows = np.genfromtxt(tmp_path / "timing.csv", delimiter=",", names=True)
    assert len(rows) == n and rows["miss"][100] == 1.0


def test_sim_clock_records_compute_but_no_latency():
    s = plant_at(100)
    pacer = Pacer(RealtimeSettings(rate_hz=100, clock="sim", lock_memory=False))
    assemble(RigSpec(s, "pid", reference=step("Fg", 0.3), duration_s=1.0, seed=1)).run(pacer=pacer)
    summary = pacer.summary()
    assert summary["cycles"] == 100
    assert summary["wakeup_latency"] is None and summary["deadline_misses"] is None
    assert summary["cycle_busy"]["p50_us"] > 0


def test_realtime_settings_are_checked():
    with pytest.raises(SettingsError, match="clock"):
        RealtimeSettings(clock="gps")
    with pytest.raises(SettingsError, match="rate_hz"):
        RealtimeSettings(rate_hz=0.0)


@pytest.mark.usefixtures("generated_mpc")  # as a 1 kHz loop would run it
def test_mpc_at_1khz_with_a_10ms_prediction_grid():
    """A 1 kHz loop with a 0.2 s preview on a 10 ms grid: the first move obeys the per-period
    move limit, the later ones the per-interval one, and the step is tracked."""
    s = plant_at(1000)
    ms = MPCSettings(period_s=0.001, prediction_dt_s=0.01)
    spec = RigSpec(s, "mpc", reference=traction_profile(), duration_s=3.0, seed=2)
    # the MPC's own QP, no backlash inverse around it (the bench's dead band set to none)
    mpc = {"prediction_dt_s": 0.01, "backlash_lower_mm": 0.0, "backlash_upper_mm": 0.0}
    rig = assemble(spec.replace(mpc=mpc))
    assert rig.controller.settings == ms
    log = rig.run()
    for i, col in enumerate(("u1_ctrl_mm_s", "u2_ctrl_mm_s")):
        moves = np.abs(np.diff(log[col]))
        assert moves.max() <= ms.du_max[i] + 1e-9  # 0.4 mm/s per 1 ms period
    assert np.mean(np.isin(log["ctrl_status"], (0, 3))) > 0.99  # its own answers (3: re-solved)
    last = log["t_s"] > 2.5
    err = np.abs(log["Fg_target_N"] - log["Fg_true_N"])[last]
    assert err.max() < 0.02
    with pytest.raises(SettingsError, match="prediction_dt_s"):
        MPCSettings(period_s=0.01, prediction_dt_s=0.001)


def test_cli_realtime_run_on_the_sim_clock(tmp_path, capsys):
    rc = main(
        [
            "run",
            "--realtime",
            "--clock",
            "sim",
            "--rate",
            "1000",
            "--controller",
            "pid",
            "--duration",
            "0.5",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    out = capsys.readouterr().out
    assert "real-time loop: 500 cycles at 1000 Hz on the sim clock" in out
    assert "| control |" in out
    assert (tmp_path / "timing.png").exists()


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
def test_cli_codegen_then_generated_mpc_run(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    gen = tmp_path / "build" / "gen"
    assert main(["codegen", "--horizon", "10", "--out", "build/gen"]) == 0  # a relative path
    assert "use it with" in capsys.readouterr().out
    manifest = json.loads((gen / "manifest.json").read_text())
    assert manifest["settings"]["horizon"] == 10
    common = ["simulate", "--controller", "mpc", "--duration", "1", "--theta", "30"]
    rc = main(
        [*common, "--solver", "generated", "--generated", str(gen), "--horizon", "10",
         "--out", str(tmp_path / "r")]
    )  # fmt: skip
    assert rc == 0
    # asked for another horizon than it was built for: refused, with the reason
    rc = main(
        [*common, "--solver", "generated", "--generated", str(gen), "--horizon", "20",
         "--out", str(tmp_path / "r2")]
    )  # fmt: skip
    assert rc == 2
    assert "horizon: built 10, asked 20" in capsys.readouterr().err
