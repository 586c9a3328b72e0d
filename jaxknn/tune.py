"""Gradient tuning of the correctors and q with optax, scored on a held-out split.

The search is done once (label counts at a fixed k for every cross-validation job); Gamma is
then a smooth function of the per-robot corrector c[j] (w'[j] = c[j] w[j]):

    Gamma[j] = sum_{p : j in nu(p)} c1 / (c1 + c[j] w[j] c0) / eta[j].

The decision 1[Gamma > q] is replaced by sigmoid((Gamma - q) / T), T annealed geometrically from
``T_START`` to ``T_END``, which makes soft confusion counts and a differentiable objective
(balanced accuracy, F1, or balanced accuracy with a penalty 10 relu(floor - TPR)). Three
parametrisations:

- ``abq``: c[j] = alpha for robots in total neighbourhoods, beta otherwise; and q.
- ``per-neighbour-count``: one corrector per neighbour count (counts of
  ``TOTAL_NEIGHBOUR_COUNT`` = 6 or more share one); q.
- ``per-robot``: one corrector per robot, L2-regularised toward 1 (``REGULARISATION`` times the
  mean of (log c)^2); q.

Correctors are optimised as log c (so they stay > 0) and q as a logit.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxknn.layout import TOTAL_NEIGHBOUR_COUNT
from jaxknn.metrics import rate_formulas
from jaxknn.options import Objective, Parametrisation, choices
from jaxknn.predict import localise, primary_probability
from jaxknn.search import NeighbourArrays

PARAMETRISATIONS = choices(Parametrisation)
OBJECTIVES = choices(Objective)
T_START, T_END = 0.05, 0.005
REGULARISATION = 0.01
TPR_PENALTY = 10.0


class TuningDiverged(ArithmeticError):
    """The optimisation reached a non-finite objective or parameters (the message says where)."""


class TuningCounts(NamedTuple):
    """Everything the closed form needs for J cross-validation jobs at one k.

    hits, valid: (J, n, M) counts c1 and c1 + c0 per neighbourhood and member slot;
    weights: (J, n) w[j] of each job's training set; truth, counted: (J, n) bool.
    """

    hits: jax.Array
    valid: jax.Array
    weights: jax.Array
    truth: jax.Array
    counted: jax.Array


def gamma_from_counts(
    counts: TuningCounts, corrector: jax.Array, neighbours: NeighbourArrays
) -> jax.Array:
    """Gamma (J, n) for a per-robot corrector c (n,): localise(c1 / (c1 + c w c0))."""
    member_weights = (counts.weights * corrector)[:, neighbours.index]
    gamma_hat = primary_probability(counts.hits, counts.valid, member_weights)
    return localise(gamma_hat, neighbours)


def neighbour_group(neighbour_count: np.ndarray) -> np.ndarray:
    """Each robot's corrector group of ``per-neighbour-count``: its neighbour count, those of
    ``TOTAL_NEIGHBOUR_COUNT`` or more in one group."""
    return np.minimum(neighbour_count, TOTAL_NEIGHBOUR_COUNT)


_CORRECTORS = {  # parametrisation -> how many log correctors, from (groups, robots)
    "abq": lambda n_groups, n_robots: 2,
    "per-neighbour-count": lambda n_groups, n_robots: n_groups,
    "per-robot": lambda n_groups, n_robots: n_robots,
}


def initial_params(kind: Parametrisation, n_groups: int, n_robots: int) -> dict:
    """Start from the paper's setting: every corrector 1, q = 0.5."""
    if kind not in _CORRECTORS:
        raise ValueError(f"unknown parametrisation {kind!r}; expected one of {PARAMETRISATIONS}")
    return {
        "log_corrector": jnp.zeros(_CORRECTORS[kind](n_groups, n_robots)),
        "logit_q": jnp.zeros(()),
    }


def robot_corrector(
    kind: Parametrisation, params: dict, total: jax.Array, group: jax.Array
) -> jax.Array:
    """The per-robot corrector c (n,) of a parametrisation."""
    values = jnp.exp(params["log_corrector"])
    if kind == "abq":
        return jnp.where(total, values[0], values[1])
    if kind == "per-neighbour-count":
        return values[group]
    return values


def _soft_ratio(numerator: jax.Array, denominator: jax.Array) -> jax.Array:
    return numerator / jnp.maximum(denominator, 1.0)


_OBJECTIVES = {  # objective -> its value from the soft rates and the TPR floor
    "balanced_accuracy": lambda rates, floor: rates["balanced_accuracy"],
    "f1": lambda rates, floor: rates["f1"],
    "balanced_accuracy_at_tpr": lambda rates, floor: (
        rates["balanced_accuracy"] - TPR_PENALTY * jax.nn.relu(floor - rates["tpr"])
    ),
}


