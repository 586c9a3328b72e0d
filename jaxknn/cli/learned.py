"""The learned predictor's commands: ``train``, ``predict --model`` and
``evaluate --predictor learned`` (the experiments live in :mod:`jaxknn.experiments.learned`)."""

from __future__ import annotations

from jaxknn.cli.commands import Output, dataset_arg, labelled
from jaxknn.experiments import learned
from jaxknn.report.tables import print_training, progress, training_payload

__all__ = ["cmd_train", "evaluate_learned", "model_prediction"]


def _bar(args) -> learned.Bar:
    """A progress bar over one fit's checks, by the fit's name."""
    return lambda name: progress(name, 1, args.quiet, unit="checks")


def evaluate_learned(args, swarm, splits, nb) -> dict:
    """The ``learned`` block of ``evaluate --predictor learned``, on the k-NN's splits."""
    return learned.evaluate_learned(
        swarm, splits, nb.neighbour_count, args.seed, args.epochs, _bar(args)
    )


def cmd_train(args) -> Output:
    path, swarm = labelled(dataset_arg(args))
    done = learned.train_model(args.output, path, swarm, args.seed, args.epochs, _bar(args))
    payload = training_payload(args.output, done.trained, done.seconds)
    print_training(args.output, swarm, done.trained.record, payload, quiet=args.quiet)
    return Output(payload, {"data": path})


def model_prediction(args, plan):
    """(prediction, description) of a plan by ``--model``."""
    return learned.model_prediction(args.model, plan)
