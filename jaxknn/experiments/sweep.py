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

import time
from collections.abc import Callable
from decimal import Decimal, InvalidOperation
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxknn import limits, native
from jaxknn.compat import enable_x64
from jaxknn.experiments.baselines import compute_baselines
from jaxknn.experiments.checks import (
    ExperimentError,
    GridTooLarge,
    check_choice,
    check_memory,
    check_unit_interval,
)
from jaxknn.experiments.cv import Splits
from jaxknn.experiments.knn import DEFAULT_SEARCH, Prepared, SearchOptions, knn_predictor
from jaxknn.metrics import (
    COUNT_NAMES,
    as_json_number,
    counts_and_rates,
    grid_metrics_traced,
    mean_std,
    rate_arrays,
    roc_auc,
)
from jaxknn.options import BaselineLevel
from jaxknn.parallel import JOBS, device_count, job_mesh, over_jobs, replicate, round_to_devices
from jaxknn.predict import Setting, robot_probability, robot_view, training_weights
from jaxknn.search import History, NeighbourArrays, over_configurations, search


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


class SweepShared(NamedTuple):
    """What every job of a chunk reads: the history and neighbourhoods, every split's training
    mask (I, N) and weights (I, n), the grid on the device, the robots of the two parts (total,
    partial neighbourhoods) and the split of the chunk."""

    history: History
    neighbours: NeighbourArrays
    train_masks: jax.Array
    weights: jax.Array
    grid: Grid
    robots: tuple
    split: jax.Array


class SweepJobs(NamedTuple):
    """A chunk of C jobs of one split: targets (C, n, 2), the class codes of the two parts
    (each (C, m), see :func:`_class_codes`) and ``real`` (C,), false for padding jobs."""

    targets: jax.Array
    codes: tuple
    real: jax.Array


class SweepStatic(NamedTuple):
    """The compile-time sizes and switches of the sweep's program."""

    k_max: int
    localised: bool
    uniform: bool
    group_counts: tuple
    mesh: Any = None


@partial(jax.jit, static_argnames=("static",), donate_argnames=("accumulator",))
def _sweep_chunk(accumulator: tuple, shared: SweepShared, jobs: SweepJobs, static: SweepStatic):
    """Add the histograms of a chunk of one split's jobs to ``accumulator[.][device, split]``:
    the chunk's jobs are split over ``static.mesh`` and each device adds its share to its own
    row (no collective per chunk; the rows are summed once, at the end)."""

    def local(shared: SweepShared, per_device: tuple) -> tuple:
        own, jobs = per_device  # own: this device's rows (1, I, ...) of each part
        histograms = _chunk_histograms(shared, jobs, static)
        return tuple(acc.at[0, shared.split].add(h) for acc, h in zip(own, histograms, strict=True))

    return over_jobs(local, static.mesh)(shared, (accumulator, jobs))


def _chunk_histograms(shared: SweepShared, jobs: SweepJobs, static: SweepStatic) -> tuple:
    """Per part (total, partial): the (k, corrector, group, class, bin) histogram of a chunk."""
    history, neighbours, grid = shared.history, shared.neighbours, shared.grid

    def one(targets):
        found = search(
            targets,
            shared.train_masks[shared.split],
            history,
            neighbours,
            static.k_max,
            static.localised,
        )
        return robot_view(found, neighbours)  # each (n, M, k_max)

    hits, valid = over_configurations(one, jobs.targets)
    weights = shared.weights[shared.split]
    parts = zip(
        shared.robots, (grid.alpha, grid.beta), jobs.codes, static.group_counts, strict=True
    )
    if native.available() and native.only_cpus():
        w = jnp.broadcast_to(weights, (len(jobs.targets), weights.shape[0]))
        return tuple(
            native.sweep_grid(
                hits,
                valid,
                w,
                correctors,
                grid.q,
                grid.k,
                robots,
                neighbours.eta,
                neighbours.mask,
                code,
                jobs.real,
                groups * 2,
            ).reshape(len(grid.k), len(correctors), groups, 2, len(grid.q) + 1)
            for robots, correctors, code, groups in parts
        )
    counts = RobotCounts(hits, valid, weights, neighbours)
    return tuple(
        _histogram(
            _grid_bins(counts, robots, correctors, grid, static.uniform),
            code,
            jobs.real,
            len(correctors),
            groups,
            len(grid.q),
        )
        for robots, correctors, code, groups in parts
    )


