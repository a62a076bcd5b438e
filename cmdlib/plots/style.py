"""The workbench's figure style, written once, and the helpers every plot module shares.

Style is set in one place. :func:`apply_style` sets the rcParams (fonts, grid, sizes); the
line conventions of the paper are module constants used by every function: trajectories
solid (several series differ in colour *and* line style, so the figures read in greyscale),
references dashed, constraints dot-dashed (the caption of Fig 7). Captions and figure
numbers belong in the book's markup, not in titles: :func:`glue_figure` hands a figure to the
book's ``{glue:figure}`` directive, which numbers and captions it.

Figures are drawn for the book's content column (:data:`BOOK_CONTENT_WIDTH_PX`, about 690 px):
a wider image is scaled down to it, so a figure meant for the book stays about 7.2 in wide at
the ``figure.dpi`` of :data:`STYLE`; :func:`label_height_px` measures the result.
"""

from __future__ import annotations

import base64
import io
import re
from dataclasses import dataclass, field

import numpy as np

__all__ = ["STYLE", "SERIES", "REFERENCE", "CONSTRAINT", "FIG10_REFERENCE", "STATE_LABELS", "BOOK_CONTENT_WIDTH_PX",
           "MIN_LABEL_HEIGHT_PX", "Drawn", "apply_style", "offline_jshtml", "axes_or_new", "axes_grid", "limit_lines", "draw_series", "figure_png",
           "label_height_px", "glue_figure"]

#: rcParams applied by :func:`apply_style`.
STYLE = {"figure.dpi": 110, "savefig.dpi": 200, "font.size": 9, "axes.labelsize": 9, "axes.titlesize": 9,
         "legend.fontsize": 8, "xtick.labelsize": 8, "ytick.labelsize": 8, "lines.linewidth": 1.2, "axes.grid": True,
         "grid.color": "0.85", "grid.linewidth": 0.6, "axes.spines.top": False, "axes.spines.right": False,
         "legend.frameon": False, "figure.constrained_layout.use": True}

#: Styles of successive series in one panel (the four wheels, two controllers, ...):
#: colour and line style both change, none of them dashed or dot-dashed.
SERIES = (
    {"color": "#1f4e9c", "linestyle": "-"}, {"color": "#c0392b", "linestyle": (0, (1, 1.2))},
    {"color": "#2e8b57", "linestyle": (0, (3, 1, 1, 1, 1, 1))}, {"color": "#444444", "linestyle": (0, (8, 1.5))},
)
#: References: dashed (the paper's convention).
REFERENCE = {"color": "black", "linestyle": "--", "linewidth": 1.0}
#: Constraints: dot-dashed.
CONSTRAINT = {"color": "0.45", "linestyle": "-.", "linewidth": 0.9}
#: The figure-of-8 reference of Fig 10 (yellow, dashed, drawn wide to stay visible in grey).
FIG10_REFERENCE = {"color": "#e6b400", "linestyle": "--", "linewidth": 2.0}

#: Width of the book's content column in CSS pixels (sphinx-book-theme in a 1280 px wide window, as
#: book/check.py opens the pages): wider images are shown scaled down to it.
BOOK_CONTENT_WIDTH_PX = 688
#: Smallest axis-label height, in displayed pixels, a figure of the book may have.
MIN_LABEL_HEIGHT_PX = 10.0

#: Axis labels of the eight states in the paper's order.
STATE_LABELS = (r"$x$ (m)", r"$y$ (m)", r"$\phi$ (rad)", r"$\theta_p$ (rad)",
                r"$v_x$ (m/s)", r"$v_y$ (m/s)", r"$\dot\phi$ (rad/s)", r"$\dot\theta_p$ (rad/s)")


@dataclass(frozen=True, eq=False)
class Drawn:
    """What a plot function drew."""

    figure: object
    axes: dict = field(default_factory=dict)  # panel name -> Axes
    artists: dict = field(default_factory=dict)  # panel name -> list of artists (lines) drawn on it


def apply_style() -> None:
    """Apply the workbench's matplotlib style (:data:`STYLE`) globally."""
    import matplotlib as mpl

    mpl.rcParams.update(STYLE)


def axes_or_new(ax, figsize):
    """``ax``, or the Axes of a new figure of ``figsize`` (inches) if it is None."""
    import matplotlib.pyplot as plt

    return plt.subplots(figsize=figsize)[1] if ax is None else ax


def axes_grid(axes, names, nrows, ncols, figsize, *, sharex=True):
    """``(figure, {panel name: Axes})`` for the named panels: the caller's ``axes`` (any iterable of
    ``len(names)``) or a new grid."""
    import matplotlib.pyplot as plt

    if axes is None:
        fig, grid = plt.subplots(nrows, ncols, sharex=sharex, figsize=figsize, squeeze=False)
        flat = list(grid.ravel())
        for ax in flat[len(names):]:
            ax.set_visible(False)
        flat = flat[: len(names)]
    else:
        flat = list(np.ravel(np.asarray(axes, dtype=object)))
        if len(flat) != len(names):
            raise ValueError(f"axes must hold {len(names)} Axes ({', '.join(names)}), got {len(flat)}")
        fig = flat[0].figure
    return fig, dict(zip(names, flat))


