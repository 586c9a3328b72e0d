"""The paper's experiment at one setting: Monte Carlo cross-validation of the k-NN, its metrics
at the robot and the observation level, and the baselines on the same splits; any other
predictor (the learned one) scored on those same splits beside it."""

from __future__ import annotations

import time
from typing import NamedTuple

from jaxknn import limits
from jaxknn.experiments.baselines import Baselines, compute_baselines
from jaxknn.experiments.checks import check_choice, check_k, check_memory
from jaxknn.experiments.cv import CrossValidation, Splits, cross_validate
from jaxknn.experiments.knn import DEFAULT_SEARCH, Prepared, SearchOptions, knn_predictor
from jaxknn.metrics import metric_block, observation_summary
from jaxknn.options import BaselineLevel
from jaxknn.predict import Predictor, Setting
from jaxknn.progress import NO_PROGRESS, Progress


class Scores(NamedTuple):
    """A predictor's cross-validation and its metric blocks (robot and observation level)."""

    cv: CrossValidation
    metrics: dict
    observation: dict
    seconds: float


def score(predictor: Predictor, data, splits: Splits, neighbour_count, on_split=None) -> Scores:
    """Cross-validate any predictor on ``splits`` and score it in the shared layouts."""
    started = time.perf_counter()
    cv = cross_validate(predictor, data, splits, on_split)
    seconds = time.perf_counter() - started
    n = cv.gamma.shape[-1]
    flat = (a.reshape(-1, n) for a in (cv.prediction, cv.gamma, cv.truth, cv.counted))
    metrics = metric_block(cv.prediction, cv.truth, cv.counted, neighbour_count)
    return Scores(cv, metrics, observation_summary(*flat), seconds)


class Evaluation(NamedTuple):
    """The k-NN at ``setting`` on ``splits``, and the baselines beside it."""

    setting: Setting
    localised: bool
    knn: Scores
    baselines: Baselines | None

    def as_json(self) -> dict:
        iterations, test_size = self.knn.cv.test_rows.shape
        return {
            "setting": self.setting._asdict(),
            "iterations": iterations,
            "test_size": test_size,
            "localised": self.localised,
            "metrics": self.knn.metrics,
            "observation": self.knn.observation,
            "baselines": {} if self.baselines is None else self.baselines.as_json(),
        }


def evaluate(
    prepared: Prepared,
    setting: Setting,
    splits: Splits,
    *,
    options: SearchOptions = DEFAULT_SEARCH,
    baselines: BaselineLevel = "cheap",
    progress: Progress = NO_PROGRESS,
) -> Evaluation:
    """The evaluation experiment; the global-distance baseline (level ``all``) only where the
    method itself is localised."""
    check_choice("baselines", baselines, BaselineLevel)
    swarm, (iterations, test_size) = prepared.swarm, splits.test_rows.shape
    check_k(
        setting.k,
        swarm.n_configs - test_size,
        f"{swarm.n_configs - test_size} configurations after the test set",
    )
    runs = 2 if baselines == "all" and options.localised else 1
    estimate = limits.cross_validation_bytes(
        swarm.n_configs,
        swarm.n_robots,
        iterations,
        test_size,
        min(options.chunk, iterations * test_size),
        prepared.history.x.dtype.itemsize,
        runs,
    )
    check_memory(
        "the cross-validation", estimate, {"iterations": iterations, "test_size": test_size}
    )
    nb = prepared.neighbourhoods
    predictor = knn_predictor(prepared.history, prepared.neighbours, setting, options)
    knn = score(predictor, prepared.swarm, splits, nb.neighbour_count, progress.main)
    unlocalised = None
    if options.localised:
        global_options = options._replace(localised=False)
        unlocalised = (
            knn_predictor(prepared.history, prepared.neighbours, setting, global_options),
            setting,
        )
    found = compute_baselines(
        prepared.swarm, nb.neighbour_count, splits, baselines, unlocalised, progress.baseline
    )
    return Evaluation(setting, options.localised, knn, found)


def learned_comparison(predictor: Predictor, data, splits: Splits, neighbour_count) -> dict:
    """Another predictor (the learned one) on the same splits, as the ``learned`` JSON block
    (without ``epochs``, which only the caller knows)."""
    scores = score(predictor, data, splits, neighbour_count)
    return {
        "iterations": int(len(scores.cv.test_rows)),
        "metrics": scores.metrics,
        "observation": scores.observation,
        "seconds": scores.seconds,
    }
