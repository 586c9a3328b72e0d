"""The learned predictor: neighbourhood features in JAX, a message-passing network, optax.

    features(graph, targets, parity, priority, assigned) -> Features
    init(key, spec) -> params;  apply(params, x) -> logits
    train(graph, configurations, seed, config) -> Trained
    train_sets([TrainingSet(graph, configurations), ...], seed, config) -> Trained
    predict(trained, graph, configurations) -> (Gamma, y)

``fit`` and ``predict_swarm`` work on a :class:`jaxknn.io.dataset.Swarm` (``fit`` on several,
of any layouts of one geometry);
:func:`learned_predictor` is the model as a :class:`jaxknn.predict.Predictor` (fit on training
rows, Gamma for test configurations), the seam the k-NN plugs into too.
"""

from __future__ import annotations

import numpy as np

from jaxknn.learned.features import (
    EDGE_FEATURES,
    NODE_FEATURES,
    Features,
    SwarmGraph,
    features,
    swarm_graph,
)
from jaxknn.learned.model import ModelSpec, apply, init
from jaxknn.learned.train import (
    Calibration,
    Configurations,
    TrainConfig,
    Trained,
    TrainingSet,
    train,
    train_sets,
)
from jaxknn.learned.train import gamma as predict
from jaxknn.predict import Prediction, Predictor

__all__ = [
    "EDGE_FEATURES",
    "NODE_FEATURES",
    "Calibration",
    "Configurations",
    "Features",
    "ModelSpec",
    "SwarmGraph",
    "TrainConfig",
    "Trained",
    "TrainingSet",
    "apply",
    "features",
    "fit",
    "graph_of",
    "init",
    "learned_predictor",
    "predict",
    "predict_swarm",
    "swarm_graph",
    "train",
    "train_sets",
]


def graph_of(swarm, slots: int = 6) -> SwarmGraph:
    """The feature graph of a swarm's layout and geometry."""
    return swarm_graph(swarm.centers, swarm.pitch_mm, swarm.alpha_arm_mm, swarm.beta_arm_mm, slots)


def configurations(swarm) -> Configurations:
    """A swarm's arrays as the trainer's configurations."""
    return Configurations(
        swarm.targets, swarm.parity, swarm.priority, swarm.assigned, swarm.converged
    )


def fit(swarm, seed: int = 0, config: TrainConfig | None = None, on_check=None) -> Trained:
    """Train on every configuration of a labelled swarm, or of a list of labelled swarms of one
    geometry and any layouts (their validation split included)."""
    config = TrainConfig() if config is None else config
    swarms = swarm if isinstance(swarm, (list, tuple)) else [swarm]
    sets = [TrainingSet(graph_of(s, config.slots), configurations(s)) for s in swarms]
    return train_sets(sets, seed, config, on_check)


def predict_swarm(trained: Trained, swarm) -> tuple[np.ndarray, np.ndarray]:
    """(Gamma, y), each (N, n), for every configuration of ``swarm``."""
    return predict(trained, graph_of(swarm, trained.spec.slots), configurations(swarm))


def learned_predictor(
    swarm, seed: int = 0, config: TrainConfig | None = None, on_check=None
) -> Predictor:
    """The learned model over the labelled ``swarm`` as a :class:`Predictor`: ``fit`` trains on
    the rows of a mask (N,), ``predict`` gives (Gamma, y) of test configurations (a Swarm)."""

    def fit_rows(train_mask) -> Trained:
        return fit(swarm.rows(np.flatnonzero(np.asarray(train_mask))), seed, config, on_check)

    def predict_rows(trained: Trained, tests) -> Prediction:
        return Prediction(*predict_swarm(trained, tests))

    return Predictor(fit=fit_rows, predict=predict_rows)
