"""Grids over (k, alpha, beta, q) from one neighbour search per test configuration.

For every job (test configuration, split) the search runs once for k_max = max k; then every
grid point is arithmetic on its cumulative counts, vmapped over the grid. The grid separates:
Gamma[j] depends on alpha only if j is in a total neighbourhood and on beta only otherwise, and
confusion counts add over robots, so

    counts(k, alpha, beta, q) = counts_total(k, alpha, q) + counts_partial(k, beta, q),

two (k, corrector, q) grids instead of one four-dimensional one. Per job only TP and FP are
accumulated (per neighbour-count group); FN and TN follow from the group's positives and
negatives, which do not depend on the setting.

The package, by concern: ``ranges`` (range texts and the grid), ``counts`` (the histogram
program over both parts), ``metrics`` (every grid point's metrics), ``summary`` (the summary
arrays, records, best point and curves) and ``experiment`` (``run_sweep``).
"""

from __future__ import annotations

from jaxknn.experiments.sweep.counts import (
    Groups,
    RobotCounts,
    SweepCounts,
    SweepJobs,
    SweepShared,
    SweepStatic,
    is_uniform,
    make_groups,
    prepared_sweep_counts,
    sweep_counts,
    threshold_bins,
)
from jaxknn.experiments.sweep.experiment import (
    NO_DETAIL,
    SweepDetail,
    SweepResult,
    check_sweep,
    run_sweep,
)
from jaxknn.experiments.sweep.metrics import (
    grid_confusion,
    grid_metrics,
    group_metrics,
    point_iteration_counts,
)
from jaxknn.experiments.sweep.ranges import (
    Grid,
    check_grid,
    grid_from_ranges,
    parse_range,
)
from jaxknn.experiments.sweep.summary import (
    Curve,
    SweepSummary,
    along,
    best_index,
    diagonal,
    roc_curves,
    sweep_summary,
)

__all__ = [
    "Grid",
    "check_grid",
    "grid_from_ranges",
    "parse_range",
    "Groups",
    "RobotCounts",
    "SweepCounts",
    "SweepJobs",
    "SweepShared",
    "SweepStatic",
    "is_uniform",
    "make_groups",
    "prepared_sweep_counts",
    "sweep_counts",
    "threshold_bins",
    "grid_confusion",
    "grid_metrics",
    "group_metrics",
    "point_iteration_counts",
    "Curve",
    "SweepSummary",
    "along",
    "best_index",
    "diagonal",
    "roc_curves",
    "sweep_summary",
    "NO_DETAIL",
    "SweepDetail",
    "SweepResult",
    "check_sweep",
    "run_sweep",
]
