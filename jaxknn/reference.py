"""Plain NumPy reference implementation of the prediction algorithm.

This module is an independent, deliberately simple reading of ``spec/algorithm.md`` (steps 1-7,
and the train/test split of step 8). It uses Python loops and float64 throughout, imports neither
JAX nor anything else from ``jaxknn``, and exists so that the fast implementation can be checked
against it. Clarity is preferred over speed: use it on small data only.

Notation: n robots; N training configurations; ``targets[i, j] = (x, y)`` is the target of robot
j in configuration i; ``labels[i, j]`` in {0, 1} (1 = converged); ``assigned[i, j]`` is False
for a robot without a target in that configuration (dataset-format.md).

The reading implemented, step by step, including the decisions fixed by the project:

1. Neighbourhoods. ``nu(p)`` is ``[p]`` followed by every other robot whose centre is *strictly*
   closer than ``radius_factor * pitch_mm`` to p's centre, in ascending robot index. A robot is
   *total* when it has 6 or more neighbours (``len(nu(p)) - 1 >= 6``), otherwise *partial*.
   ``eta[j]`` is the number of neighbourhoods that contain j, counted directly.
2. Weights, from the training rows only. ``u[j]`` = sum of ``labels[i, j]`` over the rows i where
   robot j is assigned; ``v[j]`` = (number of rows where j is assigned) - ``u[j]``;
   ``w[j] = u[j]`` if ``v[j] == 0`` else ``u[j] / v[j]``. The corrected weight is
   ``w'[j] = alpha * w[j]`` if robot j *itself* is total, else ``beta * w[j]``, whatever the
   neighbourhood being scored.
3. Distance, per neighbourhood: ``Delta_p(T, i) = sum over j in nu(p) of ||T[j] - P[i, j]||_2``.
   Targets of unassigned robots enter the distance as they are (they are folded tip positions).
   Each norm is ``math.hypot`` and each sum is ``math.fsum`` (exactly rounded), so the value does
   not depend on summation order. With ``localised=False`` the paper's global distance is used
   instead: ``Delta(T, i) = sum over all robots j``; every neighbourhood then selects the same k
   rows, and steps 5 and 6 are applied unchanged.
4. Top-k: the k training rows with the smallest ``Delta_p``; ties go to the lower row index
   (a stable argsort over the rows in ascending file order).
5. Primary probability, for each j in nu(p), over the k selected rows: ``c1`` = number of those
   rows where j is assigned and converged, ``c0`` = number where j is assigned and not converged
   (unassigned rows are ignored, so ``c1 + c0 <= k``);
   ``Gamma_hat_p[j] = c1 / (c1 + w'[j] * c0)``, and 0 where that denominator is 0.
6. Localisation: ``Gamma[j] = (sum over p with j in nu(p) of Gamma_hat_p[j]) / eta[j]``.
7. Decision filter: ``y[j] = 1`` if ``Gamma[j] > q`` (strictly), else 0.
8. Cross-validation split: for iteration r the test rows are ``test_indices[r]`` (in that
   order) and the training rows are all other rows in ascending order; weights come from the
   training rows of that iteration only.

Only ``k`` is validated (``1 <= k <= number of training rows``, else ``ValueError``).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "neighbourhoods",
    "eta",
    "is_total",
    "training_weights",
    "predict",
    "cross_validate",
]


def neighbourhoods(
    centers: np.ndarray, pitch_mm: float, radius_factor: float = 1.5
) -> list[list[int]]:
    """nu(p) for every robot p: ``[p]`` then the robots strictly closer than the radius."""
    centers = np.asarray(centers, dtype=np.float64)
    n = centers.shape[0]
    radius = float(radius_factor) * float(pitch_mm)
    result: list[list[int]] = []
    for p in range(n):
        members = [p]
        for j in range(n):
            if j == p:
                continue
            d = math.hypot(centers[j, 0] - centers[p, 0], centers[j, 1] - centers[p, 1])
            if d < radius:
                members.append(j)
        result.append(members)
    return result


def eta(nbhds: list[list[int]]) -> np.ndarray:
    """Number of neighbourhoods that contain robot j, for each j."""
    n = len(nbhds)
    counts = np.zeros(n, dtype=np.int64)
    for members in nbhds:
        for j in members:
            counts[j] += 1
    return counts


def is_total(nbhds: list[list[int]]) -> np.ndarray:
    """True for a robot with 6 or more neighbours (its own neighbourhood is total)."""
    return np.array([len(members) - 1 >= 6 for members in nbhds], dtype=bool)


def training_weights(labels: np.ndarray, assigned: np.ndarray) -> np.ndarray:
    """w[j] = u[j] if v[j] == 0 else u[j] / v[j], counting assigned entries only."""
    labels = np.asarray(labels)
    assigned = np.asarray(assigned, dtype=bool)
    n_rows, n = labels.shape
    w = np.zeros(n, dtype=np.float64)
    for j in range(n):
        u = 0
        n_assigned = 0
        for i in range(n_rows):
            if assigned[i, j]:
                n_assigned += 1
                u += int(labels[i, j])
        v = n_assigned - u
        w[j] = float(u) if v == 0 else u / v
    return w


def _distance(test_config: np.ndarray, train_config: np.ndarray, robots: list[int]) -> float:
    """sum over j in robots of ||test_config[j] - train_config[j]||_2 (exactly rounded sum)."""
    return math.fsum(
        math.hypot(
            float(test_config[j, 0]) - float(train_config[j, 0]),
            float(test_config[j, 1]) - float(train_config[j, 1]),
        )
        for j in robots
    )


def _select_k(distances: np.ndarray, k: int) -> np.ndarray:
    """Indices of the k smallest distances; ties to the lower index."""
    order = np.argsort(np.asarray(distances, dtype=np.float64), kind="stable")
    return order[:k]


def _primary_probability(
    rows: np.ndarray, j: int, labels: np.ndarray, assigned: np.ndarray, w_corrected: float
) -> float:
    """Gamma_hat[j] = c1 / (c1 + w' c0) over the selected rows; 0 where the denominator is 0."""
    c1 = 0
    c0 = 0
    for i in rows:
        if not assigned[i, j]:
            continue
        if labels[i, j] == 1:
            c1 += 1
        else:
            c0 += 1
    denominator = c1 + w_corrected * c0
    if denominator == 0:
        return 0.0
    return c1 / denominator


def predict(
    train_targets: np.ndarray,
    train_labels: np.ndarray,
    train_assigned: np.ndarray,
    test_targets: np.ndarray,
    centers: np.ndarray,
    pitch_mm: float,
    k: int,
    alpha: float,
    beta: float,
    q: float,
    radius_factor: float = 1.5,
    localised: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Predict Gamma (T, n) float64 and y (T, n) int for each test configuration.

    ``train_targets`` (N, n, 2), ``train_labels`` (N, n) 0/1 and ``train_assigned`` (N, n) bool
    are the training rows in ascending file order (row order decides distance ties).
    ``test_targets`` is (T, n, 2).
    """
    train_targets = np.asarray(train_targets, dtype=np.float64)
    train_labels = np.asarray(train_labels).astype(np.int64)
    train_assigned = np.asarray(train_assigned, dtype=bool)
    test_targets = np.asarray(test_targets, dtype=np.float64)
    n_train, n = train_labels.shape
    k = int(k)
    if k < 1 or k > n_train:
        raise ValueError(
            f"k must be between 1 and the number of training rows ({n_train}); got {k}"
        )

    nbhds = neighbourhoods(centers, pitch_mm, radius_factor)
    counts = eta(nbhds)
    total = is_total(nbhds)
    w = training_weights(train_labels, train_assigned)
    w_corrected = np.array(
        [alpha * w[j] if total[j] else beta * w[j] for j in range(n)], dtype=np.float64
    )

    n_test = test_targets.shape[0]
    gamma = np.zeros((n_test, n), dtype=np.float64)
    for t in range(n_test):
        sums = _probability_sums(test_targets[t], train_targets, train_labels, train_assigned,
                                 w_corrected, nbhds, k, localised)  # fmt: skip
        gamma[t] = sums / np.asarray(counts, np.float64)
    y = (gamma > q).astype(np.int64)
    return gamma, y


def _probability_sums(
    test_config, train_targets, train_labels, train_assigned, w_corrected, nbhds, k, localised
) -> np.ndarray:
    """Per robot j, the sum over the neighbourhoods p holding j of its primary probability
    from p's k nearest training rows (by the localised distance of p, or the global one)."""
    n_train, n = train_labels.shape
    if not localised:
        everyone = list(range(n))
        global_d = np.array([_distance(test_config, train_targets[i], everyone)
                             for i in range(n_train)])  # fmt: skip
        global_rows = _select_k(global_d, k)
    sums = np.zeros(n, dtype=np.float64)
    for p in range(n):
        members = nbhds[p]
        if localised:
            d = np.array([_distance(test_config, train_targets[i], members)
                          for i in range(n_train)])  # fmt: skip
            rows = _select_k(d, k)
        else:
            rows = global_rows
        for j in members:
            sums[j] += _primary_probability(rows, j, train_labels, train_assigned, w_corrected[j])
    return sums


def cross_validate(
    targets: np.ndarray,
    labels: np.ndarray,
    assigned: np.ndarray,
    centers: np.ndarray,
    pitch_mm: float,
    test_indices: list[np.ndarray],
    k: int,
    alpha: float,
    beta: float,
    q: float,
    radius_factor: float = 1.5,
    localised: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Run ``predict`` once per iteration r with test rows ``test_indices[r]``.

    The training rows of iteration r are all rows not in ``test_indices[r]``, in ascending order.
    Returns gamma (R, S, n) float64 and y (R, S, n) int, rows in the order of ``test_indices[r]``.
    """
    targets = np.asarray(targets, dtype=np.float64)
    labels = np.asarray(labels)
    assigned = np.asarray(assigned, dtype=bool)
    n_rows = labels.shape[0]
    n = labels.shape[1]
    if len(test_indices) == 0:
        return np.zeros((0, 0, n), dtype=np.float64), np.zeros((0, 0, n), dtype=np.int64)
    gammas = []
    ys = []
    for test_rows in test_indices:
        test_rows = np.asarray(test_rows, dtype=np.int64)
        test_set = {int(i) for i in test_rows}
        train_rows = np.array([i for i in range(n_rows) if i not in test_set], dtype=np.int64)
        g, yy = predict(
            targets[train_rows],
            labels[train_rows],
            assigned[train_rows],
            targets[test_rows],
            centers,
            pitch_mm,
            k,
            alpha,
            beta,
            q,
            radius_factor=radius_factor,
            localised=localised,
        )
        gammas.append(g)
        ys.append(yy)
    return np.stack(gammas), np.stack(ys)
