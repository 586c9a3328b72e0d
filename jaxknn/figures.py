"""Focal-plane figure of one simulated configuration (matplotlib, the optional ``plot`` extra)."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["focal_plane_figure"]

ALPHA_WIDTH_MM = 8.0  # physical width of the first arm (MOONS)
BETA_WIDTH_MM = 4.0  # physical width of the second arm


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "jaxknn figures need matplotlib: pip install 'jaxknn[plot]' (or matplotlib)"
        ) from exc
    return plt


def focal_plane_figure(
    centers: Any,
    targets: Any,
    final_angles: Any,
    converged: Any,
    l1: float,
    l2: float,
    assigned: Any | None = None,
    title: str | None = None,
    ax: Any | None = None,
):
    """Draw one configuration: centres, both arms at their final pose, targets, outcome.

    ``centers (n, 2)``, ``targets (n, 2)``, ``final_angles (n, 2)`` (a, b in rad), ``converged
    (n,)`` bool, ``assigned (n,)`` bool or None.  Arms are drawn as segments whose width is the
    physical arm width (8 mm and 4 mm) in data units; converged robots in green, deadlocked
    (not converged) in red, unassigned in grey; each target is a cross joined to its robot's
    tip when it was missed.  Returns the matplotlib ``Figure``.
    """
    plt = _pyplot()
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D

    c = np.asarray(centers, float)
    t = np.asarray(targets, float)
    q = np.asarray(final_angles, float)
    conv = np.asarray(converged, bool)
    n = c.shape[0]
    asg = np.ones(n, bool) if assigned is None else np.asarray(assigned, bool)
    a, b = q[:, 0], q[:, 1]
    elbow = c + l1 * np.stack([np.cos(a), np.sin(a)], -1)
    s = a + b + np.pi
    tip = elbow + l2 * np.stack([np.cos(s), np.sin(s)], -1)

    if ax is None:
        size = 7.0 if n < 200 else 10.0
        fig, ax = plt.subplots(figsize=(size, size))
    else:
        fig = ax.figure
    ax.set_aspect("equal")
    lo = c.min(0) - (l1 + l2 + 5)
    hi = c.max(0) + (l1 + l2 + 5)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    fig.canvas.draw()  # so that the data -> points scale is known
    bbox = ax.get_window_extent()
    pts_per_mm = bbox.width / (hi[0] - lo[0]) * 72.0 / fig.dpi

    ok_col, bad_col, off_col = "#2a9d3a", "#d62728", "#9a9a9a"
    colors = np.where(~asg, off_col, np.where(conv, ok_col, bad_col))
    patrol = [plt.Circle(ci, l1 + l2, fill=False, lw=0.3, color="#cccccc") for ci in c]
    for p in patrol:
        ax.add_patch(p)
    ax.add_collection(
        LineCollection(
            np.stack([c, elbow], 1),
            linewidths=ALPHA_WIDTH_MM * pts_per_mm,
            colors=colors,
            alpha=0.35,
            capstyle="round",
        )  # fmt: skip
    )
    ax.add_collection(
        LineCollection(
            np.stack([elbow, tip], 1),
            linewidths=BETA_WIDTH_MM * pts_per_mm,
            colors=colors,
            alpha=0.8,
            capstyle="round",
        )  # fmt: skip
    )
    ax.plot(c[:, 0], c[:, 1], "k.", ms=2)
    ax.plot(tip[:, 0], tip[:, 1], "o", ms=2, color="k")
    miss = asg & ~conv
    ax.plot(t[asg, 0], t[asg, 1], "x", ms=4, color="#1f4e9a")
    if miss.any():
        ax.add_collection(
            LineCollection(
                np.stack([tip[miss], t[miss]], 1),
                linewidths=0.6,
                colors=bad_col,
                linestyles="dotted",
            )  # fmt: skip
        )
    handles = [
        Line2D([], [], color=ok_col, lw=4, label=f"converged ({int((conv & asg).sum())})"),
        Line2D([], [], color=bad_col, lw=4, label=f"not converged ({int(miss.sum())})"),
        Line2D([], [], color="#1f4e9a", marker="x", ls="", label="target"),
        Line2D([], [], color="k", marker=".", ls="", label="robot centre"),
    ]
    if (~asg).any():
        handles.append(Line2D([], [], color=off_col, lw=4, label=f"unassigned ({(~asg).sum()})"))
    ax.legend(handles=handles, loc="upper right", fontsize=8, framealpha=0.9)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    rate = (conv & asg).sum() / max(1, asg.sum())
    ax.set_title(title if title is not None else f"{n} robots, {100 * rate:.1f} % converged")
    return fig
