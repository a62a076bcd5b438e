"""The figures of the book: what each plot function draws, and that its lettering stays readable.

Every plot function draws on the axes it is given (or makes its own) and returns what it drew
(:class:`cmdlib.plots.Drawn`). The book shows a figure at most as wide as its content column
(:data:`cmdlib.plots.style.BOOK_CONTENT_WIDTH_PX`); :func:`cmdlib.plots.style.label_height_px`
is the height of the smallest axis label there, which must be at least
:data:`cmdlib.plots.style.MIN_LABEL_HEIGHT_PX`.
"""

from __future__ import annotations

import base64

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from cmdlib.closedloop import simulate, step_reference  # noqa: E402
from cmdlib.controller import DualModeMPC, design_controller, paper_settings  # noqa: E402
from cmdlib.model import STATE_NAMES  # noqa: E402
from cmdlib.plots import style  # noqa: E402
from cmdlib.plots.closedloop import (plot_path_difference, plot_preview_gains, plot_run_comparison,  # noqa: E402
                                     plot_state_comparison)
from cmdlib.plots.experiment import FIGURE_PANELS, plot_beside  # noqa: E402


@pytest.fixture(autouse=True)
def _book_style():
    with matplotlib.rc_context(style.STYLE):
        yield
    plt.close("all")


@pytest.fixture(scope="module")
def design():
    return design_controller(paper_settings())


@pytest.fixture(scope="module")
def run(design):
    """A short closed loop of the paper's controller (linear plant, a 0.2 m y step)."""
    reference = step_reference("y", t_step=0.2, amplitude=0.2, Ts=design.settings.Ts)
    return simulate(DualModeMPC(design), np.zeros(8), reference, 1.0, plant="linear")


# ---------------------------------------------------------------------------
# style: the PNG the book shows, its label size, glue
# ---------------------------------------------------------------------------
def test_figure_png_is_the_cropped_figure_at_its_dpi():
    fig, ax = plt.subplots(figsize=(4.0, 2.0), dpi=100)
    ax.plot([0, 1], [0, 1])
    data, (width, height) = style.figure_png(fig)
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pad = 2 * 0.1 * 100 + 1  # bbox_inches="tight" pads 0.1 in on each side
    assert 300 < width <= 400 + pad and 150 < height <= 200 + pad


def test_label_height_scales_with_the_displayed_width():
    fig, ax = plt.subplots(figsize=(6.0, 2.0), dpi=100)
    ax.set_xlabel("t (s)", fontsize=9)
    ax.set_ylabel("y (m)", fontsize=12)
    _, (width, _) = style.figure_png(fig)
    assert width < style.BOOK_CONTENT_WIDTH_PX
    assert style.label_height_px(fig) == pytest.approx(9 * 100 / 72)  # shown at its own size
    assert style.label_height_px(fig, content_width_px=width / 2) == pytest.approx(9 * 100 / 72 / 2)
    wide, ax = plt.subplots(figsize=(20.0, 2.0), dpi=100)
    ax.set_xlabel("t (s)", fontsize=9)
    _, (wide_width, _) = style.figure_png(wide)
    assert style.label_height_px(wide) == pytest.approx(9 * 100 / 72 * style.BOOK_CONTENT_WIDTH_PX / wide_width)
    assert style.label_height_px(wide) < style.MIN_LABEL_HEIGHT_PX


def test_glue_figure_displays_a_named_png_once_and_closes_the_figure(monkeypatch):
    import IPython.display

    shown = []
    monkeypatch.setattr(IPython.display, "display", lambda *a, **kw: shown.append((a, kw)))
    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    style.glue_figure("fig-test", style.Drawn(fig, {"main": ax}, {}))
    (args, kwargs), = shown
    bundle, = args
    assert kwargs["raw"] is True
    assert kwargs["metadata"]["scrapbook"] == {"name": "fig-test", "mime_prefix": ""}
    assert base64.b64decode(bundle["image/png"])[:4] == b"\x89PNG"
    assert not plt.fignum_exists(fig.number)


# ---------------------------------------------------------------------------
# Figs 12-15: stacked, readable at the book's width
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("figure", sorted(FIGURE_PANELS))
def test_beside_figures_have_readable_labels_in_the_book(run, figure):
    top, bottom = plot_beside(run, run, figure)
    assert top.figure.figure is bottom.figure.figure  # one image: simulation above the experiment
    assert tuple(top.axes) == FIGURE_PANELS[figure] == tuple(bottom.axes)
    top.figure.figure.canvas.draw()
    lowest_top = min(ax.get_window_extent().y0 for ax in top.axes.values())
    assert lowest_top > max(ax.get_window_extent().y1 for ax in bottom.axes.values())
    for name in FIGURE_PANELS[figure]:
        if name != "t_exec":
            assert top.axes[name].get_ylim() == bottom.axes[name].get_ylim()
    assert style.label_height_px(top) >= style.MIN_LABEL_HEIGHT_PX


