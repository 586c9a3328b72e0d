"""The histogram program: per job, the TP and FP counts of every grid point of both parts
(total and partial neighbourhoods), accumulated over the jobs in fixed-size chunks."""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxknn import kernels
from jaxknn.experiments.checks import (
    GridTooLarge,
)
from jaxknn.experiments.cv import Splits
from jaxknn.experiments.knn import DEFAULT_SEARCH, SearchOptions
from jaxknn.experiments.sweep.ranges import Grid
from jaxknn.parallel import JOBS, device_count, job_mesh, over_jobs, replicate, round_to_devices
from jaxknn.predict import robot_probability, robot_view, training_weights
from jaxknn.progress import Tick
from jaxknn.search import History, NeighbourArrays, over_configurations, search


class GroupPart(NamedTuple):
    """The robots of one part (total or partial neighbourhoods), grouped by neighbour count:
    their indices, their one-hot groups (m, G) float, and each group's neighbour count."""

    robots: np.ndarray
    onehot: np.ndarray
    counts: list[int]


class Groups(NamedTuple):
    """Robots split by neighbourhood status, each part by neighbour count."""

    total: GroupPart
    partial: GroupPart


def make_groups(neighbour_count: np.ndarray, total: np.ndarray) -> Groups:
    def part(robots: np.ndarray) -> GroupPart:
        counts = sorted(int(c) for c in np.unique(neighbour_count[robots]))
        onehot = (neighbour_count[robots][:, None] == np.array(counts)[None, :]).astype(np.float32)
        return GroupPart(robots, onehot.reshape(len(robots), len(counts)), counts)

    return Groups(part(np.flatnonzero(total)), part(np.flatnonzero(~total)))


class Part(NamedTuple):
    """One part's counts per iteration: TP and FP over its (k, corrector, q) grid for each of
    its groups, (I, K, C, Q, G), and each group's counted positives and negatives, (I, G)."""

    tp: np.ndarray
    fp: np.ndarray
    positives: np.ndarray
    negatives: np.ndarray


class SweepCounts(NamedTuple):
    """The two parts' counts (a pytree): ``total`` over the grid's alpha (C = A), ``partial``
    over its beta (C = B)."""

    total: Part
    partial: Part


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
    (The XLA path; on a CPU the kernel's :func:`jaxknn.kernels.sweep_grid` counts instead.)"""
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
    """The compile-time sizes and switches of the sweep's program, and its histogram back end
    (:func:`histogram_backend`)."""

    k_max: int
    localised: bool
    uniform: bool
    group_counts: tuple
    histogram: Callable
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
    counts = RobotCounts(hits, valid, shared.weights[shared.split], neighbours)
    parts = zip(
        shared.robots, (grid.alpha, grid.beta), jobs.codes, static.group_counts, strict=True
    )
    return tuple(
        static.histogram(counts, robots, correctors, grid, code, jobs.real, groups, static.uniform)
        for robots, correctors, code, groups in parts
    )


def histogram_backend() -> Callable:
    """The function that histograms one part of a chunk (``(k, corrector, group, class,
    bin)`` counts), chosen once per sweep as jax-md's ``space.free()`` returns its functions:
    the fused kernel's :func:`jaxknn.kernels.sweep_grid` where it is built and every device
    is a CPU, else the XLA program (:func:`_histogram` of :func:`_grid_bins`)."""
    return _kernel_histogram if kernels.available() and kernels.only_cpus() else _xla_histogram


def _kernel_histogram(counts, robots, correctors, grid, code, real, groups, uniform):
    """One part's histogram by the fused CPU kernel (``uniform`` is the XLA path's only)."""
    del uniform
    w = jnp.broadcast_to(counts.weights, (counts.hits.shape[0], counts.weights.shape[0]))
    neighbours = counts.neighbours
    flat = kernels.sweep_grid(counts.hits, counts.valid, w, correctors, grid.q, grid.k, robots,
                              neighbours.eta, neighbours.mask, code, real, groups * 2)  # fmt: skip
    return flat.reshape(len(grid.k), len(correctors), groups, 2, len(grid.q) + 1)


def _xla_histogram(counts, robots, correctors, grid, code, real, groups, uniform):
    """One part's histogram by XLA: each robot's q bin at every (k, corrector), counted."""
    bins = _grid_bins(counts, robots, correctors, grid, uniform)
    return _histogram(bins, code, real, len(correctors), groups, len(grid.q))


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
    g_total, g_partial = (part.onehot.shape[1] for part in groups)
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
    on_chunk: Tick | None = None,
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
        _class_codes(truth, counted, robots, onehot.argmax(axis=1)) for robots, onehot, _ in groups
    )
    mesh = job_mesh(options.devices)
    accumulator = _accumulator(grid, groups, iterations, mesh)
    weights = jax.vmap(lambda mask: training_weights(history, mask, dtype))(splits.train_mask)
    device_grid = Grid(
        jnp.asarray(grid.k, jnp.int32), *(jnp.asarray(values, dtype) for values in grid[1:4])
    )
    robots = tuple(jnp.asarray(part.robots, jnp.int32) for part in groups)
    shared = replicate(
        SweepShared(history, neighbours, splits.train_mask, weights, device_grid, robots, 0), mesh
    )
    static = SweepStatic(
        int(np.max(grid.k)),
        options.localised,
        is_uniform(np.asarray(device_grid.q)),
        tuple(part.onehot.shape[1] for part in groups),
        histogram_backend(),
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


def _counts_from_histograms(accumulator: tuple, groups: Groups, data, test_rows) -> SweepCounts:
    """TP and FP as suffix sums of the histograms; each group's positives and negatives."""

    def above(histogram: np.ndarray, cls: int) -> np.ndarray:
        """(I, K, C, G, 2, Q+1) → (I, K, C, Q, G): counts with bin > i, for each q_i."""
        per_bin = histogram[..., cls, :].astype(np.int64)
        suffix = np.cumsum(per_bin[..., ::-1], axis=-1)[..., ::-1]  # sum over bins >= b
        return np.moveaxis(suffix[..., 1:], -1, -2)

    histograms = (np.asarray(a).sum(axis=0) for a in accumulator)  # over devices
    test_truth = data.converged[test_rows] & data.assigned[test_rows]  # (I, S, n)
    negative = ~data.converged[test_rows] & data.assigned[test_rows]

    def per_group(mask: np.ndarray, part: GroupPart) -> np.ndarray:
        return (mask[:, :, part.robots].sum(axis=1) @ part.onehot).astype(np.int64)

    return SweepCounts(*(
        Part(above(histogram, 0), above(histogram, 1), per_group(test_truth, part),
             per_group(negative, part))
        for histogram, part in zip(histograms, groups, strict=True)
    ))  # fmt: skip
