"""The figures of the commands (matplotlib, the optional ``plot`` extra): one configuration's focal
plane, confusion matrices, sweep curves, ROC, neighbour-count groups, per-robot values,
observation level and calibration."""

from __future__ import annotations

from typing import Any

import numpy as np

from jaxknn.io.atomic import atomic_output

__all__ = [
    "calibration_comparison_figure",
    "calibration_figure",
    "confusion_figure",
    "focal_plane_figure",
    "focal_plane_values_figure",
    "neighbour_count_figure",
    "observation_figure",
    "roc_figure",
    "sweep_curve_figure",
]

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
    pts_per_mm = ax.get_window_extent().width / (hi[0] - lo[0]) * 72.0 / fig.dpi
    colors = np.where(~asg, OFF_COLOUR, np.where(conv, OK_COLOUR, BAD_COLOUR))
    for ci in c:
        ax.add_patch(plt.Circle(ci, l1 + l2, fill=False, lw=0.3, color="#cccccc"))
    _draw_arms(ax, (c, elbow, tip), colors, pts_per_mm)
    miss = asg & ~conv
    ax.plot(t[asg, 0], t[asg, 1], "x", ms=4, color="#1f4e9a")
    if miss.any():
        ax.add_collection(LineCollection(np.stack([tip[miss], t[miss]], 1), linewidths=0.6,
                                         colors=BAD_COLOUR, linestyles="dotted"))  # fmt: skip
    _outcome_legend(ax, conv, asg)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    rate = (conv & asg).sum() / max(1, asg.sum())
    ax.set_title(title if title is not None else f"{n} robots, {100 * rate:.1f} % converged")
    return fig


OK_COLOUR, BAD_COLOUR, OFF_COLOUR = "#2a9d3a", "#d62728", "#9a9a9a"


def _draw_arms(ax, points: tuple, colors, pts_per_mm: float) -> None:
    """Both arms as segments of their physical width, then centres and tips as dots."""
    from matplotlib.collections import LineCollection

    centre, elbow, tip = points
    for (start, end), width, alpha in (((centre, elbow), ALPHA_WIDTH_MM, 0.35),
                                       ((elbow, tip), BETA_WIDTH_MM, 0.8)):  # fmt: skip
        ax.add_collection(LineCollection(np.stack([start, end], 1),
                                         linewidths=width * pts_per_mm, colors=colors,
                                         alpha=alpha, capstyle="round"))  # fmt: skip
    ax.plot(centre[:, 0], centre[:, 1], "k.", ms=2)
    ax.plot(tip[:, 0], tip[:, 1], "o", ms=2, color="k")


def _outcome_legend(ax, conv, asg) -> None:
    from matplotlib.lines import Line2D

    miss = asg & ~conv
    handles = [
        Line2D([], [], color=OK_COLOUR, lw=4, label=f"converged ({int((conv & asg).sum())})"),
        Line2D([], [], color=BAD_COLOUR, lw=4, label=f"not converged ({int(miss.sum())})"),
        Line2D([], [], color="#1f4e9a", marker="x", ls="", label="target"),
        Line2D([], [], color="k", marker=".", ls="", label="robot centre"),
    ]
    if (~asg).any():
        handles.append(Line2D([], [], color=OFF_COLOUR, lw=4, label=f"unassigned ({(~asg).sum()})"))
    ax.legend(handles=handles, loc="upper right", fontsize=8, framealpha=0.9)


def _percent_axis(ax, axis: str = "y") -> None:
    from matplotlib.ticker import PercentFormatter

    (ax.yaxis if axis == "y" else ax.xaxis).set_major_formatter(PercentFormatter(1.0))


