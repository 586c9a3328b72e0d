"""Layouts (jaxknn/layout.py): hexagonal lattices, neighbourhoods, layout CSVs and presets.

References: spec/algorithm.md §1 (neighbourhoods: closer than radius_factor x pitch, strictly;
slot 0 is the robot itself; width 1 + the largest neighbour count; total when >= 6 neighbours;
eta = |nu(j)|) and spec/dataset-format.md (layout CSV with header ``x_mm,y_mm``).

Hand-worked lattice facts used below (pitch p, axial coordinates (q, r), squared distance from
the centre q^2 + q r + r^2 pitches squared):
    shell norm 0: 1 point (the centre); norm 1: 6 points at p; norm 3: 6 points at sqrt(3) p;
    norm 4: 6 points at 2 p.  So hex_lattice(7) = centre + first ring, and hex_lattice(19) =
    the full hexagon of hex-radius 2 (1 + 6 + 6 + 6).
    At 1.5 p only the six points at distance p are neighbours (sqrt(3) = 1.732 > 1.5):
    hex_lattice(7): centre 6, each ring robot 3 (centre + its 2 ring neighbours).
    hex_lattice(19): centre and first ring 6 each (7 robots); the norm-3 edge robots, e.g.
        (1, 1), touch (1, 0), (0, 1) of the first ring and the corners (2, 0), (0, 2): 4 each;
        the norm-4 corners, e.g. (2, 0), touch (1, 0) and the edge robots (1, 1), (2, -1): 3 each.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from jaxknn.layout import (
    GEOMETRIES,
    MOONS,
    SDSS,
    Geometry,
    adjacency_lists,
    close_pairs,
    hex_lattice,
    neighbour_counts,
    neighbourhoods,
    padded_lists,
    read_centers_csv,
)

P = MOONS.pitch_mm


def pairwise_distances(centers: np.ndarray) -> np.ndarray:
    diff = centers[:, None, :] - centers[None, :, :]
    return np.sqrt(np.sum(diff * diff, axis=-1))


# --------------------------------------------------------------------------- hex_lattice


@pytest.mark.parametrize("n", [1, 2, 7, 8, 19, 116, 487])
def test_hex_lattice_shape_origin_and_dtype(n):
    centers = hex_lattice(n)
    assert centers.shape == (n, 2)
    assert centers.dtype == np.float64
    np.testing.assert_array_equal(centers[0], [0.0, 0.0])


@pytest.mark.parametrize("n", [116, 487])
def test_hex_lattice_deterministic_across_calls(n):
    first = hex_lattice(n)
    second = hex_lattice(n)
    np.testing.assert_array_equal(first, second)
    assert len({tuple(point) for point in first.tolist()}) == n


@pytest.mark.parametrize(
    ("n", "m"), [(1, 7), (7, 19), (19, 116), (116, 487), (50, 487), (487, 1000)]
)
def test_hex_lattice_is_prefix_consistent(n, m):
    """The n-robot swarm is the first n robots of any larger one (the grid size does not matter)."""
    np.testing.assert_array_equal(hex_lattice(n), hex_lattice(m)[:n])


def test_hex_lattice_first_two_shells_by_hand():
    """Order: by distance from the centre, ties by polar angle counter-clockwise from +x."""
    centers = hex_lattice(13)
    ring1 = [(P * math.cos(k * math.pi / 3), P * math.sin(k * math.pi / 3)) for k in range(6)]
    r3 = math.sqrt(3.0) * P
    ring2 = [
        (r3 * math.cos(math.pi / 6 + k * math.pi / 3), r3 * math.sin(math.pi / 6 + k * math.pi / 3))
        for k in range(6)
    ]
    np.testing.assert_allclose(centers[1:7], ring1, atol=1e-9)
    np.testing.assert_allclose(centers[7:13], ring2, atol=1e-9)


@pytest.mark.parametrize("n", [19, 116, 487])
def test_hex_lattice_is_ordered_by_radius_then_angle(n):
    centers = hex_lattice(n)
    radius = np.hypot(centers[:, 0], centers[:, 1])
    assert np.all(np.diff(radius) >= -1e-9)
    angle = np.mod(np.arctan2(centers[:, 1], centers[:, 0]), 2 * np.pi)
    same_shell = np.abs(np.diff(radius)) < 1e-9
    assert np.all(np.diff(angle)[same_shell] > 0)


@pytest.mark.parametrize("n", [7, 19, 116, 487])
def test_hex_lattice_holds_the_n_points_nearest_the_centre(n):
    """No lattice point left out is nearer the centre than the farthest one taken."""
    taken = hex_lattice(n)
    everything = hex_lattice(n + 400)
    taken_radius = np.hypot(*taken.T).max()
    left_out = everything[n:]
    assert np.hypot(*left_out.T).min() >= taken_radius - 1e-9


@pytest.mark.parametrize("n", [7, 19, 116, 487])
@pytest.mark.parametrize("pitch", [P, SDSS.pitch_mm, 1.0])
def test_hex_lattice_spacing(n, pitch):
    centers = hex_lattice(n, pitch)
    distance = pairwise_distances(centers)
    np.fill_diagonal(distance, np.inf)
    assert distance.min() >= pitch - 1e-9
    # every robot's nearest neighbour is exactly one pitch away
    np.testing.assert_allclose(distance.min(axis=1), pitch, rtol=0, atol=1e-9)


def test_hex_lattice_scales_with_pitch():
    np.testing.assert_allclose(hex_lattice(116, 22.4), hex_lattice(116, 1.0) * 22.4, atol=1e-9)


@pytest.mark.parametrize("n", [0, -3, 2.5, "7", None, np.int64(0)])
def test_hex_lattice_refuses_bad_counts(n):
    with pytest.raises(ValueError, match="positive integer"):
        hex_lattice(n)


# --------------------------------------------------------------------------- neighbourhoods


def check_invariants(centers: np.ndarray, pitch: float, radius_factor: float = 1.5):
    """The structural contract of neighbourhoods(), against a brute-force adjacency."""
    nb = neighbourhoods(centers, pitch, radius_factor)
    n = len(centers)
    distance = pairwise_distances(np.asarray(centers, dtype=np.float64))
    expected = [
        {j for j in range(n) if j != p and distance[p, j] < radius_factor * pitch} for p in range(n)
    ]
    count = np.array([len(s) for s in expected])
    width = 1 + (count.max() if n else 0)

    assert nb.index.shape == nb.mask.shape == nb.reverse_slot.shape == (n, width)
    assert np.issubdtype(nb.index.dtype, np.integer)
    assert np.issubdtype(nb.reverse_slot.dtype, np.integer)
    assert nb.mask.dtype == np.bool_
    np.testing.assert_array_equal(nb.index[:, 0], np.arange(n))  # slot 0 is self
    assert nb.mask[:, 0].all()
    for p in range(n):
        members = nb.index[p, 1:][nb.mask[p, 1:]]
        assert len(members) == len(set(members.tolist()))
        assert set(members.tolist()) == expected[p]
        # padding repeats the robot itself and is masked off
        assert np.all(nb.index[p][~nb.mask[p]] == p)
    np.testing.assert_array_equal(nb.neighbour_count, count)
    np.testing.assert_array_equal(nb.eta, 1 + count)
    np.testing.assert_array_equal(nb.total, count >= 6)
    # symmetric adjacency
    adjacency = np.zeros((n, n), dtype=bool)
    for p in range(n):
        adjacency[p, nb.index[p][nb.mask[p]]] = True
    np.testing.assert_array_equal(adjacency, adjacency.T)
    # eta[j] = number of neighbourhoods containing j
    np.testing.assert_array_equal(nb.eta, adjacency.sum(axis=0))
    # reverse slots: j sits at slot reverse_slot[j, m] of nu(index[j, m])
    for j in range(n):
        for m in range(width):
            if nb.mask[j, m]:
                p = nb.index[j, m]
                s = nb.reverse_slot[j, m]
                assert nb.index[p, s] == j
                assert nb.mask[p, s]
    return nb


def test_neighbourhoods_hex7_by_hand():
    nb = check_invariants(hex_lattice(7), P)
    np.testing.assert_array_equal(nb.neighbour_count, [6, 3, 3, 3, 3, 3, 3])
    np.testing.assert_array_equal(nb.eta, [7, 4, 4, 4, 4, 4, 4])
    np.testing.assert_array_equal(nb.total, [True] + [False] * 6)
    assert nb.index.shape == (7, 7)
    # ring robot 1 at angle 0 touches the centre and its ring neighbours 2 (60 deg) and 6 (300 deg)
    assert set(nb.index[1][nb.mask[1]].tolist()) == {1, 0, 2, 6}
    assert set(nb.index[0].tolist()) == set(range(7))


def test_neighbourhoods_hex19_by_hand():
    nb = check_invariants(hex_lattice(19), P)
    np.testing.assert_array_equal(nb.neighbour_count, [6] * 7 + [4] * 6 + [3] * 6)
    assert nb.total.sum() == 7
    assert nb.index.shape == (19, 7)
    np.testing.assert_array_equal(np.bincount(nb.neighbour_count), [0, 0, 0, 6, 6, 0, 7])


def test_neighbourhoods_fixed_swarms_histogram():
    """Regression pins for the paper's two swarm sizes (computed once; the lattice is fixed)."""
    np.testing.assert_array_equal(
        np.bincount(neighbourhoods(hex_lattice(116), P).neighbour_count), [0, 0, 0, 14, 14, 8, 80]
    )
    np.testing.assert_array_equal(
        np.bincount(neighbourhoods(hex_lattice(487), P).neighbour_count),
        [0, 0, 0, 26, 32, 20, 409],
    )


