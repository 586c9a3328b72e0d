"""The learned predictor's experiments: training it on a dataset into a model file, scoring it on
the k-NN's own splits, and predicting a plan by a model file (the numerics live in
:mod:`jaxknn.learned`).

Every fit needs 2 configurations and refuses a training set of one class, in one line named
after the fit (``training``, ``learned, split 3 of 15``); ``bar(name)``, a context that yields
``tick(done, total)``, shows the fit's progress over its checks."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from jaxknn import __version__
from jaxknn.experiments.checks import ExperimentError, check_same_layout
from jaxknn.experiments.cv import Splits
from jaxknn.experiments.evaluate import learned_comparison
from jaxknn.io.dataset import Swarm, file_sha256, geometry
from jaxknn.learned import TrainConfig, Trained, learned_predictor, predict_swarm
from jaxknn.learned.model_file import read_model, write_model
from jaxknn.predict import Prediction, Predictor

Bar = Callable[[str], AbstractContextManager[Callable[[int, int], None]]]


def no_bar(name: str) -> AbstractContextManager[Callable[[int, int], None]]:
    """A :data:`Bar` that shows nothing."""
    return contextlib.nullcontext(lambda done, total: None)


def checked_predictor(
    swarm: Swarm, seed: int, epochs: int, name: Callable[[int], str], bar: Bar = no_bar
) -> Predictor:
    """The learned predictor over ``swarm`` whose fit number ``r`` (from 1) is named
    ``name(r)`` in its progress bar and its refusals (:class:`ExperimentError`)."""
    config, fits = TrainConfig(epochs=epochs), []

    def fit(train_mask):
        fits.append(None)
        label = name(len(fits))
        if int(np.sum(train_mask)) < 2:
            raise ExperimentError(f"{label}: training needs at least 2 configurations")
        with bar(label) as tick:
            seam = learned_predictor(swarm, seed, config, lambda e, n, _: tick(e, n))
            try:
                return seam.fit(train_mask)
            except (ValueError, FloatingPointError) as error:
                raise ExperimentError(f"{label}: {error}") from None

    return Predictor(fit=fit, predict=learned_predictor(swarm, seed, config).predict)


def evaluate_learned(
    swarm: Swarm, splits: Splits, neighbour_count, seed: int, epochs: int, bar: Bar = no_bar
) -> dict:
    """The learned predictor on the k-NN's own ``splits``, as the ``learned`` JSON block of
    ``evaluate`` (the shared metric layouts, and ``epochs``)."""
    iterations = len(np.asarray(splits.test_rows))
    predictor = checked_predictor(
        swarm, seed, epochs, lambda r: f"learned, split {r} of {iterations}", bar
    )
    found = learned_comparison(predictor, swarm, splits, neighbour_count)
    return {**found, "epochs": epochs}


class Training(NamedTuple):
    """A model trained on every configuration of a dataset, and the seconds it took."""

    trained: Trained
    seconds: float


def train_model(
    output: str | Path, data: Path, swarm: Swarm, seed: int, epochs: int, bar: Bar = no_bar
) -> Training:
    """Train on every configuration of ``swarm`` (read from ``data``) and write the model file
    ``output``, with the versions, the seed, the epochs and the dataset's SHA-256."""
    started = time.perf_counter()
    fit = checked_predictor(swarm, seed, epochs, lambda _: "training", bar).fit
    trained = fit(np.ones(swarm.n_configs, bool))
    seconds = time.perf_counter() - started
    provenance = {
        "jaxknn_version": __version__,
        "jax_version": jax.__version__,
        "seed": seed,
        "data_sha256": file_sha256(data),
        "data_name": data.name,
        "epochs": epochs,
    }
    write_model(output, trained, swarm.centers, geometry(swarm), provenance)
    return Training(trained, seconds)


def model_prediction(model: str | Path, plan: Swarm) -> tuple[Prediction, dict]:
    """(prediction, description) of ``plan`` by the model file ``model``; a plan of another
    layout or geometry is refused (:class:`ExperimentError`)."""
    found = read_model(model)
    check_same_layout(plan, found.centers, found.geometry, f"model's ({model})")
    prediction = Prediction(*predict_swarm(found.trained, plan))
    threshold = found.trained.calibration.threshold
    return prediction, {"predictor": "learned", "model": str(model), "threshold": threshold}
