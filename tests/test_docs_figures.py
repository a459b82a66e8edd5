"""The figures the docs state are written by ``docs/figures.py`` (issue 28): each one in the
pages is what the script makes now, from the code or from a measurement's record."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("docs_figures", ROOT / "docs" / "figures.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_every_figure_in_the_docs_is_the_one_its_command_makes(capsys):
    figures = _script()
    assert figures.main(["--check"]) == 0, capsys.readouterr().err


def test_a_stale_figure_is_named_and_rewritten():
    figures = _script()
    cache: dict = {}
    text = "G = <!-- fig:G -->0.079<!-- /fig --> at 30 deg"
    new, stale = figures.render(text, "page.md", cache)
    assert stale == ["page.md: G"]
    assert new == f"G = <!-- fig:G -->{figures.fig_G()}<!-- /fig --> at 30 deg"
    assert figures.render(new, "page.md", cache)[1] == []


def test_every_figure_stands_in_a_page_and_the_models_G_is_the_models():
    figures = _script()
    used = {m.group(1) for p in figures.PAGES for m in figures.MARK.finditer(p.read_text())}
    assert used == set(figures.FIGURES)
    from traction.model.geometry import grasp_ratio
    from traction.plant import preset

    g30 = float(figures.fig_G().split(", ")[1])
    assert abs(g30 - grasp_ratio(preset("bench").forceps, 30.0)) < 5e-4


def test_a_misspelt_or_unclosed_marker_is_an_error_not_a_skip():
    import pytest

    figures = _script()
    for text, why in (
        ("G = <!--fig:G-->0.079<!-- /fig -->", "not a figure marker"),
        ("G = <!-- fig:G -->0.079<!--/fig-->", "not a figure marker"),
        ("a <!-- fig:G -->0.041 b\n\nc <!-- fig:G -->x<!-- /fig -->", "not closed"),
        ("a <!-- /fig -->", "closes no figure"),
    ):
        with pytest.raises(SystemExit, match=why):
            figures.render(text, "page.md", {})