def soft_objective(
    gamma: jax.Array,
    q: jax.Array,
    counts: TuningCounts,
    objective: Objective,
    temperature: jax.Array,
    tpr_floor: float,
) -> jax.Array:
    """The smooth objective from soft decisions sigmoid((Gamma - q) / T): the rates of
    :func:`jaxknn.metrics.rate_formulas` on soft counts, denominators clamped to >= 1."""
    decided = jax.nn.sigmoid((gamma - q) / temperature)
    positive = (counts.truth & counts.counted).astype(gamma.dtype)
    negative = (~counts.truth & counts.counted).astype(gamma.dtype)
    tp, fn = jnp.sum(decided * positive), jnp.sum((1 - decided) * positive)
    fp, tn = jnp.sum(decided * negative), jnp.sum((1 - decided) * negative)
    return _OBJECTIVES[objective](rate_formulas(tp, fp, tn, fn, _soft_ratio), tpr_floor)


class TuneConfig(NamedTuple):
    """What to tune and how: the parametrisation, the objective (and its TPR floor), Adam's
    steps and learning rate."""

    kind: Parametrisation = "abq"
    objective: Objective = "balanced_accuracy"
    tpr_floor: float = 0.8
    steps: int = 300
    learning_rate: float = 0.05


DEFAULT_TUNING = TuneConfig()


def tune(
    counts: TuningCounts,
    neighbours: NeighbourArrays,
    neighbour_count: np.ndarray,
    config: TuneConfig = DEFAULT_TUNING,
) -> tuple[dict, list[float]]:
    """Adam on the annealed surrogate; returns the final params and the objective history."""
    if config.objective not in OBJECTIVES:
        raise ValueError(f"unknown objective {config.objective!r}; expected one of {OBJECTIVES}")
    kind = config.kind
    group = jnp.asarray(neighbour_group(neighbour_count), jnp.int32)
    params = initial_params(kind, TOTAL_NEIGHBOUR_COUNT + 1, len(neighbour_count))
    optimiser = optax.adam(config.learning_rate)
    state = optimiser.init(params)
    temperatures = jnp.geomspace(T_START, T_END, config.steps)

    def loss(params: dict, temperature: jax.Array) -> jax.Array:
        corrector = robot_corrector(kind, params, neighbours.total, group)
        gamma = gamma_from_counts(counts, corrector, neighbours)
        q = jax.nn.sigmoid(params["logit_q"])
        value = soft_objective(gamma, q, counts, config.objective, temperature, config.tpr_floor)
        penalty = 0.0
        if kind == "per-robot":
            penalty = REGULARISATION * jnp.mean(params["log_corrector"] ** 2)
        return -value + penalty

    @jax.jit
    def step(carry, temperature):
        params, state = carry
        value, grads = jax.value_and_grad(loss)(params, temperature)
        updates, state = optimiser.update(grads, state, params)
        return (optax.apply_updates(params, updates), state), -value

    (params, _), history = jax.lax.scan(step, (params, state), temperatures)
    _check_finite(params, np.asarray(history), config.steps)
    return params, np.asarray(history).tolist()


def _check_finite(params: dict, history: np.ndarray, steps: int) -> None:
    """Refuse (:class:`TuningDiverged`) a run whose objective or parameters left the finite
    range, naming the first non-finite step."""
    bad = np.flatnonzero(~np.isfinite(history))
    if bad.size:
        raise TuningDiverged(
            f"the optimisation diverged: the objective is not finite from step {bad[0] + 1} "
            f"of {steps}"
        )
    correctors = np.exp(np.asarray(params["log_corrector"], float))
    q = np.asarray(params["logit_q"], float)
    if not (np.all(np.isfinite(correctors)) and np.all(correctors > 0) and np.isfinite(q)):
        raise TuningDiverged("the optimisation diverged: the correctors over- or underflow")


def describe(kind: Parametrisation, params: dict, neighbour_count: np.ndarray) -> dict:
    """Tuned values in plain numbers: alpha / beta, per-group or per-robot correctors, q."""
    values = np.exp(np.asarray(params["log_corrector"], float))
    q = float(jax.nn.sigmoid(params["logit_q"]))
    if kind == "abq":
        return {"alpha": float(values[0]), "beta": float(values[1]), "q": q}
    if kind == "per-neighbour-count":
        present = sorted({int(c) for c in neighbour_group(neighbour_count)})
        return {"corrector_by_neighbour_count": {str(c): float(values[c]) for c in present}, "q": q}
    return {
        "corrector_per_robot": values.tolist(),
        "corrector_summary": {
            "min": float(values.min()),
            "median": float(np.median(values)),
            "max": float(values.max()),
        },
        "q": q,
    }
