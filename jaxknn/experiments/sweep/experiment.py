"""The sweep experiment: arguments checked on entry, then counts, summary and baselines."""

from __future__ import annotations

import time
from typing import Any, NamedTuple

import numpy as np

from jaxknn import limits
from jaxknn.experiments.baselines import compute_baselines
from jaxknn.experiments.checks import (
    check_choice,
    check_memory,
    check_unit_interval,
)
from jaxknn.experiments.cv import Splits
from jaxknn.experiments.knn import DEFAULT_SEARCH, Prepared, SearchOptions, knn_predictor
from jaxknn.experiments.sweep.counts import Groups, make_groups, prepared_sweep_counts
from jaxknn.experiments.sweep.ranges import Grid, check_grid
from jaxknn.experiments.sweep.summary import SweepSummary, roc_curves, sweep_summary
from jaxknn.metrics import (
    roc_auc,
)
from jaxknn.options import BaselineLevel
from jaxknn.predict import Setting
from jaxknn.progress import NO_PROGRESS, Progress


class SweepResult(NamedTuple):
    """A sweep: its summary, the ROC curves through the best setting with their AUC, the
    baselines on the same splits (None with level ``none``) and the seconds of the counts."""

    summary: SweepSummary
    roc: dict
    auc: dict
    baselines: Any
    seconds: float


class SweepDetail(NamedTuple):
    """What a sweep keeps beyond the best records: one record per grid point (``records``),
    mean / std arrays over the whole grid (``spread``)."""

    records: bool = False
    spread: bool = False


NO_DETAIL = SweepDetail()


def run_sweep(
    prepared: Prepared,
    grid: Grid,
    splits: Splits,
    *,
    tpr_floor: float = 0.8,
    detail: SweepDetail = NO_DETAIL,
    options: SearchOptions = DEFAULT_SEARCH,
    baselines: BaselineLevel = "cheap",
    progress: Progress = NO_PROGRESS,
) -> SweepResult:
    """The sweep experiment: every grid point on ``splits`` from one search per test
    configuration, the best settings, ROC and AUC, and the baselines (the global distance at
    the best balanced-accuracy setting)."""
    check_unit_interval("tpr_floor", tpr_floor)
    check_choice("baselines", baselines, BaselineLevel)
    nb = prepared.neighbourhoods
    groups = make_groups(nb.neighbour_count, nb.total)
    check_sweep(prepared, grid, splits, options, detail, groups)
    started = time.perf_counter()
    counts = prepared_sweep_counts(prepared, groups, splits, grid, options, progress.main)
    seconds = time.perf_counter() - started
    summary = sweep_summary(counts, grid, groups, tpr_floor, detail.records, detail.spread)
    roc = roc_curves(summary, grid)
    best = summary.best["balanced_accuracy"]
    unlocalised = None
    if best is not None and options.localised:
        setting = Setting(best["k"], best["alpha"], best["beta"], best["q"])
        global_options = options._replace(localised=False)
        unlocalised = (
            knn_predictor(prepared.history, prepared.neighbours, setting, global_options),
            setting,
        )
    found = compute_baselines(
        prepared.swarm, nb.neighbour_count, splits, baselines, unlocalised, progress.baseline
    )
    auc = {label: roc_auc(fpr, tpr) for label, (fpr, tpr, _) in roc.items()}
    return SweepResult(summary, roc, auc, found, seconds)


def check_sweep(
    prepared: Prepared,
    grid: Grid,
    splits: Splits,
    options: SearchOptions,
    detail: SweepDetail,
    groups: Groups,
) -> None:
    """The grid, and the sweep's memory estimate (:func:`jaxknn.limits.sweep_bytes`)."""
    swarm, (iterations, test_size) = prepared.swarm, np.asarray(splits.test_rows).shape
    check_grid(grid, swarm.n_configs - test_size)
    points = int(np.prod(grid.shape))
    estimate = limits.sweep_bytes(
        swarm.n_configs,
        swarm.n_robots,
        iterations,
        test_size,
        min(options.chunk, test_size),
        prepared.history.x.dtype.itemsize,
        grid.shape,
        max(len(grid.alpha), len(grid.beta)),
        max(part.onehot.shape[1] for part in groups),
        points if detail.records else 0,
    )
    check_memory(
        f"over the grid {'x'.join(map(str, grid.shape))}, the sweep",
        estimate,
        {"iterations": iterations, "test_size": test_size},
    )
