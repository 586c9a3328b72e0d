"""The string options of the package as ``Literal`` types, in one place: the experiments check
their arguments against them and the command line builds its ``choices`` from them (this
module imports nothing, so parsing stays free of JAX)."""

from __future__ import annotations

from typing import Literal, get_args

BaselineLevel = Literal["all", "cheap", "none"]
Objective = Literal["balanced_accuracy", "f1", "balanced_accuracy_at_tpr"]
Parametrisation = Literal["abq", "per-neighbour-count", "per-robot"]
PredictorKind = Literal["knn", "learned"]
MoveKind = Literal["swap", "flip", "handoff", "cycle", "park"]  # jaxknn.replan.moves


def choices(option) -> tuple[str, ...]:
    """The values of a ``Literal`` option, in order (for argparse's ``choices``)."""
    return get_args(option)
