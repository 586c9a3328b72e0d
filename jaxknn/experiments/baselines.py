"""Baselines scored on the method's own splits, so a method that does not beat them is seen.

- ``always_converges``: y = 1 for every robot.
- ``training_rate``: y[j] = 1 if robot j's convergence rate over the split's training rows,
  u[j] / (u[j] + v[j]) (assigned entries only), exceeds the threshold q.
- the paper's global (unlocalised) distance is the method itself with ``localised=False``.
"""

from __future__ import annotations

import numpy as np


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
