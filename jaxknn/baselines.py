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
    """Per split, each robot's training convergence rate: ``(I, n)``; 0 with no assigned row."""
    rates = []
    for rows in test_rows:
        train = np.ones(len(converged), bool)
        train[rows] = False
        counted = assigned[train]
        hits = (converged[train] & counted).sum(axis=0)
        total = counted.sum(axis=0)
        rates.append(np.where(total > 0, hits / np.maximum(total, 1), 0.0))
    return np.stack(rates)


def training_rate_prediction(
    converged: np.ndarray, assigned: np.ndarray, test_rows: np.ndarray, q: float
) -> np.ndarray:
    """y (I, S, n) of the training-rate baseline at threshold q."""
    rates = training_rates(converged, assigned, test_rows)
    return np.broadcast_to((rates > q)[:, None, :], (*test_rows.shape, converged.shape[1]))
