"""What a sweep reports: the summary arrays, the records, the best point and curves."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from jaxknn.experiments.sweep.counts import Groups, SweepCounts
from jaxknn.experiments.sweep.metrics import grid_metrics, group_metrics, point_iteration_counts
from jaxknn.experiments.sweep.ranges import Grid
from jaxknn.metrics import (
    COUNT_NAMES,
    as_json_number,
    counts_and_rates,
    mean_std,
)


class SweepSummary(NamedTuple):
    """A sweep's metrics: the swept values by axis, the metric arrays over the grid (``pooled``,
    and ``mean`` / ``std`` with spread), each neighbour-count group's arrays and size, the best
    records (by balanced accuracy, by it with TPR >= the floor, by F1; None where undefined)
    and, if asked for, one record per grid point."""

    axes: dict
    arrays: dict
    by_neighbour_count: dict
    group_sizes: dict
    best: dict
    records: list | None = None


def _group_sizes(groups: Groups) -> dict:
    return {str(c): int(part.onehot[:, g].sum()) for part in groups
            for g, c in enumerate(part.counts)}  # fmt: skip


def _axes(grid: Grid) -> dict:
    axes = dict(zip(grid.axes, (grid.k, grid.alpha, grid.q) if grid.paired else grid, strict=False))
    return {name: np.asarray(values).tolist() for name, values in axes.items()}


class _Records(NamedTuple):
    """What a record of one grid point is made of."""

    counts: SweepCounts
    grid: Grid
    axes: dict
    arrays: dict
    by_group: dict
    group_sizes: dict
    spread: bool

    def setting_at(self, flat: int) -> dict:
        index = np.unravel_index(flat, self.grid.shape)
        values = {name: self.axes[name][i] for name, i in zip(self.grid.axes, index, strict=True)}
        if self.grid.paired:
            values["alpha"] = values["beta"] = values.pop("alpha_beta")
        return values

    def record_at(self, flat: int) -> dict:
        index = np.unravel_index(flat, self.grid.shape)
        block = {
            part: {name: as_json_number(a[index]) for name, a in self.arrays[part].items()}
            for part in self.arrays
        }
        if not self.spread:
            per_iteration = point_iteration_counts(self.counts, self.grid, index)
            block["mean"], block["std"] = mean_std(
                [
                    counts_and_rates({name: per_iteration[name][r] for name in COUNT_NAMES})
                    for r in range(len(per_iteration["tp"]))
                ]
            )
        block["by_neighbour_count"] = {
            count: {
                **{name: as_json_number(a[index]) for name, a in group.items()},
                "robots": self.group_sizes[count],
            }
            for count, group in self.by_group.items()
        }
        return {**self.setting_at(flat), "metrics": block}

    def best(self, score: np.ndarray) -> dict | None:
        if np.all(np.isnan(score)):
            return None
        return self.record_at(int(np.nanargmax(score)))


def sweep_summary(
    counts: SweepCounts,
    grid: Grid,
    groups: Groups,
    tpr_floor: float,
    records: bool,
    spread: bool | None = None,
) -> SweepSummary:
    """Metric arrays over the grid, the best settings, and (optionally) one record per point.

    Mean / std arrays over the whole grid are made with ``spread`` (default: with ``records``);
    without them a record's mean and std are computed for that point alone."""
    spread = records if spread is None else spread
    arrays = grid_metrics(counts, grid, spread)
    by_group = group_metrics(counts, grid, groups)
    made = _Records(counts, grid, _axes(grid), arrays, by_group, _group_sizes(groups), spread)
    pooled = arrays["pooled"]
    floor_ok = np.where(pooled["tpr"] >= tpr_floor, pooled["balanced_accuracy"], np.nan)
    best = {
        "balanced_accuracy": made.best(pooled["balanced_accuracy"]),
        "balanced_accuracy_at_tpr_floor": made.best(floor_ok),
        "f1": made.best(pooled["f1"]),
    }
    every = [made.record_at(i) for i in range(int(np.prod(grid.shape)))] if records else None
    return SweepSummary(made.axes, arrays, by_group, made.group_sizes, best, every)


class Curve(NamedTuple):
    """A metric traced along one swept parameter: its values and the metric there."""

    values: list
    metric: np.ndarray


def best_index(summary: SweepSummary, grid: Grid) -> dict | None:
    """Each axis's index of the best balanced-accuracy setting (None without one)."""
    best = summary.best["balanced_accuracy"]
    if best is None:
        return None
    axes = summary.axes
    index = {name: axes[name].index(best[name]) for name in axes if name != "alpha_beta"}
    if grid.paired:
        index["alpha_beta"] = axes["alpha_beta"].index(best["alpha"])
    return index


def along(summary: SweepSummary, grid: Grid, axis: str, metric: str, fixed: dict) -> Curve:
    """The pooled ``metric`` along ``axis``, every other axis at ``fixed``."""
    selector = tuple(slice(None) if a == axis else fixed[a] for a in grid.axes)
    return Curve(summary.axes[axis], summary.arrays["pooled"][metric][selector])


def diagonal(summary: SweepSummary, grid: Grid, metric: str, fixed: dict) -> Curve | None:
    """The pooled ``metric`` along alpha = beta (the paired axis, or the values common to
    both axes; None with fewer than two)."""
    if grid.paired:
        return along(summary, grid, "alpha_beta", metric, fixed)
    axes, pooled = summary.axes, summary.arrays["pooled"][metric]
    common = [v for v in axes["alpha"] if v in axes["beta"]]
    if len(common) < 2:
        return None
    values = [
        pooled[fixed["k"], axes["alpha"].index(v), axes["beta"].index(v), fixed["q"]]
        for v in common
    ]
    return Curve(common, np.array(values))


def roc_curves(summary: SweepSummary, grid: Grid) -> dict[str, tuple]:
    """ROC curves through the best balanced-accuracy setting: ``label -> (fpr, tpr, values)``
    traced by alpha = beta and by q, where those vary."""
    index = best_index(summary, grid)
    if index is None:
        return {}
    roc = {}
    tpr = diagonal(summary, grid, "tpr", index)
    if tpr is not None:
        roc["varying alpha = beta"] = (
            diagonal(summary, grid, "fpr", index).metric,
            tpr.metric,
            tpr.values,
        )
    if len(summary.axes["q"]) > 1:
        fpr, tpr = (along(summary, grid, "q", m, index).metric for m in ("fpr", "tpr"))
        roc["varying q"] = (fpr, tpr, summary.axes["q"])
    return roc
