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

from jaxknn import native
from jaxknn.compat import enable_x64
from jaxknn.experiments.cv import Splits
from jaxknn.metrics import (
    COUNT_NAMES,
    as_json_number,
    counts_and_rates,
    grid_metrics_traced,
    mean_std,
    rate_arrays,
)
from jaxknn.parallel import device_count, job_mesh, over_jobs, replicate
from jaxknn.predict import robot_probability, robot_view, training_weights
from jaxknn.search import History, NeighbourArrays, over_configurations, search


class GridTooLarge(ValueError):
    """A grid whose histogram would not fit 32-bit segment indices."""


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
    try:
        span = (stop - start) / step
    except ArithmeticError:  # beyond Decimal's exponent range: far too many values
        span = Decimal("Infinity")
    if not span < 100_000:
        raise ValueError(f"the range {text!r} has more than 100000 values")
    count = int(span) + 1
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


def threshold_bins(gamma: jax.Array, q: jax.Array, uniform: bool) -> jax.Array:
    """b = #{i : q_i < Gamma} for a sorted q grid, so y(q_i) = 1[Gamma > q_i] = 1[b > i].

    On a (near-)uniform grid b is estimated arithmetically and corrected against the actual
    q values (exact as long as the estimate is within one bin); otherwise all q are compared.
    """
    if not uniform:
        return jnp.sum(gamma[..., None] > q, axis=-1, dtype=jnp.int32)
    n_q = q.shape[0]
    estimate = jnp.ceil((gamma - q[0]) / (q[1] - q[0]))
    bins = jnp.clip(estimate, 0, n_q).astype(jnp.int32)
    below = q[jnp.clip(bins - 1, 0, n_q - 1)]
    at = q[jnp.clip(bins, 0, n_q - 1)]
    return bins - ((bins > 0) & ~(below < gamma)) + ((bins < n_q) & (at < gamma))


def is_uniform(q: np.ndarray) -> bool:
    """Whether the q grid is close enough to uniform for the arithmetic bin estimate."""
    if len(q) < 2:
        return False
    step = q[1] - q[0]
    regular = q[0] + step * np.arange(len(q))
    return bool(step > 0 and np.max(np.abs(q - regular)) < 0.25 * step)


def _histogram(bins, code, real, n_correctors, n_groups, n_q):
    """Counts of (k, corrector, group, class, bin) over a chunk's robots (one split).

    bins (C, K, A, m); code (C, m): group * 2 + class (0 converged, 1 not), or -1 (not
    counted); real (C,), false for padding jobs. Uncounted entries go to one dropped segment.
    (The XLA path; on a CPU the kernel's :func:`jaxknn.native.sweep_grid` counts instead.)"""
    n_k = bins.shape[1]
    shape = (n_k, n_correctors, n_groups, 2, n_q + 1)
    cells = n_k * n_correctors * n_groups * 2 * (n_q + 1)
    k_index = jnp.arange(n_k)[None, :, None, None]
    a_index = jnp.arange(n_correctors)[None, None, :, None]
    segment = (k_index * n_correctors + a_index) * (n_groups * 2) + code[:, None, None, :]
    segment = segment * (n_q + 1) + bins
    dropped = (code[:, None, None, :] < 0) | ~real[:, None, None, None]
    segment = jnp.where(dropped, cells, segment)
    counts = jax.ops.segment_sum(
        jnp.ones(segment.size, jnp.int32), segment.reshape(-1), num_segments=cells + 1
    )
    return counts[:cells].reshape(shape)