class RobotCounts(NamedTuple):
    """Robot-view cumulative counts of a chunk, (C, n, M, k_max) each, with what turns them
    into Gamma: the split's weights (n,) and the neighbourhoods."""

    hits: jax.Array
    valid: jax.Array
    weights: jax.Array
    neighbours: NeighbourArrays


def _grid_bins(counts: RobotCounts, robots, correctors, grid: Grid, uniform: bool) -> jax.Array:
    """q bins (C, K, A, m) of one part of the robots at every (k, corrector) (XLA: any
    platform)."""
    neighbours = counts.neighbours
    w, mask, eta = counts.weights[robots], neighbours.mask[robots], neighbours.eta[robots]

    def per_job(hits, valid):
        h, v = (
            jnp.moveaxis(jnp.take(c[robots], grid.k - 1, axis=-1), -1, 0).astype(w.dtype)
            for c in (hits, valid)
        )  # (K, robots, M), converted once

        def bins_at(corrector):  # one corrector at a time: (K, robots, M) stays in cache
            gamma = robot_probability(h, v, w * corrector, mask, eta)
            return threshold_bins(gamma, grid.q, uniform)

        return jnp.moveaxis(jax.lax.map(bins_at, correctors), 0, 1)  # (K, A, robots)

    return jax.vmap(per_job)(counts.hits, counts.valid)


def _class_codes(truth, counted, robots, group_of_robot):
    """group * 2 + (0 converged | 1 not), -1 where not counted; (J, m)."""
    code = group_of_robot[None, :] * 2 + (~truth[:, robots]).astype(np.int32)
    return np.where(counted[:, robots], code, -1).astype(np.int32)


def _accumulator(grid: Grid, groups: Groups, iterations: int, mesh: Mesh | None) -> tuple:
    """Zero histograms (D, I, K, C, G, 2, Q+1) of the two parts, a row on each of the mesh's D
    devices; refused where their segment indices would overflow 32 bits."""
    g_total, g_partial = groups.total_onehot.shape[1], groups.partial_onehot.shape[1]
    n_k, n_q = len(grid.k), len(grid.q)
    cells = iterations * n_k * max(len(grid.alpha), len(grid.beta)) * 2 * (n_q + 1)
    if cells * max(g_total, g_partial) >= 2**31:
        raise GridTooLarge(
            f"the grid is too large for one pass ({cells} histogram cells per group, over 2^31): "
            "split it, e.g. into ranges of q"
        )
    shapes = ((len(grid.alpha), g_total), (len(grid.beta), g_partial))
    sharding = None if mesh is None else NamedSharding(mesh, PartitionSpec(JOBS))
    return tuple(
        jax.device_put(
            np.zeros((device_count(mesh), iterations, n_k, c, g, 2, n_q + 1), np.int32), sharding
        )
        for c, g in shapes
    )


