"""Issue 32, hazard 4: ``traction study`` and ``compare`` stop on SIGTERM and SIGINT: their
workers stopped (none left behind), the partial summary and report written and marked
incomplete, exit 143 or 130, one line and no traceback. Before, SIGTERM left the pool's
workers alive for over a minute and SIGINT a traceback and no summary."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.exclusive  # signals on the wall clock (tests/conftest.py)


def _children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True)
    return [int(x) for x in out.stdout.split()]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = subprocess.run(["ps", "-o", "stat=", "-p", str(pid)], capture_output=True, text=True)
    return bool(stat.stdout.strip()) and not stat.stdout.strip().startswith("Z")


def _start(args, tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "-m", "traction", *args],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # a test worker (pytest-xdist's) may ignore SIGINT, and an ignored signal is inherited
        # (Python then leaves Ctrl-C ignored): the command gets the terminal's default
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    # wait until the pool's workers run (a few runs started), at most a minute on a busy machine
    end = time.monotonic() + 60.0
    workers: list[int] = []
    while time.monotonic() < end and len(workers) < 2 and proc.poll() is None:
        time.sleep(0.2)
        workers = _children(proc.pid)
    assert proc.poll() is None and len(workers) >= 2, proc.communicate()
    time.sleep(2.0)  # some runs finish
    return proc, workers


def test_a_study_stops_its_workers_and_writes_its_part(tmp_path):
    sig, code = signal.SIGTERM, 143
    out = tmp_path / "study"
    proc, workers = _start(
        ["study", "traction", "--controller", "pid", "--out", str(out), "--workers", "2"], tmp_path
    )
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert "Traceback" not in err and "incomplete" in err
    end = time.monotonic() + 10.0
    while time.monotonic() < end and any(_alive(w) for w in workers):
        time.sleep(0.1)
    assert not any(_alive(w) for w in workers), "a worker was left behind"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["incomplete"]["stopped_by"] == "SIGTERM"
    assert 0 <= summary["incomplete"]["runs_done"] < summary["incomplete"]["runs_total"] == 15


def test_compare_stopped_by_ctrl_c_writes_a_report_marked_incomplete(tmp_path):
    out = tmp_path / "cmp"
    proc, workers = _start(
        ["compare", "--controllers", "pid", "--studies", "traction", "--out", str(out)], tmp_path
    )
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    report = (out / "report.md").read_text()
    assert "INCOMPLETE: stopped by SIGINT" in report
    assert "stopped by SIGINT" in json.loads((out / "summary.json").read_text())["incomplete"]
    time.sleep(1.0)
    assert not any(_alive(w) for w in workers)


@pytest.mark.parametrize(
    "signame, rc, said", [("SIGINT", 130, "interrupted"), ("SIGTERM", 143, "terminated")]
)
def test_a_signal_before_the_command_begins_is_one_line_and_its_exit_code(
    monkeypatch, capsys, signame, rc, said
):
    """A review: SIGINT half a second into a study was a KeyboardInterrupt traceback out of
    an import, SIGTERM an exit of -15 with nothing said (the handlers came with the
    command). main() now holds SIGTERM from its first line; the signal is sent here (to this
    process, its handler main's) while the parser is built: no wall clock involved."""
    import traction.cli as cli

    seen = {}

    def parser_hit_by_a_signal():
        seen["handler"] = signal.getsignal(signal.SIGTERM)
        os.kill(os.getpid(), getattr(signal, signame))
        time.sleep(1.0)  # the handler raises within this
        raise AssertionError("the signal did not arrive")

    before = signal.getsignal(signal.SIGTERM)
    monkeypatch.setattr(cli, "build_parser", parser_hit_by_a_signal)
    sigint = signal.signal(
        signal.SIGINT, signal.default_int_handler
    )  # (an xdist worker ignores it)
    try:
        assert cli.main(["study", "robustness"]) == rc
    finally:
        signal.signal(signal.SIGINT, sigint)
    err = capsys.readouterr().err
    assert err.strip() == f"traction: {said} ({'Ctrl-C' if rc == 130 else 'SIGTERM'})"
    assert seen["handler"] is not before and signal.getsignal(signal.SIGTERM) is before


def _interrupting(exc):
    def raise_(*a, **k):
        raise exc

    return raise_


def test_a_signal_while_a_study_summarizes_leaves_its_summary_marked_incomplete(
    tmp_path, monkeypatch
):
    # every run finished (stood in for), then SIGTERM while the summary was made: the summary
    # says so, and the signal goes on to the command line (exit 143)
    import dataclasses

    import traction.studies as studies
    from traction.signals import Terminated

    monkeypatch.setattr(studies, "run_specs", lambda specs, *a, **k: [{}] * len(specs))
    study = dataclasses.replace(
        studies.REGISTRY["traction"], make_summary=_interrupting(Terminated("SIGTERM"))
    )
    monkeypatch.setitem(studies.REGISTRY, "traction", study)
    with pytest.raises(Terminated):
        studies.run_study("traction", "pid", tmp_path / "s", workers=1, progress=False)
    marker = json.loads((tmp_path / "s" / "summary.json").read_text())["incomplete"]
    assert marker["stopped_by"] == "SIGTERM" and marker["while"] == "summarizing"
    assert marker["runs_done"] == marker["runs_total"] == 15

    # the study had written its summary (its figures come after) when the signal came: the
    # summary is kept whole, marked; one from an earlier run is not
    def writes_then_stops(controller, results, out):
        (out / "summary.json").write_text(json.dumps({"study": "traction", "runs": [1, 2]}))
        raise Terminated("SIGTERM")

    study = dataclasses.replace(study, make_summary=writes_then_stops)
    monkeypatch.setitem(studies.REGISTRY, "traction", study)
    (tmp_path / "t").mkdir()
    with pytest.raises(Terminated):
        studies.run_study("traction", "pid", tmp_path / "t", workers=1, progress=False)
    kept = json.loads((tmp_path / "t" / "summary.json").read_text())
    assert kept["runs"] == [1, 2] and kept["incomplete"]["while"] == "summarizing"


def test_a_signal_while_compare_writes_its_report_leaves_a_report_marked_incomplete(
    tmp_path, monkeypatch
):
    import dataclasses

    import traction.studies as studies
    import traction.studies.compare as compare

    monkeypatch.setattr(compare, "run_specs", lambda specs, *a, **k: [{}] * len(specs))
    study = dataclasses.replace(studies.REGISTRY["traction"], make_summary=lambda *a: {})
    monkeypatch.setitem(studies.REGISTRY, "traction", study)
    monkeypatch.setattr(compare, "write_report", _interrupting(KeyboardInterrupt()))
    out = tmp_path / "cmp"
    with pytest.raises(KeyboardInterrupt):
        compare.compare(out, ["pid"], studies=["traction"], workers=1, progress=False)
    said = "INCOMPLETE: stopped by SIGINT while writing the report, after 15 of 15 runs"
    assert said in (out / "report.md").read_text()
    assert said in json.loads((out / "summary.json").read_text())["incomplete"]

    # the report was written when the signal came: kept, the note under its title, where
    # write_report puts the note of an incomplete comparison
    title = "# traction: controller comparison on the simulated bench"

    def writes_then_stops(out, *a, **k):
        (out / "report.md").write_text(f"{title}\n\ntraction 1.0.\n\n## Tables\n")
        (out / "summary.json").write_text(json.dumps({"summaries": {"traction": {}}}))
        raise KeyboardInterrupt

    monkeypatch.setattr(compare, "write_report", writes_then_stops)
    with pytest.raises(KeyboardInterrupt):
        compare.compare(out, ["pid"], studies=["traction"], workers=1, progress=False)
    report = (out / "report.md").read_text()
    note = report.split("**")[1]
    assert note.startswith(said)
    assert report == f"{title}\n\n**{note}**\n\ntraction 1.0.\n\n## Tables\n"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["summaries"] == {"traction": {}} and said in summary["incomplete"]


def test_a_signal_while_the_pool_shuts_down_keeps_every_finished_run(monkeypatch):
    # all three runs done, the signal arriving while the local pool shut down: the partial
    # result holds them all (before, a plain KeyboardInterrupt escaped and nothing was written)
    from concurrent.futures import Future

    import traction.studies.base as base
    from traction.signals import Terminated

    class Pool:
        def __init__(self, *a, **k):
            self._processes = {}

        def submit(self, fn, spec):
            fut = Future()
            fut.set_result({"run": spec})
            return fut

        def shutdown(self, **k):
            raise Terminated("SIGTERM")

    monkeypatch.setattr(base, "ProcessPoolExecutor", Pool)
    with pytest.raises(base.Interrupted) as stop:
        base.run_specs(["a", "b", "c"], workers=2, progress=False)
    assert stop.value.done == 3 and stop.value.signal == "SIGTERM"


def test_a_marker_that_cannot_be_written_is_said_and_the_signal_goes_on(tmp_path, capsys):
    from traction.studies.base import mark_written

    (tmp_path / "f").write_text("a file where a folder should be")
    mark_written(tmp_path / "f" / "summary.json", 0.0, lambda t: t, "{}")
    assert "could not mark" in capsys.readouterr().err


def test_runs_that_finished_as_the_signal_came_are_kept(monkeypatch):
    # three runs done (one of them failed), the signal arriving while the first was taken:
    # the partial result has the two that finished, not only the first
    from concurrent.futures import Future

    import traction.studies.base as base

    class Done:
        def submit(self, fn, spec):
            fut = Future()
            if spec == "bad":
                fut.set_exception(RuntimeError("a run that failed"))
            else:
                fut.set_result({"run": spec})
            return fut

    def first_then_signal(futures):
        yield next(iter(futures))
        raise KeyboardInterrupt

    monkeypatch.setattr(base, "as_completed", first_then_signal)
    with pytest.raises(base.Interrupted) as stop:
        base.run_specs(["a", "bad", "c"], progress=False, executor=Done())
    assert stop.value.results == [{"run": "a"}, None, {"run": "c"}]
    assert stop.value.done == 2 and stop.value.signal == "SIGINT"
