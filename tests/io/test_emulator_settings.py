"""``serve(ServeSettings, PlantSettings, out)``: its settings validated, ``traction emulate``
mapping its flags and ``--config``'s ``[plant]`` table onto them, its lines going to ``out``,
SIGTERM handled while it runs (from the main thread) and the previous handler restored."""

import io
import math
import os
import signal
import threading
import time

import pytest

import traction.plant.emulator as emulator_module
from traction.cli import main
from traction.plant import Command, preset
from traction.plant.emulator import EmulatorFaults, ServeSettings, serve
from traction.plant.serial.plant import SerialPlant
from traction.settings import SettingsError

CONFIG = """
[plant]
preset = "chicken"

[plant.lower]
v_max_mm_s = 12.5

[plant.forceps]
ks_N_per_mm = 3.0
"""


def test_the_defaults_are_the_cli_defaults():
    s = ServeSettings()
    assert (s.rate_hz, s.lockstep_s, s.seed, s.port, s.baud, s.link) == (
        1000.0,
        None,
        0,
        None,
        921600,
        None,
    )
    assert s.faults == EmulatorFaults()


@pytest.mark.parametrize(
    "field,value,says",
    [
        ("rate_hz", 0.0, ">= 1.0 and <= 65535 (Hz)"),
        ("rate_hz", 1e6, ">= 1.0 and <= 65535 (Hz)"),  # more than the HELLO's u16
        ("rate_hz", math.nan, "NaN"),
        ("lockstep_s", 0.0, "> 0.0 (s)"),
        ("lockstep_s", -0.01, "> 0.0 (s)"),
        ("lockstep_s", math.inf, "not finite"),
        ("lockstep_s", "0.01", "must be a number"),
        ("seed", -1, "<= 4294967295"),
        ("seed", 2**32, "<= 4294967295"),
        ("seed", 1.5, "whole number"),
        ("baud", 0, ">= 1"),
        ("port", 3, "a path"),
        ("link", 3.5, "a path"),
        ("faults", {"drop_rate": 0.1}, "EmulatorFaults"),
    ],
)
def test_a_bad_setting_is_an_error_naming_field_value_and_range(field, value, says):
    with pytest.raises(SettingsError) as info:
        ServeSettings(**{field: value})
    msg = str(info.value)
    assert f"ServeSettings.{field}" in msg and says in msg, msg
    if not (isinstance(value, float) and math.isnan(value)):
        assert repr(value) in msg, msg


def test_a_bad_fault_is_the_faults_own_error():
    with pytest.raises(SettingsError, match=r"EmulatorFaults\.drop_rate = 2"):
        ServeSettings(faults=EmulatorFaults(drop_rate=2.0))


def test_serve_refuses_anything_but_its_settings():
    import argparse

    with pytest.raises(TypeError, match="ServeSettings"):
        serve(argparse.Namespace(rate=1000.0), preset("bench"))
    with pytest.raises(TypeError, match="PlantSettings"):
        serve(ServeSettings(), "bench")


def test_emulate_gives_serve_the_flags_and_the_config_plant(monkeypatch, tmp_path):
    """``traction emulate --config``: the ``[plant]`` table (its preset too) is the served
    plant; the flags are the ServeSettings."""
    cfg = tmp_path / "plant.toml"
    cfg.write_text(CONFIG)
    seen = {}

    def fake_serve(settings, plant, out=None):
        seen.update(settings=settings, plant=plant)
        return 0

    monkeypatch.setattr(emulator_module, "serve", fake_serve)  # cmd_emulate imports it late
    link = str(tmp_path / "device")
    argv = ["emulate", "--config", str(cfg), "--theta", "40", "--lockstep", "0.01"]
    argv += ["--seed", "7", "--drop-rate", "0.1", "--stall-at", "2", "--stall-for", "0.5"]
    argv += ["--disconnect-at", "3", "--link", link, "--rate", "500"]
    assert main(argv) == 0
    plant, settings = seen["plant"], seen["settings"]
    assert plant.lower.v_max_mm_s == 12.5 and plant.forceps.ks_N_per_mm == 3.0
    assert plant.forceps.theta_deg == 40.0
    assert plant.tissue == preset("chicken").tissue
    assert plant.period_s == preset("chicken").period_s  # --rate is the sensor rate only
    assert settings == ServeSettings(
        rate_hz=500.0,
        lockstep_s=0.01,
        seed=7,
        link=link,
        faults=EmulatorFaults(drop_rate=0.1, stall_at_s=2.0, stall_for_s=0.5, disconnect_at_s=3.0),
    )