def confusion_figure(pooled: dict, title: str):
    """The pooled confusion matrix as an annotated heat map (rows: truth, columns: prediction)."""
    plt = _pyplot()
    matrix = np.array([[pooled["tp"], pooled["fn"]], [pooled["fp"], pooled["tn"]]], float)
    fig, ax = plt.subplots(figsize=(4.6, 4.0))
    shares = matrix / matrix.sum(axis=1, keepdims=True).clip(min=1)
    image = ax.imshow(shares, cmap="Blues", vmin=0, vmax=1)
    for (i, j), count in np.ndenumerate(matrix):
        ax.text(
            j,
            i,
            f"{int(count)}\n{100 * shares[i, j]:.1f} % of row",
            ha="center",
            va="center",
            color="white" if shares[i, j] > 0.5 else "black",
        )
    ax.set_xticks([0, 1], ["converged", "not converged"])
    ax.set_yticks([0, 1], ["converged", "not converged"])
    ax.set_xlabel("predicted")
    ax.set_ylabel("true outcome")
    ax.set_title(title)
    fig.colorbar(image, ax=ax, label="share of the true class")
    fig.tight_layout()
    return fig


def sweep_curve_figure(x, curves: dict, xlabel: str, title: str):
    """Metric curves (percent) against one swept parameter."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for label, values in curves.items():
        ax.plot(x, values, marker="o", ms=3, label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("rate")
    _percent_axis(ax)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(title)
    fig.tight_layout()
    return fig


def roc_figure(curves: dict, aucs: dict, title: str):
    """ROC curves: ``curves[label] = (fpr, tpr, parameter values)``, labelled with ``aucs[label]``
    (from :func:`jaxknn.metrics.roc_auc`)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.0, 5.0))
    for label, (fpr, tpr, values) in curves.items():
        fpr, tpr = np.asarray(fpr, float), np.asarray(tpr, float)
        ax.plot(fpr, tpr, marker="o", ms=3, label=f"{label} (AUC {aucs[label]:.3f})")
        for i in (0, len(values) - 1):
            ax.annotate(
                f"{values[i]:g}",
                (fpr[i], tpr[i]),
                fontsize=7,
                xytext=(3, -8),
                textcoords="offset points",
            )
    ax.plot([0, 1], [0, 1], color="grey", lw=0.8, ls="--", label="chance")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("false positive rate (FPR)")
    ax.set_ylabel("true positive rate (TPR)")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    return fig


def neighbour_count_figure(by_count: dict, title: str):
    """TPR, TNR and balanced accuracy per neighbour-count group (pooled counts)."""
    plt = _pyplot()
    groups = list(by_count)
    names = (("tpr", "TPR"), ("tnr", "TNR"), ("balanced_accuracy", "balanced accuracy"))
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    width = 0.27
    for i, (key, label) in enumerate(names):
        values = [np.nan if by_count[g][key] is None else by_count[g][key] for g in groups]
        ax.bar(np.arange(len(groups)) + (i - 1) * width, values, width, label=label)
    ax.set_xticks(
        np.arange(len(groups)), [f"{g}\n({by_count[g]['robots']} robots)" for g in groups]
    )
    ax.set_xlabel("neighbours of the robot")
    ax.set_ylabel("rate")
    _percent_axis(ax)
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3, axis="y")
    ax.legend()
    ax.set_title(title)
    fig.tight_layout()
    return fig


def focal_plane_values_figure(centers, values, label: str, title: str, vmin=0.0, vmax=1.0):
    """One value per robot (e.g. balanced accuracy, probability) coloured at its centre."""
    plt = _pyplot()
    c = np.asarray(centers, float)
    fig, ax = plt.subplots(figsize=(6.4, 5.6))
    points = ax.scatter(
        c[:, 0],
        c[:, 1],
        c=values,
        cmap="viridis",
        vmin=vmin,
        vmax=vmax,
        s=max(8.0, 9000.0 / max(len(c), 1)),
        edgecolors="k",
        linewidths=0.3,
    )
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    fig.colorbar(points, ax=ax, label=label)
    ax.set_title(title)
    fig.tight_layout()
    return fig


