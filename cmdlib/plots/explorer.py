"""Explorers of the MCAS section (Figs 5-6) as n_c and the theta_p_dot weight change.

Two views of the same choices (:func:`explorer_specs`): :func:`section_explorer`, an ipywidgets
explorer that needs a kernel (JupyterLab; the static book embeds no widget manager), and
:func:`section_animation`, every choice pre-rendered as a frame of a self-contained HTML player
that works offline in the book.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from cmdlib.analysis.sections import SectionSpec, section_pair, section_sweep
from cmdlib.controller import fig5_settings
from cmdlib.model import STATE_NAMES
from cmdlib.paper import FIGURE_N_C
from cmdlib.plots.feasibility import plot_sections
from cmdlib.plots.style import offline_jshtml

__all__ = ["EXPLORER_WEIGHTS", "explorer_specs", "section_explorer", "section_animation"]

#: theta_p_dot weights of Q offered by the explorers (Fig 5 has 0, Fig 6 0.01).
EXPLORER_WEIGHTS = (0.0, 1e-3, 1e-2, 1e-1)

_THETA_P_DOT = STATE_NAMES.index("theta_p_dot")


def _explorer_specs(n_c: int, theta_p_dot_weight: float) -> list[SectionSpec]:
    """The :func:`~cmdlib.analysis.sections.section_pair` of Fig 5 at ``n_c`` with the theta_p_dot weight."""
    base = fig5_settings(n_c)
    Q = list(base.Q)
    Q[_THETA_P_DOT] = theta_p_dot_weight
    return section_pair(dataclasses.replace(base, Q=tuple(Q)))


def explorer_specs(n_c_values: Sequence[int] = FIGURE_N_C,
                   theta_p_dot_weights: Sequence[float] = EXPLORER_WEIGHTS) -> list[SectionSpec]:
    """The sections behind the explorers: for each weight (outer) and n_c (inner) the pair through the origin
    and through theta_p_dot = 4 rad/s, Fig 5 settings otherwise (compute them with
    :func:`cmdlib.analysis.sections.section_sweep`, draw them with :func:`section_animation`)."""
    return [spec for q in theta_p_dot_weights for n in n_c_values for spec in _explorer_specs(int(n), float(q))]


def section_animation(results: Sequence, *, interval_ms: int = 700):
    """The explorer pre-rendered: one frame per choice of :func:`explorer_specs`, with a slider.

    Parameters
    ----------
    results : sequence of cmdlib.analysis.sections.SectionResult
        :func:`cmdlib.analysis.sections.section_sweep` of :func:`explorer_specs`, in its order.
    interval_ms : int
        Time per frame when played.

    Returns
    -------
    IPython.display.HTML
        ``FuncAnimation.to_jshtml``: embedded PNG frames and the player's own JavaScript, made
        offline by :func:`cmdlib.plots.style.offline_jshtml` (nothing is fetched from elsewhere).
    """
    import matplotlib as mpl
    import matplotlib.pyplot as plt
    from IPython.display import HTML
    from matplotlib.animation import FuncAnimation

    results = list(results)
    if not results or len(results) % 2:
        raise ValueError(f"results must hold pairs (origin, through) of section results, got {len(results)}")
    pairs = list(zip(results[0::2], results[1::2]))
    fig, ax = plt.subplots(figsize=(7.0, 3.6))
    limits = [(a.section.vertices, b.section.vertices) for a, b in pairs]

    def frame(k: int):
        origin, through = pairs[k]
        settings = origin.spec.settings
        ax.clear()
        drawn = plot_sections([origin.section], [through.section], labels=[str(settings.n_c)], ax=ax)
        _same_limits(ax, limits)
        ax.set_title(rf"$n_c = {settings.n_c}$, weight of $\dot\theta_p$ in $Q$: {settings.Q[_THETA_P_DOT]:g}; "
                     f"coverage of the expected set {100 * origin.coverage:.1f} %")
        return drawn.artists["solid"] + drawn.artists["hatched"]

    animation = FuncAnimation(fig, frame, frames=len(pairs), interval=interval_ms, blit=False)
    with mpl.rc_context({"savefig.dpi": fig.dpi, "animation.frame_format": "png"}):  # frames as large as shown
        html = animation.to_jshtml(default_mode="once")
    plt.close(fig)
    return HTML(offline_jshtml(html))


def _same_limits(ax, vertex_pairs) -> None:
    """Axis limits that hold every frame's polygons, so the frames compare by eye."""
    V = np.vstack([v for pair in vertex_pairs for v in pair if v.shape[0]])
    pad = 0.05 * np.ptp(V, axis=0)
    ax.set_xlim(V[:, 0].min() - pad[0], V[:, 0].max() + pad[0])
    ax.set_ylim(V[:, 1].min() - pad[1], V[:, 1].max() + pad[1])


def section_explorer(n_c_values: Sequence[int] = FIGURE_N_C,
                     theta_p_dot_weights: Sequence[float] = EXPLORER_WEIGHTS, *,
                     fallback: str | None = None):
    """An ipywidgets explorer that redraws the section as n_c and the theta_p_dot weight change.

    For local use (JupyterLab): each choice computes the sections of :func:`explorer_specs` (cached).

    Parameters
    ----------
    n_c_values : sequence of int
    theta_p_dot_weights : sequence of float
    fallback : str, optional
        Markdown shown instead when ipywidgets is not installed (without it: ImportError).

    Returns
    -------
    ipywidgets.VBox or IPython.display.Markdown

    Raises
    ------
    ImportError
        If ipywidgets is not installed and no ``fallback`` is given.
    """
    try:
        import ipywidgets as widgets
    except ImportError:
        if fallback is None:
            raise
        from IPython.display import Markdown

        return Markdown(fallback)
    import matplotlib.pyplot as plt
    from IPython.display import display

    nc = widgets.SelectionSlider(options=[int(n) for n in n_c_values], value=int(n_c_values[0]),
                                 description="n_c", continuous_update=False)
    qw = widgets.Dropdown(options=[float(q) for q in theta_p_dot_weights], value=float(theta_p_dot_weights[0]),
                          description="Q[theta_p_dot]")
    out = widgets.Output()
    status = widgets.HTML()

    def redraw(_change=None) -> None:
        res = section_sweep(_explorer_specs(nc.value, qw.value), max_workers=1, progress=False)
        with out:
            out.clear_output(wait=True)
            fig, ax = plt.subplots(figsize=(7.0, 3.6))
            plot_sections([res[0].section], [res[1].section], labels=[str(nc.value)], ax=ax)
            display(fig)
            plt.close(fig)
        status.value = (f"coverage of the expected set {100 * res[0].coverage:.1f} %, "
                        f"covered: {res[0].covers}; MAS rows {res[0].mas_rows}, DoF {res[0].dof}")

    nc.observe(redraw, names="value")
    qw.observe(redraw, names="value")
    redraw()
    return widgets.VBox([widgets.HBox([nc, qw]), status, out])