def limit_lines(ax, limit):
    """+-limit as dot-dashed horizontal lines (none if the limit is unknown)."""
    if limit is None:
        return []
    return [ax.axhline(limit, **CONSTRAINT), ax.axhline(-limit, **CONSTRAINT)]


def draw_series(ax, t, Y, labels, drawstyle="default"):
    """Columns of ``Y`` against ``t`` in the :data:`SERIES` styles; returns the lines."""
    Y = np.atleast_2d(np.asarray(Y).T).T
    return [ax.plot(t, Y[:, j], drawstyle=drawstyle, label=labels[j] if labels else None, **SERIES[j % len(SERIES)])[0]
            for j in range(Y.shape[1])]


def _figure_of(drawn):
    """The root Figure of a Drawn, a Figure or a SubFigure (whose ``.figure`` is its root)."""
    return (drawn.figure if isinstance(drawn, Drawn) else drawn).figure


def figure_png(drawn) -> tuple[bytes, tuple[int, int]]:
    """The figure of ``drawn`` (a Drawn, Figure or SubFigure: its whole figure) as the book shows it: the
    PNG at its ``dpi``, cropped to its content, and its size (width, height) in pixels."""
    fig = _figure_of(drawn)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=fig.dpi, bbox_inches="tight")
    data = buffer.getvalue()
    width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")  # PNG IHDR
    return data, (width, height)


def label_height_px(drawn, content_width_px: float = BOOK_CONTENT_WIDTH_PX) -> float:
    """Height of the smallest axis label (x or y) as displayed in a column ``content_width_px`` wide.

    The font size in points times ``dpi / 72`` is its height in the PNG of :func:`figure_png`;
    an image wider than the column is scaled down to it.  Pixels; ``inf`` if no visible axes has a label.
    """
    fig = _figure_of(drawn)
    _, (width, _) = figure_png(fig)
    scale = min(1.0, content_width_px / width)
    sizes = [label.get_fontsize() for ax in fig.get_axes() if ax.get_visible()
             for label in (ax.xaxis.label, ax.yaxis.label) if label.get_visible() and label.get_text()]
    return min(sizes, default=float("inf")) * fig.dpi / 72.0 * scale


def glue_figure(name: str, drawn) -> None:
    """Show a figure once and record it as ``name`` for the book's ``{glue:figure}`` directive.

    The PNG of :func:`figure_png` is displayed with the record metadata that MyST-NB's ``glue``
    reads (the papermill/scrapbook ``{"scrapbook": {"name": ...}}`` output format), so the book
    places it as a numbered, captioned, referenceable figure, and JupyterLab shows it in the
    cell. The figure is then closed (the inline backend would show it a second time). Tag the
    cell ``remove-output`` so the book shows the figure only where the directive puts it.
    """
    import matplotlib.pyplot as plt
    from IPython.display import display

    fig = _figure_of(drawn)
    data, (width, height) = figure_png(fig)
    plt.close(fig)
    bundle = {"image/png": base64.b64encode(data).decode("ascii"), "text/plain": f"figure {name} ({width} x {height} px)"}
    display(bundle, raw=True, metadata={"scrapbook": {"name": name, "mime_prefix": ""}})


#: matplotlib's ``to_jshtml`` player links its icons from a CDN; the Unicode symbols that replace them.
_CDN_LINK = re.compile(r"<link[^>]*href=\"https?://[^\"]*font-awesome[^\"]*\"[^>]*>", re.S)
_ICON = re.compile(r"<i class=\"(fa [^\"]*)\"></i>")
_ICONS = {"fa fa-minus": "&minus;", "fa fa-plus": "+", "fa fa-fast-backward": "|&#x25C0;&#x25C0;",
          "fa fa-step-backward": "|&#x25C0;", "fa fa-play fa-flip-horizontal": "&#x25C0;", "fa fa-pause": "||",
          "fa fa-play": "&#x25B6;", "fa fa-step-forward": "&#x25B6;|", "fa fa-fast-forward": "&#x25B6;&#x25B6;|"}


def offline_jshtml(html: str) -> str:
    """matplotlib's ``to_jshtml`` page without its one outside request.

    ``to_jshtml`` embeds the frames and the player's script but links its button icons from a
    CDN stylesheet (Font Awesome); the link is removed and each icon replaced by a Unicode
    symbol, so the player works with no network.  ValueError if an outside link or an unknown icon
    is left (a changed matplotlib template).
    """
    html = _ICON.sub(lambda m: _ICONS.get(m.group(1), m.group(0)), _CDN_LINK.sub("", html))
    left = re.findall(r"https?://[^\s\"'>]+|<i class=\"fa [^\"]*\">", html)
    if left:
        raise ValueError(f"to_jshtml output still needs {left[0]!r}: update offline_jshtml")
    return html