@pytest.mark.parametrize("n", [116, 487])
def test_neighbourhoods_invariants_on_fixed_swarms(n):
    nb = check_invariants(hex_lattice(n), P)
    assert nb.index.shape[1] == 7
    assert nb.neighbour_count.max() == 6


def test_neighbourhoods_pitch_invariant():
    a = neighbourhoods(hex_lattice(116, P), P)
    b = neighbourhoods(hex_lattice(116, SDSS.pitch_mm), SDSS.pitch_mm)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


def test_radius_factor_one_gives_no_neighbours_on_hex7():
    nb = neighbourhoods(hex_lattice(7), P, radius_factor=1.0)
    assert nb.index.shape == (7, 1)
    np.testing.assert_array_equal(nb.neighbour_count, 0)
    np.testing.assert_array_equal(nb.eta, 1)


@pytest.mark.parametrize("n", [19, 116, 487])
def test_radius_factor_one_gives_no_neighbours_on_lattice(n):
    nb = neighbourhoods(hex_lattice(n), P, radius_factor=1.0)
    np.testing.assert_array_equal(nb.neighbour_count, 0)
    assert nb.index.shape == (n, 1)


def test_radius_factor_1_8_takes_the_sqrt3_ring():
    nb = check_invariants(hex_lattice(19), P, radius_factor=1.8)
    assert nb.neighbour_count[0] == 12  # 6 at p, 6 at sqrt(3) p; the 2 p ring is excluded
    assert nb.index.shape == (19, 13)
    assert set(nb.index[0].tolist()) == set(range(13))


