"""Issue 32, hazards 3 and 7: the supervisor is not switched off silently, and unbounded
inputs (a device file, a deep nesting, a reference lasting years) are one line, not a
traceback or a run without end. Each test failed on main before the issue's work."""

import json
import os

import pytest

from tests.test_cli_errors import one_error_line
from traction.cli import main
from traction.settings import SettingsError, load_toml

ZERO = "/dev/zero"
pytestmark = pytest.mark.skipif(not os.path.exists(ZERO), reason="no /dev/zero here")


def test_a_device_file_as_settings_or_reference_is_refused_before_it_is_read(tmp_path, capsys):
    with pytest.raises(SettingsError, match="not a regular file"):
        load_toml(ZERO)
    rc = main(["simulate", "--config", ZERO, "--duration", "0.1", "--out", str(tmp_path / "a")])
    one_error_line(capsys, rc, "not a regular file")
    link = tmp_path / "zero.csv"
    link.symlink_to(ZERO)
    args = ["simulate", "--profile", str(link), "--duration", "0.1", "--out", str(tmp_path / "b")]
    one_error_line(capsys, main(args), "not a regular file")
    lab = tmp_path / "lab.toml"
    lab.write_text(f'[reference]\ncsv = "{ZERO}"\n')
    rc = main(["simulate", "--config", str(lab), "--duration", "0.1", "--out", str(tmp_path / "c")])
    one_error_line(capsys, rc, "not a regular file")


def test_a_settings_file_or_meta_nested_600_deep_is_one_line(tmp_path, capsys):
    deep = tmp_path / "deep.toml"
    deep.write_text("x = " + "[" * 600 + "]" * 600 + "\n")
    rc = main(
        ["simulate", "--config", str(deep), "--duration", "0.1", "--out", str(tmp_path / "a")]
    )
    one_error_line(capsys, rc, "nested deeper")
    run = tmp_path / "run"
    run.mkdir()
    (run / "meta.json").write_text("[" * 600 + "]" * 600)
    rc = main(["simulate", "--from", str(run), "--out", str(tmp_path / "b")])
    one_error_line(capsys, rc, "nested deeper")


def test_a_reference_whose_last_knot_is_years_away_does_not_run_for_years(tmp_path, capsys):
    csv = tmp_path / "far.csv"
    csv.write_text("t_s,Fg_N,Fp_N\n0,0,0\n1e7,0.2,0\n")
    out = tmp_path / "far"
    rc = main(["simulate", "--profile", str(csv), "--out", str(out), "--no-figure"])
    one_error_line(capsys, rc, "at most a week")
    assert not (out / "run.csv").exists()
    # an asked duration within the week runs the same profile
    rc = main(["simulate", "--profile", str(csv), "--duration", "0.1", "--out", str(out)])
    assert rc == 0 and (out / "run.csv").exists()


def test_the_supervisor_is_never_off_silently(tmp_path, capsys):
    lab = tmp_path / "lab.toml"
    lab.write_text("[supervisor]\nenabled = false\n")
    rc = main(["simulate", "--config", str(lab), "--duration", "0.1", "--out", str(tmp_path / "a")])
    one_error_line(capsys, rc, "does not switch the supervisor off", "--without-supervisor")
    off = tmp_path / "off"
    rc = main(["simulate", "--without-supervisor", "--duration", "0.1", "--out", str(off)])
    err = capsys.readouterr().err
    assert rc == 0 and "WITHOUT the supervisor" in err
    meta = json.loads((off / "meta.json").read_text())
    assert meta["supervisor_enabled"] is False
    assert "supervisor_off" in (off / "events.csv").read_text()
    # repeating it needs the flag again, said in one line
    rc = main(["simulate", "--from", str(off), "--out", str(tmp_path / "again")])
    one_error_line(capsys, rc, "--without-supervisor")
    again = tmp_path / "again2"
    args = ["simulate", "--from", str(off), "--without-supervisor", "--out", str(again)]
    assert main(args) == 0
    assert json.loads((again / "meta.json").read_text())["supervisor_enabled"] is False


class Device:
    """What ``assemble`` sees of a serial plant: no simulated plant's settings."""

    period_s = 0.01
    settings = None
    hello = None
    closed = False

    def close(self):
        self.closed = True


