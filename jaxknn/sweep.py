"""Grids over (k, alpha, beta, q) from one neighbour search per test configuration.

For every job (test configuration, split) the search runs once for k_max = max k; then every
grid point is arithmetic on its cumulative counts, vmapped over the grid. The grid separates:
Gamma[j] depends on alpha only if j is in a total neighbourhood and on beta only otherwise, and
confusion counts add over robots, so

    counts(k, alpha, beta, q) = counts_total(k, alpha, q) + counts_partial(k, beta, q),

two (k, corrector, q) grids instead of one four-dimensional one. Per job only TP and FP are
accumulated (per neighbour-count group); FN and TN follow from the group's positives and
negatives, which do not depend on the setting.
"""

from __future__ import annotations

from collections.abc import Callable
from decimal import Decimal, InvalidOperation
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxknn.cv import Splits
from jaxknn.metrics import as_json_number, grid_metric_arrays, rate_arrays
from jaxknn.predict import robot_probability, robot_view, training_weights
from jaxknn.search import History, NeighbourArrays, search


def parse_range(text: str, integer: bool = False) -> list:
    """``a``, ``a:b`` (step 1) or ``a:b:step``, b included; decimal strings parsed exactly."""
    parts = text.split(":")
    try:
        numbers = [Decimal(part) for part in parts]
    except InvalidOperation:
        raise ValueError(f"not a number or range a:b[:step]: {text!r}") from None
    if len(numbers) > 3 or not all(n.is_finite() for n in numbers):
        raise ValueError(f"expected a, a:b or a:b:step with finite numbers, got {text!r}")
    start = numbers[0]
    stop = numbers[1] if len(numbers) > 1 else start
    step = numbers[2] if len(numbers) > 2 else Decimal(1)
    if step <= 0:
        raise ValueError(f"the step of {text!r} must be > 0")
    if stop < start:
        raise ValueError(f"the range {text!r} is empty (end before start)")
    count = int((stop - start) / step) + 1
    if count > 100_000:
        raise ValueError(f"the range {text!r} has {count} values; at most 100000")
    values = [start + i * step for i in range(count)]
    if integer:
        if not all(v == v.to_integral_value() for v in values):
            raise ValueError(f"expected integers, got {text!r}")
        return [int(v) for v in values]
    return [float(v) for v in values]


class Grid(NamedTuple):
    """The swept values; with ``paired`` alpha and beta run together (alpha = beta)."""

    k: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    q: np.ndarray
    paired: bool = False

    @property
    def shape(self) -> tuple[int, ...]:
        if self.paired:
            return (len(self.k), len(self.alpha), len(self.q))
        return (len(self.k), len(self.alpha), len(self.beta), len(self.q))

    @property
    def axes(self) -> tuple[str, ...]:
        return ("k", "alpha_beta", "q") if self.paired else ("k", "alpha", "beta", "q")


class Groups(NamedTuple):
    """Robots split by neighbourhood status, each part by neighbour count."""

    total_robots: np.ndarray  # indices of robots in total neighbourhoods
    total_onehot: np.ndarray  # (n_total, G_total) float
    partial_robots: np.ndarray
    partial_onehot: np.ndarray  # (n_partial, G_partial)
    total_counts: list[int]  # neighbour count of each total group
    partial_counts: list[int]


def make_groups(neighbour_count: np.ndarray, total: np.ndarray) -> Groups:
    def part(robots: np.ndarray) -> tuple[np.ndarray, list[int]]:
        counts = sorted(int(c) for c in np.unique(neighbour_count[robots]))
        onehot = (neighbour_count[robots][:, None] == np.array(counts)[None, :]).astype(np.float32)
        return onehot.reshape(len(robots), len(counts)), counts

    total_robots, partial_robots = np.flatnonzero(total), np.flatnonzero(~total)
    total_onehot, total_counts = part(total_robots)
    partial_onehot, partial_counts = part(partial_robots)
    return Groups(
        total_robots, total_onehot, partial_robots, partial_onehot, total_counts, partial_counts
    )


