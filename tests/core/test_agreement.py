"""The JAX pipeline against the independent NumPy reference, in float64, to 1e-9."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from jaxknn import reference
from jaxknn.experiments.cv import Labelled, cross_validate, make_splits, split_keys
from jaxknn.experiments.knn import SearchOptions, knn_predictor, predict_plan
from jaxknn.layout import neighbourhoods
from jaxknn.predict import Setting
from jaxknn.search import history_from_arrays, neighbour_arrays
from tests.helpers import PITCH, history, layout

CASES = [
    # kind, n robots, N configurations, k, alpha, beta, q, duplicates, localised
    ("lattice", 7, 1, 1, 1.0, 1.0, 0.47, 0, True),
    ("lattice", 19, 40, 40, 0.9, 1.1, 0.5, 5, True),
    ("holes", 30, 120, 13, 1.0, 0.85, 0.43, 20, True),
    ("jittered", 37, 200, 7, 1.2, 0.8, 0.61, 30, True),
    ("loners", 24, 60, 1, 0.7, 1.3, 0.5, 10, True),
    ("lattice", 61, 300, 64, 1.0, 1.0, 0.52, 40, True),
    ("holes", 19, 80, 9, 1.05, 0.95, 0.5, 15, False),
]


def _compare(gamma_jax, y_jax, gamma_ref, y_ref, q):
    np.testing.assert_allclose(gamma_jax, gamma_ref, rtol=0, atol=1e-9)
    decided = np.abs(gamma_ref - q) > 1e-9  # exactly-at-q values may round either way
    np.testing.assert_array_equal(y_jax[decided], y_ref[decided].astype(bool))


@pytest.mark.parametrize("kind,n,n_configs,k,alpha,beta,q,duplicates,localised", CASES)
def test_predict_agrees_with_reference(
    kind, n, n_configs, k, alpha, beta, q, duplicates, localised
):
    rng = np.random.default_rng(n * 1000 + n_configs)
    centers = layout(kind, n, rng)
    targets, converged, assigned = history(centers, n_configs, rng, duplicates)
    plan = history(centers, 9, rng)[0]
    plan[3] = targets[0]  # a test configuration that equals a training row exactly
    nb = neighbour_arrays(neighbourhoods(centers, PITCH))
    hist = history_from_arrays(targets, converged, assigned, dtype=jnp.float64)
    setting = Setting(k, alpha, beta, q)
    gamma, y = predict_plan(hist, nb, plan, setting, SearchOptions(localised, chunk=4))
    gamma_ref, y_ref = reference.predict(
        targets,
        converged,
        assigned,
        plan,
        centers,
        PITCH,
        k,
        alpha,
        beta,
        q,
        localised=localised,
    )
    _compare(gamma, y, gamma_ref, y_ref, q)


@pytest.mark.parametrize(
    "kind,n,n_configs,test_size,iterations,k",
    [
        ("lattice", 19, 60, 7, 3, 13),
        ("jittered", 30, 150, 20, 4, 50),
        ("holes", 25, 41, 40, 2, 1),  # one training row only
    ],
)
def test_cross_validation_agrees_with_reference(kind, n, n_configs, test_size, iterations, k):
    rng = np.random.default_rng(7 + n)
    centers = layout(kind, n, rng)
    targets, converged, assigned = history(centers, n_configs, rng, duplicates=n_configs // 5)
    nb = neighbour_arrays(neighbourhoods(centers, PITCH))
    hist = history_from_arrays(targets, converged, assigned, dtype=jnp.float64)
    setting = Setting(k, 0.9, 1.1, 0.45)
    predictor = knn_predictor(hist, nb, setting, SearchOptions(chunk=5))
    splits = make_splits(split_keys(3, iterations), n_configs, test_size)
    result = cross_validate(predictor, Labelled(targets, converged, assigned), splits)
    gamma_ref, y_ref = reference.cross_validate(
        targets, converged, assigned, centers, PITCH, list(result.test_rows), k, 0.9, 1.1, 0.45
    )
    _compare(result.gamma, result.prediction, gamma_ref, y_ref, 0.45)
    np.testing.assert_array_equal(result.truth, converged[result.test_rows])


def test_splits_are_uniform_disjoint_and_seeded():
    splits = make_splits(split_keys(0, 200), 30, 5)
    rows = np.asarray(splits.test_rows)
    assert all(len(set(r)) == 5 for r in rows)
    assert not np.asarray(splits.train_mask)[np.arange(200)[:, None], rows].any()
    assert np.asarray(splits.train_mask).sum(axis=1).tolist() == [25] * 200
    counts = np.bincount(rows.ravel(), minlength=30)
    assert counts.min() > 10 and counts.max() < 60  # mean 33.3: every row gets drawn
    again = make_splits(split_keys(0, 200), 30, 5)
    np.testing.assert_array_equal(np.asarray(again.test_rows), rows)
    other = make_splits(split_keys(1, 200), 30, 5)
    assert not np.array_equal(np.asarray(other.test_rows), rows)
    prefix = make_splits(split_keys(0, 3), 30, 5)
    np.testing.assert_array_equal(np.asarray(prefix.test_rows), rows[:3])