def test_radius_factor_2_5_takes_the_two_pitch_ring():
    nb = check_invariants(hex_lattice(19), P, radius_factor=2.5)
    assert nb.neighbour_count[0] == 18


@pytest.mark.parametrize("factor", [0.0, -1.5, math.nan, math.inf, -math.inf])
def test_invalid_radius_factor_refused(factor):
    with pytest.raises(ValueError, match="radius factor"):
        neighbourhoods(hex_lattice(7), P, radius_factor=factor)


def test_lattice_with_central_hole_by_hand():
    """hex_lattice(19) without its centre: the first ring loses one neighbour each."""
    centers = hex_lattice(19)[1:]
    nb = check_invariants(centers, P)
    np.testing.assert_array_equal(nb.neighbour_count, [5] * 6 + [4] * 6 + [3] * 6)
    assert not nb.total.any()
    assert nb.index.shape == (18, 6)  # width follows the layout's own largest count


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lattice_with_random_holes(seed):
    rng = np.random.default_rng(seed)
    full = hex_lattice(150)
    keep = np.sort(rng.choice(len(full), size=110, replace=False))
    check_invariants(full[keep], P)


@pytest.mark.parametrize("seed", [0, 1])
def test_jittered_centres(seed):
    rng = np.random.default_rng(seed)
    centers = hex_lattice(116) + rng.normal(0.0, 0.15 * P, size=(116, 2))
    check_invariants(centers, P)


def test_robot_with_no_neighbour():
    centers = np.vstack([hex_lattice(7), [[40 * P, 0.0]]])
    nb = check_invariants(centers, P)
    assert nb.neighbour_count[7] == 0
    assert nb.eta[7] == 1
    assert not nb.total[7]
    assert nb.index.shape == (8, 7)  # width still set by the centre robot
    np.testing.assert_array_equal(nb.index[7], 7)
    np.testing.assert_array_equal(nb.mask[7], [True] + [False] * 6)


