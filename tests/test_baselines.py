"""The training-rate baseline, worked by hand."""

import numpy as np

from jaxknn.baselines import training_rate_prediction, training_rates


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
