"""jaxknn: predict which robots of an astrobot swarm reach their targets.

The method is the weighted, neighbourhood-localised k-NN of Macktoobian, Basciani, Gillet and
Kneib, "Data-Driven Convergence Prediction of Astrobots Swarms". The public API below is pure
JAX where it computes (``search.search``, ``probability``, ``predict.predict``,
``training_weights``, ``make_splits``, ``simulate_batch``): the functions compose inside a
user's ``jit``, ``vmap`` and ``grad``. Names are imported lazily, so ``import jaxknn`` is cheap.
The three functions named like their modules are reached through them: ``jaxknn.search.search``,
``jaxknn.predict.predict`` and ``jaxknn.tune.tune``.

    jaxknn.layout:            Geometry, MOONS, SDSS, hex_lattice, read_centers_csv, neighbourhoods
    jaxknn.io.dataset:        Swarm, read_swarm, write_swarm, merge_swarms, DatasetError
    jaxknn.search:            History, NeighbourArrays, SearchResult, history_from_arrays,
                              neighbour_arrays, (search.search)
    jaxknn.predict:           Setting, Predictor, Prediction (the predictor protocol),
                              training_weights, corrected_weights, primary_probability,
                              localise, decide, probability, (predict.predict)
    jaxknn.experiments.cv:    Splits, Labelled, split_keys, make_splits, cross_validate
    jaxknn.experiments.knn:   knn_predictor, predict_plan, SearchOptions, Fitted
    jaxknn.experiments.sweep: Grid, parse_range, make_groups, sweep_counts, grid_confusion,
                              run_sweep
    jaxknn.experiments.evaluate, .tune: evaluate, heldout_tuning
    jaxknn.metrics:           confusion_counts, rates, metric_block
    jaxknn.tune:              TuningCounts, gamma_from_counts, soft_objective, (tune.tune)
    jaxknn.distributed:       training_mesh, shard_history, sharded_search
    jaxknn.learned:           TrainConfig, Trained, learned_predictor, (learned.fit,
                              learned.predict_swarm, learned.features, learned.init,
                              learned.apply, learned.train, learned.predict)
    jaxknn.simulator.controller: simulate_batch, SimulationOptions, SimulationResult,
                              ControllerContext,
                              ControllerState, controller_context, initial_state,
                              controller_step (one pure time step), controller_result
    jaxknn.kinematics:        random_targets, forward, inverse
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_EXPORTS = {
    "jaxknn.layout": (
        "Geometry",
        "MOONS",
        "SDSS",
        "hex_lattice",
        "read_centers_csv",
        "neighbourhoods",
    ),
    "jaxknn.io.dataset": ("Swarm", "read_swarm", "write_swarm", "merge_swarms", "DatasetError"),
    "jaxknn.search": (
        "History",
        "NeighbourArrays",
        "SearchResult",
        "history_from_arrays",
        "neighbour_arrays",
    ),
    "jaxknn.predict": (
        "Setting",
        "Predictor",
        "Prediction",
        "training_weights",
        "corrected_weights",
        "primary_probability",
        "localise",
        "decide",
        "probability",
    ),
    "jaxknn.experiments.cv": (
        "Splits",
        "Labelled",
        "split_keys",
        "make_splits",
        "cross_validate",
    ),
    "jaxknn.experiments.knn": ("knn_predictor", "predict_plan", "SearchOptions", "Fitted"),
    "jaxknn.metrics": ("confusion_counts", "rates", "metric_block"),
    "jaxknn.experiments.sweep": (
        "Grid",
        "parse_range",
        "make_groups",
        "sweep_counts",
        "grid_confusion",
        "run_sweep",
    ),
    "jaxknn.experiments.evaluate": ("evaluate",),
    "jaxknn.experiments.tuning": ("heldout_tuning",),
    "jaxknn.tune": ("TuningCounts", "gamma_from_counts", "soft_objective"),
    "jaxknn.distributed": ("training_mesh", "shard_history", "sharded_search"),
    "jaxknn.simulator.controller": (
        "simulate_batch",
        "SimulationOptions",
        "SimulationResult",
        "ControllerContext",
        "ControllerState",
        "controller_context",
        "initial_state",
        "controller_step",
        "controller_result",
    ),
    "jaxknn.kinematics": ("random_targets", "forward", "inverse"),
    "jaxknn.learned": ("TrainConfig", "Trained", "learned_predictor"),
}
_WHERE = {name: module for module, names in _EXPORTS.items() for name in names}
__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name in ("search", "predict", "tune", *(m.split(".")[1] for m in _EXPORTS)):
        return importlib.import_module(f"jaxknn.{name}")
    if name in _WHERE:
        value = getattr(importlib.import_module(_WHERE[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'jaxknn' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(list(globals()) + __all__)
