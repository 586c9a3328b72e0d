"""The one expensive step: per-neighbourhood distances and top-k over the training set.

For a test configuration T and every training configuration i (algorithm.md §3-4)

    Delta_p(T, i) = sum_{j in nu(p)} || T[j] - P[i, j] ||_2,

and the k_max rows with the smallest Delta_p, ties to the lower row index (``lax.top_k`` keeps the
lower index first among equal values). A split is a boolean mask over all N rows, so shapes stay
static under ``vmap``. The search then gathers the labels of those rows for every member of the
neighbourhood and keeps *cumulative* counts, so any k <= k_max, alpha, beta and q is arithmetic on
them (see :mod:`jaxknn.predict`). Nothing here knows alpha, beta or q.

Training arrays are robot-major, ``(n, N)``: a neighbourhood's gather is a contiguous row read.
On a CPU the rows come from the fused kernel of :mod:`jaxknn.kernels` (one pass over the history,
nothing (n, N)-sized written); elsewhere, or without a C++ compiler, from the same computation
as XLA array operations (:func:`xla_nearest_rows`). Both give the same rows.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxknn import kernels
from jaxknn.layout import Neighbourhoods


class History(NamedTuple):
    """Robot-major training history: ``x``, ``y`` (n, N) target coordinates in mm; ``converged``
    and ``assigned`` (n, N) bool. Rows used for training are chosen by a mask, not by slicing."""

    x: jax.Array
    y: jax.Array
    converged: jax.Array
    assigned: jax.Array


class NeighbourArrays(NamedTuple):
    """The device-side part of :class:`jaxknn.layout.Neighbourhoods` (see there)."""

    index: jax.Array  # (n, M) int32
    mask: jax.Array  # (n, M) bool
    reverse_slot: jax.Array  # (n, M) int32
    eta: jax.Array  # (n,) int32
    total: jax.Array  # (n,) bool


class SearchResult(NamedTuple):
    """Top-k rows and cumulative label counts of one test configuration.

    rows[p, r]: the (r+1)-th closest training row under Delta_p.
    hits[p, m, r]: among rows[p, :r+1], how many have member m of nu(p) assigned and converged.
    valid[p, m, r]: among rows[p, :r+1], how many have member m assigned (r+1 when all are).
    """

    rows: jax.Array
    hits: jax.Array
    valid: jax.Array


def history_from_arrays(
    targets: np.ndarray, converged: np.ndarray, assigned: np.ndarray, dtype=jnp.float32
) -> History:
    """Configuration-major NumPy arrays ``(N, n, 2)``, ``(N, n)`` to a robot-major History
    (converted on the host: no device program to compile)."""
    return robot_major_history(targets[..., 0].T, targets[..., 1].T, converged.T, assigned.T, dtype)


def robot_major_history(x, y, converged, assigned, dtype=jnp.float32) -> History:
    """Robot-major host arrays ``(n, N)`` (a cached history's, memory-mapped ones too) to a
    History on the device: copied once, in ``dtype`` (``device_put``: no conversion program)."""
    dtype = np.dtype(dtype)
    return History(
        x=jax.device_put(np.ascontiguousarray(x, dtype=dtype)),
        y=jax.device_put(np.ascontiguousarray(y, dtype=dtype)),
        converged=jax.device_put(np.ascontiguousarray(converged, dtype=bool)),
        assigned=jax.device_put(np.ascontiguousarray(assigned, dtype=bool)),
    )


def neighbour_arrays(neighbourhoods: Neighbourhoods) -> NeighbourArrays:
    """Move the neighbourhood arrays of a layout to the device."""
    return NeighbourArrays(
        index=jax.device_put(np.asarray(neighbourhoods.index, np.int32)),
        mask=jax.device_put(np.asarray(neighbourhoods.mask, bool)),
        reverse_slot=jax.device_put(np.asarray(neighbourhoods.reverse_slot, np.int32)),
        eta=jax.device_put(np.asarray(neighbourhoods.eta, np.int32)),
        total=jax.device_put(np.asarray(neighbourhoods.total, bool)),
    )


def robot_distances(test_targets: jax.Array, history: History) -> jax.Array:
    """d[j, i] = || T[j] - P[i, j] ||_2 for a test configuration ``(n, 2)``: shape ``(n, N)``."""
    dx = history.x - test_targets[:, 0:1].astype(history.x.dtype)
    dy = history.y - test_targets[:, 1:2].astype(history.y.dtype)
    return jnp.sqrt(dx * dx + dy * dy)


def neighbourhood_distances(distances: jax.Array, neighbours: NeighbourArrays) -> jax.Array:
    """Delta_p(T, i) = sum_{j in nu(p)} d[j, i], ``(n, N)``; members summed in slot order."""
    total = distances
    for slot in range(1, neighbours.index.shape[1]):
        member = distances[neighbours.index[:, slot]]
        total = total + jnp.where(neighbours.mask[:, slot, None], member, 0.0)
    return total


# Exact selection. Working sizes (static): a training chunk holds at most this many (row, column)
# distances per test configuration, so memory stays bounded as N grows (N = 100k runs in chunks).
_CHUNK_ELEMENTS = 8_000_000


_BLOCK = 16  # training rows per block of the first selection stage


def _block_best(blocks: jax.Array) -> jax.Array:
    """Each block's first entry in ``lax.top_k(-x)``'s order (R, B, L) -> (R, B): its smallest
    non-NaN value, NaN where all are NaN (top_k ranks NaN after +inf)."""
    nan = jnp.isnan(blocks)
    best = jnp.min(jnp.where(nan, jnp.inf, blocks), axis=-1)
    return jnp.where(jnp.all(nan, axis=-1), jnp.nan, best)


def smallest_rows(delta: jax.Array, k: int) -> jax.Array:
    """Column indices of the ``k`` smallest entries of each row of ``delta`` (R, N), ascending,
    ties to the lower column, NaN after +inf: exactly ``lax.top_k(-delta, k)[1]``, by a bounded
    two-stage selection.

    Stage 1 splits the columns into blocks of ``_BLOCK`` and keeps the k blocks whose best
    entry ranks first (ties to the lower block). Every one of the k smallest entries lies in
    them: an entry e of another block b ranks after best(b), which ranks after each kept
    block's best (or ties it, the kept block being the lower one, so its best ranks before e);
    k entries rank before e.
    Stage 2 is ``top_k`` over the kept blocks' k * _BLOCK entries in column order. Work and
    memory beyond the distances: R * (N / _BLOCK + k * _BLOCK), not R * N log k. On a CPU
    backend one ``top_k`` is used instead (faster there: bench/RESULTS.md); the same rows."""
    rows, n = delta.shape
    n_blocks = -(-n // _BLOCK)
    if n_blocks <= 2 * k or jax.default_backend() == "cpu":  # XLA's CPU TopK is faster there
        return jax.lax.top_k(-delta, k)[1]
    pad = n_blocks * _BLOCK - n  # NaN padding ranks after every real entry, NaN included
    padded = jnp.pad(delta, ((0, 0), (0, pad)), constant_values=jnp.nan)
    blocks = padded.reshape(rows, n_blocks, _BLOCK)
    minima = _block_best(blocks)
    kept = jnp.sort(jax.lax.top_k(-minima, k)[1], axis=-1)  # (R, k) blocks, in column order
    values = jnp.take_along_axis(blocks, kept[..., None], axis=1).reshape(rows, k * _BLOCK)
    columns = (kept[..., None] * _BLOCK + jnp.arange(_BLOCK)).reshape(rows, k * _BLOCK)
    best = jax.lax.top_k(-values, k)[1]
    return jnp.take_along_axis(columns, best, axis=-1)


def _merge_smallest(
    values: jax.Array, rows: jax.Array, new_values: jax.Array, new_rows: jax.Array, k: int
) -> tuple[jax.Array, jax.Array]:
    """Exact k smallest of two partial results whose rows are all lower in the first one.

    Both are sorted by (value, row); concatenated, equal values stand in row order, so
    ``top_k`` (ties to the lower position) keeps the lower row, as over the full row."""
    both = jnp.concatenate([values, new_values], axis=-1)
    keep = jax.lax.top_k(-both, k)[1]
    merged_rows = jnp.take_along_axis(jnp.concatenate([rows, new_rows], axis=-1), keep, axis=-1)
    return jnp.take_along_axis(both, keep, axis=-1), merged_rows


def masked_distances(
    test_targets: jax.Array,
    train_mask: jax.Array,
    history: History,
    neighbours: NeighbourArrays,
    localised: bool,
) -> jax.Array:
    """Delta_p(T, i) over all N rows, ``(n, N)`` (``(1, N)`` for the global Delta), +inf on the
    rows outside ``train_mask``: what every top-k here (and the sharded one) selects from."""
    distances = robot_distances(test_targets, history)
    if localised:
        delta = neighbourhood_distances(distances, neighbours)
    else:
        delta = jnp.sum(distances, axis=0, keepdims=True)
    return jnp.where(train_mask[None, :], delta, jnp.inf)


def _chunked_rows(
    test_targets: jax.Array,
    train_mask: jax.Array,
    history: History,
    neighbours: NeighbourArrays,
    k_max: int,
    localised: bool,
    chunk: int,
) -> jax.Array:
    """Top-k rows over the training axis in chunks of ``chunk`` rows, merged exactly."""
    n_configs = history.x.shape[1]
    n_chunks = -(-n_configs // chunk)
    pad = n_chunks * chunk - n_configs

    def padded(a, value):
        return jnp.pad(a, ((0, 0), (0, pad)), constant_values=value).reshape(
            a.shape[0], n_chunks, chunk
        )

    xs = jnp.moveaxis(padded(history.x, jnp.inf), 1, 0)
    ys = jnp.moveaxis(padded(history.y, jnp.inf), 1, 0)
    masks = padded(train_mask[None, :], False)[0]
    part = history._replace(assigned=None, converged=None)
    rows_out = 1 if not localised else history.x.shape[0]
    init = (
        jnp.full((rows_out, k_max), jnp.inf, history.x.dtype),
        jnp.full((rows_out, k_max), n_chunks * chunk, jnp.int32),
    )

    def step(carry, item):
        x, y, mask, start = item
        delta = masked_distances(test_targets, mask, part._replace(x=x, y=y), neighbours, localised)
        local = smallest_rows(delta, min(k_max, chunk))
        values = jnp.take_along_axis(delta, local, axis=-1)
        if local.shape[-1] < k_max:
            fill = k_max - local.shape[-1]
            values = jnp.pad(values, ((0, 0), (0, fill)), constant_values=jnp.inf)
            local = jnp.pad(local, ((0, 0), (0, fill)), constant_values=chunk)
        return _merge_smallest(*carry, values, local.astype(jnp.int32) + start, k_max), None

    starts = jnp.arange(n_chunks, dtype=jnp.int32) * chunk
    (_, rows), _ = jax.lax.scan(step, init, (xs, ys, masks, starts))
    return rows


def xla_nearest_rows(
    test_targets: jax.Array,
    train_mask: jax.Array,
    history: History,
    neighbours: NeighbourArrays,
    k_max: int,
    localised: bool = True,
) -> jax.Array:
    """The top-``k_max`` rows as XLA array operations (any platform): ``(n, k_max)``, or
    ``(1, k_max)`` for the global Delta; the training axis in chunks when N is large."""
    n, n_configs = history.x.shape
    chunk = max(_CHUNK_ELEMENTS // n, 4 * k_max)
    if n_configs > chunk:
        return _chunked_rows(test_targets, train_mask, history, neighbours, k_max, localised, chunk)
    delta = masked_distances(test_targets, train_mask, history, neighbours, localised)
    return smallest_rows(delta, k_max)


def nearest_rows(
    test_targets: jax.Array,
    train_mask: jax.Array,
    history: History,
    neighbours: NeighbourArrays,
    k_max: int,
    localised: bool = True,
) -> jax.Array:
    """The top-``k_max`` rows of every neighbourhood: on a CPU by the fused kernel of
    :mod:`jaxknn.kernels` when it is available, else (and on accelerators) by
    :func:`xla_nearest_rows`. Both give the same rows. Where every device is a CPU the kernel
    is called directly; otherwise the choice is left to the platform the program runs on."""
    xla = partial(
        xla_nearest_rows, history=history, neighbours=neighbours, k_max=k_max, localised=localised
    )
    if not (localised and kernels.available()):
        return xla(test_targets, train_mask)

    def fused(test_targets: jax.Array, train_mask: jax.Array) -> jax.Array:
        return kernels.nearest_rows(
            test_targets, train_mask, history.x, history.y, neighbours.index, neighbours.mask, k_max
        )

    if kernels.only_cpus():  # nothing to choose: one branch to trace and compile, not two
        return fused(test_targets, train_mask)
    return jax.lax.platform_dependent(test_targets, train_mask, cpu=fused, default=xla)


def over_configurations(function, *arrays):
    """``vmap(function)(*arrays)`` over the leading axis, except on the XLA path of a CPU, where
    one configuration at a time (``lax.map``) keeps each (n, N) Delta small (a paper-scale
    cross-validation runs faster so than as a batch there: bench/RESULTS.md). The same values
    either way."""
    if kernels.available() or jax.default_backend() != "cpu":
        return jax.vmap(function)(*arrays)
    return jax.lax.map(lambda item: function(*item), arrays)


def _cumulative(flags: jax.Array) -> jax.Array:
    """Inclusive running count along the last axis, as int32 (a small matmul for short rows)."""
    k = flags.shape[-1]
    if k > 256:
        return jnp.cumsum(flags, axis=-1, dtype=jnp.int32)
    upper = jnp.triu(jnp.ones((k, k), jnp.float32))
    counts = jnp.matmul(flags.astype(jnp.float32), upper, precision=jax.lax.Precision.HIGHEST)
    return jnp.round(counts).astype(jnp.int32)


def search(
    test_targets: jax.Array,
    train_mask: jax.Array,
    history: History,
    neighbours: NeighbourArrays,
    k_max: int,
    localised: bool = True,
) -> SearchResult:
    """Top-``k_max`` training rows per neighbourhood and cumulative label counts.

    ``test_targets`` (n, 2); ``train_mask`` (N,) bool selects the training rows. With
    ``localised=False`` the paper's global Delta(T, i) = sum_j d[j, i] is used for every
    neighbourhood. Requires ``k_max <= train_mask.sum()`` (checked at the edge, not here).

    The rows are exactly those of ``lax.top_k(-Delta, k_max)`` over the full (n, N) distances
    (see :func:`nearest_rows`); neither path holds more than a bounded part of the (n, N)
    distances at once, so memory does not grow with n * N.
    """
    n = history.x.shape[0]
    rows = nearest_rows(test_targets, train_mask, history, neighbours, k_max, localised)
    rows = jnp.broadcast_to(rows, (n, k_max))
    members = neighbours.index[:, :, None]
    assigned = history.assigned[members, rows[:, None, :]]
    converged = history.converged[members, rows[:, None, :]] & assigned
    return SearchResult(rows=rows, hits=_cumulative(converged), valid=_cumulative(assigned))