def test_only_loners_gives_width_one():
    centers = np.array([[0.0, 0.0], [10 * P, 0.0], [0.0, 10 * P]])
    nb = check_invariants(centers, P)
    assert nb.index.shape == (3, 1)
    np.testing.assert_array_equal(nb.eta, 1)


def test_single_robot():
    nb = check_invariants(np.zeros((1, 2)), P)
    assert nb.index.shape == (1, 1)


def test_dense_cluster_gives_more_than_six_neighbours():
    """Ten robots on a circle of radius p/2 are all mutually adjacent: 9 neighbours each."""
    angle = np.arange(10) * 2 * np.pi / 10
    cluster = 0.5 * P * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    centers = np.vstack([cluster, hex_lattice(19) + [100 * P, 0.0]])
    nb = check_invariants(centers, P)
    np.testing.assert_array_equal(nb.neighbour_count[:10], 9)
    assert nb.total[:10].all()
    assert nb.index.shape == (29, 10)  # 1 + max count
    # the lattice robots are padded out to the wider width
    assert not nb.mask[10:, 7:].any()


def test_float32_centres_accepted():
    check_invariants(hex_lattice(19).astype(np.float32), P)


@pytest.mark.parametrize("block", [1, 7, 1 << 20])
@pytest.mark.parametrize("margin", [0.0, 1e-9])
def test_close_pairs_are_every_closer_pair_in_order(block, margin):
    """close_pairs against the pairs of a full distance matrix, by one comparison of squared
    distances, for row blocks of one robot, of a few, and of the whole layout."""
    rng = np.random.default_rng(5)
    centers = np.vstack([hex_lattice(61), hex_lattice(61)[:20] + rng.normal(0, 0.3 * P, (20, 2))])
    radius = 2.3 * P
    robot, other = close_pairs(centers, radius, margin=margin, block=block * len(centers))
    distance2 = np.sum((centers[:, None, :] - centers[None]) ** 2, axis=-1)
    close = distance2 < radius * radius * (1 - margin)
    np.fill_diagonal(close, False)
    expected_robot, expected_other = np.nonzero(close)
    np.testing.assert_array_equal(robot, expected_robot)
    np.testing.assert_array_equal(other, expected_other)
    lists = adjacency_lists(centers, radius, margin=margin)
    assert len(lists) == len(centers)
    for p, members in enumerate(lists):
        np.testing.assert_array_equal(members, np.flatnonzero(close[p]))


def test_the_margin_keeps_a_rounded_radius_out():
    """Two centres 25 (1 - 2e-10) mm apart, radius 25 mm: d^2 = 625 (1 - 4e-10), inside the
    radius but not inside 625 (1 - 1e-9), the default margin's bound."""
    two = np.array([[0.0, 0.0], [25.0 * (1 - 2e-10), 0.0]])
    np.testing.assert_array_equal(close_pairs(two, 25.0, margin=0.0)[0], [0, 1])
    assert close_pairs(two, 25.0)[0].size == 0
    assert adjacency_lists(np.zeros((0, 2)), P) == []


def test_padded_lists_by_hand():
    """Each list in its own order, then the row's robot as padding; width of the longest list,
    at least 1."""
    index, mask = padded_lists([np.array([2, 1]), np.array([], np.int64), np.array([0])])
    assert index.dtype == np.int32 and mask.dtype == np.bool_
    np.testing.assert_array_equal(index, [[2, 1], [1, 1], [0, 2]])
    np.testing.assert_array_equal(mask, [[True, True], [False, False], [True, False]])
    lone, lone_mask = padded_lists([np.array([], np.int64)] * 2)
    np.testing.assert_array_equal(lone, [[0], [1]])
    assert not lone_mask.any()
    assert padded_lists([])[0].shape == (0, 1)


@pytest.mark.parametrize("factor", [1.0, 1.5, 1.8, 2.5])
@pytest.mark.parametrize("seed", [0, 1])
def test_neighbour_counts_are_the_neighbourhoods_counts(factor, seed):
    rng = np.random.default_rng(seed)
    centers = hex_lattice(116) + rng.normal(0.0, 0.15 * P, size=(116, 2))
    counts = neighbour_counts(centers, P, factor)
    assert counts.dtype == np.int32
    np.testing.assert_array_equal(counts, neighbourhoods(centers, P, factor).neighbour_count)
    with pytest.raises(ValueError, match="radius factor"):
        neighbour_counts(centers, P, 0.0)


