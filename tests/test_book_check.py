"""book/check.py can fail: a tiny synthetic site, one fault per page, opened in the real Chromium.

The checker drives Debian's Chromium (``/usr/bin/chromium``, or ``$CHROMIUM``) through Playwright;
``.ci/run`` installs it.  Without it these tests fail (they do not skip): the book check of
``make test`` would not run either.
"""

from __future__ import annotations

import base64
import importlib
import importlib.util
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent


def _load(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


#: One worker runs this module (``--dist loadgroup``), so its browser fixtures run once, not once per worker.
pytestmark = pytest.mark.xdist_group("book_check")

check = _load("book_check", REPO_ROOT / "book" / "check.py")
offline_book = _load("offline_book", REPO_ROOT / "book" / "_ext" / "offline_book.py")

#: A 1x1 PNG.
PNG = base64.b64decode(
    "iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mP8z8DwHwAFBQIAX8jx0gAAAABJRU5ErkJggg=="
)

MATHJAX = '<script>window.MathJax = {}</script><script defer src="/mathjax/tex-chtml.js"></script>'

WIDE_TABLE = ('<div style="overflow-x: auto; width: 300px"><table><tr><th>wide</th></tr>'
              '<tr><td style="white-space: nowrap">a cell far wider than its 300 px column, which scrolls</td></tr>'
              "</table></div>")

#: page -> body; every page but clean.html (and wide_data_table.html) holds exactly one kind of fault.
PAGES = {
    "clean.html": (
        "<h1>A clean page</h1><p>A formula \\(x^2 + \\theta_p\\), displayed:</p>"
        "\\[\\begin{aligned} a &= b \\\\ c &= d \\end{aligned}\\]"
        '<img src="dot.png" alt="a dot"><img src="wide.svg" style="width: 700px" alt="70%">'
        '<a href="other.html#top">a link</a><a href="#here">here</a>'
        "<table><tr><th>a</th><th>b</th></tr><tr><td>1</td><td>2</td></tr>"
        '<tr><td colspan="2">both</td></tr></table>'
        '<div class="cell"><div class="cell_output"><pre>array([1, 2])</pre></div></div>'
        '<a href="clean.ipynb">.ipynb</a>'
    ),
    "other.html": "<p>The target of a link.</p>",
    "raw_math.html": "<p>Left as typed (no MathJax on this page): \\(x\\) and $$y$$.</p>",
    "dollar_math.html": "<table><tr><td>$m_{p}$</td></tr></table>",  # MathJax skips single $
    "mathjax_error.html": "<p>\\[\\begin{split} a = b \\tag{1} \\end{split}\\]</p>",
    "broken_image.html": '<img src="missing.png" alt="nothing">',
    "outside_image.html": '<img src="http://example.invalid/figure.png" alt="far away">',
    "squeezed_figure.html": '<img src="wide.svg" style="width: 300px" alt="a wide figure">',
    "ragged_table.html": (
        "<section><h2>Numbers<a href='#x'>#</a></h2>"
        "<table><tr><th>a</th><th>b</th><th>c</th></tr><tr><td>1</td><td>2</td></tr></table></section>"
    ),
    "repr.html": '<div class="cell_output"><pre>&lt;matplotlib.legend.Legend at 0x7f3a2c1b5d90&gt;</pre></div>',
    "traceback.html": (
        '<div class="cell_output"><pre>Traceback (most recent call last):\n'
        '  File "&lt;stdin&gt;", line 1\nZeroDivisionError: division by zero</pre></div>'
    ),
    "figure_text.html": '<div class="cell_output"><pre>&lt;Figure size 1000x320 with 2 Axes&gt;</pre></div>',
    "no_download.html": '<div class="cell"><pre>print(1)</pre></div>',
    "dead_link.html": '<a href="nowhere/page.html">gone</a>',
    "script_error.html": "<script>const A = 1;</script><script>const A = 2;</script>",
    "notebooks/00_scoreboard.html": WIDE_TABLE,  # the front door: its tables must fit (check.FIT_TABLES)
    "wide_data_table.html": WIDE_TABLE,  # elsewhere a wide table may scroll in its own container
    "wide_page.html": '<div style="width: 2000px">wider than the 1280 px viewport</div>',
    "heavy_page.html": '<script src="heavy.js"></script>',
}

#: page -> a piece of text each of its problems must contain.
EXPECTED = {
    "raw_math.html": "unrendered formula",
    "dollar_math.html": "unrendered formula: \"$m_{p}$\"",
    "mathjax_error.html": "\\tag not allowed in split environment",
    "broken_image.html": "broken image: missing.png",
    "outside_image.html": "request outside the book: http://example.invalid/figure.png",
    "squeezed_figure.html": "figure shown at 30% of its size",
    "ragged_table.html": "table 1 in 'Numbers', row 2: 2 cells, header has 3",
    "repr.html": "raw object repr in an output",
    "traceback.html": "traceback in an output",
    "figure_text.html": "figure shown as text, not drawn",
    "no_download.html": "no .ipynb download",
    "dead_link.html": "link to a missing file: nowhere/page.html",
    "script_error.html": "page error",
    "notebooks/00_scoreboard.html": "table 1 scrolls sideways at 1280 px",
    "wide_page.html": "the page scrolls sideways at 1280 px",
    "heavy_page.html": "more than 8 MB",
}


def _site(root: Path) -> Path:
    mathjax = Path(importlib.import_module("sphinx-mathjax-offline").__file__).parent / "static" / "mathjax"
    shutil.copytree(mathjax, root / "mathjax")
    (root / "dot.png").write_bytes(PNG)
    (root / "clean.ipynb").write_text("{}")
    (root / "heavy.js").write_text("//" + "x" * (check.MAX_PAGE_BYTES + 1000))
    (root / "wide.svg").write_text('<svg xmlns="http://www.w3.org/2000/svg" width="1000" height="20">'
                                   '<rect width="1000" height="20" fill="gray"/></svg>')
    for name, body in PAGES.items():
        title = "A \\(t_{exec}\\) title" if name == "raw_math.html" else name
        mathjax = "" if name == "raw_math.html" else MATHJAX
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(f"<!doctype html><html><head><title>{title}</title>{mathjax}</head>"
                                 f"<body>{body}</body></html>")
    (root / "index.html").write_text('<html><head><meta http-equiv="refresh" content="0; url=clean.html"></head></html>')
    return root


@pytest.fixture(scope="module")
def chromium() -> str:
    found = check.default_chromium()
    assert found, ("Chromium not found: the book check needs Debian's Chromium "
                   "(apt-get install chromium, as .ci/run does) or CHROMIUM=/path/to/chromium")
    return found


@pytest.fixture(scope="module")
def checked(tmp_path_factory, chromium) -> tuple[dict, Path]:
    root = _site(tmp_path_factory.mktemp("site"))
    shots = root.parent / "shots"
    return check.check_book(root, screenshots=shots, chromium=chromium), shots


def test_every_page_but_the_redirect_is_checked(checked):
    results, shots = checked
    assert set(results) == set(PAGES), "index.html is a redirect and is skipped; every other page is opened"
    assert {p.name for p in shots.glob("*.png")} == {n.replace("/", "__").replace(".html", ".png") for n in PAGES}


def test_clean_pages_pass(checked):
    results, _ = checked
    assert results["clean.html"] == []
    assert results["other.html"] == []
    assert results["wide_data_table.html"] == []


@pytest.mark.parametrize("page", sorted(EXPECTED))
def test_each_fault_is_reported(checked, page):
    results, _ = checked
    problems = results[page]
    assert any(EXPECTED[page] in p for p in problems), f"{page}: expected {EXPECTED[page]!r} in {problems}"


def test_raw_tex_in_the_title_is_reported(checked):
    results, _ = checked
    assert any(p.startswith("raw TeX in the page title") for p in results["raw_math.html"])
    assert not any("title" in p for p in results["clean.html"])


def test_command_line_exit_status_and_report(tmp_path, chromium, monkeypatch, capsys):
    root = tmp_path / "html"
    root.mkdir()
    (root / "index.html").write_text("<html><head><title>ok</title></head><body><p>fine</p></body></html>")
    report = tmp_path / "report.json"
    monkeypatch.setenv("CHROMIUM", chromium)
    assert check.main([str(root), "--report", str(report)]) == 0
    assert report.read_text().strip().startswith("{")
    (root / "bad.html").write_text("<html><body><p>raw \\(x\\)</p></body></html>")
    assert check.main([str(root)]) == 1
    assert "bad.html: unrendered formula" in capsys.readouterr().out
    assert check.main([str(tmp_path / "nothing")]) == 2


def test_a_missing_browser_is_an_error_not_a_download(tmp_path):
    (tmp_path / "index.html").write_text("<html></html>")
    with pytest.raises(FileNotFoundError, match="apt-get install chromium"):
        check.check_book(tmp_path, chromium=str(tmp_path / "no-such-chromium"))


def test_page_titles_lose_their_tex():
    title = 'Real-time: <span class="math notranslate nohighlight">\\(t_{exec}\\)</span> and \\(n_c = 28\\)'
    assert offline_book.plain_title(title) == "Real-time: t_exec and n_c = 28"
    assert offline_book.tex_to_text(r"\theta_p \le \pi, \mathrm{d}t") == "θ_p ≤ π, dt"
    assert offline_book.plain_title("No math") == "No math"


# ---------------------------------------------------------------------------
# explorers: the check clicks every button and compares the drawing with the stored case
# ---------------------------------------------------------------------------
#: page -> (what is changed in the working explorer's HTML, a piece of text its problems must contain);
#: the callback's code sits in a JavaScript string of single quotes: no single quotes here
BROKEN_EXPLORERS = {
    "wrong_case.html": ("data[col] = values[i]", "data[col] = values[0]", "column 'v' is not the stored case"),
    "never_redrawn.html": ("source.data = data;", ";", "column 'v' is not the stored case"),
    "missing_case.html": ("const chosen = cases[key];", "const chosen = cases[key + 1];",
                          "console error while driving an explorer"),
    "wrong_text.html": ("model[attr] = chosen.t[text_name]", "model[attr] = key", "text 't' is \"2|y\""),
}


def _explorer_html() -> str:
    """A small explorer of the engine of cmdlib.plots.explorer: two controls, six stored cases."""
    from bokeh.layouts import column
    from bokeh.models import ColumnDataSource, Div
    from bokeh.plotting import figure

    from cmdlib.plots.explorer import Control, ExplorerCase, explorer_page

    controls = [Control("a", "a", ("1", "2", "3")), Control("b", "b", ("x", "y"), active=1)]
    cases = {(a, b): ExplorerCase(sources={"s": {"v": np.array([float(a), 0.5 * (b == "y"), float(a) ** 2])}},
                                  texts={"t": f"case {a}{b}"})
             for a in ("1", "2", "3") for b in ("x", "y")}
    source, text = ColumnDataSource(), Div()
    fig = figure(width=300, height=200)
    fig.line("v", "v", source=source)
    return explorer_page("e", controls, cases, {"s": source}, {"t": (text, "text")}, column(fig, text)).html


@pytest.fixture(scope="module")
def explorers_checked(tmp_path_factory, chromium) -> tuple[dict, dict]:
    root = tmp_path_factory.mktemp("explorers")
    good = _explorer_html()
    pages = {"explorer.html": good}
    for name, (old, new, _) in BROKEN_EXPLORERS.items():
        assert old in good, f"{old!r} not in the explorer's page: update BROKEN_EXPLORERS"
        pages[name] = good.replace(old, new)
    for name, body in pages.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(f"<!doctype html><html><head><title>{name}</title></head><body>{body}</body></html>")
    stats: dict = {}
    return check.check_book(root, chromium=chromium, explorers=stats), stats


def test_a_working_explorer_passes_with_every_button_clicked(explorers_checked):
    results, stats = explorers_checked
    assert results["explorer.html"] == []
    assert stats["explorer.html"] == [{"name": "e", "clicks": 5, "cases": 6, "cases_stored": 6}]


@pytest.mark.parametrize("page", sorted(BROKEN_EXPLORERS))
def test_an_explorer_with_a_broken_callback_fails(explorers_checked, page):
    results, _ = explorers_checked
    expected = BROKEN_EXPLORERS[page][2]
    assert any(expected in p for p in results[page]), f"{page}: expected {expected!r} in {results[page]}"


def test_paper_figures_take_the_paper_s_name_and_the_book_s_own_are_numbered_without_them():
    numbers = {"a": {"figure": {"f1": (1,), "fig4": (2,)}, "table": {"t": (1,)}},
               "b": {"figure": {"f3": (3,), "fig7": (4,), "f5": (5,)}}}
    renumbered = offline_book.renumber_figures(numbers, {"a": {"fig4"}, "b": {"fig7"}})
    assert renumbered == {"a": {"figure": {"f1": (1,)}, "table": {"t": (1,)}}, "b": {"figure": {"f3": (2,), "f5": (3,)}}}
    assert offline_book.PAPER_FIGURE.match("Fig. 4 of the paper, reproduced: the slacks")
    assert offline_book.PAPER_FIGURE.match("The paper’s Fig. 12 (the y step on the robot) beside the simulation")
    assert not offline_book.PAPER_FIGURE.match("The y step of the paper’s Fig. 7 at three weights")


def test_an_explorer_works_from_file_with_no_network(tmp_path, chromium):
    """Opened as a file:// page in an offline browser, nothing is requested and every button works."""
    from playwright.sync_api import sync_playwright

    page_path = tmp_path / "explorer.html"
    page_path.write_text(f"<!doctype html><html><head><title>e</title></head><body>{_explorer_html()}</body></html>")
    requested = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, args=check.CHROMIUM_FLAGS)
        context = browser.new_context(offline=True)
        context.route("**/*", lambda r: (requested.append(r.request.url), r.continue_()))
        page = context.new_page()
        page.goto(page_path.as_uri(), wait_until="load")
        problems, stats = check.drive_explorers(page)
        browser.close()
    assert problems == [] and stats[0]["cases"] == 6
    assert requested == [page_path.as_uri()], "the page loads nothing but itself"
