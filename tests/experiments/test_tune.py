"""Gradient tuning: the closed form on stored counts, and the held-out comparison with the grid."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxknn.cli import main
from jaxknn.experiments.cv import Labelled, cross_validate, make_splits, split_keys
from jaxknn.experiments.knn import Jobs, counts_for_jobs, knn_predictor
from jaxknn.layout import neighbourhoods
from jaxknn.predict import Setting, training_weights
from jaxknn.search import history_from_arrays, neighbour_arrays
from jaxknn.tune import TuningCounts, gamma_from_counts, robot_corrector, soft_objective
from tests.helpers import PITCH, history, layout


def test_gamma_from_counts_equals_predict_and_has_gradients():
    rng = np.random.default_rng(3)
    centers = layout("holes", 30, rng)
    targets, converged, assigned = history(centers, 90, rng, duplicates=5)
    nb = neighbourhoods(centers, PITCH)
    neighbours = neighbour_arrays(nb)
    hist = history_from_arrays(targets, converged, assigned, dtype=jnp.float64)
    splits = make_splits(split_keys(1, 3), 90, 10)
    rows = np.asarray(splits.test_rows).reshape(-1)
    job_split = np.repeat(np.arange(3), 10)
    hits, valid = counts_for_jobs(
        hist, neighbours, Jobs(targets[rows], job_split, splits.train_mask), 9
    )
    weights = jax.vmap(lambda m: training_weights(hist, m, jnp.float64))(splits.train_mask)
    counts = TuningCounts(
        jnp.asarray(hits, jnp.float64), jnp.asarray(valid, jnp.float64),
        weights[jnp.asarray(job_split)], jnp.asarray(converged[rows]), jnp.asarray(assigned[rows]),
    )  # fmt: skip
    params = {"log_corrector": jnp.log(jnp.array([1.1, 0.85])), "logit_q": jnp.zeros(())}
    corrector = robot_corrector("abq", params, neighbours.total, None)
    gamma = gamma_from_counts(counts, corrector, neighbours)
    predictor = knn_predictor(hist, neighbours, Setting(9, 1.1, 0.85, 0.5))
    expected = cross_validate(predictor, Labelled(targets, converged, assigned), splits).gamma
    expected = expected.reshape(-1, expected.shape[-1])
    np.testing.assert_allclose(gamma, expected, rtol=0, atol=1e-12)

    def objective(log_corrector):
        c = robot_corrector("abq", {"log_corrector": log_corrector}, neighbours.total, None)
        g = gamma_from_counts(counts, c, neighbours)
        return soft_objective(g, 0.5, counts, "balanced_accuracy", jnp.asarray(0.02), 0.8)

    grad = jax.grad(objective)(params["log_corrector"])
    assert np.all(np.isfinite(grad)) and np.any(grad != 0)


@pytest.mark.parametrize("kind", ["abq", "per-neighbour-count"])
def test_tuned_abq_is_within_half_a_point_of_the_grid_on_held_out(tmp_path, kind):
    out = tmp_path / "t.json"
    assert main(["tune", "--params", kind, "--quiet", "--json", str(out), "--iterations", "8"]) == 0
    result = json.loads(out.read_text())
    grid = result["grid_best"]["heldout"]["pooled"]["balanced_accuracy"]
    abq = (result["tuned"] if kind == "abq" else result["abq"])["heldout"]["pooled"]
    assert abq["balanced_accuracy"] >= grid - 0.005
    assert result["heldout_configurations"] == 400
    if kind == "per-neighbour-count":
        assert set(result["tuned"]["values"]["corrector_by_neighbour_count"]) == {
            "3",
            "4",
            "5",
            "6",
        }
