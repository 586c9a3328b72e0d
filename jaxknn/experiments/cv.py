"""Monte Carlo cross-validation (algorithm.md §8) and the chunked search + predict driver.

How a seed becomes the splits (stable across versions, since it uses only JAX's threefry bits):
iteration r draws ``jax.random.bits(jax.random.fold_in(jax.random.key(seed), r), (N,), uint32)``
and its test set is the ``test_size`` rows with the smallest of those 32-bit keys (a stable
sort, ties to the lower row index), in that order; every other row is its training set, weights
included. Iterations are independent of each other and of ``iterations``: asking for 30
iterations gives the 15 of a 15-iteration run followed by 15 more.

The work is a list of (test configuration, training mask) jobs, run in fixed-size chunks by one
jitted program (the last chunk padded), so memory does not grow with the number of test
configurations and the progress bar ticks once per chunk.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxknn.parallel import device_count, job_mesh, over_jobs, replicate
from jaxknn.predict import Setting, probability, training_weights
from jaxknn.search import History, NeighbourArrays, over_configurations, search

DEFAULT_CHUNK = 8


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


@partial(jax.jit, static_argnames=("k_max", "localised", "mesh"))
def _gamma_chunk(
    history: History,
    neighbours: NeighbourArrays,
    train_masks: jax.Array,
    weights: jax.Array,
    setting: Setting,
    test_targets: jax.Array,
    job_split: jax.Array,
    k_max: int,
    localised: bool,
    mesh=None,
) -> jax.Array:
    """Gamma (C, n) for C jobs; job c tests ``test_targets[c]`` on split ``job_split[c]``."""

    def jobs(history, neighbours, train_masks, weights, setting, test_targets, job_split):
        def one(targets: jax.Array, split: jax.Array) -> jax.Array:
            result = search(targets, train_masks[split], history, neighbours, k_max, localised)
            return probability(
                result, weights[split], neighbours, setting.k, setting.alpha, setting.beta
            )

        return over_configurations(one, test_targets, job_split)

    run = over_jobs(jobs, mesh, n_shared=5, n_per_job=2)
    return run(history, neighbours, train_masks, weights, setting, test_targets, job_split)


def run_in_chunks(
    chunk_fn: Callable[..., Any],
    per_job: tuple[np.ndarray, ...],
    chunk: int,
    on_chunk: Callable[[int, int], None] | None = None,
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


def _device_setting(setting: Setting, dtype) -> Setting:
    return Setting(
        jnp.asarray(setting.k, jnp.int32),
        *(jnp.asarray(v, dtype) for v in (setting.alpha, setting.beta, setting.q)),
    )


def gamma_for_jobs(
    history: History,
    neighbours: NeighbourArrays,
    test_targets: np.ndarray,
    job_split: np.ndarray,
    train_masks: jax.Array,
    setting: Setting,
    k_max: int | None = None,
    localised: bool = True,
    chunk: int = DEFAULT_CHUNK,
    on_chunk: Callable[[int, int], None] | None = None,
    devices: int | None = None,
) -> np.ndarray:
    """Final probabilities Gamma (J, n) for J jobs, in fixed chunks of ``chunk`` jobs, each chunk
    split over ``devices`` local devices (default all; see :mod:`jaxknn.parallel`).

    ``test_targets`` (J, n, 2); ``job_split`` (J,) picks the row of ``train_masks`` (I, N) that
    is the job's training set; weights come from that same training set. ``setting.alpha`` and
    ``setting.beta`` may be per-robot arrays (n,) (a corrector per robot).
    """
    k_max = int(np.max(setting.k)) if k_max is None else k_max
    dtype = history.x.dtype
    mesh = job_mesh(devices)
    weights = jax.vmap(lambda mask: training_weights(history, mask, dtype))(train_masks)
    shared = replicate(
        (history, neighbours, train_masks, weights, _device_setting(setting, dtype)), mesh
    )

    def chunk_fn(targets: np.ndarray, split: np.ndarray) -> jax.Array:
        per_job = (jnp.asarray(targets, dtype), jnp.asarray(split, jnp.int32))
        return _gamma_chunk(*shared, *per_job, k_max=k_max, localised=localised, mesh=mesh)

    chunk = min(chunk, len(job_split))  # one plan configuration: no padding jobs to compute
    chunk = -(-chunk // device_count(mesh)) * device_count(mesh)
    return run_in_chunks(chunk_fn, (test_targets, job_split), chunk, on_chunk)


@partial(jax.jit, static_argnames=("k", "localised"))
def _counts_chunk(history, neighbours, test_targets, job_split, train_masks, k, localised):
    def one(targets: jax.Array, split: jax.Array) -> tuple[jax.Array, jax.Array]:
        result = search(targets, train_masks[split], history, neighbours, k, localised)
        return result.hits[..., k - 1], result.valid[..., k - 1]

    return over_configurations(one, test_targets, job_split)


def counts_for_jobs(
    history: History,
    neighbours: NeighbourArrays,
    test_targets: np.ndarray,
    job_split: np.ndarray,
    train_masks: jax.Array,
    k: int,
    localised: bool = True,
    chunk: int = DEFAULT_CHUNK,
    on_chunk: Callable[[int, int], None] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The label counts (c1, c1 + c0) at one k, each (J, n, M), for J jobs: everything the
    closed-form predict needs, so tuning can differentiate through it without searching again."""
    dtype = history.x.dtype

    def chunk_fn(targets: np.ndarray, split: np.ndarray):
        return _counts_chunk(
            history,
            neighbours,
            jnp.asarray(targets, dtype),
            jnp.asarray(split, jnp.int32),
            train_masks,
            k,
            localised,
        )

    return run_in_chunks(chunk_fn, (test_targets, job_split), chunk, on_chunk)


