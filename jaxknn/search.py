"""The one expensive step: per-neighbourhood distances and top-k over the training set.

For a test configuration T and every training configuration i (algorithm.md §3-4)

    Delta_p(T, i) = sum_{j in nu(p)} || T[j] - P[i, j] ||_2,

and the k_max rows with the smallest Delta_p, ties to the lower row index (``lax.top_k`` keeps the
lower index first among equal values). A split is a boolean mask over all N rows, so shapes stay
static under ``vmap``. The search then gathers the labels of those rows for every member of the
neighbourhood and keeps *cumulative* counts, so any k <= k_max, alpha, beta and q is arithmetic on
them (see :mod:`jaxknn.predict`). Nothing here knows alpha, beta or q.

Training arrays are robot-major, ``(n, N)``: a neighbourhood's gather is a contiguous row read.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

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
    """Configuration-major NumPy arrays ``(N, n, 2)``, ``(N, n)`` to a robot-major History."""
    return History(
        x=jnp.asarray(np.ascontiguousarray(targets[..., 0].T), dtype=dtype),
        y=jnp.asarray(np.ascontiguousarray(targets[..., 1].T), dtype=dtype),
        converged=jnp.asarray(np.ascontiguousarray(converged.T), dtype=bool),
        assigned=jnp.asarray(np.ascontiguousarray(assigned.T), dtype=bool),
    )


def neighbour_arrays(neighbourhoods: Neighbourhoods) -> NeighbourArrays:
    """Move the neighbourhood arrays of a layout to the device."""
    return NeighbourArrays(
        index=jnp.asarray(neighbourhoods.index, jnp.int32),
        mask=jnp.asarray(neighbourhoods.mask),
        reverse_slot=jnp.asarray(neighbourhoods.reverse_slot, jnp.int32),
        eta=jnp.asarray(neighbourhoods.eta, jnp.int32),
        total=jnp.asarray(neighbourhoods.total),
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
    """
    distances = robot_distances(test_targets, history)
    if localised:
        delta = neighbourhood_distances(distances, neighbours)
    else:
        delta = jnp.sum(distances, axis=0, keepdims=True)
    delta = jnp.where(train_mask[None, :], delta, jnp.inf)
    _, rows = jax.lax.top_k(-delta, k_max)
    n = test_targets.shape[0]
    rows = jnp.broadcast_to(rows, (n, k_max))
    members = neighbours.index[:, :, None]
    assigned = history.assigned[members, rows[:, None, :]]
    converged = history.converged[members, rows[:, None, :]] & assigned
    return SearchResult(
        rows=rows,
        hits=jnp.cumsum(converged, axis=-1, dtype=jnp.int32),
        valid=jnp.cumsum(assigned, axis=-1, dtype=jnp.int32),
    )