def test_a_bad_config_plant_value_is_an_error_before_anything_opens(capsys, tmp_path):
    cfg = tmp_path / "plant.toml"
    cfg.write_text("[plant.lower]\nv_max_mm_s = -1.0\n")
    link = tmp_path / "device"
    assert main(["emulate", "--config", str(cfg), "--link", str(link)]) == 2
    err = capsys.readouterr().err
    assert "v_max_mm_s" in err and "-1.0" in err
    assert not link.is_symlink()


def test_a_config_plant_value_reaches_the_emulated_device(capsys, tmp_path):
    """End to end, in-process: ``traction emulate --config`` on a pty in lockstep (in a
    thread: serve leaves the signals alone there); the host's HELLO shows the configured
    driver speed and spring; three commands reach the disconnect time and serve returns."""
    cfg = tmp_path / "plant.toml"
    cfg.write_text(CONFIG)
    link = tmp_path / "device"
    rc = []
    argv = ["emulate", "--config", str(cfg), "--lockstep", "0.01"]
    argv += ["--disconnect-at", "0.03", "--link", str(link)]
    t = threading.Thread(target=lambda: rc.append(main(argv)), daemon=True)
    before = signal.getsignal(signal.SIGTERM)
    t.start()
    end = time.monotonic() + 30
    while not link.is_symlink() and time.monotonic() < end:
        time.sleep(0.01)
    assert link.is_symlink(), "the emulator did not start"
    plant = SerialPlant(str(link), lockstep=True)
    try:
        assert plant.hello.v1_max_mm_s == 12.5
        assert plant.hello.ks_N_per_mm == 3.0
        plant.reset(1)
        for _ in range(2):
            plant.write(Command(0.5, 0.0))
            assert plant.read().u1_applied_mm_s == pytest.approx(0.5)
        plant.write(Command(0.0, 0.0))  # device time 0.03: the emulator disconnects
    finally:
        plant.close()
    t.join(30)
    assert rc == [0]
    assert signal.getsignal(signal.SIGTERM) is before
    out = capsys.readouterr().out
    assert f"device: {link}" in out and "emulator stopped:" in out
    assert "'commands': 3" in out and "'stopped_on_disconnect': True" in out
    assert not link.is_symlink() and not link.exists()


@pytest.mark.parametrize("kind", ["callable", "stream"])
def test_serve_reports_to_out_and_handles_sigterm_only_while_it_runs(kind):
    lines, handlers = [], []

    def record(line):
        handlers.append(signal.getsignal(signal.SIGTERM))
        lines.append(line)

    class Stream(io.StringIO):
        flushes = 0

        def write(self, text):
            handlers.append(signal.getsignal(signal.SIGTERM))
            return super().write(text)

        def flush(self):
            self.flushes += 1

    stream = Stream()
    before = signal.getsignal(signal.SIGTERM)
    settings = ServeSettings(faults=EmulatorFaults(disconnect_at_s=0.05))
    assert serve(settings, preset("bench"), out=record if kind == "callable" else stream) == 0
    if kind == "stream":
        lines = stream.getvalue().splitlines()
        assert stream.flushes == 2  # each line flushed: a reader sees the device at once
    assert len(lines) == 2, lines
    assert lines[0].startswith("device: /dev/") and lines[1].startswith("emulator stopped:")
    assert "'stopped_on_disconnect': True" in lines[1]
    assert handlers[0] is not before  # installed before the device line
    assert signal.getsignal(signal.SIGTERM) is before  # and restored


def test_sigterm_stops_serve_cleanly(tmp_path):
    """SIGTERM while serving (from the main thread): the loop ends, the link is removed, the
    counters are reported, 0 is returned (not a killed process)."""
    link = tmp_path / "device"
    lines = []
    before = signal.getsignal(signal.SIGTERM)

    def record(line):
        lines.append(line)
        if line.startswith("device:") and signal.getsignal(signal.SIGTERM) is not before:
            threading.Timer(0.1, os.kill, (os.getpid(), signal.SIGTERM)).start()

    t0 = time.monotonic()
    settings = ServeSettings(link=str(link), faults=EmulatorFaults(disconnect_at_s=20.0))
    assert serve(settings, preset("bench"), out=record) == 0  # 20 s: only if SIGTERM failed
    assert time.monotonic() - t0 < 15
    assert lines[0] == f"device: {link}" and lines[-1].startswith("emulator stopped:")
    assert "'stopped_on_disconnect': False" in lines[-1]
    assert not link.is_symlink() and not link.exists()
    assert signal.getsignal(signal.SIGTERM) is before