def sweep_counts(
    history: History,
    neighbours: NeighbourArrays,
    groups: Groups,
    data,
    splits: Splits,
    grid: Grid,
    options: SearchOptions = DEFAULT_SEARCH,
    on_chunk: Callable[[int, int], None] | None = None,
) -> SweepCounts:
    """Confusion counts of every grid point and iteration of the labelled configurations
    ``data`` (``targets``, ``converged``, ``assigned``), one search per test configuration.

    Per job, every robot's Gamma at every (k, corrector) is placed in its q bin
    (:func:`threshold_bins`) and histogrammed by (iteration, k, corrector, group, class, bin);
    TP(q_i) and FP(q_i) are then suffix sums over the bins above i.
    """
    dtype = history.x.dtype
    test_rows = np.asarray(splits.test_rows)
    iterations, test_size = test_rows.shape
    flat_rows = test_rows.reshape(-1)
    truth, counted = data.converged[flat_rows], data.assigned[flat_rows]
    codes = tuple(
        _class_codes(truth, counted, robots, onehot.argmax(axis=1))
        for robots, onehot in _parts(groups)
    )
    mesh = job_mesh(options.devices)
    accumulator = _accumulator(grid, groups, iterations, mesh)
    weights = jax.vmap(lambda mask: training_weights(history, mask, dtype))(splits.train_mask)
    device_grid = Grid(
        jnp.asarray(grid.k, jnp.int32), *(jnp.asarray(values, dtype) for values in grid[1:4])
    )
    robots = tuple(jnp.asarray(robots, jnp.int32) for robots, _ in _parts(groups))
    shared = replicate(
        SweepShared(history, neighbours, splits.train_mask, weights, device_grid, robots, 0), mesh
    )
    static = SweepStatic(
        int(np.max(grid.k)),
        options.localised,
        is_uniform(np.asarray(device_grid.q)),
        tuple(onehot.shape[1] for _, onehot in _parts(groups)),
        mesh,
    )
    chunk = round_to_devices(min(options.chunk, test_size), mesh)
    done = 0
    for split in range(iterations):  # chunks never straddle two splits
        at_split = shared._replace(split=replicate(jnp.asarray(split, jnp.int32), mesh))
        for start in range(0, test_size, chunk):
            slot = np.arange(start, start + chunk)
            take = split * test_size + np.minimum(slot, test_size - 1)
            jobs = SweepJobs(  # device_put: no conversion program per array
                jax.device_put(np.asarray(data.targets[flat_rows[take]], dtype)),
                tuple(jax.device_put(c[take]) for c in codes),
                jax.device_put(slot < test_size),
            )
            accumulator = _sweep_chunk(accumulator, at_split, jobs, static)
            done += min(chunk, test_size - start)
            if on_chunk is not None:
                on_chunk(done, len(flat_rows))
    return _counts_from_histograms(accumulator, groups, data, test_rows)


def prepared_sweep_counts(prepared, groups: Groups, splits: Splits, grid: Grid, options, on_chunk):
    """:func:`sweep_counts` on a prepared history (``experiments.knn.prepare``)."""
    return sweep_counts(
        prepared.history,
        prepared.neighbours,
        groups,
        prepared.swarm,
        splits,
        grid,
        options,
        on_chunk,
    )


def _parts(groups: Groups) -> tuple:
    """(robots, one-hot of their groups) of the total part, then of the partial part."""
    return (
        (groups.total_robots, groups.total_onehot),
        (groups.partial_robots, groups.partial_onehot),
    )