class SweepCounts(NamedTuple):
    """Per iteration: TP and FP over the two separated grids, and each group's P and N.

    tp_total, fp_total: (I, K, A, Q, G_total); tp_partial, fp_partial: (I, K, B, Q, G_partial);
    positives_*, negatives_*: (I, G_*) counted robots that did / did not converge.
    """

    tp_total: np.ndarray
    fp_total: np.ndarray
    tp_partial: np.ndarray
    fp_partial: np.ndarray
    positives_total: np.ndarray
    negatives_total: np.ndarray
    positives_partial: np.ndarray
    negatives_partial: np.ndarray


def _tp_fp(gamma, q, truth, counted, onehot):
    """TP and FP per group for every leading grid index: gamma (..., m), q (Q,) → (..., Q, G)."""
    decided = (gamma[..., None, :] > q[:, None]).astype(onehot.dtype)
    positive = (truth & counted).astype(onehot.dtype)[:, None] * onehot
    negative = (~truth & counted).astype(onehot.dtype)[:, None] * onehot
    return decided @ positive, decided @ negative


@partial(jax.jit, static_argnames=("k_max", "localised"), donate_argnames=("accumulator",))
def _sweep_chunk(
    accumulator: tuple,
    history: History,
    neighbours: NeighbourArrays,
    test_targets: jax.Array,
    truth: jax.Array,
    counted: jax.Array,
    job_split: jax.Array,
    job_weight: jax.Array,
    train_masks: jax.Array,
    weights: jax.Array,
    grid_k: jax.Array,
    grid_alpha: jax.Array,
    grid_beta: jax.Array,
    grid_q: jax.Array,
    groups: tuple,
    k_max: int,
    localised: bool,
) -> tuple:
    total_robots, total_onehot, partial_robots, partial_onehot = groups

    def one(targets, truth_row, counted_row, split):
        result = search(targets, train_masks[split], history, neighbours, k_max, localised)
        hits, valid = (
            jnp.moveaxis(jnp.take(c, grid_k - 1, axis=-1), -1, 0)  # (K, n, M)
            for c in robot_view(result, neighbours)
        )

        def part(robots, correctors, onehot):
            h, v = hits[:, robots], valid[:, robots]
            w, mask, eta = weights[split][robots], neighbours.mask[robots], neighbours.eta[robots]
            gamma = jax.vmap(lambda c: robot_probability(h, v, w * c, mask, eta), out_axes=1)(
                correctors
            )  # (K, C, robots)
            return _tp_fp(gamma, grid_q, truth_row[robots], counted_row[robots], onehot)

        return (
            *part(total_robots, grid_alpha, total_onehot),
            *part(partial_robots, grid_beta, partial_onehot),
        )

    parts = jax.vmap(one)(test_targets, truth, counted, job_split)
    updated = []
    for acc, part in zip(accumulator, parts, strict=True):
        weighted = part.astype(jnp.int32) * job_weight.reshape((-1,) + (1,) * (part.ndim - 1))
        updated.append(acc.at[job_split].add(weighted))
    return tuple(updated)