@partial(
    jax.jit,
    static_argnames=("k_max", "localised", "uniform", "group_counts", "mesh"),
    donate_argnames=("accumulator",),
)
def _sweep_chunk(
    accumulator: tuple,
    history: History,
    neighbours: NeighbourArrays,
    train_masks: jax.Array,
    weights: jax.Array,
    grid_k: jax.Array,
    grid_alpha: jax.Array,
    grid_beta: jax.Array,
    grid_q: jax.Array,
    robots: tuple,
    split: jax.Array,
    test_targets: jax.Array,
    codes: tuple,
    real: jax.Array,
    k_max: int,
    localised: bool,
    uniform: bool,
    group_counts: tuple,
    mesh=None,
) -> tuple:
    """Add the histograms of a chunk of one split's jobs to ``accumulator[.][split]`` (only
    that split's slice is touched); the chunk's jobs are split over ``mesh``."""

    def jobs(history, neighbours, train_masks, weights, grid_k, grid_alpha, grid_beta, grid_q,
             robots, split, test_targets, codes, real):  # fmt: skip
        def one(targets):
            result = search(targets, train_masks[split], history, neighbours, k_max, localised)
            return robot_view(result, neighbours)  # each (n, M, k_max)

        hits, valid = over_configurations(one, test_targets)
        parts = zip(robots, (grid_alpha, grid_beta), codes, group_counts, strict=True)
        if native.available() and native.only_cpus():
            w = jnp.broadcast_to(weights[split], (len(test_targets), weights.shape[1]))
            return tuple(
                native.sweep_grid(hits, valid, w, correctors, grid_q, grid_k, part_robots,
                                  neighbours.eta, neighbours.mask, code, real, groups * 2)
                .reshape(len(grid_k), len(correctors), groups, 2, len(grid_q) + 1)
                for part_robots, correctors, code, groups in parts
            )  # fmt: skip
        return tuple(
            _histogram(
                _grid_bins(
                    hits,
                    valid,
                    weights[split],
                    part_robots,
                    correctors,
                    grid_k,
                    grid_q,
                    neighbours,
                    uniform,
                ),
                code,
                real,
                len(correctors),
                groups,
                len(grid_q),
            )  # fmt: skip
            for part_robots, correctors, code, groups in parts
        )

    run = over_jobs(jobs, mesh, n_shared=10, n_per_job=3, summed=True)
    histograms = run(history, neighbours, train_masks, weights, grid_k, grid_alpha, grid_beta,
                     grid_q, robots, split, test_targets, codes, real)  # fmt: skip
    return tuple(acc.at[split].add(h) for acc, h in zip(accumulator, histograms, strict=True))


def _grid_bins(hits, valid, weights, robots, correctors, grid_k, grid_q, neighbours, uniform):
    """q bins (C, K, A, m) of one part of the robots at every (k, corrector), from the robot-view
    counts ``hits``, ``valid`` (C, n, M, k_max) of a chunk of jobs (XLA: any platform)."""
    w, mask, eta = weights[robots], neighbours.mask[robots], neighbours.eta[robots]

    def per_job(hits, valid):
        h, v = (
            jnp.moveaxis(jnp.take(c[robots], grid_k - 1, axis=-1), -1, 0).astype(w.dtype)
            for c in (hits, valid)
        )  # (K, robots, M), converted once

        def bins_at(corrector):  # one corrector at a time: (K, robots, M) stays in cache
            return threshold_bins(robot_probability(h, v, w * corrector, mask, eta), grid_q,
                                  uniform)  # fmt: skip

        return jnp.moveaxis(jax.lax.map(bins_at, correctors), 0, 1)  # (K, A, robots)

    return jax.vmap(per_job)(hits, valid)


