"""The search equals a plain ``lax.top_k`` over the full distances exactly (rows, hits, valid),
on random and heavily tied data, with the training axis in one piece or in merged chunks."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxknn import kernels
from jaxknn import search as search_module
from jaxknn.layout import neighbourhoods
from jaxknn.search import (
    SearchResult,
    history_from_arrays,
    neighbour_arrays,
    neighbourhood_distances,
    robot_distances,
    search,
)
from tests.helpers import PITCH, history, layout


def plain_search(test_targets, train_mask, hist, neighbours, k_max, localised=True):
    """The obvious search: full (n, N) distances, one lax.top_k, cumsum of labels."""
    distances = robot_distances(test_targets, hist)
    if localised:
        delta = neighbourhood_distances(distances, neighbours)
    else:
        delta = jnp.sum(distances, axis=0, keepdims=True)
    delta = jnp.where(train_mask[None, :], delta, jnp.inf)
    _, rows = jax.lax.top_k(-delta, k_max)
    rows = jnp.broadcast_to(rows, (test_targets.shape[0], k_max))
    members = neighbours.index[:, :, None]
    assigned = hist.assigned[members, rows[:, None, :]]
    converged = hist.converged[members, rows[:, None, :]] & assigned
    return SearchResult(
        rows, jnp.cumsum(converged, -1, dtype=jnp.int32), jnp.cumsum(assigned, -1, dtype=jnp.int32)
    )


def _case(kind, n, n_configs, tied, seed, dtype):
    rng = np.random.default_rng(seed)
    centers = layout(kind, n, rng)
    targets, converged, assigned = history(centers, n_configs, rng, duplicates=n_configs // 5)
    if tied:  # integer-valued targets: many exactly equal distances
        targets = np.round(targets / 4.0) * 4.0
    hist = history_from_arrays(targets, converged, assigned, dtype=dtype)
    nb = neighbour_arrays(neighbourhoods(centers, PITCH))
    tests = targets[rng.integers(0, n_configs, size=4)].copy()
    masks = rng.random((4, n_configs)) > 0.2
    masks[0] = True
    masks[1, : n_configs // 2] = False  # a long masked run
    return hist, nb, jnp.asarray(tests, dtype), jnp.asarray(masks)


def _assert_same(a: SearchResult, b: SearchResult):
    for name, x, y in zip(SearchResult._fields, a, b, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=name)


CASES = [
    # kind, n, N, tied, localised, dtype
    ("lattice", 19, 400, False, True, jnp.float32),
    ("holes", 30, 333, True, True, jnp.float32),
    ("jittered", 24, 257, True, True, jnp.float64),
    ("loners", 16, 300, True, False, jnp.float32),
]


@pytest.mark.parametrize("kind,n,n_configs,tied,localised,dtype", CASES)
@pytest.mark.parametrize("path", ["native", "xla", "xla-chunked"])
def test_search_equals_plain_top_k(kind, n, n_configs, tied, localised, dtype, path, monkeypatch):
    hist, nb, tests, masks = _case(kind, n, n_configs, tied, n + n_configs, dtype)
    if path == "native" and not kernels.available():
        pytest.skip("the fused CPU kernel could not be built here")
    if path != "native":
        monkeypatch.setattr(kernels, "available", lambda: False)
    if path == "xla-chunked":  # training chunks of max(elements // n, 4 k) rows, merged exactly
        monkeypatch.setattr(search_module, "_CHUNK_ELEMENTS", 37 * n)
    min_train = int(np.asarray(masks).sum(axis=1).min())
    for k in (1, 13, min_train, min_train + 3):  # beyond the training rows: masked rows, in order
        fast = jax.jit(jax.vmap(lambda t, m, k=k: search(t, m, hist, nb, k, localised)))
        slow = jax.jit(jax.vmap(lambda t, m, k=k: plain_search(t, m, hist, nb, k, localised)))
        _assert_same(fast(tests, masks), slow(tests, masks))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_two_stage_selection_is_top_k(dtype, monkeypatch):
    """The accelerators' bounded two-stage selection (forced here on the CPU) gives exactly
    lax.top_k's columns on random, tied, +inf and NaN rows, in any block layout."""
    from jaxknn import search

    monkeypatch.setattr(search.jax, "default_backend", lambda: "gpu")
    rng = np.random.default_rng(11)
    select = jax.jit(search.smallest_rows, static_argnums=1)
    shapes = [(3, 700, 5), (2, 333, 3), (1, 900, 20), (4, 257, 2)]  # n / 16 blocks > 2 k
    for trial in range(16):
        rows, n, k = shapes[trial % 4]
        kind = trial // 4
        delta = rng.integers(0, 4, (rows, n)).astype(dtype) if kind == 1 else rng.random((rows, n))
        if kind >= 2:
            delta[rng.random((rows, n)) < 0.3] = np.inf
            delta[rng.random((rows, n)) < (0.2 if kind == 2 else 0.9)] = np.nan
        delta = jnp.asarray(delta.astype(dtype))
        expected = np.asarray(jax.lax.top_k(-delta, k)[1])
        np.testing.assert_array_equal(np.asarray(select(delta, k)), expected)
