"""Baselines scored on the method's own splits, so a method that does not beat them is seen.

- ``always_converges``: y = 1 for every robot.
- ``training_rate``: y[j] = 1 if robot j's convergence rate over the split's training rows,
  u[j] / (u[j] + v[j]) (assigned entries only), exceeds the threshold q.
- the paper's global (unlocalised) distance is the method itself with ``localised=False``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from jaxknn.experiments.checks import check_choice
from jaxknn.options import BaselineLevel
from jaxknn.predict import Predictor, Setting
from jaxknn.progress import Tick


def training_rates(
    converged: np.ndarray, assigned: np.ndarray, test_rows: np.ndarray
) -> np.ndarray:
    """Per split, each robot's training convergence rate: ``(I, n)``; 0 with no assigned row.

    From whole-history counts less each split's test rows (test rows are distinct within a
    split): u_r[j] = U[j] - sum_{s} (converged & assigned)[test_rows[r, s], j], likewise v."""
    hits_all = np.sum(converged & assigned, axis=0)
    total_all = np.sum(assigned, axis=0)
    hits = hits_all - np.sum(converged[test_rows] & assigned[test_rows], axis=1)
    total = total_all - np.sum(assigned[test_rows], axis=1)
    return np.where(total > 0, hits / np.maximum(total, 1), 0.0)


def best_training_rate_threshold(
    converged: np.ndarray, assigned: np.ndarray, test_rows: np.ndarray, thresholds: np.ndarray
) -> float:
    """The first threshold q of ``thresholds`` with the highest pooled balanced accuracy of the
    training-rate baseline on the test rows; the first one when it is undefined (one class).

    A robot's decision is constant over a split, so with P[r, j] and M[r, j] its converged and
    not-converged test entries: tp(q) = sum P 1[rate > q], tn(q) = sum M 1[rate <= q]."""
    counted = assigned[test_rows]
    positives = np.sum(converged[test_rows] & counted, axis=1)  # (I, n)
    negatives = np.sum(~converged[test_rows] & counted, axis=1)
    total_p, total_m = int(positives.sum()), int(negatives.sum())
    if total_p == 0 or total_m == 0:
        return float(thresholds[0])
    above = training_rates(converged, assigned, test_rows)[None] > thresholds[:, None, None]
    tp = np.sum(np.where(above, positives, 0), axis=(1, 2))
    tn = np.sum(np.where(above, 0, negatives), axis=(1, 2))
    balanced = (tp / total_p + tn / total_m) / 2
    return float(thresholds[int(np.argmax(balanced))])


def training_rate_prediction(
    converged: np.ndarray, assigned: np.ndarray, test_rows: np.ndarray, q: float
) -> np.ndarray:
    """y (I, S, n) of the training-rate baseline at threshold q."""
    rates = training_rates(converged, assigned, test_rows)
    return np.broadcast_to((rates > q)[:, None, :], (*test_rows.shape, converged.shape[1]))


class Baselines(NamedTuple):
    """The baselines' metric blocks on the method's splits (``global_distance`` None unless
    asked for); :meth:`as_json` gives the layout of the commands' JSON."""

    always_converges: dict
    training_rate: dict
    training_rate_q: float
    global_distance: dict | None = None
    global_setting: Setting | None = None

    def as_json(self) -> dict:
        result = {
            "always_converges": {"metrics": self.always_converges},
            "training_rate": {"q": self.training_rate_q, "metrics": self.training_rate},
        }
        if self.global_distance is not None:
            result["global_distance"] = {
                "setting": self.global_setting._asdict(),
                "metrics": self.global_distance,
            }
        return result


THRESHOLDS = np.arange(101) / 100  # the training-rate baseline's thresholds 0:1:0.01


def compute_baselines(
    data,
    neighbour_count: np.ndarray,
    splits,
    level: BaselineLevel = "cheap",
    unlocalised: tuple[Predictor, Setting] | None = None,
    on_split: Tick | None = None,
) -> Baselines | None:
    """The baselines on the method's own ``splits`` of the labelled swarm ``data``.

    ``cheap`` (arithmetic on the labels): always converges; each robot's training convergence
    rate against its own best threshold in 0:1:0.01 (chosen by pooled balanced accuracy on
    these same folds, which can only flatter it). ``all`` adds ``unlocalised``, the paper's
    global distance (a k-NN predictor and its setting: a second full search) where given;
    ``none`` gives None."""
    from jaxknn.experiments.cv import cross_validate
    from jaxknn.metrics import metric_block

    check_choice("level", level, BaselineLevel)
    if level == "none":
        return None
    test_rows = np.asarray(splits.test_rows)
    truth, counted = data.converged[test_rows], data.assigned[test_rows]

    def block(prediction):
        return metric_block(prediction, truth, counted, neighbour_count)

    thresholds = THRESHOLDS
    best_q = best_training_rate_threshold(data.converged, data.assigned, test_rows, thresholds)
    rate_prediction = training_rate_prediction(data.converged, data.assigned, test_rows, best_q)
    result = Baselines(block(np.ones_like(truth)), block(rate_prediction), best_q)
    if level == "all" and unlocalised is not None:
        predictor, setting = unlocalised
        found = cross_validate(predictor, data, splits, on_split)
        result = result._replace(global_distance=block(found.prediction), global_setting=setting)
    return result