def sweep_counts(
    history: History,
    neighbours: NeighbourArrays,
    groups: Groups,
    targets: np.ndarray,
    converged: np.ndarray,
    assigned: np.ndarray,
    splits: Splits,
    grid: Grid,
    localised: bool = True,
    chunk: int = 8,
    on_chunk: Callable[[int, int], None] | None = None,
) -> SweepCounts:
    """Confusion counts of every grid point and iteration, one search per test configuration."""
    dtype = history.x.dtype
    test_rows = np.asarray(splits.test_rows)
    iterations, test_size = test_rows.shape
    flat_rows = test_rows.reshape(-1)
    job_split = np.repeat(np.arange(iterations), test_size).astype(np.int32)
    weights = jax.vmap(lambda mask: training_weights(history, mask, dtype))(splits.train_mask)
    k_values, alphas = np.asarray(grid.k), np.asarray(grid.alpha)
    betas, qs = np.asarray(grid.beta), np.asarray(grid.q)
    g_total, g_partial = groups.total_onehot.shape[1], groups.partial_onehot.shape[1]
    accumulator = (
        jnp.zeros((iterations, len(k_values), len(alphas), len(qs), g_total), jnp.int32),
        jnp.zeros((iterations, len(k_values), len(alphas), len(qs), g_total), jnp.int32),
        jnp.zeros((iterations, len(k_values), len(betas), len(qs), g_partial), jnp.int32),
        jnp.zeros((iterations, len(k_values), len(betas), len(qs), g_partial), jnp.int32),
    )
    device_groups = (
        jnp.asarray(groups.total_robots, jnp.int32),
        jnp.asarray(groups.total_onehot, dtype),
        jnp.asarray(groups.partial_robots, jnp.int32),
        jnp.asarray(groups.partial_onehot, dtype),
    )
    grid_arrays = (
        jnp.asarray(k_values, jnp.int32),
        jnp.asarray(alphas, dtype),
        jnp.asarray(betas, dtype),
        jnp.asarray(qs, dtype),
    )
    n_jobs = len(flat_rows)
    for start in range(0, n_jobs, chunk):
        stop = min(start + chunk, n_jobs)
        take = np.minimum(np.arange(start, start + chunk), n_jobs - 1)
        rows = flat_rows[take]
        accumulator = _sweep_chunk(
            accumulator,
            history,
            neighbours,
            jnp.asarray(targets[rows], dtype),
            jnp.asarray(converged[rows]),
            jnp.asarray(assigned[rows]),
            jnp.asarray(job_split[take]),
            jnp.asarray(np.arange(start, start + chunk) < n_jobs, jnp.int32),
            splits.train_mask,
            weights,
            *grid_arrays,
            device_groups,
            k_max=int(k_values.max()),
            localised=localised,
        )
        if on_chunk is not None:
            on_chunk(stop, n_jobs)
    truth = converged[test_rows] & assigned[test_rows]  # (I, S, n)
    negative = ~converged[test_rows] & assigned[test_rows]

    def per_group(mask: np.ndarray, robots: np.ndarray, onehot: np.ndarray) -> np.ndarray:
        return (mask[:, :, robots].sum(axis=1) @ onehot).astype(np.int64)

    return SweepCounts(
        *(np.asarray(a).astype(np.int64) for a in accumulator),
        positives_total=per_group(truth, groups.total_robots, groups.total_onehot),
        negatives_total=per_group(negative, groups.total_robots, groups.total_onehot),
        positives_partial=per_group(truth, groups.partial_robots, groups.partial_onehot),
        negatives_partial=per_group(negative, groups.partial_robots, groups.partial_onehot),
    )


def grid_confusion(counts: SweepCounts, grid: Grid) -> dict[str, np.ndarray]:
    """TP, FP, TN, FN over (I, *grid.shape), summed over groups (total + partial parts)."""
    tp_t, fp_t = counts.tp_total.sum(-1), counts.fp_total.sum(-1)  # (I, K, A, Q)
    tp_p, fp_p = counts.tp_partial.sum(-1), counts.fp_partial.sum(-1)  # (I, K, B, Q)
    if grid.paired:
        tp, fp = tp_t + tp_p, fp_t + fp_p
        expand = (slice(None), None, None, None)
    else:
        tp = tp_t[:, :, :, None, :] + tp_p[:, :, None, :, :]
        fp = fp_t[:, :, :, None, :] + fp_p[:, :, None, :, :]
        expand = (slice(None), None, None, None, None)
    positives = (counts.positives_total.sum(-1) + counts.positives_partial.sum(-1))[expand]
    negatives = (counts.negatives_total.sum(-1) + counts.negatives_partial.sum(-1))[expand]
    return {"tp": tp, "fp": fp, "tn": negatives - fp, "fn": positives - tp}


