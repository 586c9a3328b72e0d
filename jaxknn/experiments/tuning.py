"""The held-out tuning experiment: optax against a grid, both scored on rows neither saw.

A held-out split (``HOLDOUT_STREAM`` of the seed, a fraction of the rows) is set aside. On the
rest, the tuning rows, Monte Carlo splits give the label counts at one k (one search); optax
tunes the correctors and q on them (:func:`jaxknn.tune.tune`), and a comparison grid over
alpha, beta and q is swept on the same splits, its best point chosen for the objective. Every
candidate is then scored once on the held-out rows, predicted from all the tuning rows.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxknn import limits
from jaxknn.experiments.checks import (
    ExperimentError,
    check_choice,
    check_k,
    check_memory,
    check_positive_finite,
    check_positive_int,
    check_unit_interval,
)
from jaxknn.experiments.cv import holdout_rows, make_splits, split_keys
from jaxknn.experiments.knn import (
    DEFAULT_SEARCH,
    Jobs,
    Prepared,
    SearchOptions,
    counts_for_jobs,
    predict_plan,
)
from jaxknn.experiments.sweep import (
    Grid,
    make_groups,
    parse_range,
    prepared_sweep_counts,
    sweep_summary,
)
from jaxknn.metrics import metric_block
from jaxknn.options import Objective, Parametrisation
from jaxknn.predict import Setting, training_weights
from jaxknn.progress import NO_PROGRESS, Progress
from jaxknn.tune import (
    DEFAULT_TUNING,
    TuneConfig,
    TuningCounts,
    TuningDiverged,
    describe,
    neighbour_group,
    robot_corrector,
    tune,
)


class ComparisonGrid(NamedTuple):
    """The grid optax is compared with, as ranges ``a:b:step`` (k is the tuned one)."""

    alpha: str = "0.8:1.2:0.05"
    beta: str = "0.8:1.2:0.05"
    q: str = "0.3:0.7:0.02"

    def grid(self, k: int) -> Grid:
        return Grid(np.array([k]), *(np.array(parse_range(r)) for r in self))

    def describe(self) -> str:
        if self.alpha == self.beta:
            return f"alpha, beta {self.alpha}, q {self.q}"
        return f"alpha {self.alpha}, beta {self.beta}, q {self.q}"


COMPARISON_GRID = ComparisonGrid()


class TuningProtocol(NamedTuple):
    """The splits of the experiment: the held-out fraction, the Monte Carlo splits of the
    tuning rows and the seed of both."""

    holdout: float = 0.2
    iterations: int = 15
    test_size: int = 51
    seed: int = 0


DEFAULT_PROTOCOL = TuningProtocol()


def holdout_size(fraction: float, n_configs: int) -> int:
    """How many rows a held-out ``fraction`` of ``n_configs`` sets aside (at least one)."""
    return max(1, int(round(fraction * n_configs)))


class Candidate(NamedTuple):
    """One tuned or chosen setting: its values, how it did where it was chosen and on the
    held-out rows (a metric block)."""

    values: dict
    heldout: dict
    surrogate_first_last: list | None = None
    tuning_splits: dict | None = None

    def as_json(self, grid: str | None = None) -> dict:
        if self.surrogate_first_last is not None:
            return {
                "values": self.values,
                "surrogate_objective_first_last": self.surrogate_first_last,
                "heldout": self.heldout,
            }
        return {
            "values": self.values,
            "tuning_splits": self.tuning_splits,
            "heldout": self.heldout,
            "grid": grid,
        }


class HeldOutTuning(NamedTuple):
    """The experiment's result: optax's setting (and the abq one beside a richer
    parametrisation), the grid's best, and the sizes of both parts."""

    k: int
    config: TuneConfig
    heldout_configurations: int
    tuning_configurations: int
    tuned: Candidate
    abq: Candidate | None
    grid_best: Candidate
    grid: str

    def as_json(self) -> dict:
        payload = {
            "k": self.k,
            "objective": self.config.objective,
            "params": self.config.kind,
            "heldout_configurations": self.heldout_configurations,
            "tuning_configurations": self.tuning_configurations,
            "tuned": self.tuned.as_json(),
            "grid_best": self.grid_best.as_json(self.grid),
        }
        if self.abq is not None:
            payload["abq"] = self.abq.as_json()
        return payload


def _check(swarm, k: int, config: TuneConfig, protocol: TuningProtocol) -> int:
    """Arguments checked on entry; the held-out size."""
    check_positive_int("k", k)
    check_choice("config.kind", config.kind, Parametrisation)
    check_choice("config.objective", config.objective, Objective)
    check_unit_interval("config.tpr_floor", config.tpr_floor)
    check_positive_int("config.steps", config.steps)
    check_unit_interval("protocol.holdout", protocol.holdout, open_=True)
    check_positive_int("protocol.iterations", protocol.iterations)
    check_positive_int("protocol.test_size", protocol.test_size)
    check_positive_finite("config.learning_rate", config.learning_rate)
    n, size, test_size = (
        swarm.n_configs,
        holdout_size(protocol.holdout, swarm.n_configs),
        protocol.test_size,
    )
    if size >= n:
        raise ExperimentError(
            "protocol.holdout", protocol.holdout, f"holds out all {n} configurations"
        )
    if test_size >= n - size:
        raise ExperimentError(
            "protocol.test_size",
            test_size,
            f"leaves no training set ({n} "
            f"configurations less {size} held out leave {n - size} to tune on)",
        )
    check_k(
        k,
        n - size - test_size,
        f"{n} configurations less {size} held out less the {test_size} of the test set",
    )
    return size


