"""The best vectorised NumPy predictor we could write, as an honest opponent for the benchmark.

Robot-major (n, N) float64 arrays, the neighbourhood sum as row gathers, exact top-k with
``np.partition`` (k-th value) + ties to the lower row + a stable sort of the k chosen, then the
closed form of algorithm.md §5-7. One test configuration at a time (its (n, N) working set).
"""

from __future__ import annotations

import numpy as np


def smallest_rows(delta: np.ndarray, k: int) -> np.ndarray:
    """Indices of the k smallest of each row, ascending by (value, index): exact ties."""
    kth = np.partition(delta, k - 1, axis=1)[:, k - 1 : k]
    less = delta < kth
    equal = delta == kth
    need = k - less.sum(axis=1, keepdims=True)
    chosen = less | (equal & (np.cumsum(equal, axis=1) <= need))
    cols = np.nonzero(chosen)[1].reshape(delta.shape[0], k)  # ascending columns per row
    values = np.take_along_axis(delta, cols, axis=1)
    order = np.argsort(values, axis=1, kind="stable")
    return np.take_along_axis(cols, order, axis=1)


class Model:
    """Training arrays (robot-major) and neighbourhoods for repeated predictions."""

    def __init__(self, targets, converged, assigned, nbhd):
        self.x = np.ascontiguousarray(targets[..., 0].T, dtype=np.float64)
        self.y = np.ascontiguousarray(targets[..., 1].T, dtype=np.float64)
        self.hit = np.ascontiguousarray((converged & assigned).T)
        self.assigned = np.ascontiguousarray(assigned.T)
        self.index, self.mask = nbhd.index, nbhd.mask
        self.reverse, self.eta, self.total = nbhd.reverse_slot, nbhd.eta, nbhd.total

    def predict(self, test, train_mask, k, alpha=1.0, beta=1.0, q=0.5, localised=True):
        """(Gamma, y) of one test configuration ``test`` (n, 2) on rows where ``train_mask``."""
        counted = self.assigned & train_mask[None, :]
        u = (self.hit & counted).sum(axis=1).astype(np.float64)
        v = counted.sum(axis=1) - u
        w = np.where(v == 0, u, u / np.where(v == 0, 1, v))
        w = w * np.where(self.total, alpha, beta)
        d = np.hypot(self.x - test[:, 0:1], self.y - test[:, 1:2])
        if localised:
            delta = d.copy()
            for slot in range(1, self.index.shape[1]):
                delta += np.where(self.mask[:, slot, None], d[self.index[:, slot]], 0.0)
        else:
            delta = d.sum(axis=0, keepdims=True)
        delta[:, ~train_mask] = np.inf
        rows = smallest_rows(delta, k)
        rows = np.broadcast_to(rows, (len(test), k))
        members = self.index[:, :, None]
        c1 = self.hit[members, rows[:, None, :]].sum(axis=-1)
        valid = self.assigned[members, rows[:, None, :]].sum(axis=-1)
        c0 = valid - c1
        den = c1 + w[self.index] * c0
        gamma_hat = np.where(den > 0, c1 / np.where(den > 0, den, 1), 0.0)
        gathered = np.where(self.mask, gamma_hat[self.index, self.reverse], 0.0)
        gamma = gathered.sum(axis=1) / self.eta
        return gamma, gamma > q