def _class_codes(truth, counted, robots, group_of_robot):
    """group * 2 + (0 converged | 1 not), -1 where not counted; (J, m)."""
    code = group_of_robot[None, :] * 2 + (~truth[:, robots]).astype(np.int32)
    return np.where(counted[:, robots], code, -1).astype(np.int32)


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
    devices: int | None = None,
) -> SweepCounts:
    """Confusion counts of every grid point and iteration, one search per test configuration.

    Per job, every robot's Gamma at every (k, corrector) is placed in its q bin
    (:func:`threshold_bins`) and histogrammed by (iteration, k, corrector, group, class, bin);
    TP(q_i) and FP(q_i) are then suffix sums over the bins above i.
    """
    dtype = history.x.dtype
    test_rows = np.asarray(splits.test_rows)
    iterations, test_size = test_rows.shape
    flat_rows = test_rows.reshape(-1)
    weights = jax.vmap(lambda mask: training_weights(history, mask, dtype))(splits.train_mask)
    k_values, alphas = np.asarray(grid.k), np.asarray(grid.alpha)
    betas, qs = np.asarray(grid.beta), np.asarray(grid.q)
    g_total, g_partial = groups.total_onehot.shape[1], groups.partial_onehot.shape[1]
    n_q = len(qs)
    cells = iterations * len(k_values) * max(len(alphas), len(betas)) * 2 * (n_q + 1)
    if cells * max(g_total, g_partial) >= 2**31:
        raise GridTooLarge(
            f"the grid is too large for one pass ({cells} histogram cells per group, over 2^31): "
            "split it, e.g. into ranges of q"
        )
    accumulator = (
        jnp.zeros((iterations, len(k_values), len(alphas), g_total, 2, n_q + 1), jnp.int32),
        jnp.zeros((iterations, len(k_values), len(betas), g_partial, 2, n_q + 1), jnp.int32),
    )
    truth, counted = converged[flat_rows], assigned[flat_rows]
    codes = (
        _class_codes(truth, counted, groups.total_robots, groups.total_onehot.argmax(axis=1)),
        _class_codes(truth, counted, groups.partial_robots, groups.partial_onehot.argmax(axis=1)),
    )
    device_q = jnp.asarray(qs, dtype)
    mesh = job_mesh(devices)
    shared = replicate(
        (
            history,
            neighbours,
            splits.train_mask,
            weights,
            jnp.asarray(k_values, jnp.int32),
            jnp.asarray(alphas, dtype),
            jnp.asarray(betas, dtype),
            device_q,
            (
                jnp.asarray(groups.total_robots, jnp.int32),
                jnp.asarray(groups.partial_robots, jnp.int32),
            ),
        ),
        mesh,
    )
    fixed = dict(
        k_max=int(k_values.max()),
        localised=localised,
        uniform=is_uniform(np.asarray(device_q)),
        group_counts=(g_total, g_partial),
        mesh=mesh,
    )
    chunk = -(-min(chunk, test_size) // device_count(mesh)) * device_count(mesh)
    n_jobs, done = len(flat_rows), 0
    for split in range(iterations):  # chunks never straddle two splits
        for start in range(0, test_size, chunk):
            slot = np.arange(start, start + chunk)
            take = split * test_size + np.minimum(slot, test_size - 1)
            accumulator = _sweep_chunk(
                accumulator,
                *shared,
                replicate(jnp.asarray(split, jnp.int32), mesh),
                jnp.asarray(targets[flat_rows[take]], dtype),
                tuple(jnp.asarray(c[take]) for c in codes),
                jnp.asarray(slot < test_size),
                **fixed,
            )
            done += min(chunk, test_size - start)
            if on_chunk is not None:
                on_chunk(done, n_jobs)

    def above(histogram: np.ndarray, cls: int) -> np.ndarray:
        """(I, K, C, G, 2, Q+1) → (I, K, C, Q, G): counts with bin > i, for each q_i."""
        per_bin = histogram[..., cls, :].astype(np.int64)
        suffix = np.cumsum(per_bin[..., ::-1], axis=-1)[..., ::-1]  # sum over bins >= b
        return np.moveaxis(suffix[..., 1:], -1, -2)

    hist_total, hist_partial = (np.asarray(a) for a in accumulator)
    test_truth = converged[test_rows] & assigned[test_rows]  # (I, S, n)
    negative = ~converged[test_rows] & assigned[test_rows]

    def per_group(mask: np.ndarray, robots: np.ndarray, onehot: np.ndarray) -> np.ndarray:
        return (mask[:, :, robots].sum(axis=1) @ onehot).astype(np.int64)

    return SweepCounts(
        tp_total=above(hist_total, 0),
        fp_total=above(hist_total, 1),
        tp_partial=above(hist_partial, 0),
        fp_partial=above(hist_partial, 1),
        positives_total=per_group(test_truth, groups.total_robots, groups.total_onehot),
        negatives_total=per_group(negative, groups.total_robots, groups.total_onehot),
        positives_partial=per_group(test_truth, groups.partial_robots, groups.partial_onehot),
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


def grid_metrics(
    counts: SweepCounts, grid: Grid, spread: bool = True
) -> dict[str, dict[str, np.ndarray]]:
    """Pooled (and with ``spread`` mean and std) metrics over the grid as one float64 XLA
    program. Counts are linear in the iterations, so the pooled ones come from the iterations'
    summed counts; mean and std run over the iterations one at a time (two passes: the sums,
    then the squared deviations from the mean), so no (I, *grid) array is ever formed."""
    with enable_x64(True):
        program = jax.jit(lambda c: _grid_metrics_traced(c, grid, spread))
        arrays = program(SweepCounts(*(np.asarray(part) for part in counts)))
        return jax.tree_util.tree_map(np.asarray, arrays)


def _grid_metrics_traced(counts: SweepCounts, grid: Grid, spread: bool) -> dict:
    """pooled, and with ``spread`` mean and std (NaN-aware, ddof = 1, NaN with fewer than two
    defined values): the definitions of :func:`jaxknn.metrics.grid_metrics_traced`."""
    pooled_counts = SweepCounts(*(jnp.sum(a, axis=0, keepdims=True) for a in counts))
    arrays = grid_metrics_traced(grid_confusion(pooled_counts, grid), spread=False)
    if not spread:
        return arrays

    def values_at(i):
        one = SweepCounts(*(jax.lax.dynamic_index_in_dim(a, i, 0, keepdims=True) for a in counts))
        confusion = {name: a[0] for name, a in grid_confusion(one, grid).items()}
        rates = rate_arrays(*(confusion[name] for name in COUNT_NAMES), xp=jnp)
        return {**{n: confusion[n].astype(jnp.float64) for n in COUNT_NAMES}, **rates}

    def add(tree, other):
        return jax.tree_util.tree_map(jnp.add, tree, other)

    shapes = jax.eval_shape(values_at, 0)
    zeros = jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), shapes)
    defined0 = jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, jnp.int32), shapes)
    steps = jnp.arange(counts.tp_total.shape[0])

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


