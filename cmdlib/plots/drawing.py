"""Schematic drawings of the Collinear Mecanum Drive (sign conventions of Section II).

Pure drawing: no model computation. Used by the Section II notebook.
"""

from __future__ import annotations

import numpy as np

from cmdlib.params import RobotParams

__all__ = ["draw_conventions"]


def draw_conventions(params: RobotParams | None = None, *, axes=None):
    """Draw the CMD's frames, wheel numbering and positive directions.

    Left: top view (frame B, wheels 1-4 at ``l_i b_x``, roller angles ``alpha_i``,
    ``phi`` about ``e_z``). Right: side view along ``b_x`` (positive ``theta_p``
    leans the pendulum towards ``-b_y``; positive ``tau_i`` spins wheel ``i``
    positively about ``b_x`` and reacts on the pendulum).  ``params`` (Table I when omitted) sets the
    wheel offsets and heights; returns the two ``axes`` (created when omitted).
    """
    import matplotlib.pyplot as plt
    from matplotlib.patches import Arc, FancyArrowPatch, Rectangle

    p = params if params is not None else RobotParams()
    if axes is None:
        _, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    top, side = axes

    def arrow(ax, x0, y0, dx, dy, text, **kw):
        ax.add_patch(FancyArrowPatch((x0, y0), (x0 + dx, y0 + dy), arrowstyle="-|>", mutation_scale=12, lw=1.4, color=kw.get("color", "k")))
        ax.annotate(text, (x0 + dx, y0 + dy), textcoords="offset points", xytext=kw.get("off", (4, 4)), fontsize=10)

    # --- top view
    wheel_w, wheel_d = 0.025, 2 * p.r_w
    for i, (li, ai) in enumerate(zip(p.l, p.alpha)):
        top.add_patch(Rectangle((li - wheel_w / 2, -wheel_d / 2), wheel_w, wheel_d, fill=False, lw=1.5))
        # roller axis direction at the contact: (cos alpha, sin alpha) in B
        d = 0.022 * np.array([np.cos(ai), np.sin(ai)])
        top.plot([li - d[0], li + d[0]], [-d[1], d[1]], "k-", lw=1)
        top.text(li, wheel_d / 2 + 0.008, f"{i + 1}", ha="center", fontsize=10)
        top.text(li, -wheel_d / 2 - 0.02, f"{'+' if ai > 0 else '-'}$\\pi/4$", ha="center", fontsize=8)
    top.plot([p.l[-1] - 0.02, p.l[0] + 0.02], [0, 0], "k--", lw=0.8)
    arrow(top, 0, 0, 0.06, 0, "$b_x$ (axle)", off=(-10, -16))
    arrow(top, 0, 0, 0, 0.06, "$b_y$ (balance direction)")
    top.add_patch(Arc((0, 0), 0.05, 0.05, theta1=20, theta2=160, lw=1))
    top.annotate(r"$+\phi$", (-0.03, 0.03), fontsize=10, ha="center")
    top.plot(0, 0, "ko", ms=4)
    top.set_aspect("equal")
    top.set(xlim=(-0.16, 0.16), ylim=(-0.08, 0.09), xticks=[], yticks=[],
            xlabel="top view: wheels 1-4 at $l_i b_x$; roller axes at $\\alpha_i$")

    # --- side view, looking along -b_x (b_y to the right, up = b_z)
    th = 0.35
    side.add_patch(plt.Circle((0, 0), p.r_w, fill=False, lw=1.5))
    com = p.h_p * np.array([-np.sin(th), np.cos(th)])
    side.plot([0, 2.2 * com[0]], [0, 2.2 * com[1]], "k-", lw=3, alpha=0.5)
    side.plot(*com, "ko", ms=6)
    side.annotate("pendulum CoM at $h_p p_z$", com, textcoords="offset points", xytext=(-120, 8), fontsize=9)
    side.plot([0, 0], [0, 0.13], "k:", lw=0.8)
    side.add_patch(Arc((0, 0), 0.1, 0.1, theta1=90, theta2=90 + np.degrees(th), lw=1))
    side.annotate(r"$+\theta_p$", (-0.03, 0.055), fontsize=10)
    arrow(side, 0, 0, 0.07, 0, "$b_y$, $v_y$", off=(2, -12))
    arrow(side, 0, 0, 0, 0.14, "$b_z$")
    side.add_patch(Arc((0, 0), 0.035, 0.035, theta1=200, theta2=340, lw=1.2))
    side.annotate(r"$+\tau_i$ on wheel, $-\tau_i$ on pendulum", (0.0, -0.045), ha="center", fontsize=9)
    side.plot([-0.12, 0.12], [-p.r_w, -p.r_w], "k-", lw=1)
    side.set_aspect("equal")
    side.set(xlim=(-0.13, 0.13), ylim=(-0.06, 0.16), xticks=[], yticks=[],
             xlabel=r"side view along $b_x$: $\theta_p > 0$ leans towards $-b_y$")
    return axes
