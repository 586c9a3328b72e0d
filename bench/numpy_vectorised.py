"""The best vectorised NumPy predictor we could write, as an honest opponent for the benchmark.

What a competent NumPy user would write: robot-major (n, N) float32 arrays (the precision the
JAX path runs in), the training axis in blocks of ``BLOCK`` rows so that one block's distances
and neighbourhood sums (n x BLOCK float32, about 1 MB) stay in the cache, the neighbourhood sum
as row gathers, and the exact top-k per block by ``np.argpartition`` (k-th value, ties to the
lower row kept by a stable sort of the candidates), merged across blocks. Then the closed form
of algorithm.md §5-7 in float64. One test configuration at a time.
"""

from __future__ import annotations

import numpy as np

BLOCK = 512  # training rows per block: n x BLOCK float32 distances stay in the L2 cache


def smallest_rows(delta: np.ndarray, k: int) -> np.ndarray:
    """Indices of the k smallest of each row, ascending by (value, index): exact ties."""
    if k >= delta.shape[1]:
        return np.argsort(delta, axis=1, kind="stable")[:, :k]
    part = np.argpartition(delta, k - 1, axis=1)[:, :k]
    kth = np.take_along_axis(delta, part, axis=1).max(axis=1, keepdims=True)
    less = delta < kth
    need = k - less.sum(axis=1, keepdims=True)
    equal = delta == kth
    chosen = less | (equal & (np.cumsum(equal, axis=1) <= need))
    cols = np.nonzero(chosen)[1].reshape(delta.shape[0], k)  # ascending columns per row
    order = np.argsort(np.take_along_axis(delta, cols, axis=1), axis=1, kind="stable")
    return np.take_along_axis(cols, order, axis=1)


def _merge(values, rows, new_values, new_rows, k):
    """The k smallest (value, row) of two candidate sets whose rows are all lower in the first."""
    both_values = np.concatenate([values, new_values], axis=1)
    both_rows = np.concatenate([rows, new_rows], axis=1)
    keep = smallest_rows(both_values, min(k, both_values.shape[1]))  # ties to the lower row
    return np.take_along_axis(both_values, keep, 1), np.take_along_axis(both_rows, keep, 1)


class Model:
    """Training arrays (robot-major) and neighbourhoods for repeated predictions."""

    def __init__(self, targets, converged, assigned, nbhd):
        self.x = np.ascontiguousarray(targets[..., 0].T, dtype=np.float32)
        self.y = np.ascontiguousarray(targets[..., 1].T, dtype=np.float32)
        self.hit = np.ascontiguousarray((converged & assigned).T)
        self.assigned = np.ascontiguousarray(assigned.T)
        self.index, self.mask = nbhd.index, nbhd.mask
        self.reverse, self.eta, self.total = nbhd.reverse_slot, nbhd.eta, nbhd.total

    def delta(self, test, start, stop, train_mask, localised):
        """Delta_p over training rows start:stop (n or 1, stop - start), +inf off the mask."""
        dx = self.x[:, start:stop] - test[:, 0:1].astype(np.float32)
        dy = self.y[:, start:stop] - test[:, 1:2].astype(np.float32)
        d = np.sqrt(dx * dx + dy * dy)
        if localised:
            delta = d.copy()
            for slot in range(1, self.index.shape[1]):
                delta += np.where(self.mask[:, slot, None], d[self.index[:, slot]], 0.0)
        else:
            delta = d.sum(axis=0, keepdims=True)
        delta[:, ~train_mask[start:stop]] = np.inf
        return delta

    def rows(self, test, train_mask, k, localised=True):
        """Exact top-k rows per neighbourhood, block by block over the training axis."""
        values = rows = None
        for start in range(0, self.x.shape[1], BLOCK):
            stop = min(start + BLOCK, self.x.shape[1])
            delta = self.delta(test, start, stop, train_mask, localised)
            local = smallest_rows(delta, min(k, stop - start))
            local_values = np.take_along_axis(delta, local, 1)
            if values is None:
                values, rows = local_values, local + start
            else:
                values, rows = _merge(values, rows, local_values, local + start, k)
        return rows

    def predict(self, test, train_mask, k, alpha=1.0, beta=1.0, q=0.5, localised=True):
        """(Gamma, y) of one test configuration ``test`` (n, 2) on rows where ``train_mask``."""
        counted = self.assigned & train_mask[None, :]
        u = (self.hit & counted).sum(axis=1).astype(np.float64)
        v = counted.sum(axis=1) - u
        w = np.where(v == 0, u, u / np.where(v == 0, 1, v))
        w = w * np.where(self.total, alpha, beta)
        rows = np.broadcast_to(self.rows(test, train_mask, k, localised), (len(test), k))
        members = self.index[:, :, None]
        c1 = self.hit[members, rows[:, None, :]].sum(axis=-1)
        valid = self.assigned[members, rows[:, None, :]].sum(axis=-1)
        c0 = valid - c1
        den = c1 + w[self.index] * c0
        gamma_hat = np.where(den > 0, c1 / np.where(den > 0, den, 1), 0.0)
        gathered = np.where(self.mask, gamma_hat[self.index, self.reverse], 0.0)
        gamma = gathered.sum(axis=1) / self.eta
        return gamma, gamma > q