def point_iteration_counts(counts: SweepCounts, grid: Grid, index: tuple) -> dict:
    """TP, FP, TN, FN per iteration (I,) at one grid index."""
    if grid.paired:
        k, a, q = index
        b = a
    else:
        k, a, b, q = index
    tp = counts.tp_total[:, k, a, q].sum(-1) + counts.tp_partial[:, k, b, q].sum(-1)
    fp = counts.fp_total[:, k, a, q].sum(-1) + counts.fp_partial[:, k, b, q].sum(-1)
    positives = counts.positives_total.sum(-1) + counts.positives_partial.sum(-1)
    negatives = counts.negatives_total.sum(-1) + counts.negatives_partial.sum(-1)
    return {"tp": tp, "fp": fp, "tn": negatives - fp, "fn": positives - tp}


def sweep_summary(
    counts: SweepCounts,
    grid: Grid,
    groups: Groups,
    tpr_floor: float,
    records: bool,
    spread: bool | None = None,
) -> dict:
    """Metric arrays over the grid, the best settings, and (optionally) one record per point.

    Mean / std arrays over the whole grid are made with ``spread`` (default: with ``records``);
    without them a record's mean and std are computed for that point alone."""
    spread = records if spread is None else spread
    arrays = grid_metrics(counts, grid, spread)
    by_group = {
        count: {**group, **rate_arrays(group["tp"], group["fp"], group["tn"], group["fn"])}
        for count, group in group_confusion(counts, grid, groups).items()
    }
    group_sizes = {
        str(c): int(onehot[:, g].sum())
        for counts_of, onehot in (
            (groups.total_counts, groups.total_onehot),
            (groups.partial_counts, groups.partial_onehot),
        )
        for g, c in enumerate(counts_of)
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
            for part in arrays
        }
        if not spread:
            per_iteration = point_iteration_counts(counts, grid, index)
            block["mean"], block["std"] = mean_std(
                [
                    counts_and_rates({name: per_iteration[name][r] for name in COUNT_NAMES})
                    for r in range(len(per_iteration["tp"]))
                ]
            )
        block["by_neighbour_count"] = {
            count: {
                **{name: as_json_number(a[index]) for name, a in group.items()},
                "robots": group_sizes[count],
            }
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
        "group_sizes": group_sizes,
        "best": {
            "balanced_accuracy": best(pooled["balanced_accuracy"]),
            "balanced_accuracy_at_tpr_floor": best(floor_ok),
            "f1": best(pooled["f1"]),
        },
    }
    if records:
        summary["records"] = [record_at(i) for i in range(int(np.prod(grid.shape)))]
    return summary
