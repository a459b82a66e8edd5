"""Every figure a study test draws is checked when the test ends: each panel has data, each
row of panels a y label with its unit, a legend somewhere (test_figures.check_figure). The
studies' own tests run their figures already; this looks at each one, at no extra run."""

import pytest

from tests.studies.test_figures import capture_figures, check_figure


@pytest.fixture(autouse=True)
def every_figure_checked(monkeypatch):
    figures = capture_figures(monkeypatch)
    yield figures
    bad = []
    for path, fig in figures:
        try:
            check_figure(fig, path)
        except AssertionError as exc:
            bad.append(str(exc))
    assert not bad, bad
