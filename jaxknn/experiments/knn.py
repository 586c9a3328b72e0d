"""The k-NN as a :class:`jaxknn.predict.Predictor`: fit = the training weights, predict = the
search and the closed form, in fixed-size chunks of test configurations split over devices.

``Fitted(history, neighbours, weights, train_mask)`` is everything a prediction needs: the
history (all N rows; the search reads only those of ``train_mask``), the neighbourhoods and the
weights w of the training rows. ``predict_plan`` is the same path with every row training.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxknn import limits
from jaxknn.experiments.checks import check_k, check_memory, check_same_layout
from jaxknn.experiments.cv import DEFAULT_CHUNK, run_in_chunks
from jaxknn.io.program_cache import stored_call
from jaxknn.layout import Neighbourhoods, neighbourhoods
from jaxknn.parallel import job_mesh, over_jobs, replicate, round_to_devices
from jaxknn.predict import Prediction, Predictor, Setting, probability, training_weights
from jaxknn.progress import Tick
from jaxknn.search import (
    History,
    NeighbourArrays,
    history_from_arrays,
    neighbour_arrays,
    over_configurations,
    robot_major_history,
    search,
)


class Prepared(NamedTuple):
    """A labelled swarm made ready for the k-NN: the swarm (configuration-major, on the host),
    its neighbourhoods (host), their device arrays and the robot-major history (device)."""

    swarm: Any
    neighbourhoods: Neighbourhoods
    neighbours: NeighbourArrays
    history: History


def prepare(swarm, radius_factor: float = 1.5, dtype=jnp.float32) -> Prepared:
    """The device arrays of a swarm's history and neighbourhoods, in ``dtype``."""
    nb = neighbourhoods(swarm.centers, swarm.pitch_mm, radius_factor)
    history = history_from_arrays(swarm.targets, swarm.converged, swarm.assigned, dtype)
    return Prepared(swarm, nb, neighbour_arrays(nb), history)


def prepare_robot_major(
    history, radius_factor: float = 1.5, dtype=jnp.float32
) -> tuple[History, NeighbourArrays]:
    """The device history and neighbourhood arrays of a robot-major history (a
    :class:`jaxknn.io.history_cache.RobotMajor`: ``x``, ``y``, ``converged``, ``assigned``
    (n, N), ``centers``, ``pitch_mm``), with no transposition on the way."""
    nb = neighbourhoods(history.centers, history.pitch_mm, radius_factor)
    arrays = (history.x, history.y, history.converged, history.assigned)
    return robot_major_history(*arrays, dtype), neighbour_arrays(nb)


class Fitted(NamedTuple):
    """The k-NN fitted on one training set: the history, its neighbourhoods, the weights w (n,)
    of the training rows and those rows as a mask (N,)."""

    history: History
    neighbours: NeighbourArrays
    weights: jax.Array
    train_mask: jax.Array


class SearchOptions(NamedTuple):
    """How the search runs: the localised Delta (or the paper's global one), test
    configurations per compiled step, and over how many local devices (default all)."""

    localised: bool = True
    chunk: int = DEFAULT_CHUNK
    devices: int | None = None


DEFAULT_SEARCH = SearchOptions()


_training_weights = jax.jit(training_weights, static_argnames="dtype")


def fit(history: History, neighbours: NeighbourArrays, train_mask: jax.Array) -> Fitted:
    """The weights of the rows of ``train_mask``: all the k-NN learns (one compiled program)."""
    train_mask = jax.device_put(train_mask)
    weights = stored_call(
        _training_weights, "knn.training_weights", history, train_mask, dtype=history.x.dtype
    )
    return Fitted(history, neighbours, weights, train_mask)


@partial(jax.jit, static_argnames=("k_max", "localised", "mesh"))
def _gamma_chunk(fitted: Fitted, setting: Setting, test_targets, k_max, localised, mesh=None):
    """Gamma (C, n) of a chunk of C test configurations, the chunk split over ``mesh``."""

    def jobs(shared, targets):
        fitted, setting = shared

        def one(config: jax.Array) -> jax.Array:
            found = search(
                config, fitted.train_mask, fitted.history, fitted.neighbours, k_max, localised
            )
            return probability(
                found, fitted.weights, fitted.neighbours, setting.k, setting.alpha, setting.beta
            )

        return over_configurations(one, targets)

    return over_jobs(jobs, mesh)((fitted, setting), test_targets)