def test_beside_figures_side_by_side_would_be_too_small(run):
    left, _ = plot_beside(run, run, 14, stacked=False)
    assert style.label_height_px(left) < style.MIN_LABEL_HEIGHT_PX


def test_beside_rejects_an_unknown_figure(run):
    with pytest.raises(ValueError, match="figure must be one of"):
        plot_beside(run, run, 11)


# ---------------------------------------------------------------------------
# Sections II-III figures
# ---------------------------------------------------------------------------
def test_state_comparison_draws_the_chosen_states_on_the_given_axes():
    t = np.linspace(0.0, 1.0, 11)
    X = np.outer(t, np.arange(1, 9))
    fig, axes = plt.subplots(1, 2)
    drawn = plot_state_comparison(t, {"a": X, "b": 2 * X}, ("theta_p", "v_y"), axes=axes)
    assert drawn.axes["theta_p"] is axes[0] and drawn.axes["v_y"] is axes[1]
    a, b = drawn.artists["v_y"]
    np.testing.assert_array_equal(a.get_ydata(), X[:, STATE_NAMES.index("v_y")])
    np.testing.assert_array_equal(b.get_ydata(), 2 * X[:, STATE_NAMES.index("v_y")])
    assert style.label_height_px(plot_state_comparison(t, {"a": X})) >= style.MIN_LABEL_HEIGHT_PX
    with pytest.raises(ValueError, match="states must be among"):
        plot_state_comparison(t, {"a": X}, ("theta",))


def test_path_difference_draws_the_paths_and_the_largest_difference():
    t = np.linspace(0.0, 1.0, 11)
    x_a = np.outer(t, np.ones(8))
    x_b = x_a.copy()
    x_b[:, 5] += t ** 2
    drawn = plot_path_difference(t, x_a, x_b, labels=("a", "b"))
    path_a, path_b = drawn.artists["path"]
    np.testing.assert_array_equal(path_b.get_xdata(), x_b[:, 0])
    line, = drawn.artists["difference"]
    np.testing.assert_allclose(line.get_ydata(), (t ** 2)[1:])
    assert drawn.axes["difference"].get_yscale() == "log"
    assert style.label_height_px(drawn) >= style.MIN_LABEL_HEIGHT_PX


def test_preview_gains_are_the_rows_of_P_by_block(design):
    drawn = plot_preview_gains(design, wheel=2)
    P = design.P[2].reshape(design.n_r + 1, 3)
    lines = drawn.artists["P"]
    assert len(lines) == 3
    for component, line in enumerate(lines):
        np.testing.assert_array_equal(line.get_xdata(), np.arange(1, design.n_r + 2))
        np.testing.assert_array_equal(line.get_ydata(), P[:, component])
    assert style.label_height_px(drawn) >= style.MIN_LABEL_HEIGHT_PX
    with pytest.raises(ValueError, match="wheel must be in"):
        plot_preview_gains(design, wheel=4)


def test_run_comparison_draws_each_run_and_one_reference(run):
    fig, axes = plt.subplots(1, 2)
    drawn = plot_run_comparison({"first": run, "second": run}, axis="y", xlim=(0.0, 0.8), axes=axes)
    assert drawn.axes["position"] is axes[0]
    assert len(drawn.artists["position"]) == 3 and len(drawn.artists["c_inf"]) == 2
    np.testing.assert_array_equal(drawn.artists["c_inf"][0].get_ydata(), run.c_inf[:, 0])
    np.testing.assert_array_equal(drawn.artists["position"][-1].get_ydata(), run.ref[:, 1])
    assert axes[1].get_xlim() == (0.0, 0.8)
    with pytest.raises(ValueError, match="axis must be one of"):
        plot_run_comparison({"first": run}, axis="z")


# ---------------------------------------------------------------------------
# the model chapter's equations
# ---------------------------------------------------------------------------
def test_reduced_model_latex_keeps_its_row_breaks():
    from cmdlib.model import reduced_model_expressions

    latex = reduced_model_expressions(latex=True)
    assert set(latex) == {"M", "G", "H"}
    for name, rows in (("M", 4), ("G", 4), ("H", 4)):
        text = latex[name]
        assert text.startswith(rf"{name}(\zeta) = \begin{{bmatrix}}") and text.endswith(r"\end{bmatrix}")
        assert text.count(r"\\") == rows - 1
        assert "$" not in text
    assert r"\theta_p" in latex["M"] and r"\phi" in latex["M"]