class CrossValidation(NamedTuple):
    """Per iteration r and test slot s: the row tested, Gamma, y, truth and whether counted."""

    test_rows: np.ndarray  # (I, S)
    gamma: np.ndarray  # (I, S, n)
    prediction: np.ndarray  # (I, S, n) bool
    truth: np.ndarray  # (I, S, n) bool
    counted: np.ndarray  # (I, S, n) bool: assigned robots only


def cross_validate(
    targets: np.ndarray,
    converged: np.ndarray,
    assigned: np.ndarray,
    history: History,
    neighbours: NeighbourArrays,
    setting: Setting,
    iterations: int,
    test_size: int,
    seed: int,
    localised: bool = True,
    chunk: int = DEFAULT_CHUNK,
    on_chunk: Callable[[int, int], None] | None = None,
    devices: int | None = None,
) -> CrossValidation:
    """The paper's experiment: ``iterations`` random splits, each predicting its test rows."""
    n_configs = targets.shape[0]
    splits = make_splits(split_keys(seed, iterations), n_configs, test_size)
    test_rows = np.asarray(splits.test_rows)
    flat_rows = test_rows.reshape(-1)
    job_split = np.repeat(np.arange(iterations), test_size)
    gamma = gamma_for_jobs(
        history,
        neighbours,
        targets[flat_rows],
        job_split,
        splits.train_mask,
        setting,
        localised=localised,
        chunk=chunk,
        on_chunk=on_chunk,
        devices=devices,
    )
    shape = (iterations, test_size, targets.shape[1])
    gamma = gamma.reshape(shape)
    return CrossValidation(
        test_rows=test_rows,
        gamma=gamma,
        prediction=gamma > np.asarray(setting.q, gamma.dtype),
        truth=converged[flat_rows].reshape(shape),
        counted=assigned[flat_rows].reshape(shape),
    )


@partial(jax.jit, static_argnames=("k_max", "localised", "mesh"))
def _plan_chunk(history, neighbours, setting, test_targets, k_max, localised, mesh=None):
    """Gamma (C, n) of C plan configurations against every row of the history: the weights,
    the search and the closed form in one program (one compilation, one cache entry)."""

    def jobs(history, neighbours, setting, test_targets):
        train_mask = jnp.ones(history.x.shape[1], bool)
        weights = training_weights(history, train_mask, history.x.dtype)

        def one(targets: jax.Array) -> jax.Array:
            result = search(targets, train_mask, history, neighbours, k_max, localised)
            return probability(result, weights, neighbours, setting.k, setting.alpha, setting.beta)

        return over_configurations(one, test_targets)

    run = over_jobs(jobs, mesh, n_shared=3, n_per_job=1)
    return run(history, neighbours, setting, test_targets)


def predict_plan(
    history: History,
    neighbours: NeighbourArrays,
    plan_targets: np.ndarray,
    setting: Setting,
    localised: bool = True,
    chunk: int = DEFAULT_CHUNK,
    on_chunk: Callable[[int, int], None] | None = None,
    devices: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(Gamma, y), each (T, n), for a plan's configurations against the whole history, in
    chunks of ``chunk`` configurations split over ``devices`` (one device for a single one).
    ``setting.alpha`` and ``setting.beta`` may be per-robot arrays (n,)."""
    dtype = np.dtype(history.x.dtype)
    k_max = int(np.max(setting.k))
    mesh = job_mesh(1 if len(plan_targets) == 1 else devices)
    corrections = (np.asarray(v, dtype) for v in (setting.alpha, setting.beta, setting.q))
    values = Setting(np.asarray(setting.k, np.int32), *corrections)
    shared = replicate((history, neighbours, values), mesh)

    def chunk_fn(targets: np.ndarray) -> jax.Array:
        return _plan_chunk(*shared, np.asarray(targets, dtype), k_max=k_max,
                           localised=localised, mesh=mesh)  # fmt: skip

    chunk = min(chunk, len(plan_targets))
    chunk = -(-chunk // device_count(mesh)) * device_count(mesh)
    gamma = run_in_chunks(chunk_fn, (plan_targets,), chunk, on_chunk)
    return gamma, gamma > np.asarray(setting.q, gamma.dtype)