def _expand(array: np.ndarray, grid: Grid, corrector_axis: str) -> np.ndarray:
    """(..., K, C, Q) of one part to the grid's shape (alpha part or beta part)."""
    if grid.paired:
        return array
    if corrector_axis == "alpha":
        return array[..., :, :, None, :]
    return array[..., :, None, :, :]


def group_confusion(counts: SweepCounts, grid: Grid, groups: Groups) -> dict[str, dict]:
    """Pooled TP, FP, TN, FN of each neighbour-count group over the grid's shape."""
    result = {}
    parts = (
        (
            "alpha",
            counts.tp_total,
            counts.fp_total,
            counts.positives_total,
            counts.negatives_total,
            groups.total_counts,
        ),
        (
            "beta",
            counts.tp_partial,
            counts.fp_partial,
            counts.positives_partial,
            counts.negatives_partial,
            groups.partial_counts,
        ),
    )
    for axis, tp, fp, positives, negatives, neighbour_counts in parts:
        for g, count in enumerate(neighbour_counts):
            tp_g = _expand(tp[..., g].sum(axis=0), grid, axis)
            fp_g = _expand(fp[..., g].sum(axis=0), grid, axis)
            shape = np.broadcast_shapes(tp_g.shape, grid.shape)
            tp_g, fp_g = np.broadcast_to(tp_g, shape), np.broadcast_to(fp_g, shape)
            result[str(count)] = {
                "tp": tp_g,
                "fp": fp_g,
                "tn": negatives[:, g].sum() - fp_g,
                "fn": positives[:, g].sum() - tp_g,
            }
    return dict(sorted(result.items(), key=lambda item: int(item[0])))


def sweep_summary(
    counts: SweepCounts, grid: Grid, groups: Groups, tpr_floor: float, records: bool
) -> dict:
    """Metric arrays over the grid, the best settings, and (optionally) one record per point."""
    arrays = grid_metric_arrays(grid_confusion(counts, grid))
    by_group = {
        count: {**group, **rate_arrays(group["tp"], group["fp"], group["tn"], group["fn"])}
        for count, group in group_confusion(counts, grid, groups).items()
    }
    axes = dict(zip(grid.axes, (grid.k, grid.alpha, grid.q) if grid.paired else grid, strict=False))
    axes = {name: np.asarray(values).tolist() for name, values in axes.items()}

    def setting_at(flat: int) -> dict:
        index = np.unravel_index(flat, grid.shape)
        values = {name: axes[name][i] for name, i in zip(grid.axes, index, strict=True)}
        if grid.paired:
            values["alpha"] = values["beta"] = values.pop("alpha_beta")
        return values

    def record_at(flat: int) -> dict:
        index = np.unravel_index(flat, grid.shape)
        block = {
            part: {name: as_json_number(a[index]) for name, a in arrays[part].items()}
            for part in ("pooled", "mean", "std")
        }
        block["by_neighbour_count"] = {
            count: {name: as_json_number(a[index]) for name, a in group.items()}
            for count, group in by_group.items()
        }
        return {**setting_at(flat), "metrics": block}

    def best(score: np.ndarray) -> dict | None:
        if np.all(np.isnan(score)):
            return None
        return record_at(int(np.nanargmax(score)))

    pooled = arrays["pooled"]
    floor_ok = np.where(pooled["tpr"] >= tpr_floor, pooled["balanced_accuracy"], np.nan)
    summary = {
        "axes": axes,
        "arrays": arrays,
        "by_neighbour_count": by_group,
        "best": {
            "balanced_accuracy": best(pooled["balanced_accuracy"]),
            "balanced_accuracy_at_tpr_floor": best(floor_ok),
            "f1": best(pooled["f1"]),
        },
    }
    if records:
        summary["records"] = [record_at(i) for i in range(int(np.prod(grid.shape)))]
    return summary
