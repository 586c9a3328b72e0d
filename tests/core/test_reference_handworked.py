"""Hand-worked cases for the NumPy reference (jaxknn/reference.py), one per formula of
spec/algorithm.md. Every expected number below was worked out by hand; the comments show how.

The main case is a 3-robot line, pitch 1, centres (0,0), (1,0), (2,0):
    nu(0) = [0, 1], nu(1) = [1, 0, 2], nu(2) = [2, 1]; eta = [2, 3, 2]; all partial.
The test configuration T puts each robot's target on its centre. Training row i puts robot j's
target at T[j] + (d[i][j], 0), so ||T[j] - P[i, j]|| = d[i][j] exactly:

         d (robot 0, 1, 2)    labels g (robot 0, 1, 2)
    row0   0  0  3              1  0  1
    row1   1  1  0              0  1  1
    row2   5  0  0              1  1  0
    row3   2  2  2              0  1  0

Weights: u = [2, 3, 2], v = [2, 1, 2], w = [1, 3, 1].
Distances per neighbourhood (row0..row3):
    nu(0) = [0,1]:   0, 2, 5, 4  -> order 0, 1, 3, 2
    nu(1) = [1,0,2]: 3, 2, 5, 6  -> order 1, 0, 2, 3
    nu(2) = [2,1]:   3, 1, 0, 4  -> order 2, 1, 0, 3
    global:          same as nu(1) (all three robots)
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from jaxknn import reference as ref

LINE = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
D = np.array([[0, 0, 3], [1, 1, 0], [5, 0, 0], [2, 2, 2]], dtype=np.float64)
G = np.array([[1, 0, 1], [0, 1, 1], [1, 1, 0], [0, 1, 0]])


def line_train():
    targets = LINE[None, :, :] + np.stack([D, np.zeros_like(D)], axis=-1)
    return targets, G.copy(), np.ones(G.shape, dtype=bool)


def line_test():
    return LINE[None, :, :].copy()


def hexagon():
    # centre robot 0 and six robots on the unit circle at 0, 60, ..., 300 degrees
    angles = np.deg2rad(np.arange(6) * 60.0)
    ring = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    return np.vstack([[0.0, 0.0], ring])


# ---------------------------------------------------------------- step 1: neighbourhoods


def test_neighbourhoods_line():
    # 0-1 and 1-2 at distance 1 < 1.5; 0-2 at distance 2 >= 1.5
    assert ref.neighbourhoods(LINE, 1.0) == [[0, 1], [1, 0, 2], [2, 1]]


def test_neighbourhoods_radius_factor_parameter():
    # factor 2.5: radius 2.5 > 2, so everybody is everybody's neighbour; own index first,
    # the others ascending
    assert ref.neighbourhoods(LINE, 1.0, radius_factor=2.5) == [[0, 1, 2], [1, 0, 2], [2, 0, 1]]
    # factor 0.5: radius 0.5 < 1, nobody has a neighbour
    assert ref.neighbourhoods(LINE, 1.0, radius_factor=0.5) == [[0], [1], [2]]
    # the radius scales with the pitch: pitch 2, factor 1.5 -> radius 3 > 2
    assert ref.neighbourhoods(LINE, 2.0) == [[0, 1, 2], [1, 0, 2], [2, 0, 1]]


def test_neighbourhoods_strictly_closer():
    # distance exactly 1.5 = 1.5 * pitch is NOT a neighbour; 1.6 * pitch makes it one
    centers = np.array([[0.0, 0.0], [1.5, 0.0]])
    assert ref.neighbourhoods(centers, 1.0) == [[0], [1]]
    assert ref.neighbourhoods(centers, 1.0, radius_factor=1.6) == [[0, 1], [1, 0]]


def test_neighbourhoods_isolated_robot_and_eta():
    # robot 2 is far away from everybody: nu(2) = [2], eta[2] = 1
    centers = np.array([[0.0, 0.0], [1.0, 0.0], [10.0, 10.0]])
    nb = ref.neighbourhoods(centers, 1.0)
    assert nb == [[0, 1], [1, 0], [2]]
    np.testing.assert_array_equal(ref.eta(nb), [2, 2, 1])
    np.testing.assert_array_equal(ref.is_total(nb), [False, False, False])


def test_neighbourhoods_hexagon_total_and_partial():
    # centre: six neighbours at distance 1 -> total. Ring robot j: centre and its two ring
    # neighbours at distance 1; the next ones are at sqrt(3) = 1.73 > 1.5 -> 3 neighbours.
    nb = ref.neighbourhoods(hexagon(), 1.0)
    assert nb[0] == [0, 1, 2, 3, 4, 5, 6]
    assert nb[1] == [1, 0, 2, 6]
    assert nb[2] == [2, 0, 1, 3]
    assert nb[4] == [4, 0, 3, 5]
    assert nb[6] == [6, 0, 1, 5]
    np.testing.assert_array_equal(ref.eta(nb), [7, 4, 4, 4, 4, 4, 4])
    np.testing.assert_array_equal(ref.is_total(nb), [True] + [False] * 6)


def test_neighbourhoods_irregular_more_than_six():
    # centre plus 8 robots on the unit circle every 45 degrees. Ring-ring distances:
    # 45 deg -> 2 sin(22.5) = 0.77, 90 deg -> 2 sin(45) = 1.41 (both < 1.5),
    # 135 deg -> 1.85, 180 deg -> 2 (not neighbours).
    # Centre: 8 neighbours (total, |nu| = 9 > 7). Ring robot: centre + 4 = 5 (partial).
    angles = np.deg2rad(np.arange(8) * 45.0)
    centers = np.vstack([[0.0, 0.0], np.stack([np.cos(angles), np.sin(angles)], axis=1)])
    nb = ref.neighbourhoods(centers, 1.0)
    assert nb[0] == list(range(9))
    assert nb[1] == [1, 0, 2, 3, 7, 8]  # ring index 0: ring neighbours 1, 2, 6, 7 -> robots
    assert nb[5] == [5, 0, 3, 4, 6, 7]
    np.testing.assert_array_equal(ref.eta(nb), [9] + [6] * 8)
    np.testing.assert_array_equal(ref.is_total(nb), [True] + [False] * 8)


def test_is_total_threshold_six():
    # hand-written neighbourhoods: 6 neighbours -> total, 5 -> partial, 7 -> total
    nb = [[0, 1, 2, 3, 4, 5, 6], [1, 0, 2, 3, 4, 5], [2, 0, 1, 3, 4, 5, 6, 7]]
    np.testing.assert_array_equal(ref.is_total(nb), [True, False, True])


def test_eta_counts_memberships():
    # eta counts neighbourhoods containing j (here asymmetric on purpose to check it counts)
    nb = [[0, 1, 2], [1], [2, 0]]
    np.testing.assert_array_equal(ref.eta(nb), [2, 2, 2])


# ---------------------------------------------------------------- step 2: weights


def test_weights_all_assigned():
    # u = [2, 3, 2], v = [4-2, 4-3, 4-2] = [2, 1, 2] -> w = [1, 3, 1]
    w = ref.training_weights(G, np.ones(G.shape, dtype=bool))
    np.testing.assert_array_equal(w, [1.0, 3.0, 1.0])


def test_weights_v_zero_and_u_zero():
    labels = np.array([[1, 1, 0], [1, 0, 0], [1, 1, 0], [1, 1, 0]])
    # robot 0: u = 4, v = 0 -> w = u = 4; robot 1: u = 3, v = 1 -> 3; robot 2: u = 0, v = 4 -> 0
    w = ref.training_weights(labels, np.ones(labels.shape, dtype=bool))
    np.testing.assert_array_equal(w, [4.0, 3.0, 0.0])


def test_weights_unassigned_entries_ignored():
    labels = np.array([[1, 1, 0], [1, 0, 0], [1, 1, 0], [1, 1, 1]])
    assigned = np.ones(labels.shape, dtype=bool)
    assigned[1, 1] = False  # robot 1: its only 0 is ignored -> u = 3, v = 3 - 3 = 0 -> w = 3
    assigned[3, 2] = False  # robot 2: its only 1 is ignored -> u = 0, v = 3 -> w = 0
    assigned[0, 0] = False  # robot 0: u = 3, v = 3 - 3 = 0 -> w = 3
    w = ref.training_weights(labels, assigned)
    np.testing.assert_array_equal(w, [3.0, 3.0, 0.0])
    # a robot never assigned: u = 0, v = 0 -> w = u = 0
    w = ref.training_weights(labels, np.zeros(labels.shape, dtype=bool))
    np.testing.assert_array_equal(w, [0.0, 0.0, 0.0])
    # mixed: robot 0 labels 1, 0, 1, 0 with row 3 unassigned -> u = 2, v = 1 -> w = 2
    labels = np.array([[1], [0], [1], [0]])
    assigned = np.array([[True], [True], [True], [False]])
    np.testing.assert_array_equal(ref.training_weights(labels, assigned), [2.0])


# ---------------------------------------------------------------- step 3: distance


def test_distance_per_neighbourhood():
    t = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    # displacements (3, 4) -> 5, (0, 0) -> 0, (5, 12) -> 13
    p = np.array([[3.0, 4.0], [1.0, 0.0], [7.0, 12.0]])
    assert ref._distance(t, p, [0, 1]) == 5.0
    assert ref._distance(t, p, [1, 0, 2]) == 18.0
    assert ref._distance(t, p, [2, 1]) == 13.0
    assert ref._distance(t, p, [2]) == 13.0
    # Euclidean, not squared and not L1: (1, 1) -> sqrt(2)
    assert ref._distance(np.zeros((1, 2)), np.ones((1, 2)), [0]) == math.sqrt(2.0)


# ---------------------------------------------------------------- step 4: top-k


def test_select_k_ties_to_lower_index():
    d = np.array([2.0, 1.0, 1.0, 0.5, 1.0])
    np.testing.assert_array_equal(ref._select_k(d, 1), [3])
    np.testing.assert_array_equal(ref._select_k(d, 2), [3, 1])
    np.testing.assert_array_equal(ref._select_k(d, 3), [3, 1, 2])
    np.testing.assert_array_equal(ref._select_k(d, 4), [3, 1, 2, 4])
    np.testing.assert_array_equal(ref._select_k(np.ones(6), 3), [0, 1, 2])


def test_predict_top_k_exact_tie_goes_to_lower_row():
    # one robot. Test target (0, 0). Rows 0 and 1 are both at distance exactly 5 ((3,4) and
    # (-4,3)); row 2 at 6. k = 1 must pick row 0.
    centers = np.array([[0.0, 0.0]])
    train = np.array([[[3.0, 4.0]], [[-4.0, 3.0]], [[0.0, 6.0]]])
    test = np.array([[[0.0, 0.0]]])
    assigned = np.ones((3, 1), dtype=bool)
    # labels 0, 1, 1: u = 2, v = 1, w = 2. Row 0 only: c1 = 0, c0 = 1 -> 0 / (0 + 2) = 0
    g, y = ref.predict(
        train,
        np.array([[0], [1], [1]]),
        assigned,
        test,
        centers,
        1.0,
        k=1,
        alpha=1.0,
        beta=1.0,
        q=0.5,
    )
    np.testing.assert_array_equal(g, [[0.0]])
    np.testing.assert_array_equal(y, [[0]])
    # labels 1, 0, 1: same weights. Row 0 only: c1 = 1, c0 = 0 -> 1
    g, y = ref.predict(
        train,
        np.array([[1], [0], [1]]),
        assigned,
        test,
        centers,
        1.0,
        k=1,
        alpha=1.0,
        beta=1.0,
        q=0.5,
    )
    np.testing.assert_array_equal(g, [[1.0]])
    np.testing.assert_array_equal(y, [[1]])
    # k = 2 takes rows 0, 1 (not 2): labels 1, 0 -> c1 = 1, c0 = 1, w = 2 -> 1 / 3
    g, _ = ref.predict(
        train,
        np.array([[1], [0], [1]]),
        assigned,
        test,
        centers,
        1.0,
        k=2,
        alpha=1.0,
        beta=1.0,
        q=0.5,
    )
    assert g[0, 0] == 1.0 / 3.0


def test_predict_k_validation():
    train, labels, assigned = line_train()
    for k in (0, 5):
        with pytest.raises(ValueError, match="k"):
            ref.predict(
                train, labels, assigned, line_test(), LINE, 1.0, k=k, alpha=1.0, beta=1.0, q=0.5
            )
    # k = N = 4 is allowed: every neighbourhood takes all rows, Gamma_hat = u / (u + w v)
    # = 1 / (1 + w') when w = u / v: robots 0, 2 -> 1/2; robot 1: 3 / (3 + 3 * 1) = 1/2
    g, _ = ref.predict(
        train, labels, assigned, line_test(), LINE, 1.0, k=4, alpha=1.0, beta=1.0, q=0.5
    )
    np.testing.assert_array_equal(g, [[0.5, 0.5, 0.5]])


# ---------------------------------------------- steps 5-7 on the 3-robot line (see top)


def test_line_localised_k2():
    # k = 2: nu(0) -> rows {0, 1}, nu(1) -> rows {1, 0}, nu(2) -> rows {2, 1}.
    # All partial -> w' = beta * w = [1, 3, 1] with beta = 1 (alpha = 7 must not matter).
    # nu(0): j0 labels 1,0 -> 1/(1+1) = 1/2;   j1 labels 0,1 -> 1/(1+3) = 1/4
    # nu(1): j0 -> 1/2; j1 -> 1/4; j2 labels 1,1 -> c0 = 0 -> 1
    # nu(2): j1 labels 1,1 -> 1; j2 labels 1,0 -> 1/(1+1) = 1/2
    # Gamma = [(1/2 + 1/2)/2, (1/4 + 1/4 + 1)/3, (1 + 1/2)/2] = [1/2, 1/2, 3/4]
    train, labels, assigned = line_train()
    g, y = ref.predict(
        train, labels, assigned, line_test(), LINE, 1.0, k=2, alpha=7.0, beta=1.0, q=0.49
    )
    assert g.dtype == np.float64
    np.testing.assert_array_equal(g, [[0.5, 0.5, 0.75]])
    np.testing.assert_array_equal(y, [[1, 1, 1]])


def test_decision_filter_is_strict():
    # same case, q = 0.5: Gamma == q gives 0 -> y = [0, 0, 1]; q = 0.75 -> all 0; q = 0 -> all 1
    train, labels, assigned = line_train()
    for q, expected in ((0.5, [0, 0, 1]), (0.75, [0, 0, 0]), (0.0, [1, 1, 1]), (1.0, [0, 0, 0])):
        _, y = ref.predict(
            train, labels, assigned, line_test(), LINE, 1.0, k=2, alpha=7.0, beta=1.0, q=q
        )
        np.testing.assert_array_equal(y, [expected])


def test_line_beta_scales_partial_weights():
    # beta = 1/2 -> w' = [1/2, 3/2, 1/2]
    # nu(0): j0 1/(1+1/2) = 2/3; j1 1/(1+3/2) = 2/5
    # nu(1): j0 2/3; j1 2/5; j2 1
    # nu(2): j1 1; j2 2/3
    # Gamma = [2/3, (2/5 + 2/5 + 1)/3 = 3/5, (1 + 2/3)/2 = 5/6]
    train, labels, assigned = line_train()
    g, y = ref.predict(
        train, labels, assigned, line_test(), LINE, 1.0, k=2, alpha=7.0, beta=0.5, q=0.61
    )
    np.testing.assert_allclose(g, [[2 / 3, 3 / 5, 5 / 6]], rtol=1e-15, atol=0)
    np.testing.assert_array_equal(y, [[1, 0, 1]])


def test_line_global_delta():
    # localised=False: the global Delta equals Delta over nu(1) -> rows {1, 0} for every p.
    # j0: labels 1,0 -> 1/2 (in both its neighbourhoods) -> 1/2
    # j1: labels 0,1 -> 1/4 in all three -> 1/4
    # j2: labels 1,1 -> 1 -> 1
    train, labels, assigned = line_train()
    g, y = ref.predict(
        train,
        labels,
        assigned,
        line_test(),
        LINE,
        1.0,
        k=2,
        alpha=7.0,
        beta=1.0,
        q=0.3,
        localised=False,
    )
    np.testing.assert_array_equal(g, [[0.5, 0.25, 1.0]])
    np.testing.assert_array_equal(y, [[1, 0, 1]])


def test_line_k1_localised():
    # k = 1: nu(0) -> row 0, nu(1) -> row 1, nu(2) -> row 2.  w' = [1, 3, 1].
    # nu(0) row 0: j0 g=1 -> 1; j1 g=0 -> 0/(0+3) = 0
    # nu(1) row 1: j0 g=0 -> 0; j1 g=1 -> 1; j2 g=1 -> 1
    # nu(2) row 2: j1 g=1 -> 1; j2 g=0 -> 0
    # Gamma = [(1+0)/2, (0+1+1)/3, (1+0)/2] = [1/2, 2/3, 1/2]
    train, labels, assigned = line_train()
    g, y = ref.predict(
        train, labels, assigned, line_test(), LINE, 1.0, k=1, alpha=1.0, beta=1.0, q=0.5
    )
    np.testing.assert_allclose(g, [[0.5, 2 / 3, 0.5]], rtol=1e-15, atol=0)
    np.testing.assert_array_equal(y, [[0, 1, 0]])


def test_several_test_configurations_are_independent():
    # two test rows: the line test T, then T shifted so that it equals training row 2 exactly.
    # Row 1 of the output: T' = P[2], so distance to row i is |d[i][j] - d[2][j]| per robot:
    #   row0 |0-5|,|0-0|,|3-0| = 5,0,3 ; row1 4,1,0 ; row2 0,0,0 ; row3 3,2,2
    #   nu(0): 5, 5, 0, 5 -> rows {2, 0} (tie 0/1/3 at 5 -> lower row 0)
    #   nu(1): 8, 5, 0, 7 -> rows {2, 1}
    #   nu(2): 3, 1, 0, 4 -> rows {2, 1}
    # w' = [1, 3, 1]
    #   nu(0): j0 labels (row2 1, row0 1) -> 1; j1 (1, 0) -> 1/(1+3) = 1/4
    #   nu(1): j0 (1, 0) -> 1/2; j1 (1, 1) -> 1; j2 (0, 1) -> 1/2
    #   nu(2): j1 (1, 1) -> 1; j2 (0, 1) -> 1/2
    # Gamma = [(1 + 1/2)/2, (1/4 + 1 + 1)/3, (1/2 + 1/2)/2] = [3/4, 3/4, 1/2]
    train, labels, assigned = line_train()
    test = np.concatenate([line_test(), train[2:3]], axis=0)
    g, _ = ref.predict(train, labels, assigned, test, LINE, 1.0, k=2, alpha=1.0, beta=1.0, q=0.5)
    np.testing.assert_array_equal(g, [[0.5, 0.5, 0.75], [0.75, 0.75, 0.5]])


# ---------------------------------------------- unassigned entries in predict


def test_unassigned_label_ignored_in_counts():
    # row 1, robot 2 unassigned. Weights robot 2: rows 0, 2, 3 labels 1, 0, 0 -> u = 1, v = 2,
    # w = 1/2; robots 0, 1 unchanged (w = 1, 3). Distances unchanged (the target still counts).
    # nu(1) rows {1, 0}: j2 row1 ignored, row0 g=1 -> c1 = 1, c0 = 0 -> 1
    # nu(2) rows {2, 1}: j2 row2 g=0, row1 ignored -> c1 = 0, c0 = 1 -> 0/(0 + 1/2) = 0
    # Gamma[2] = (1 + 0)/2 = 1/2; Gamma[0], Gamma[1] as in the plain case: 1/2, 1/2
    train, labels, assigned = line_train()
    assigned[1, 2] = False
    for flipped in (1, 0):  # the label of an unassigned entry must not matter
        labels[1, 2] = flipped
        g, _ = ref.predict(
            train, labels, assigned, line_test(), LINE, 1.0, k=2, alpha=1.0, beta=1.0, q=0.5
        )
        np.testing.assert_array_equal(g, [[0.5, 0.5, 0.5]])


def test_unassigned_target_still_enters_distance():
    # row 0, robot 2 unassigned (its target offset d = 3 stays in the distance).
    # Weights robot 2: rows 1, 2, 3 labels 1, 0, 0 -> u = 1, v = 2, w = 1/2.
    # Selections as in the plain case: nu(1) {1, 0}, nu(2) {2, 1}.
    # (If the target were dropped, nu(2) would see row0 at 0, tied with row2 -> {0, 2}.)
    # nu(1): j2 row1 g=1, row0 ignored -> 1
    # nu(2): j2 row2 g=0, row1 g=1 -> 1/(1 + 1/2) = 2/3
    # Gamma[2] = (1 + 2/3)/2 = 5/6
    train, labels, assigned = line_train()
    assigned[0, 2] = False
    g, _ = ref.predict(
        train, labels, assigned, line_test(), LINE, 1.0, k=2, alpha=1.0, beta=1.0, q=0.5
    )
    np.testing.assert_allclose(g, [[0.5, 0.5, 5 / 6]], rtol=1e-15, atol=0)


def test_zero_denominator_gives_zero():
    # robot 2 never assigned: w = 0, c1 = c0 = 0 everywhere -> 0, not NaN
    train, labels, assigned = line_train()
    assigned[:, 2] = False
    g, y = ref.predict(
        train, labels, assigned, line_test(), LINE, 1.0, k=2, alpha=1.0, beta=1.0, q=0.0
    )
    np.testing.assert_array_equal(g, [[0.5, 0.5, 0.0]])
    np.testing.assert_array_equal(y, [[1, 1, 0]])
    # robot 2 never converged: u = 0 -> w = 0; c1 = 0 -> denominator 0 + 0 * c0 = 0 -> 0
    train, labels, assigned = line_train()
    labels[:, 2] = 0
    g, _ = ref.predict(
        train, labels, assigned, line_test(), LINE, 1.0, k=2, alpha=1.0, beta=1.0, q=0.5
    )
    assert g[0, 2] == 0.0
    assert not np.isnan(g).any()


# ---------------------------------------------- alpha vs beta by j's own status


def test_alpha_beta_by_own_status_hexagon():
    # 7-robot hexagon; two training rows: row 0 all converged, row 1 none; u = v = 1, w = 1.
    # k = 2 = N: every neighbourhood takes both rows, c1 = c0 = 1 -> Gamma_hat = 1/(1 + w').
    # Centre (total): w' = alpha; ring robots (partial): w' = beta, also inside nu(0), which
    # is a total neighbourhood (a reading by the neighbourhood's status would give the ring
    # robots (1/(1+alpha) + 3/(1+beta))/4 instead).
    centers = hexagon()
    train = np.stack([centers, centers + 0.1])
    labels = np.array([[1] * 7, [0] * 7])
    assigned = np.ones((2, 7), dtype=bool)
    test = centers[None]
    g, y = ref.predict(train, labels, assigned, test, centers, 1.0, k=2, alpha=3.0, beta=1.0, q=0.4)
    np.testing.assert_array_equal(g, [[0.25] + [0.5] * 6])
    np.testing.assert_array_equal(y, [[0] + [1] * 6])
    g, y = ref.predict(train, labels, assigned, test, centers, 1.0, k=2, alpha=1.0, beta=3.0, q=0.4)
    np.testing.assert_array_equal(g, [[0.5] + [0.25] * 6])
    np.testing.assert_array_equal(y, [[1] + [0] * 6])


def test_hexagon_k1_all_or_nothing():
    # hexagon, k = 1, row 0: everybody converged, each target (0.1, 0.1) from T's;
    # row 1: nobody converged, far away. Every neighbourhood picks row 0 -> Gamma = 1, any
    # alpha/beta. Then put the test on row 1: every neighbourhood picks row 1 ->
    # c1 = 0 -> 0 / (0 + w') = 0.
    centers = hexagon()
    train = np.stack([centers + 0.1, centers + 5.0])
    labels = np.array([[1] * 7, [0] * 7])
    assigned = np.ones((2, 7), dtype=bool)
    g, _ = ref.predict(
        train,
        labels,
        assigned,
        np.stack([centers, centers + 5.0]),
        centers,
        1.0,
        k=1,
        alpha=0.3,
        beta=2.0,
        q=0.5,
    )
    np.testing.assert_array_equal(g, [[1.0] * 7, [0.0] * 7])


# ---------------------------------------------- step 8: cross-validation split


def test_cross_validate_excludes_test_rows():
    # dataset = the 4 line training rows + row 4 = the line test T (label row 1,1,1).
    # Iteration 0: test rows [4, 3]; training rows [0, 1, 2] (ascending).
    #   weights from rows 0..2: u = [2, 2, 2], v = [1, 1, 1], w = [2, 2, 2].
    #   Test T (row 4): selections nu(0) {0,1}, nu(1) {1,0}, nu(2) {2,1} (row 3 is not there,
    #   it was never in the top 2 anyway).
    #     nu(0): j0 (1,0) -> 1/3; j1 (0,1) -> 1/3
    #     nu(1): j0 1/3; j1 1/3; j2 (1,1) -> 1
    #     nu(2): j1 (1,1) -> 1; j2 (1,0) -> 1/3
    #     Gamma = [1/3, (1/3 + 1/3 + 1)/3 = 5/9, (1 + 1/3)/2 = 2/3]
    #   Test row 3 (T + (2, 0) per robot): distance to row i per robot is |d[i][j] - 2|:
    #     row0 2,2,1; row1 1,1,2; row2 3,2,2   (row 3 itself, at 0, must NOT be available)
    #     nu(0): 4, 2, 5 -> {1, 0}; nu(1): 5, 4, 7 -> {1, 0}; nu(2): 3, 3, 4 -> {0, 1} (tie)
    #     all take rows {0, 1}: j0 (1,0) -> 1/3; j1 (0,1) -> 1/3; j2 (1,1) -> 1
    #     Gamma = [1/3, 1/3, 1]
    # Iteration 1: test rows [3, 4] -> the same two rows in the other order.
    train, labels, assigned = line_train()
    targets = np.concatenate([train, line_test()], axis=0)
    labels = np.concatenate([labels, [[1, 1, 1]]], axis=0)
    assigned = np.ones(labels.shape, dtype=bool)
    splits = [np.array([4, 3]), np.array([3, 4])]
    g, y = ref.cross_validate(
        targets, labels, assigned, LINE, 1.0, splits, k=2, alpha=1.0, beta=1.0, q=0.5
    )
    assert g.shape == (2, 2, 3) and y.shape == (2, 2, 3)
    expected = np.array([[1 / 3, 5 / 9, 2 / 3], [1 / 3, 1 / 3, 1.0]])
    np.testing.assert_allclose(g[0], expected, rtol=1e-15, atol=0)
    np.testing.assert_allclose(g[1], expected[::-1], rtol=1e-15, atol=0)
    np.testing.assert_array_equal(y[0], [[0, 1, 1], [0, 0, 1]])
    np.testing.assert_array_equal(y[1], [[0, 0, 1], [0, 1, 1]])


def test_cross_validate_matches_predict_on_explicit_split():
    # test rows [0] -> training rows [1, 2, 3, 4] in that order; must equal predict on them
    train, labels, assigned = line_train()
    targets = np.concatenate([train, line_test()], axis=0)
    labels = np.concatenate([labels, [[1, 1, 1]]], axis=0)
    assigned = np.ones(labels.shape, dtype=bool)
    g_cv, y_cv = ref.cross_validate(
        targets, labels, assigned, LINE, 1.0, [np.array([0])], k=2, alpha=1.0, beta=0.5, q=0.5
    )
    rows = [1, 2, 3, 4]
    g, y = ref.predict(
        targets[rows],
        labels[rows],
        assigned[rows],
        targets[[0]],
        LINE,
        1.0,
        k=2,
        alpha=1.0,
        beta=0.5,
        q=0.5,
    )
    np.testing.assert_array_equal(g_cv[0], g)
    np.testing.assert_array_equal(y_cv[0], y)