def _check_memory(prepared: Prepared, protocol: TuningProtocol, options: SearchOptions) -> None:
    jobs = protocol.iterations * protocol.test_size
    estimate = limits.tuning_bytes(
        prepared.swarm.n_configs,
        prepared.swarm.n_robots,
        protocol.iterations,
        protocol.test_size,
        min(options.chunk, jobs),
        prepared.history.x.dtype.itemsize,
        16,
    )
    check_memory(
        "the tuning",
        estimate,
        {"protocol.iterations": protocol.iterations, "protocol.test_size": protocol.test_size},
    )


def tuning_counts(prepared: Prepared, k: int, splits, options: SearchOptions, on_chunk=None):
    """The label counts of every job of ``splits`` at ``k`` with the jobs' weights and labels."""
    history, swarm = prepared.history, prepared.swarm
    iterations, test_size = np.asarray(splits.test_rows).shape
    rows = np.asarray(splits.test_rows).reshape(-1)
    job_split = np.repeat(np.arange(iterations), test_size)
    jobs = Jobs(swarm.targets[rows], job_split, splits.train_mask)
    chunk = min(options.chunk, len(rows))
    hits, valid = counts_for_jobs(
        history, prepared.neighbours, jobs, k, options._replace(chunk=chunk), on_chunk
    )
    dtype = history.x.dtype
    weights = jax.vmap(lambda mask: training_weights(history, mask, dtype))(splits.train_mask)
    return TuningCounts(
        hits=jnp.asarray(hits, dtype),
        valid=jnp.asarray(valid, dtype),
        weights=weights[jnp.asarray(job_split)],
        truth=jnp.asarray(swarm.converged[rows]),
        counted=jnp.asarray(swarm.assigned[rows]),
    )


class _Scorer(NamedTuple):
    """Scores a setting on the held-out rows, predicted from every tuning row."""

    prepared: Prepared
    heldout: Any
    k: int
    options: SearchOptions

    def __call__(self, alpha, beta, q) -> dict:
        prediction = predict_plan(
            self.prepared.history,
            self.prepared.neighbours,
            self.heldout.targets,
            Setting(self.k, alpha, beta, q),
            self.options._replace(devices=None),
        )
        return metric_block(
            prediction.decision[None],
            self.heldout.converged[None],
            self.heldout.assigned[None],
            self.prepared.neighbourhoods.neighbour_count,
        )


def _optax_candidate(counts, prepared: Prepared, config: TuneConfig, score: _Scorer):
    nb = prepared.neighbourhoods
    try:
        params, history = tune(counts, prepared.neighbours, nb.neighbour_count, config)
    except TuningDiverged as error:
        raise ExperimentError(
            "config.learning_rate", config.learning_rate, f"{error} (try a smaller one)"
        ) from None
    group = jnp.asarray(neighbour_group(nb.neighbour_count), jnp.int32)
    corrector = np.asarray(robot_corrector(config.kind, params, prepared.neighbours.total, group))
    q = float(jax.nn.sigmoid(params["logit_q"]))
    return Candidate(
        describe(config.kind, params, nb.neighbour_count),
        score(corrector, corrector, q),
        [history[0], history[-1]],
    )


def _grid_candidate(prepared, splits, grid, config: TuneConfig, score, options, on_chunk):
    nb = prepared.neighbourhoods
    groups = make_groups(nb.neighbour_count, nb.total)
    counts = prepared_sweep_counts(prepared, groups, splits, grid, options, on_chunk)
    summary = sweep_summary(counts, grid, groups, config.tpr_floor, records=False)
    key = {"balanced_accuracy_at_tpr": "balanced_accuracy_at_tpr_floor"}.get(
        config.objective, config.objective
    )
    best = summary.best[key]
    if best is None:
        raise ExperimentError(
            f"no grid point meets the objective {config.objective} on the tuning splits"
        )
    values = {"alpha": best["alpha"], "beta": best["beta"], "q": best["q"]}
    return Candidate(
        values,
        score(best["alpha"], best["beta"], best["q"]),
        tuning_splits=best["metrics"]["pooled"],
    )


def heldout_tuning(
    swarm,
    k: int,
    config: TuneConfig = DEFAULT_TUNING,
    protocol: TuningProtocol = DEFAULT_PROTOCOL,
    *,
    prepare: Callable[[Any], Prepared],
    options: SearchOptions = DEFAULT_SEARCH,
    comparison: ComparisonGrid = COMPARISON_GRID,
    progress: Progress = NO_PROGRESS,
) -> HeldOutTuning:
    """The held-out tuning experiment on a labelled swarm at one ``k`` (see the module).
    ``prepare`` makes the tuning rows ready for the k-NN (precision, neighbourhood radius)."""
    size = _check(swarm, k, config, protocol)
    held = holdout_rows(protocol.seed, swarm.n_configs, size)
    tuning = swarm.rows(np.setdiff1d(np.arange(swarm.n_configs), held))
    prepared = prepare(tuning)
    _check_memory(prepared, protocol, options)
    splits = make_splits(
        split_keys(protocol.seed, protocol.iterations), tuning.n_configs, protocol.test_size
    )
    counts = tuning_counts(prepared, k, splits, options, progress.main)
    score = _Scorer(prepared, swarm.rows(held), k, options)
    tuned = _optax_candidate(counts, prepared, config, score)
    abq = None
    if config.kind != "abq":
        abq = _optax_candidate(counts, prepared, config._replace(kind="abq"), score)
    best = _grid_candidate(
        prepared, splits, comparison.grid(k), config, score, options, progress.baseline
    )
    return HeldOutTuning(
        k, config, int(size), int(tuning.n_configs), tuned, abq, best, comparison.describe()
    )