def observation_figure(predicted, true, min_rates, accuracy, title: str):
    """Predicted against true convergence rate per configuration, and the min-rate decision's
    accuracy against the minimum rate."""
    plt = _pyplot()
    fig, (left, right) = plt.subplots(1, 2, figsize=(10.0, 4.4))
    left.scatter(true, predicted, s=6, alpha=0.5)
    left.plot([0, 1], [0, 1], color="grey", ls="--", lw=0.8, label="perfect")
    left.set_xlabel("true convergence rate of the configuration")
    left.set_ylabel("predicted rate (mean y)")
    _percent_axis(left)
    _percent_axis(left, "x")
    left.legend()
    left.grid(alpha=0.3)
    right.plot(min_rates, accuracy, marker="o")
    right.set_xlabel("minimum convergence rate asked for")
    right.set_ylabel("accuracy of 'worth executing?'")
    _percent_axis(right)
    _percent_axis(right, "x")
    right.set_ylim(0, 1)
    right.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def calibration_figure(bin_centres, observed, counts, title: str):
    """Calibration of Gamma: observed convergence frequency per probability bin."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.0, 5.0))
    ax.plot([0, 1], [0, 1], color="grey", ls="--", lw=0.8, label="perfectly calibrated")
    ax.plot(bin_centres, observed, marker="o", label="observed")
    for x, y, n in zip(bin_centres, observed, counts, strict=True):
        if n:
            ax.annotate(str(n), (x, y), fontsize=6, xytext=(2, 4), textcoords="offset points")
    _calibration_axes(ax, title)
    fig.tight_layout()
    return fig


def _calibration_axes(ax, title: str) -> None:
    """Labels, percent scales, limits, grid, legend and title of a calibration plot."""
    ax.set_xlabel("predicted probability Gamma (bin centre)")
    ax.set_ylabel("observed convergence frequency")
    _percent_axis(ax)
    _percent_axis(ax, "x")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left")
    ax.set_title(title)


def calibration_comparison_figure(curves: dict, title: str):
    """Calibration of several predictors: ``curves[label] = (bin_centres, observed, ece)``."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.0, 5.0))
    ax.plot([0, 1], [0, 1], color="grey", ls="--", lw=0.8, label="perfectly calibrated")
    for label, (centres, observed, ece) in curves.items():
        ax.plot(centres, observed, marker="o", label=f"{label} (ECE {100 * ece:.1f} %)")
    _calibration_axes(ax, title)
    fig.tight_layout()
    return fig


def save(fig, path) -> None:
    """Save a figure as PNG atomically and close it."""
    with atomic_output(path) as partial:
        fig.savefig(partial, dpi=110, format="png")
    _pyplot().close(fig)


def show_figure(swarm, i: int, final_angles, name: str):
    """``jaxknn show``: configuration ``i`` of a simulated swarm at its final angles."""
    rate = swarm.converged[i][swarm.assigned[i]].mean()
    return focal_plane_figure(
        swarm.centers,
        swarm.targets[i],
        final_angles,
        swarm.converged[i],
        swarm.alpha_arm_mm,
        swarm.beta_arm_mm,
        assigned=swarm.assigned[i],
        title=f"{name}, configuration {i}: {100 * rate:.1f} % converged",
    )


def image_format(output) -> str:
    """The image format of a path (its suffix; PNG without one); a :class:`ValueError` where
    matplotlib cannot write it."""
    from pathlib import Path

    from matplotlib.figure import Figure

    kind = Path(output).suffix.lstrip(".").lower() or "png"
    supported = Figure().canvas.get_supported_filetypes()
    if kind not in supported:
        formats = ", ".join(sorted(supported))
        raise ValueError(f"cannot write a .{kind} image (formats: {formats})")
    return kind


def save_as(fig, output, dpi: int, kind: str) -> None:
    """Save a figure in format ``kind`` atomically (NAME.partial, then rename)."""
    with atomic_output(output) as partial:
        fig.savefig(partial, dpi=dpi, format=kind)
