"""The learned predictor's experiments: training it on a dataset into a model file, scoring it on
the k-NN's own splits, and predicting a plan by a model file (the numerics live in
:mod:`jaxknn.learned`).

Every fit needs 2 configurations and refuses a training set of one class, in one line named
after the fit (``training``, ``learned, split 3 of 15``); ``bar(name)``, a context that yields
``tick(done, total)``, shows the fit's progress over its checks."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from jaxknn import __version__
from jaxknn.experiments.checks import ExperimentError, check_same_geometry
from jaxknn.experiments.cv import Splits
from jaxknn.experiments.evaluate import learned_comparison
from jaxknn.io.dataset import Swarm, file_sha256, geometry
from jaxknn.learned import TrainConfig, Trained, fit, learned_predictor, predict_swarm
from jaxknn.learned.model_file import read_model, write_model
from jaxknn.predict import Prediction, Predictor
from jaxknn.progress import Tick

Bar = Callable[[str], AbstractContextManager[Tick]]


def no_bar(name: str) -> AbstractContextManager[Tick]:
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
            seam = learned_predictor(swarm, seed, config, tick)
            return _refused_as(label, lambda: seam.fit(train_mask))

    return Predictor(fit=fit, predict=learned_predictor(swarm, seed, config).predict)


def _refused_as(label: str, run: Callable[[], Trained]) -> Trained:
    """``run()``, its refusals (a ValueError, a divergence) as one :class:`ExperimentError`
    named ``label``."""
    try:
        return run()
    except (ValueError, FloatingPointError) as error:
        raise ExperimentError(f"{label}: {error}") from None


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
    output: str | Path,
    data: Sequence[Path],
    swarms: Sequence[Swarm],
    seed: int,
    config: TrainConfig,
    bar: Bar = no_bar,
    made_by: str | None = None,
) -> Training:
    """Train on every configuration of ``swarms`` (read from ``data``; any layouts of one
    geometry, :func:`check_same_geometry`) and write the model file ``output``, with the
    versions, the seed, the epochs, each dataset's name and SHA-256 (comma-separated) and
    ``made_by`` (the command that made it, where given)."""
    for path, swarm in zip(data[1:], swarms[1:], strict=True):
        check_same_geometry(swarm, geometry(swarms[0]), f"first dataset's ({data[0]})", str(path))
    started = time.perf_counter()
    with bar("training") as tick:
        trained = _refused_as("training", lambda: fit(list(swarms), seed, config,
                                                      tick))  # fmt: skip
    seconds = time.perf_counter() - started
    provenance = {
        "jaxknn_version": __version__,
        "jax_version": jax.__version__,
        "seed": seed,
        "data_sha256": ",".join(file_sha256(path) for path in data),
        "data_name": ",".join(path.name for path in data),
        "epochs": config.epochs,
        "made_by": made_by,
    }
    write_model(output, trained, swarms[0].centers, geometry(swarms[0]), provenance)
    return Training(trained, seconds)


def model_prediction(model: str | Path, plan: Swarm) -> tuple[Prediction, dict]:
    """(prediction, description) of ``plan`` by the model file ``model``, of any layout: a plan
    of other arm lengths is refused (:class:`ExperimentError`), one of another pitch warned of
    (:func:`check_same_geometry`)."""
    found = read_model(model)
    check_same_geometry(plan, found.geometry, f"model's ({model})")
    prediction = Prediction(*predict_swarm(found.trained, plan))
    threshold = found.trained.calibration.threshold
    return prediction, {"predictor": "learned", "model": str(model), "threshold": threshold}


def describe_model(model: str | Path) -> dict:
    """What a model file holds: its shape, geometry, calibration, the layouts and
    configurations it was trained on, its validation scores and its provenance."""
    found = read_model(model)
    spec, record = found.trained.spec, found.trained.record
    history = record.get("history") or [{}]
    best = history[record.get("best_check", len(history)) - 1]
    keep = (
        "jaxknn_version",
        "jax_version",
        "seed",
        "epochs",
        "data_name",
        "data_sha256",
        "made_by",
    )
    return {
        "model": str(model),
        "spec": {"slots": spec.slots, "width": spec.width, "rounds": spec.rounds},
        "geometry": found.geometry,
        "calibration": found.trained.calibration._asdict(),
        "training_rate": record["training_rate"],
        "layouts": record.get("layouts", [{"robots": len(found.centers)}]),
        "training_configurations": record.get("training_configurations"),
        "validation": {k: v for k, v in best.items() if k.startswith("validation_")},
        "provenance": {k: found.provenance[k] for k in keep if k in found.provenance},
    }
