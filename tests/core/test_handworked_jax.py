"""The hand-worked cases of test_reference_handworked.py, through the JAX path (float64).

A 3-robot line with pitch 1 and 4 training configurations; each number is worked by hand in
test_reference_handworked.py (same data, same expected values), so both implementations are held
to the hand-computed arithmetic, not only to each other.
"""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxknn.experiments.knn import SearchOptions, predict_plan
from jaxknn.layout import neighbourhoods
from jaxknn.predict import Setting, training_weights
from jaxknn.search import history_from_arrays, neighbour_arrays

LINE = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
D = np.array([[0, 0, 3], [1, 1, 0], [5, 0, 0], [2, 2, 2]], dtype=np.float64)
G = np.array([[1, 0, 1], [0, 1, 1], [1, 1, 0], [0, 1, 0]], dtype=bool)


def line_gamma(k, alpha, beta, q, localised=True):
    targets = LINE[None] + np.stack([D, np.zeros_like(D)], axis=-1)
    history = history_from_arrays(targets, G, np.ones(G.shape, bool), dtype=jnp.float64)
    neighbours = neighbour_arrays(neighbourhoods(LINE, 1.0))
    return predict_plan(history, neighbours, LINE[None], Setting(k, alpha, beta, q),
                        SearchOptions(localised))  # fmt: skip


def test_weights_by_hand():
    # u = [2, 3, 2], v = [2, 1, 2] -> w = [1, 3, 1]
    targets = LINE[None] + np.stack([D, np.zeros_like(D)], axis=-1)
    history = history_from_arrays(targets, G, np.ones(G.shape, bool), dtype=jnp.float64)
    np.testing.assert_array_equal(training_weights(history, jnp.ones(4, bool), jnp.float64),
                                  [1.0, 3.0, 1.0])  # fmt: skip


@pytest.mark.parametrize(
    "k,alpha,beta,q,localised,gamma,y",
    [
        (2, 7.0, 1.0, 0.49, True, [0.5, 0.5, 0.75], [1, 1, 1]),
        (2, 7.0, 1.0, 0.5, True, [0.5, 0.5, 0.75], [0, 0, 1]),  # Gamma == q gives 0
        (2, 7.0, 0.5, 0.61, True, [2 / 3, 3 / 5, 5 / 6], [1, 0, 1]),
        (2, 7.0, 1.0, 0.3, False, [0.5, 0.25, 1.0], [1, 0, 1]),
        (1, 1.0, 1.0, 0.5, True, [0.5, 2 / 3, 0.5], [0, 1, 0]),
    ],
)
def test_line_by_hand(k, alpha, beta, q, localised, gamma, y):
    got_gamma, got_y = line_gamma(k, alpha, beta, q, localised)
    np.testing.assert_allclose(got_gamma, [gamma], rtol=1e-15, atol=0)
    np.testing.assert_array_equal(got_y, [np.array(y, bool)])


def test_alpha_beta_by_own_status_hexagon():
    # centre total (w' = alpha), ring partial (w' = beta); k = N = 2, c1 = c0 = 1
    angles = np.deg2rad(np.arange(6) * 60.0)
    centers = np.vstack([[0.0, 0.0], np.stack([np.cos(angles), np.sin(angles)], axis=1)])
    targets = np.stack([centers, centers + 0.1])
    labels = np.array([[1] * 7, [0] * 7], bool)
    history = history_from_arrays(targets, labels, np.ones((2, 7), bool), dtype=jnp.float64)
    neighbours = neighbour_arrays(neighbourhoods(centers, 1.0))
    gamma, _ = predict_plan(history, neighbours, centers[None], Setting(2, 3.0, 1.0, 0.4))
    np.testing.assert_array_equal(gamma, [[0.25] + [0.5] * 6])


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_a_tie_at_q_is_divided_exactly_in_every_batch(dtype):
    """Slots giving Gamma_hat 0, 0, 1, 1, 1 (eta 5): Gamma = 3 / 5, which rounds to the q = 0.6
    of a grid, so y = 0. One configuration or a batch of them (vmap), the division by eta is a
    true one: multiplying by 1/5 gives 3 * (1/5) > 0.6 and y = 1 in a batch (XLA did that)."""
    import jax

    from jaxknn.predict import robot_probability

    hits = jnp.asarray([[0, 0, 1, 1, 1, 1, 1]], jnp.int32)  # the last two slots are masked
    valid = jnp.ones((1, 7), jnp.int32)
    mask = jnp.asarray([[True] * 5 + [False] * 2])
    eta, w = jnp.asarray([5], jnp.int32), jnp.asarray([0.8], dtype)
    one = robot_probability(hits, valid, w, mask, eta)
    batch = jax.jit(jax.vmap(lambda h: robot_probability(h, valid, w, mask, eta)))(
        jnp.stack([hits] * 3)
    )
    q = jnp.asarray(0.6, dtype)
    for gamma in (one[0], *batch[:, 0]):
        assert gamma == jnp.asarray(3.0, dtype) / jnp.asarray(5.0, dtype)
        assert not gamma > q
