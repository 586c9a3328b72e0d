"""The closed form in k, alpha, beta and q on top of one search (algorithm.md §2, §5-7).

Weights from the training rows only:

    u[j] = #(training rows with j assigned and converged),  v[j] = #(j assigned) - u[j],
    w[j] = u[j] if v[j] = 0 else u[j] / v[j],

corrected by j's own status: w'[j] = alpha w[j] if j is in a total neighbourhood, else beta w[j].
For neighbourhood p and member j over its k nearest rows, with c1 converged and c0 not converged
(unassigned entries are ignored, so c1 + c0 <= k):

    Gamma_hat_p[j] = c1 / (c1 + w'[j] c0)     (0 where the denominator is 0),
    Gamma[j]       = sum_{p : j in nu(p)} Gamma_hat_p[j] / eta[j],
    y[j]           = 1 if Gamma[j] > q else 0.

Every predictor (this k-NN, the learned one of :mod:`jaxknn.learned`) is reached through one
small protocol, :class:`Predictor`, as optax reaches every transformation through
``GradientTransformation(init, update)``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxknn.search import History, NeighbourArrays, SearchResult


class Prediction(NamedTuple):
    """What a predictor says of T test configurations: Gamma (T, n) and y (T, n) bool."""

    gamma: Any
    decision: Any


class Predictor(NamedTuple):
    """(fit on training rows) -> (Gamma for test configurations): one small protocol, many
    instances (the k-NN: :func:`jaxknn.experiments.knn.knn_predictor`; the learned model:
    :func:`jaxknn.learned.learned_predictor`).

    ``fit(train_mask)``: a fitted pytree from the rows of the predictor's history selected by
    ``train_mask`` (N,) bool. ``predict(fitted, tests)``: the :class:`Prediction` of the test
    configurations ``tests`` (a :class:`jaxknn.io.dataset.Swarm` of the same layout).
    Cross-validation, prediction and the reports never ask which instance they hold.
    """

    fit: Callable[[Any], Any]
    predict: Callable[[Any, Any], Prediction]


class Setting(NamedTuple):
    """One point of the predictor's hyperparameters (k <= the search's k_max)."""

    k: int | jax.Array
    alpha: float | jax.Array = 1.0
    beta: float | jax.Array = 1.0
    q: float | jax.Array = 0.5


def training_weights(history: History, train_mask: jax.Array, dtype=jnp.float32) -> jax.Array:
    """w[j] = u/v (or u where v = 0) over the training rows selected by ``train_mask`` (N,)."""
    counted = history.assigned & train_mask[None, :]
    u = jnp.sum(history.converged & counted, axis=1).astype(dtype)
    v = jnp.sum(counted, axis=1).astype(dtype) - u
    return jnp.where(v == 0, u, u / jnp.where(v == 0, 1, v))


def corrected_weights(
    weights: jax.Array, neighbours: NeighbourArrays, alpha: jax.Array, beta: jax.Array
) -> jax.Array:
    """w'[j] = alpha w[j] for robots in a total neighbourhood, beta w[j] otherwise."""
    return weights * jnp.where(neighbours.total, alpha, beta).astype(weights.dtype)


def primary_probability(hits: jax.Array, valid: jax.Array, member_weights: jax.Array) -> jax.Array:
    """Gamma_hat = c1 / (c1 + w' c0) with c0 = valid - c1; 0 where the denominator is 0."""
    c1 = hits.astype(member_weights.dtype)
    c0 = valid.astype(member_weights.dtype) - c1
    denominator = c1 + member_weights * c0
    return jnp.where(denominator > 0, c1 / jnp.where(denominator > 0, denominator, 1), 0.0)


def slot_mean(per_slot: jax.Array, mask: jax.Array, eta: jax.Array) -> jax.Array:
    """Mean over the neighbourhoods of each robot: ``per_slot (..., n, M)`` in robot view
    (``[j, m]`` is what the neighbourhood ``index[j, m]`` says of j), ``mask (n, M)``, ``eta (n,)``.

    The sum runs slot by slot so that every batch shape rounds alike (sweeps equal evaluations
    exactly), and the division by eta is a true division in every batch shape: divided by a
    broadcast eta, XLA multiplies by 1/eta in a batch (3 * (1/5) > 0.6 = 3 / 5, measured), so
    eta is first made an array of the sum's own shape.
    """
    summed = per_slot[..., 0]
    for slot in range(1, per_slot.shape[-1]):
        summed = summed + jnp.where(mask[:, slot], per_slot[..., slot], 0.0)
    return summed / (eta.astype(per_slot.dtype) + 0.0 * summed)


def localise(gamma_hat: jax.Array, neighbours: NeighbourArrays) -> jax.Array:
    """Gamma[j] = mean of Gamma_hat_p[j] over the eta[j] neighbourhoods p that contain j.

    ``gamma_hat`` is ``(..., n, M)`` (neighbourhood, slot); the result is ``(..., n)``.
    """
    gathered = gamma_hat[..., neighbours.index, neighbours.reverse_slot]
    return slot_mean(gathered, neighbours.mask, neighbours.eta)


def robot_view(result: SearchResult, neighbours: NeighbourArrays) -> tuple[jax.Array, jax.Array]:
    """The cumulative counts rearranged per robot: ``[j, m, r]`` counts robot j among the first
    r + 1 rows of neighbourhood ``index[j, m]``; each (n, M, k_max). Localisation then needs no
    gather per setting."""
    view = (neighbours.index, neighbours.reverse_slot)
    return result.hits[view], result.valid[view]


def robot_probability(
    hits: jax.Array, valid: jax.Array, corrected: jax.Array, mask: jax.Array, eta: jax.Array
) -> jax.Array:
    """Gamma (..., n) from robot-view counts at one k, ``(..., n, M)``, and w' (..., n)."""
    gamma_hat = primary_probability(hits, valid, corrected[..., None])
    return slot_mean(gamma_hat, mask, eta)


def decide(gamma: jax.Array, q: jax.Array) -> jax.Array:
    """The decision filter y = 1[Gamma > q]."""
    return gamma > q


def probability(
    result: SearchResult,
    weights: jax.Array,
    neighbours: NeighbourArrays,
    k: int | jax.Array,
    alpha: jax.Array,
    beta: jax.Array,
) -> jax.Array:
    """Final probability Gamma (n,) at any k <= k_max from one search's cumulative counts."""
    corrected = corrected_weights(weights, neighbours, alpha, beta)
    index = jnp.asarray(k) - 1
    hits, valid = (jnp.take(counts, index, axis=-1) for counts in robot_view(result, neighbours))
    return robot_probability(hits, valid, corrected, neighbours.mask, neighbours.eta)


def predict(
    result: SearchResult, weights: jax.Array, neighbours: NeighbourArrays, setting: Setting
) -> tuple[jax.Array, jax.Array]:
    """(Gamma, y) of every robot of one test configuration at one setting."""
    gamma = probability(result, weights, neighbours, setting.k, setting.alpha, setting.beta)
    return gamma, decide(gamma, setting.q)
