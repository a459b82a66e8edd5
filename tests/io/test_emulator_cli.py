"""``traction emulate``: bad options are one-line errors, and --link never replaces a file."""

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from traction.cli import main


def one_line_error(capsys, argv):
    rc = main(["emulate", *argv])
    err = capsys.readouterr().err.strip()
    assert rc != 0, argv
    assert err.startswith("traction: error: ") and "\n" not in err, err
    return err


@pytest.mark.parametrize(
    "argv,says",
    [
        (["--rate", "0"], "--rate"),
        (["--rate", "-5"], "--rate"),
        (["--rate", "nan"], "--rate"),
        (["--rate", "1e6"], "--rate"),  # more than the HELLO's u16 sensor rate
        (["--lockstep", "0"], "--lockstep"),
        (["--lockstep", "-0.01"], "--lockstep"),
        (["--lockstep", "inf"], "--lockstep"),
    ],
)
def test_a_bad_rate_or_lockstep_period_is_a_one_line_error(capsys, argv, says):
    assert says in one_line_error(capsys, argv)


def test_a_link_into_a_missing_folder_is_a_one_line_error(capsys, tmp_path):
    link = tmp_path / "no" / "such" / "device"
    assert "does not exist" in one_line_error(capsys, ["--link", str(link)])
    assert not (tmp_path / "no").exists()


@pytest.mark.parametrize("kind", ["file", "folder"])
def test_a_link_never_replaces_a_file_or_a_folder(capsys, tmp_path, kind):
    path = tmp_path / "precious"
    if kind == "file":
        path.write_text("keep me")
    else:
        path.mkdir()
        (path / "inside").write_text("keep me")
    err = one_line_error(capsys, ["--link", str(path)])
    assert kind in err and "only a symlink" in err
    assert not path.is_symlink()
    assert (path if kind == "file" else path / "inside").read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["precious"]  # no temporary left


@pytest.mark.exclusive  # on the wall clock against another process
def test_a_link_replaces_a_symlink_and_is_removed_on_exit(tmp_path):
    """An old symlink (a previous emulator's) is replaced by one to this pty; the emulator
    removes its link when it ends (a stale link could later name someone else's terminal)."""
    link = tmp_path / "device"
    link.symlink_to("/dev/null")
    proc = subprocess.Popen(
        [sys.executable, "-m", "traction", "emulate", "--link", str(link)]
        + ["--disconnect-at", "1.0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        seen = None
        end = time.monotonic() + 60
        while time.monotonic() < end and proc.poll() is None:
            target = os.readlink(link) if link.is_symlink() else None
            if target and target != "/dev/null":
                seen = target
                break
            time.sleep(0.02)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert seen is not None and seen.startswith("/dev/pts/"), (seen, out, err)
    assert f"device: {link}" in out
    assert not link.is_symlink() and not link.exists()
    assert list(Path(tmp_path).iterdir()) == []
