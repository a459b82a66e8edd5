"""The figures carry information: every panel has data, a labelled axis with its unit and a
legend (its own or the figure's), and where lines coincide an error panel shows them apart."""

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from traction.estimation import make_estimator  # noqa: E402
from traction.plant import SimulatedPlant, preset  # noqa: E402
from traction.plotting import plot_run  # noqa: E402
from traction.reference import traction_profile  # noqa: E402
from traction.registry import make_controller  # noqa: E402
from traction.run.loop import run_closed_loop  # noqa: E402
from traction.studies.base import TRACE_COLUMNS  # noqa: E402
from traction.studies.figures import grid_figure, hz  # noqa: E402


@pytest.fixture(scope="module")
def log():
    s = preset("bench")
    ctrl = make_controller("pid", s.forceps, s.period_s, plant=s)
    return run_closed_loop(
        SimulatedPlant(s, seed=1), make_estimator("paper", s.forceps), ctrl, traction_profile(),
        12.0, seed=1,
    )  # fmt: skip


def _check_axes(fig):
    """Every panel has data (lines, bars or boxes, points, an image); every row of panels an
    axis label with a unit (a row may share one); a legend somewhere where a panel draws more
    than one series."""
    legends = bool(fig.legends)
    rows: dict[int, list[str]] = {}
    several = False
    for ax in fig.axes:
        lines = [ln for ln in ax.get_lines() if len(ln.get_xdata()) > 1]
        others = list(ax.patches) + list(ax.collections) + list(ax.images)
        assert lines or others, f"an empty panel: {ax.get_title()!r}"
        labelled = [a for a in [*lines, *ax.containers] if not a.get_label().startswith("_")]
        several = several or len(labelled) > 1
        rows.setdefault(ax.get_subplotspec().rowspan.start, []).extend(
            [ax.get_ylabel(), ax.get_xlabel()]
        )
        legends = legends or ax.get_legend() is not None
    for labels in rows.values():
        assert any("(" in x and ")" in x for x in labels), f"no unit in {labels}"
    assert legends or not several, "several series and no legend"


def capture_figures(monkeypatch) -> list:
    """Every figure saved while the test runs (the studies save theirs): (path, figure)."""
    from matplotlib.figure import Figure

    saved, save = [], Figure.savefig

    def spy(self, fname, *args, **kwargs):
        saved.append((str(fname), self))
        return save(self, fname, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", spy)
    return saved


def check_figure(fig, name: str = "") -> None:
    """What a test can check of any study figure: each panel has data, each row a y label
    with its unit, a legend somewhere (``_check_axes``); ``name`` in the failure."""
    try:
        _check_axes(fig)
    except AssertionError as exc:
        raise AssertionError(f"{name}: {exc}") from None


def test_the_run_figure_shows_the_errors_the_force_panels_hide(log):
    fig = plot_run(log)
    _check_axes(fig)
    force, error = fig.axes[0], fig.axes[1]
    assert all(ax.get_legend() is not None for ax in fig.axes)
    # the error panel's lines are the differences of the force panel's: not all zero, and
    # at their largest well below the forces themselves (that is why they get a panel)
    errs = [np.asarray(ln.get_ydata()) for ln in error.get_lines() if len(ln.get_xdata()) > 2]
    forces = [np.asarray(ln.get_ydata()) for ln in force.get_lines()]
    assert all(np.nanmax(np.abs(e)) > 0 for e in errs)
    assert max(np.nanmax(np.abs(e)) for e in errs) < 0.5 * max(np.nanmax(f) for f in forces)


def test_the_study_grid_has_an_error_row_per_theta_and_one_legend(log):
    trace = {c: log[c] for c in TRACE_COLUMNS}
    runs = [
        {"theta_deg": th, "freq_hz": f, "seed": 1, "trace": trace, "label": "x"}
        for th in (10.0, 30.0)
        for f in (1 / 30, 1 / 10)
    ]
    fig = grid_figure(runs, "Fg", None, "test", truth=True)
    _check_axes(fig)
    assert len(fig.axes) == 8 and len(fig.legends) == 1
    titles = [ax.get_title() for ax in fig.axes if ax.get_title()]
    assert "theta = 10 deg, f = 1/30 Hz" in titles and "theta = 30 deg, f = 1/10 Hz" in titles


def test_frequencies_are_written_as_the_paper_writes_them():
    assert (hz(1 / 30), hz(1 / 15), hz(0.1), hz(0.37)) == (
        "1/30 Hz",
        "1/15 Hz",
        "1/10 Hz",
        "0.37 Hz",
    )


def test_the_figure_check_can_fail():
    """An empty panel, a row without a unit, two series without a legend: each refused."""
    from traction.plotting import subplots

    fig, ax = subplots()
    ax.set_ylabel("force (N)")
    with pytest.raises(AssertionError, match="empty panel"):
        check_figure(fig)
    ax.plot([0, 1], [0, 1], label="a")
    ax.set_ylabel("force")
    with pytest.raises(AssertionError, match="no unit"):
        check_figure(fig)
    ax.set_ylabel("force (N)")
    ax.plot([0, 1], [1, 0], label="b")
    with pytest.raises(AssertionError, match="no legend"):
        check_figure(fig)
    ax.legend()
    check_figure(fig)
