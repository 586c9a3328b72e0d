"""The learned predictor's commands: ``train``, ``predict --model`` and
``evaluate --predictor learned`` (parsing and rendering only; the numerics live in
``jaxknn.learned``)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from jaxknn import __version__

PREDICTORS = ("knn", "learned")


def add_train_parser(commands, add_common, seed_type, positive_int) -> None:
    """``jaxknn train DATA -o MODEL.h5 [--seed S] [--epochs E]``."""
    train = commands.add_parser("train", help="train the learned predictor to a model file")
    train.add_argument("data", nargs="?", type=Path, help="dataset (default: the embedded one)")
    train.add_argument("-o", "--output", required=True, type=Path, metavar="MODEL.h5")
    train.add_argument("--seed", type=seed_type, default=0)
    add_epochs(train, positive_int)
    add_common(train)
    train.set_defaults(handler=cmd_train)


DEFAULT_EPOCHS = 30  # TrainConfig().epochs, kept here so that parsing imports no JAX (tested)


def add_epochs(parser: argparse.ArgumentParser, positive_int) -> None:
    default = DEFAULT_EPOCHS
    parser.add_argument(
        "--epochs", type=positive_int, default=default,
        help=f"most training epochs (early stopping on a validation split; default {default})",
    )  # fmt: skip


def _train(swarm, seed: int, epochs: int, quiet: bool, label: str):
    """Train with a progress bar over epochs; one class only is a one-line refusal."""
    from jaxknn.cli import UsageError
    from jaxknn.cli.report import progress
    from jaxknn.learned import TrainConfig, fit

    if swarm.n_configs < 2:
        raise UsageError(f"{label}: training needs at least 2 configurations")
    with progress(label, 1, quiet, unit="checks") as tick:
        try:
            return fit(swarm, seed, TrainConfig(epochs=epochs), lambda e, total, _: tick(e, total))
        except (ValueError, FloatingPointError) as error:
            raise UsageError(f"{label}: {error}") from None


def cmd_train(args: argparse.Namespace) -> dict:
    import jax

    from jaxknn.cli import _dataset_arg
    from jaxknn.cli.report import _fmt, console
    from jaxknn.io.dataset import file_sha256, read_swarm
    from jaxknn.io.model_file import write_model

    path = _dataset_arg(args)
    swarm = read_swarm(path, require_labels=True)
    started = time.perf_counter()
    trained = _train(swarm, args.seed, args.epochs, args.quiet, "training")
    seconds = time.perf_counter() - started
    geometry = {n: getattr(swarm, n) for n in ("pitch_mm", "alpha_arm_mm", "beta_arm_mm")}
    provenance = {
        "jaxknn_version": __version__, "jax_version": jax.__version__, "seed": args.seed,
        "data_sha256": file_sha256(path), "data_name": path.name, "epochs": args.epochs,
    }  # fmt: skip
    write_model(args.output, trained, swarm.centers, geometry, provenance)
    record = trained.record
    best = record["history"][record["best_check"] - 1]
    payload = {
        "output": str(args.output),
        "steps_run": record["history"][-1]["step"],
        "best_step": best["step"],
        "validation": {k: v for k, v in best.items() if k != "step"},
        "training_rate": trained.record["training_rate"],
        "threshold": trained.calibration.threshold,
        "seconds": seconds,
    }
    if not args.quiet:
        console().print(
            f"trained on {trained.record['training_configurations']} configurations of "
            f"{swarm.n_robots} robots in {seconds:.1f} s ({payload['steps_run']} steps, best at "
            f"{payload['best_step']}): validation balanced accuracy "
            f"{_fmt(best['validation_balanced_accuracy'])} → [bold]{args.output}[/]"
        )
    return {**payload, "_datasets": {"data": path}}


def model_prediction(args: argparse.Namespace, plan, plan_path: Path):
    """(Gamma, y, description) of a plan by a model file; another layout or geometry is
    refused in one line."""
    from jaxknn.cli import check_same_layout
    from jaxknn.io.model_file import read_model
    from jaxknn.learned import predict_swarm

    model = read_model(args.model)
    check_same_layout(plan, plan_path, model.centers, model.geometry, f"model's ({args.model})")
    gamma, prediction = predict_swarm(model.trained, plan)
    description = {"predictor": "learned", "model": str(args.model),
                   "threshold": model.trained.calibration.threshold}  # fmt: skip
    return gamma, prediction, description


def evaluate_learned(args: argparse.Namespace, swarm, test_rows: np.ndarray, neighbour_count):
    """The learned predictor on the k-NN's own splits: train on each iteration's training
    rows, predict its test rows; metrics in the shared layout."""
    from jaxknn.learned import predict_swarm
    from jaxknn.metrics import metric_block, observation_summary

    started = time.perf_counter()
    gammas, predictions = [], []
    for r, rows in enumerate(test_rows):
        train = np.setdiff1d(np.arange(swarm.n_configs), rows)
        label = f"learned, split {r + 1} of {len(test_rows)}"
        trained = _train(swarm.rows(train), args.seed, args.epochs, args.quiet, label)
        gamma, prediction = predict_swarm(trained, swarm.rows(rows))
        gammas.append(gamma)
        predictions.append(prediction)
    gamma, prediction = np.stack(gammas), np.stack(predictions)
    truth, counted = swarm.converged[test_rows], swarm.assigned[test_rows]
    n = swarm.n_robots
    return {
        "iterations": int(len(test_rows)),
        "epochs": args.epochs,
        "metrics": metric_block(prediction, truth, counted, neighbour_count),
        "observation": observation_summary(
            prediction.reshape(-1, n),
            gamma.reshape(-1, n),
            truth.reshape(-1, n),
            counted.reshape(-1, n),
        ),  # fmt: skip
        "seconds": time.perf_counter() - started,
    }


def calibration_plot(directory: Path, payload: dict) -> Path:
    """``calibration_learned_vs_knn.png``: both predictors' calibration curves and ECE."""
    from jaxknn.cli import figures

    curves = {}
    knn = f"k-NN, k={payload['setting']['k']}"
    for label, observation in (("learned", payload["learned"]["observation"]),
                               (knn, payload["observation"])):  # fmt: skip
        calibration = observation["calibration"]
        edges = np.array(calibration["bin_edges"])
        observed = [np.nan if v is None else v for v in calibration["observed_rate"]]
        curves[label] = ((edges[:-1] + edges[1:]) / 2, observed,
                         observation["expected_calibration_error"])  # fmt: skip
    path = Path(directory) / "calibration_learned_vs_knn.png"
    figures.save(figures.calibration_comparison_figure(curves, "calibration on the same splits"),
                 path)  # fmt: skip
    return path
