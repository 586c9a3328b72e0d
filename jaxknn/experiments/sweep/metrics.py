"""The metrics of every grid point from the sweep's counts: confusion counts, rates, their
spread over iterations, and per neighbour-count group."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxknn.compat import enable_x64
from jaxknn.experiments.sweep.counts import Groups, SweepCounts
from jaxknn.experiments.sweep.ranges import Grid
from jaxknn.metrics import (
    COUNT_NAMES,
    grid_metrics_traced,
    rate_arrays,
)


def grid_confusion(counts: SweepCounts, grid: Grid) -> dict[str, np.ndarray]:
    """TP, FP, TN, FN over (I, *grid.shape), summed over groups (total + partial parts)."""
    (tp_t, fp_t), (tp_p, fp_p) = ((p.tp.sum(-1), p.fp.sum(-1)) for p in counts)  # (I, K, C, Q)
    if grid.paired:
        tp, fp = tp_t + tp_p, fp_t + fp_p
        expand = (slice(None), None, None, None)
    else:
        tp = tp_t[:, :, :, None, :] + tp_p[:, :, None, :, :]
        fp = fp_t[:, :, :, None, :] + fp_p[:, :, None, :, :]
        expand = (slice(None), None, None, None, None)
    positives = sum(p.positives.sum(-1) for p in counts)[expand]
    negatives = sum(p.negatives.sum(-1) for p in counts)[expand]
    return {"tp": tp, "fp": fp, "tn": negatives - fp, "fn": positives - tp}


def grid_metrics(
    counts: SweepCounts, grid: Grid, spread: bool = True
) -> dict[str, dict[str, np.ndarray]]:
    """Pooled (and with ``spread`` mean and std) metrics over the grid as one float64 XLA
    program. Counts are linear in the iterations, so the pooled ones come from the iterations'
    summed counts; mean and std run over the iterations one at a time (two passes: the sums,
    then the squared deviations from the mean), so no (I, *grid) array is ever formed."""
    with enable_x64(True):
        program = jax.jit(lambda c: _grid_metrics_traced(c, grid, spread))
        arrays = program(jax.tree_util.tree_map(np.asarray, counts))
        return jax.tree_util.tree_map(np.asarray, arrays)


def _grid_metrics_traced(counts: SweepCounts, grid: Grid, spread: bool) -> dict:
    """pooled, and with ``spread`` mean and std (NaN-aware, ddof = 1, NaN with fewer than two
    defined values): the definitions of :func:`jaxknn.metrics.grid_metrics_traced`."""
    pooled_counts = jax.tree_util.tree_map(lambda a: jnp.sum(a, axis=0, keepdims=True), counts)
    arrays = grid_metrics_traced(grid_confusion(pooled_counts, grid), spread=False)
    if not spread:
        return arrays

    def values_at(i):
        one = jax.tree_util.tree_map(
            lambda a: jax.lax.dynamic_index_in_dim(a, i, 0, keepdims=True), counts
        )
        confusion = {name: a[0] for name, a in grid_confusion(one, grid).items()}
        rates = rate_arrays(*(confusion[name] for name in COUNT_NAMES), xp=jnp)
        return {**{n: confusion[n].astype(jnp.float64) for n in COUNT_NAMES}, **rates}

    def add(tree, other):
        return jax.tree_util.tree_map(jnp.add, tree, other)

    shapes = jax.eval_shape(values_at, 0)
    zeros = jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), shapes)
    defined0 = jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, jnp.int32), shapes)
    steps = jnp.arange(counts.total.tp.shape[0])

    def sums(carry, i):
        v = values_at(i)
        known = jax.tree_util.tree_map(lambda a: ~jnp.isnan(a), v)
        total = add(carry[0], jax.tree_util.tree_map(lambda a, k: jnp.where(k, a, 0.0), v, known))
        return (
            total,
            add(carry[1], jax.tree_util.tree_map(lambda k: k.astype(jnp.int32), known)),
        ), None

    (total, defined), _ = jax.lax.scan(sums, (zeros, defined0), steps)
    mean = jax.tree_util.tree_map(
        lambda t, d: jnp.where(d > 0, t / jnp.maximum(d, 1), jnp.nan), total, defined
    )

    def squares(carry, i):
        deviation = jax.tree_util.tree_map(
            lambda a, m: jnp.where(jnp.isnan(a), 0.0, (a - m) ** 2), values_at(i), mean
        )
        return add(carry, deviation), None

    squared, _ = jax.lax.scan(squares, zeros, steps)
    std = jax.tree_util.tree_map(
        lambda q, d: jnp.where(d > 1, jnp.sqrt(q / jnp.maximum(d - 1, 1)), jnp.nan),
        squared,
        defined,
    )
    return {**arrays, "mean": mean, "std": std}


def _on_grid(array: np.ndarray, grid: Grid, corrector_axis: str) -> np.ndarray:
    """(K, C, Q) of one part as a read-only view of the grid's shape (alpha or beta part)."""
    if not grid.paired:
        array = array[:, :, None, :] if corrector_axis == "alpha" else array[:, None, :, :]
    return np.broadcast_to(array, grid.shape)


def group_metrics(counts: SweepCounts, grid: Grid, groups: Groups) -> dict[str, dict]:
    """Pooled counts and rates of each neighbour-count group over the grid's shape.

    A group lies in one part, so its metrics depend on (k, its corrector, q) only: they are
    computed on that (K, C, Q) grid and broadcast (as views) to the whole grid."""
    result = {}
    for axis, part, group in zip(("alpha", "beta"), counts, groups, strict=True):
        tp, fp, positives, negatives = part
        for g, count in enumerate(group.counts):
            tp_g, fp_g = tp[..., g].sum(axis=0), fp[..., g].sum(axis=0)  # (K, C, Q)
            confusion = {
                "tp": tp_g,
                "fp": fp_g,
                "tn": negatives[:, g].sum() - fp_g,
                "fn": positives[:, g].sum() - tp_g,
            }
            metrics = {**confusion, **rate_arrays(*(confusion[n] for n in COUNT_NAMES))}
            result[str(count)] = {name: _on_grid(a, grid, axis) for name, a in metrics.items()}
    return dict(sorted(result.items(), key=lambda item: int(item[0])))


def point_iteration_counts(counts: SweepCounts, grid: Grid, index: tuple) -> dict:
    """TP, FP, TN, FN per iteration (I,) at one grid index."""
    if grid.paired:
        k, a, q = index
        b = a
    else:
        k, a, b, q = index
    corrector = (a, b)
    tp = sum(p.tp[:, k, c, q].sum(-1) for p, c in zip(counts, corrector, strict=True))
    fp = sum(p.fp[:, k, c, q].sum(-1) for p, c in zip(counts, corrector, strict=True))
    positives = sum(p.positives.sum(-1) for p in counts)
    negatives = sum(p.negatives.sum(-1) for p in counts)
    return {"tp": tp, "fp": fp, "tn": negatives - fp, "fn": positives - tp}