def _counts_from_histograms(accumulator: tuple, groups: Groups, data, test_rows) -> SweepCounts:
    """TP and FP as suffix sums of the histograms; each group's positives and negatives."""

    def above(histogram: np.ndarray, cls: int) -> np.ndarray:
        """(I, K, C, G, 2, Q+1) → (I, K, C, Q, G): counts with bin > i, for each q_i."""
        per_bin = histogram[..., cls, :].astype(np.int64)
        suffix = np.cumsum(per_bin[..., ::-1], axis=-1)[..., ::-1]  # sum over bins >= b
        return np.moveaxis(suffix[..., 1:], -1, -2)

    hist_total, hist_partial = (np.asarray(a).sum(axis=0) for a in accumulator)  # over devices
    test_truth = data.converged[test_rows] & data.assigned[test_rows]  # (I, S, n)
    negative = ~data.converged[test_rows] & data.assigned[test_rows]

    def per_group(mask: np.ndarray, robots: np.ndarray, onehot: np.ndarray) -> np.ndarray:
        return (mask[:, :, robots].sum(axis=1) @ onehot).astype(np.int64)

    (total, total_onehot), (partial_, partial_onehot) = _parts(groups)
    return SweepCounts(
        tp_total=above(hist_total, 0),
        fp_total=above(hist_total, 1),
        tp_partial=above(hist_partial, 0),
        fp_partial=above(hist_partial, 1),
        positives_total=per_group(test_truth, total, total_onehot),
        negatives_total=per_group(negative, total, total_onehot),
        positives_partial=per_group(test_truth, partial_, partial_onehot),
        negatives_partial=per_group(negative, partial_, partial_onehot),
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
    tp = counts.tp_total[:, k, a, q].sum(-1) + counts.tp_partial[:, k, b, q].sum(-1)
    fp = counts.fp_total[:, k, a, q].sum(-1) + counts.fp_partial[:, k, b, q].sum(-1)
    positives = counts.positives_total.sum(-1) + counts.positives_partial.sum(-1)
    negatives = counts.negatives_total.sum(-1) + counts.negatives_partial.sum(-1)
    return {"tp": tp, "fp": fp, "tn": negatives - fp, "fn": positives - tp}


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
    return {
        str(c): int(onehot[:, g].sum())
        for counts_of, onehot in (
            (groups.total_counts, groups.total_onehot),
            (groups.partial_counts, groups.partial_onehot),
        )
        for g, c in enumerate(counts_of)
    }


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
    on_chunk: Callable[[int, int], None] | None = None,
    on_baseline: Callable[[int, int], None] | None = None,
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
    counts = prepared_sweep_counts(prepared, groups, splits, grid, options, on_chunk)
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
        prepared.swarm, nb.neighbour_count, splits, baselines, unlocalised, on_baseline
    )
    auc = {label: roc_auc(fpr, tpr) for label, (fpr, tpr, _) in roc.items()}
    return SweepResult(summary, roc, auc, found, seconds)


def check_grid(grid: Grid, n_train: int) -> None:
    """Every k in 1 .. the training rows, correctors finite and > 0, q in [0, 1]."""
    k = np.asarray(grid.k)
    if k.size == 0 or k.min() < 1:
        raise ExperimentError("grid.k", k, "every k must be >= 1")
    for name in ("alpha", "beta"):
        values = np.asarray(getattr(grid, name), float)
        if values.size == 0 or not np.all(np.isfinite(values) & (values > 0)):
            raise ExperimentError(f"grid.{name}", values, "every value must be a finite number > 0")
    q = np.asarray(grid.q, float)
    if q.size == 0 or not np.all((q >= 0) & (q <= 1)):
        raise ExperimentError("grid.q", q, "every value must lie in [0, 1]")
    if k.max() > n_train:
        raise ExperimentError(
            "grid.k",
            k,
            f"k = {k.max()} is larger than the training set "
            f"({n_train} configurations after the test set)",
        )


def grid_from_ranges(k: str, alpha: str, beta: str | None, q: str, paired: bool = False) -> Grid:
    """A grid from ranges ``a:b[:step]`` (:func:`parse_range`); ``paired`` sweeps beta = alpha
    (``beta`` None). A range that does not parse is refused naming its axis."""

    def axis(name: str, text: str, integer: bool = False) -> np.ndarray:
        try:
            return np.array(parse_range(text, integer=integer))
        except ValueError as error:
            raise ExperimentError(f"grid.{name}", text, str(error)) from None

    if paired and beta is not None:
        raise ExperimentError("grid.beta", beta, "a paired grid sweeps beta with alpha")
    alphas = axis("alpha", alpha)
    betas = alphas if paired else axis("beta", beta or "1")
    return Grid(axis("k", k, integer=True), alphas, betas, axis("q", q), paired=paired)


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
        max(groups.total_onehot.shape[1], groups.partial_onehot.shape[1]),
        points if detail.records else 0,
    )
    check_memory(
        f"over the grid {'x'.join(map(str, grid.shape))}, the sweep",
        estimate,
        {"iterations": iterations, "test_size": test_size},
    )
