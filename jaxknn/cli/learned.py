"""The learned predictor's commands: ``train``, ``predict --model`` and
``evaluate --predictor learned`` (the numerics live in ``jaxknn.learned``)."""

from __future__ import annotations

import time

import jax
import numpy as np

from jaxknn import __version__
from jaxknn.cli.commands import Output, dataset_arg, geometry, labelled
from jaxknn.cli.parser import DEFAULT_EPOCHS, UsageError
from jaxknn.experiments.checks import check_same_layout
from jaxknn.experiments.evaluate import learned_comparison
from jaxknn.io.dataset import file_sha256
from jaxknn.io.model_file import read_model, write_model
from jaxknn.learned import TrainConfig, learned_predictor, predict_swarm
from jaxknn.predict import Prediction, Predictor
from jaxknn.report.tables import print_training, progress, training_payload

__all__ = ["DEFAULT_EPOCHS", "cmd_train", "evaluate_learned", "model_prediction"]


def _learned(swarm, args, label):
    """The learned predictor over ``swarm`` whose every fit shows a progress bar over epochs,
    needs 2 configurations and refuses one class in one line, named ``label(fit number)``."""
    config, fits = TrainConfig(epochs=args.epochs), []

    def fit(train_mask):
        fits.append(None)
        name = label(len(fits))
        if int(np.sum(train_mask)) < 2:
            raise UsageError(f"{name}: training needs at least 2 configurations")
        with progress(name, 1, args.quiet, unit="checks") as tick:
            seam = learned_predictor(swarm, args.seed, config, lambda e, n, _: tick(e, n))
            try:
                return seam.fit(train_mask)
            except (ValueError, FloatingPointError) as error:
                raise UsageError(f"{name}: {error}") from None

    return Predictor(fit=fit, predict=learned_predictor(swarm, args.seed, config).predict)


def evaluate_learned(args, swarm, splits, nb) -> dict:
    """The learned predictor on the k-NN's own splits, in the shared metric layouts."""
    iterations = len(np.asarray(splits.test_rows))
    predictor = _learned(swarm, args, lambda r: f"learned, split {r} of {iterations}")
    found = learned_comparison(predictor, swarm, splits, nb.neighbour_count)
    return {**found, "epochs": args.epochs}


def cmd_train(args) -> Output:
    path, swarm = labelled(dataset_arg(args))
    started = time.perf_counter()
    trained = _learned(swarm, args, lambda _: "training").fit(np.ones(swarm.n_configs, bool))
    seconds = time.perf_counter() - started
    provenance = {
        "jaxknn_version": __version__, "jax_version": jax.__version__, "seed": args.seed,
        "data_sha256": file_sha256(path), "data_name": path.name, "epochs": args.epochs,
    }  # fmt: skip
    write_model(args.output, trained, swarm.centers, geometry(swarm), provenance)
    payload = training_payload(args.output, trained, seconds)
    print_training(args.output, swarm, trained.record, payload, quiet=args.quiet)
    return Output(payload, {"data": path})


def model_prediction(args, plan):
    """(prediction, description) of a plan by a model file; another layout or geometry is
    refused in one line."""
    model = read_model(args.model)
    check_same_layout(plan, model.centers, model.geometry, f"model's ({args.model})")
    prediction = Prediction(*predict_swarm(model.trained, plan))
    description = {"predictor": "learned", "model": str(args.model),
                   "threshold": model.trained.calibration.threshold}  # fmt: skip
    return prediction, description