# --------------------------------------------------------------------------- read_centers_csv


def write_csv(tmp_path, text: str, name: str = "layout.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_read_centers_csv_values(tmp_path):
    path = write_csv(tmp_path, "x_mm,y_mm\n0,0\n25.26,0\n-12.63,21.876\n1e1,-3.5\n")
    centers = read_centers_csv(path)
    assert centers.dtype == np.float64
    np.testing.assert_array_equal(
        centers, [[0.0, 0.0], [25.26, 0.0], [-12.63, 21.876], [10.0, -3.5]]
    )


def test_read_centers_csv_accepts_crlf_blank_lines_and_spaces(tmp_path):
    path = write_csv(tmp_path, "x_mm, y_mm\r\n 1.5 , 2\r\n\r\n3,4\r\n\n")
    np.testing.assert_array_equal(read_centers_csv(path), [[1.5, 2.0], [3.0, 4.0]])


def test_read_centers_csv_round_trip_of_a_lattice(tmp_path):
    centers = hex_lattice(116)
    lines = ["x_mm,y_mm"] + [f"{x!r},{y!r}" for x, y in centers.tolist()]
    path = write_csv(tmp_path, "\n".join(lines) + "\n")
    np.testing.assert_array_equal(read_centers_csv(path), centers)


@pytest.mark.parametrize(
    ("text", "words"),
    [
        pytest.param("x,y\n0,0\n", ["header", "x_mm,y_mm"], id="wrong-header"),
        pytest.param("y_mm,x_mm\n0,0\n", ["header"], id="swapped-header"),
        pytest.param("0,0\n1,1\n", ["header"], id="no-header"),
        pytest.param("", ["header"], id="empty-file"),
        pytest.param("x_mm,y_mm\n0,0\nabc,1\n", ["line 3", "not a number"], id="non-number"),
        pytest.param("x_mm,y_mm\n0,\n", ["line 2", "not a number"], id="empty-cell"),
        pytest.param("x_mm,y_mm\n0,0,0\n", ["line 2", "expected 2 values"], id="three-columns"),
        pytest.param("x_mm,y_mm\n0,0\n5\n", ["line 3", "expected 2 values"], id="one-column"),
        pytest.param("x_mm,y_mm\nnan,0\n", ["line 2", "non-finite"], id="nan"),
        pytest.param("x_mm,y_mm\n0,0\n1,inf\n", ["line 3", "non-finite"], id="inf"),
        pytest.param("x_mm,y_mm\n-inf,1\n", ["non-finite"], id="minus-inf"),
        pytest.param("x_mm,y_mm\n", ["no robots"], id="header-only"),
        pytest.param("x_mm,y_mm\n\n\n", ["no robots"], id="blank-body"),
        pytest.param("x_mm,y_mm\n0,0\n1,2\n1.0,2.0\n", ["share", "(1.0, 2.0)"], id="duplicate"),
    ],
)
def test_read_centers_csv_refusals(tmp_path, text, words):
    path = write_csv(tmp_path, text, name="bad_layout.csv")
    with pytest.raises(ValueError) as info:
        read_centers_csv(path)
    message = str(info.value)
    assert "bad_layout.csv" in message
    for word in words:
        assert word in message


def test_read_centers_csv_missing_file(tmp_path):
    with pytest.raises(ValueError) as info:
        read_centers_csv(tmp_path / "absent_layout.csv")
    assert "absent_layout.csv" in str(info.value)
    assert "cannot read" in str(info.value)


# --------------------------------------------------------------------------- presets


def test_presets():
    assert (MOONS.pitch_mm, MOONS.alpha_arm_mm, MOONS.beta_arm_mm) == (25.26, 8.0, 17.0)
    assert (SDSS.pitch_mm, SDSS.alpha_arm_mm, SDSS.beta_arm_mm) == (22.4, 7.4, 15.0)
    assert GEOMETRIES == {"moons": MOONS, "sdss": SDSS}
    assert isinstance(MOONS, Geometry)
    with pytest.raises(dataclasses.FrozenInstanceError):
        MOONS.pitch_mm = 1.0  # type: ignore[misc]


def test_hex_lattice_accepts_numpy_integers():
    np.testing.assert_array_equal(hex_lattice(np.int64(19)), hex_lattice(19))
