"""The training-rate baseline, worked by hand."""

import numpy as np

from jaxknn.experiments.baselines import training_rate_prediction, training_rates


def test_training_rates_by_hand():
    converged = np.array([[1, 0], [1, 1], [0, 1], [1, 0]], bool)
    assigned = np.array([[1, 1], [1, 0], [1, 1], [1, 1]], bool)
    test_rows = np.array([[0], [3]])
    rates = training_rates(converged, assigned, test_rows)
    # split 0 trains on rows 1..3: robot 0: 1,0,1 -> 2/3; robot 1: (unassigned), 1, 0 -> 1/2
    # split 1 trains on rows 0..2: robot 0: 1,1,0 -> 2/3; robot 1: 0, (unassigned), 1 -> 1/2
    np.testing.assert_allclose(rates, [[2 / 3, 1 / 2], [2 / 3, 1 / 2]])
    y = training_rate_prediction(converged, assigned, test_rows, q=0.5)
    assert y.shape == (2, 1, 2)
    np.testing.assert_array_equal(y[:, 0], [[True, False], [True, False]])  # 1/2 > 0.5 is false


def test_best_threshold_equals_the_brute_force_choice():
    """The counts-based threshold choice picks what scoring every threshold's predictions
    with metric_block picks (the first of the best), on random labels with unassigned rows."""
    from jaxknn.experiments.baselines import best_training_rate_threshold
    from jaxknn.metrics import metric_block

    rng = np.random.default_rng(0)
    for _ in range(5):
        converged = rng.random((60, 9)) < rng.uniform(0.2, 0.9, 9)
        assigned = rng.random((60, 9)) < 0.9
        test_rows = np.stack([rng.permutation(60)[:7] for _ in range(4)])
        thresholds = np.round(np.arange(0, 101) * 0.01, 2)
        groups = np.full(9, 6)
        scores = []
        for q in thresholds:
            y = training_rate_prediction(converged, assigned, test_rows, q)
            block = metric_block(y, converged[test_rows], assigned[test_rows], groups)
            value = block["pooled"]["balanced_accuracy"]
            scores.append(-1.0 if value is None else value)
        expected = thresholds[int(np.argmax(scores))]
        assert best_training_rate_threshold(converged, assigned, test_rows, thresholds) == expected
