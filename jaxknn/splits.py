"""How a seed becomes the splits, and the fixed-size chunks every predictor runs in.

Iteration r draws ``jax.random.bits(jax.random.fold_in(jax.random.key(seed), r), (N,), uint32)``
and its test set is the ``test_size`` rows with the smallest of those 32-bit keys (a stable
sort, ties to the lower row index); the held-out split of tuning and the learned model's
validation split draw on streams of their own. Pure JAX and NumPy, no I/O: the learned layer and
the experiments both use it.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxknn.progress import Tick


class Splits(NamedTuple):
    """test_rows (I, S) int32 row indices; train_mask (I, N) bool, false on each test row."""

    test_rows: jax.Array
    train_mask: jax.Array


HOLDOUT_STREAM = 2**31 - 1  # fold_in index of the held-out split (tuning); CV uses 0, 1, ...


def holdout_rows(seed: int, n_configs: int, size: int, stream: int = HOLDOUT_STREAM) -> np.ndarray:
    """Held-out rows (ascending): the ``size`` rows with the smallest keys of
    ``jax.random.bits(fold_in(key(seed), stream), (N,), uint32)``; ``HOLDOUT_STREAM`` is
    ``jaxknn tune``'s."""
    key = jax.random.fold_in(jax.random.key(seed), stream)
    return np.sort(np.asarray(make_splits(key[None], n_configs, size).test_rows[0]))


def split_keys(seed: int, iterations: int) -> jax.Array:
    """One PRNG key per iteration: fold_in(key(seed), r)."""
    base = jax.random.key(seed)
    return jax.vmap(lambda r: jax.random.fold_in(base, r))(jnp.arange(iterations))


@partial(jax.jit, static_argnames=("n_configs", "test_size"))
def make_splits(keys: jax.Array, n_configs: int, test_size: int) -> Splits:
    """Uniform test sets of ``test_size`` rows without replacement, one per key (vmapped)."""

    def one(key: jax.Array) -> tuple[jax.Array, jax.Array]:
        bits = jax.random.bits(key, (n_configs,), jnp.uint32)
        test_rows = jnp.argsort(bits, stable=True)[:test_size].astype(jnp.int32)
        mask = jnp.ones(n_configs, bool).at[test_rows].set(False)
        return test_rows, mask

    test_rows, mask = jax.vmap(one)(keys)
    return Splits(test_rows, mask)


def run_in_chunks(
    chunk_fn: Callable[..., Any],
    per_job: tuple[np.ndarray, ...],
    chunk: int,
    on_chunk: Tick | None = None,
) -> Any:
    """Call ``chunk_fn`` on fixed-size chunks of the per-job arrays (the last chunk padded by
    repeating the last job, so one shape is compiled) and concatenate its outputs (a pytree of
    arrays with a leading job axis), dropping the padding."""
    n_jobs = len(per_job[0])
    outputs = []
    for start in range(0, n_jobs, chunk):
        stop = min(start + chunk, n_jobs)
        take = np.minimum(np.arange(start, start + chunk), n_jobs - 1)
        result = chunk_fn(*(array[take] for array in per_job))
        outputs.append(jax.tree_util.tree_map(lambda a, m=stop - start: np.asarray(a)[:m], result))
        if on_chunk is not None:
            on_chunk(stop, n_jobs)
    return jax.tree_util.tree_map(lambda *parts: np.concatenate(parts), *outputs)