def gamma(
    fitted: Fitted,
    setting: Setting,
    test_targets: np.ndarray,
    options: SearchOptions = DEFAULT_SEARCH,
    on_chunk: Tick | None = None,
) -> np.ndarray:
    """Gamma (T, n) of T test configurations ``(T, n, 2)``; ``setting.alpha`` and
    ``setting.beta`` may be per-robot arrays (n,) (a corrector per robot)."""
    dtype = np.dtype(fitted.history.x.dtype)
    mesh = job_mesh(1 if len(test_targets) == 1 else options.devices)
    corrections = (np.asarray(v, dtype) for v in (setting.alpha, setting.beta, setting.q))
    values = Setting(np.asarray(setting.k, np.int32), *corrections)
    shared = replicate((fitted, values), mesh)
    k_max = int(np.max(setting.k))

    def chunk_fn(targets: np.ndarray) -> jax.Array:
        return stored_call(_gamma_chunk, "knn.gamma_chunk", *shared, np.asarray(targets, dtype),
                           kernels=True, k_max=k_max, localised=options.localised,
                           mesh=mesh)  # fmt: skip

    chunk = round_to_devices(min(options.chunk, len(test_targets)), mesh)
    return run_in_chunks(chunk_fn, (test_targets,), chunk, on_chunk)


def knn_predictor(
    history: History,
    neighbours: NeighbourArrays,
    setting: Setting,
    options: SearchOptions = DEFAULT_SEARCH,
    on_chunk: Tick | None = None,
) -> Predictor:
    """The k-NN at ``setting`` over ``history``, as a :class:`Predictor`."""

    def predict(fitted: Fitted, tests) -> Prediction:
        values = gamma(fitted, setting, tests.targets, options, on_chunk)
        return Prediction(values, values > np.asarray(setting.q, values.dtype))

    return Predictor(fit=partial(fit, history, neighbours), predict=predict)


def predict_plan(
    history: History,
    neighbours: NeighbourArrays,
    plan_targets: np.ndarray,
    setting: Setting,
    options: SearchOptions = DEFAULT_SEARCH,
    on_chunk: Tick | None = None,
) -> Prediction:
    """(Gamma, y), each (T, n), of a plan's configurations against every row of the history;
    k and the memory estimate checked on entry."""
    (n_robots, n_history), n_plan = history.x.shape[:2], len(plan_targets)
    check_k(int(np.max(setting.k)), n_history, f"{n_history} configurations in the history")
    estimate = limits.prediction_bytes(
        n_history, n_plan, n_robots, options.chunk, history.x.dtype.itemsize
    )
    check_memory(f"the prediction of {n_plan} configurations", estimate, {"plan": None})
    fitted = fit(history, neighbours, np.ones(history.x.shape[1], bool))
    values = gamma(fitted, setting, plan_targets, options, on_chunk)
    return Prediction(values, values > np.asarray(setting.q, values.dtype))


def history_prediction(
    path: Path,
    plan,
    setting: Setting,
    options: SearchOptions = DEFAULT_SEARCH,
    radius_factor: float = 1.5,
    dtype=jnp.float32,
    on_chunk: Tick | None = None,
) -> Prediction:
    """(Gamma, y) of a plan (a Swarm) against the labelled history file ``path``, read
    robot-major through :mod:`jaxknn.io.history_cache`; another layout or geometry is refused
    in one line."""
    from jaxknn.io import history_cache
    from jaxknn.io.dataset import geometry

    history = history_cache.read_history(path)
    check_same_layout(plan, history.centers, geometry(history), f"history's ({path})")
    device_history, neighbours = prepare_robot_major(history, radius_factor, dtype)
    return predict_plan(device_history, neighbours, plan.targets, setting, options, on_chunk)


class Jobs(NamedTuple):
    """J (test configuration, training set) jobs: targets (J, n, 2); split (J,), the row of
    ``train_masks`` (I, N) that is the job's training set."""

    targets: np.ndarray
    split: np.ndarray
    train_masks: jax.Array


@partial(jax.jit, static_argnames=("k", "localised"))
def _counts_chunk(history, neighbours, train_masks, targets, split, k, localised):
    def one(config: jax.Array, split: jax.Array) -> tuple[jax.Array, jax.Array]:
        found = search(config, train_masks[split], history, neighbours, k, localised)
        return found.hits[..., k - 1], found.valid[..., k - 1]

    return over_configurations(one, targets, split)


def counts_for_jobs(
    history: History,
    neighbours: NeighbourArrays,
    jobs: Jobs,
    k: int,
    options: SearchOptions = DEFAULT_SEARCH,
    on_chunk: Tick | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The label counts (c1, c1 + c0) at one k, each (J, n, M): everything the closed form
    needs, so tuning can differentiate through it without searching again (one device)."""
    dtype = history.x.dtype

    def chunk_fn(targets: np.ndarray, split: np.ndarray):
        return _counts_chunk(
            history,
            neighbours,
            jobs.train_masks,
            jnp.asarray(targets, dtype),
            jnp.asarray(split, jnp.int32),
            k,
            options.localised,
        )

    return run_in_chunks(chunk_fn, (jobs.targets, jobs.split), options.chunk, on_chunk)
