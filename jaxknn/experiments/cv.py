"""Monte Carlo cross-validation (algorithm.md §8) and the chunked search + predict driver.

How a seed becomes the splits (stable across versions, since it uses only JAX's threefry bits):
iteration r draws ``jax.random.bits(jax.random.fold_in(jax.random.key(seed), r), (N,), uint32)``
and its test set is the ``test_size`` rows with the smallest of those 32-bit keys (a stable
sort, ties to the lower row index), in that order; every other row is its training set, weights
included. Iterations are independent of each other and of ``iterations``: asking for 30
iterations gives the 15 of a 15-iteration run followed by 15 more.

Any predictor is cross-validated through the one protocol of :class:`jaxknn.predict.Predictor`:
per split, ``fit`` on its training rows, then ``predict`` its test rows. A predictor runs its
test configurations in fixed-size chunks (:func:`run_in_chunks`), so memory does not grow with
their number.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from jaxknn import limits
from jaxknn.experiments.checks import ExperimentError, check_memory, check_positive_int
from jaxknn.predict import Predictor
from jaxknn.progress import Tick
from jaxknn.splits import (
    HOLDOUT_STREAM,
    Splits,
    holdout_rows,
    make_splits,
    run_in_chunks,
    split_keys,
)

DEFAULT_CHUNK = 8
__all__ = ["HOLDOUT_STREAM", "Splits", "holdout_rows", "make_splits", "run_in_chunks", "split_keys"]


class Labelled(NamedTuple):
    """Labelled configurations as plain arrays, configuration-major: targets (N, n, 2),
    converged and assigned (N, n) bool; what the experiments read of a
    :class:`jaxknn.io.dataset.Swarm`, for data that is not in a file."""

    targets: np.ndarray
    converged: np.ndarray
    assigned: np.ndarray

    @property
    def n_configs(self) -> int:
        return len(self.targets)

    def rows(self, index) -> Labelled:
        return Labelled(*(np.asarray(a)[index] for a in self))


class CrossValidation(NamedTuple):
    """Per iteration r and test slot s: the row tested, Gamma, y, truth and whether counted."""

    test_rows: np.ndarray  # (I, S)
    gamma: np.ndarray  # (I, S, n)
    prediction: np.ndarray  # (I, S, n) bool
    truth: np.ndarray  # (I, S, n) bool
    counted: np.ndarray  # (I, S, n) bool: assigned robots only


def monte_carlo_splits(seed: int, n_configs: int, iterations: int, test_size: int) -> Splits:
    """The paper's splits: ``iterations`` test sets of ``test_size`` rows (see the module's
    docstring for how a seed becomes them); checked on entry."""
    check_positive_int("iterations", iterations)
    check_positive_int("test_size", test_size)
    if test_size >= n_configs:
        raise ExperimentError(
            "test_size",
            test_size,
            f"leaves no training set ({n_configs} configurations in the dataset)",
        )
    check_memory(
        "making the splits",
        limits.splits_bytes(iterations, n_configs),
        {"iterations": iterations, "test_size": test_size},
    )
    return make_splits(split_keys(seed, iterations), n_configs, test_size)


def cross_validate(
    predictor: Predictor,
    data,
    splits: Splits,
    on_split: Tick | None = None,
) -> CrossValidation:
    """Any predictor on the splits of a labelled swarm ``data``: per split r, ``fit`` on its
    training mask and ``predict`` its test rows. ``on_split(done, total)`` counts configurations."""
    test_rows = np.asarray(splits.test_rows)
    expected = (len(test_rows), data.n_configs)
    if test_rows.ndim != 2 or np.asarray(splits.train_mask).shape != expected:
        raise ExperimentError(
            "splits", None, f"of shape {test_rows.shape} do not fit {data.n_configs} rows"
        )
    gammas, decisions = [], []
    for r, rows in enumerate(test_rows):
        fitted = predictor.fit(splits.train_mask[r])
        prediction = predictor.predict(fitted, data.rows(rows))
        gammas.append(np.asarray(prediction.gamma))
        decisions.append(np.asarray(prediction.decision, bool))
        if on_split is not None:
            on_split((r + 1) * test_rows.shape[1], test_rows.size)
    return CrossValidation(
        test_rows=test_rows,
        gamma=np.stack(gammas),
        prediction=np.stack(decisions),
        truth=data.converged[test_rows],
        counted=data.assigned[test_rows],
    )