def test_the_supervisor_cannot_be_off_on_a_device():
    from traction.run import RigSpec, assemble

    dev = Device()
    with pytest.raises(SettingsError, match="cannot be switched off on a device"):
        assemble(RigSpec(controller="pid", supervisor={"enabled": False}), plant=dev)
    assert dev.closed


def test_a_supervisor_with_its_protections_out_of_reach_is_announced_and_refused_on_a_device(
    tmp_path, capsys
):
    """An adversary's settings file (every limit 1e300, the filter off) turned the supervisor
    off with meta.json saying enabled: the run is now announced as weakened, and a device
    refuses it. Loosening within the tenfold margin is no weakening."""
    from traction.run import RigSpec, assemble

    lab = tmp_path / "wide.toml"
    lab.write_text("[supervisor]\nFp_max_N = 1e300\nforce_filter = false\nlatch_after = 1000000\n")
    out = tmp_path / "wide"
    rc = main(
        ["simulate", "--config", str(lab), "--duration", "0.2", "--no-figure", "--out", str(out)]
    )
    err = capsys.readouterr().err
    assert rc == 0 and "supervisor is WEAKENED" in err and "Fp_max_N = 1e+300" in err
    meta = json.loads((out / "meta.json").read_text())
    assert meta["supervisor_enabled"] is True
    assert len(meta["supervisor_weakened"]) == 3, meta["supervisor_weakened"]
    assert "supervisor_weakened" in (out / "events.csv").read_text()
    fine = tmp_path / "fine"
    rc = main(
        ["simulate", "--Fp-max-N", "6", "--duration", "0.2", "--no-figure", "--out", str(fine)]
    )
    assert rc == 0 and json.loads((fine / "meta.json").read_text())["supervisor_weakened"] == []

    for table in ({"Fp_max_N": 1e300}, {"force_filter": False}, {"dl_min_mm": -1e6}):
        dev = Device()
        with pytest.raises(SettingsError, match="cannot be weakened on a device"):
            assemble(RigSpec(controller="pid", supervisor=table), plant=dev)
        assert dev.closed


def _returns_within(seconds, fn, *args):
    """``fn(*args)``'s value, or a failure if it has not returned after ``seconds`` (a
    daemon thread: a blocked open() must not hang the suite)."""
    import threading

    box = []
    th = threading.Thread(target=lambda: box.append(fn(*args)), daemon=True)
    th.start()
    th.join(seconds)
    assert box, f"still blocked after {seconds} s"
    return box[0]


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
def test_a_fifo_with_no_writer_is_refused_not_waited_on(tmp_path, capsys):
    """A FIFO as a reference, a settings file or a run's meta hung the command forever
    (open() waits for a writer; the type was checked after it). 30 s is the margin for a
    busy machine: the refusal takes milliseconds."""
    fifo = tmp_path / "ff.csv"
    os.mkfifo(fifo)
    args = ["simulate", "--profile", str(fifo), "--duration", "0.1", "--out", str(tmp_path / "a")]
    one_error_line(capsys, _returns_within(30, main, args), "not a regular file")
    args = ["simulate", "--config", str(fifo), "--duration", "0.1", "--out", str(tmp_path / "b")]
    one_error_line(capsys, _returns_within(30, main, args), "not a regular file")
    run = tmp_path / "run"
    run.mkdir()
    os.mkfifo(run / "meta.json")
    args = ["simulate", "--from", str(run), "--out", str(tmp_path / "c")]
    one_error_line(capsys, _returns_within(30, main, args), "not a regular file")


def test_a_run_folder_whose_meta_nests_600_deep_is_one_line_to_every_reader(tmp_path, capsys):
    """``traction export`` read a run's meta.json without the bounds: a RecursionError."""
    out = tmp_path / "run"
    assert main(["simulate", "--duration", "0.2", "--no-figure", "--out", str(out)]) == 0
    capsys.readouterr()
    (out / "meta.json").write_text("[" * 600 + "]" * 600)
    rc = main(["export", "--format", "mat", str(out)])
    one_error_line(capsys, rc, "nested deeper")
    (out / "meta.json").write_text("[]")  # valid JSON, but not a run's meta
    one_error_line(capsys, main(["export", "--format", "mat", str(out)]), "not a JSON object")
