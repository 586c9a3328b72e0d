"""The learned predictor: features (hand-worked geometry, lattice slots, rotation), the model's
composability, deterministic training, model files, planted structure, and the commands."""

from __future__ import annotations

import itertools
import json

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxknn.cli import main
from jaxknn.io.dataset import DatasetError, Swarm, default_dataset_path, read_swarm
from jaxknn.kinematics import random_targets
from jaxknn.layout import MOONS, hex_lattice
from jaxknn.learned import (
    EDGE_FEATURES,
    NODE_FEATURES,
    TrainConfig,
    apply,
    features,
    fit,
    graph_of,
    init,
    predict_swarm,
    swarm_graph,
)
from jaxknn.learned.features import point_segment_distance, segment_distance, slot_neighbours
from jaxknn.learned.model import ModelSpec, parameter_shapes, with_scaling
from jaxknn.learned.model_file import read_model, write_model

L1, L2, PITCH = MOONS.alpha_arm_mm, MOONS.beta_arm_mm, MOONS.pitch_mm
QUICK = TrainConfig(epochs=3, patience=3)


def test_segment_distances_by_hand():
    p = jnp.array
    assert float(point_segment_distance(p([2.0, 0.0]), p([0.0, 0.0]), p([1.0, 0.0]))) == 1.0
    assert float(point_segment_distance(p([0.5, 2.0]), p([0.0, 0.0]), p([1.0, 0.0]))) == 2.0
    parallel = segment_distance(p([0.0, 0.0]), p([1.0, 0.0]), p([0.0, 1.0]), p([1.0, 1.0]))
    crossing = segment_distance(p([0.0, -1.0]), p([0.0, 1.0]), p([-1.0, 0.0]), p([1.0, 0.0]))
    apart = segment_distance(p([0.0, 0.0]), p([1.0, 0.0]), p([4.0, 4.0]), p([4.0, 5.0]))
    assert float(parallel) == 1.0 and float(crossing) == 0.0
    assert float(apart) == pytest.approx(5.0)  # (1, 0) to (4, 4)


def test_slots_follow_the_lattice_directions():
    centers = hex_lattice(37, PITCH)
    index, mask = slot_neighbours(centers, PITCH, 2 * (L1 + L2) + 7.5)
    assert mask[0].all()  # the centre robot has all 18 slots
    radii, first_angle = (1.0, 3**0.5, 2.0), (0.0, 30.0, 0.0)
    for slot in range(18):
        ring, direction = divmod(slot, 6)
        angle = np.radians(first_angle[ring] + 60.0 * direction)
        expected = radii[ring] * PITCH * np.array([np.cos(angle), np.sin(angle)])
        np.testing.assert_allclose(centers[index[0, slot]], expected, atol=1e-9)
    edge = int(np.argmax(np.linalg.norm(centers, axis=1)))
    assert 0 < mask[edge, :6].sum() < 6


def _slots_by_loop(centers: np.ndarray, pitch: float, radius: float):
    """slot_neighbours' definition written robot by robot: the nearest-to-ideal neighbour of
    each (robot, slot), the first index among equally near ones."""
    index = np.tile(np.arange(len(centers))[:, None], (1, 18))
    mask, misfit = np.zeros((len(centers), 18), bool), np.full((len(centers), 18), np.inf)
    for i, j in itertools.permutations(range(len(centers)), 2):
        offset = centers[j] - centers[i]
        distance = np.hypot(*offset)
        if offset[0] ** 2 + offset[1] ** 2 >= radius * radius:
            continue
        ring = int(
            np.searchsorted(np.array([1.5, 0.5 * (3**0.5 + 2.0)]) * pitch, distance, "right")
        )
        first = (0.0, 30.0, 0.0)[ring]
        direction = int(np.round((np.degrees(np.arctan2(offset[1], offset[0])) - first) / 60)) % 6
        ideal = np.radians(first + 60.0 * direction)
        gap = offset - (1.0, 3**0.5, 2.0)[ring] * pitch * np.array([np.cos(ideal), np.sin(ideal)])
        if np.hypot(*gap) < misfit[i, 6 * ring + direction]:
            slot = 6 * ring + direction
            index[i, slot], mask[i, slot], misfit[i, slot] = j, True, np.hypot(*gap)
    return index, mask


@pytest.mark.parametrize("count, jitter", [(1, 0.0), (19, 0.0), (61, 0.4), (61, 3.0)])
def test_slots_equal_the_robot_by_robot_definition(count, jitter):
    centers = hex_lattice(count, PITCH) + jitter * np.random.default_rng(count).normal(
        size=(count, 2)
    )
    index, mask = slot_neighbours(centers, PITCH, 2 * (L1 + L2) + 7.5)
    expected_index, expected_mask = _slots_by_loop(centers, PITCH, 2 * (L1 + L2) + 7.5)
    np.testing.assert_array_equal(mask, expected_mask)
    np.testing.assert_array_equal(index, expected_index)


@pytest.mark.parametrize("jitter", [0.0, 3.0])
def test_the_graph_counts_the_simulators_pairs_and_the_neighbourhoods(jitter):
    """reach_count is the simulator's interaction list length, ring_count the neighbourhood's
    neighbour count, and the slots those of slot_neighbours."""
    from jaxknn.layout import neighbourhoods
    from jaxknn.simulator.context import interaction_slots

    centers = hex_lattice(91, PITCH) + jitter * np.random.default_rng(2).normal(size=(91, 2))
    graph = swarm_graph(centers, PITCH, L1, L2, slots=18)
    radius = 2 * (L1 + L2) + 7.5
    np.testing.assert_array_equal(graph.reach_count, interaction_slots(centers, radius)[1].sum(1))
    np.testing.assert_array_equal(graph.ring_count, neighbourhoods(centers, PITCH).neighbour_count)
    index, mask = slot_neighbours(centers, PITCH, radius)
    np.testing.assert_array_equal(graph.neighbour, index)
    np.testing.assert_array_equal(graph.mask, mask)


def _rotation(t: float) -> np.ndarray:
    return np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])


VECTOR_NODE = [("target_x", "target_y"), ("elbow_x", "elbow_y"), ("mid_x", "mid_y"),
               ("sin_a", "cos_a")]  # fmt: skip
SCALAR_NODE = ["target_r", "sin_b", "cos_b", "travel_b", "parity", "priority", "assigned",
               "ring_count", "reach_count"]  # fmt: skip
VECTOR_EDGE = [("offset_x", "offset_y"), ("other_target_x", "other_target_y"),
               ("target_gap_x", "target_gap_y")]  # fmt: skip
START_TERMS = {"start_gap", "other_start_gap", "other_travel_a"}


def test_features_rotate_with_the_lattice():
    """Rotating centres and targets by 60 degrees rotates every vector feature by 60 degrees,
    moves each neighbour one slot on (s -> s + 1 within its ring), and keeps every scalar
    except the start-pose terms (documented in jaxknn.learned.features)."""
    centers = hex_lattice(37, PITCH)
    targets = np.asarray(random_targets(jax.random.key(3), centers, L1, L2, (2,)), np.float64)
    rotation = _rotation(np.pi / 3)
    ones = np.ones((2, 37))

    def feats(c, t):
        graph = swarm_graph(c, PITCH, L1, L2, slots=18, dtype=jnp.float64)
        return features(graph, t, ones, ones, ones)

    base = feats(centers, targets)  # float64: the suite enables x64 (conftest)
    turned = feats(centers @ rotation.T, targets @ rotation.T)
    node = {name: i for i, name in enumerate(NODE_FEATURES)}
    edge = {name: i for i, name in enumerate(EDGE_FEATURES)}
    n0, n1 = np.asarray(base.nodes), np.asarray(turned.nodes)
    # sin_a, cos_a: a turns by 60 degrees, so (cos a, sin a) rotates; stored as (sin, cos)
    for x, y in VECTOR_NODE:
        pair0 = n0[..., [node[x], node[y]]] if x != "sin_a" else n0[..., [node[y], node[x]]]
        pair1 = n1[..., [node[x], node[y]]] if x != "sin_a" else n1[..., [node[y], node[x]]]
        np.testing.assert_allclose(pair1, pair0 @ rotation.T, atol=1e-7)
    for name in SCALAR_NODE:
        np.testing.assert_allclose(n1[..., node[name]], n0[..., node[name]], atol=1e-7)
    shifted = [6 * (s // 6) + (s % 6 + 1) % 6 for s in range(18)]  # slot s moves to shifted[s]
    e0, e1 = np.asarray(base.edges)[:, 0], np.asarray(turned.edges)[:, 0][:, shifted]
    for x, y in VECTOR_EDGE:
        np.testing.assert_allclose(
            e1[..., [edge[x], edge[y]]], e0[..., [edge[x], edge[y]]] @ rotation.T, atol=1e-7
        )
    vectors = {name for pair in VECTOR_EDGE for name in pair}
    for name in set(EDGE_FEATURES) - vectors - START_TERMS:
        np.testing.assert_allclose(e1[..., edge[name]], e0[..., edge[name]], atol=1e-7)


def _embedded(rows: slice) -> Swarm:
    return read_swarm(default_dataset_path()).rows(rows)


def test_model_composes_with_jit_vmap_grad():
    swarm = _embedded(slice(0, 4))
    x = features(graph_of(swarm), swarm.targets, swarm.parity, swarm.priority, swarm.assigned)
    params = init(jax.random.key(0), ModelSpec(len(NODE_FEATURES), len(EDGE_FEATURES)))
    logits = jax.jit(apply)(params, x)
    assert logits.shape == (4, swarm.n_robots)
    grads = jax.jit(jax.grad(lambda p: jnp.mean(apply(p, x) ** 2)))(params)  # jit: not op by op
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in jax.tree_util.tree_leaves(grads))
    one = jax.jit(jax.vmap(lambda xi: apply(params, xi), in_axes=(jax.tree_util.tree_map(
        lambda a: 0 if a.ndim > 2 else None, x),)))  # fmt: skip
    assert one(jax.tree_util.tree_map(lambda a: a[:, None] if a.ndim > 2 else a, x)).shape == (
        4, 1, swarm.n_robots)  # fmt: skip


def _gelu(x: np.ndarray) -> np.ndarray:
    return 0.5 * x * (1 + np.tanh(np.sqrt(2 / np.pi) * (x + 0.044715 * x**3)))  # jax's default


def _apply_by_formula(params, x) -> np.ndarray:
    """The module docstring of jaxknn.learned.model in NumPy float64: each message from the
    concatenation [h_i, h_j, e_is], as written there."""
    p = jax.tree_util.tree_map(np.asarray, params)
    nodes, edges = np.asarray(x.nodes), np.asarray(x.edges)
    neighbour, present = np.asarray(x.neighbour), np.asarray(x.mask)[None, :, :, None]

    def mlp(layers, v):
        for layer in layers:
            v = _gelu(v @ layer["w"] + layer["b"])
        return v

    s = p["scaling"]
    h = mlp(p["input"], (nodes - s["node_mean"]) / s["node_std"])
    e = (edges - s["edge_mean"]) / s["edge_std"]
    for layer in p["rounds"]:
        mine = np.broadcast_to(h[:, :, None], (*h.shape[:2], neighbour.shape[1], h.shape[-1]))
        m = mlp(layer["message"], np.concatenate([mine, h[:, neighbour], e], -1)) + layer["slot"]
        total = np.where(present, m, 0.0).sum(axis=2) / 6.0
        largest = np.where(present, m, -np.inf).max(axis=2)
        largest = np.where(np.isfinite(largest), largest, 0.0)
        h = h + mlp(layer["update"], np.concatenate([h, total, largest], -1))
    hidden, last = p["output"]
    return (mlp([hidden], h) @ last["w"] + last["b"])[..., 0]


def test_the_model_is_its_docstrings_formula():
    """apply (which multiplies the node terms of the first message layer once per robot)
    against the formula with the concatenated message input, in float64, on random
    parameters with scaling and two rounds."""
    swarm = _embedded(slice(0, 3))
    x = features(graph_of(swarm), swarm.targets, swarm.parity, swarm.priority, swarm.assigned)
    x = x._replace(nodes=x.nodes.astype(jnp.float64), edges=x.edges.astype(jnp.float64))
    spec = ModelSpec(len(NODE_FEATURES), len(EDGE_FEATURES), width=16, rounds=2)
    params = init(jax.random.key(4), spec)
    params = jax.tree_util.tree_map(lambda a: a.astype(jnp.float64), with_scaling(params, x))
    params["rounds"][0]["message"][0]["b"] = jnp.linspace(-1.0, 1.0, 16)
    expected = _apply_by_formula(params, x)
    np.testing.assert_allclose(np.asarray(apply(params, x)), expected, rtol=1e-10, atol=1e-12)


@pytest.fixture(scope="module")
def small_model():
    """A model trained briefly on 40 configurations of the embedded dataset, seed 0."""
    return fit(_embedded(slice(0, 40)), 0, QUICK)


def _geometry(swarm: Swarm) -> dict:
    return {"pitch_mm": swarm.pitch_mm, "alpha_arm_mm": swarm.alpha_arm_mm,
            "beta_arm_mm": swarm.beta_arm_mm}  # fmt: skip


@pytest.mark.parametrize("spec", [ModelSpec(9, 7), ModelSpec(5, 3, slots=4, width=16, rounds=3),
                                  ModelSpec(2, 1, width=8, rounds=0)])  # fmt: skip
def test_parameter_shapes_are_init_s(spec):
    """The shapes a model file is checked against are those init makes, in the same tree."""
    traced = jax.eval_shape(lambda: init(jax.random.key(0), spec))
    listed = parameter_shapes(spec)
    is_shape = lambda node: isinstance(node, tuple)  # noqa: E731
    assert jax.tree_util.tree_structure(listed, is_leaf=is_shape) == (
        jax.tree_util.tree_structure(traced)
    )
    shapes = jax.tree_util.tree_leaves(listed, is_leaf=is_shape)
    assert shapes == [leaf.shape for leaf in jax.tree_util.tree_leaves(traced)]


def test_training_is_bit_identical_from_a_seed(small_model):
    again = fit(_embedded(slice(0, 40)), 0, QUICK)
    for a, b in zip(jax.tree_util.tree_leaves(small_model.params),
                    jax.tree_util.tree_leaves(again.params), strict=True):  # fmt: skip
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert small_model.calibration == again.calibration
    assert small_model.record["history"] == again.record["history"]


def test_a_configuration_is_predicted_the_same_in_a_plan_of_any_size(small_model):
    plan = _embedded(slice(40, 80))
    whole, _ = predict_swarm(small_model, plan)
    for size in (1, 3, 33):
        part, _ = predict_swarm(small_model, plan.rows(np.arange(size)))
        np.testing.assert_array_equal(part, whole[:size])


def test_model_file_round_trips(tmp_path, small_model):
    swarm = _embedded(slice(0, 40))
    path = tmp_path / "m.h5"
    write_model(path, small_model, swarm.centers, _geometry(swarm), {"seed": 0})
    model = read_model(path)
    assert model.trained.spec == small_model.spec
    assert model.trained.calibration == small_model.calibration
    np.testing.assert_array_equal(model.centers, swarm.centers)
    plan = _embedded(slice(40, 45))
    pairs = zip(predict_swarm(small_model, plan), predict_swarm(model.trained, plan), strict=True)
    for a, b in pairs:
        np.testing.assert_array_equal(a, b)
    with h5py.File(path, "a") as handle:
        handle["params/input/0/w"][0, 0] = np.nan
    with pytest.raises(DatasetError, match="non-finite"):
        read_model(path)


@pytest.mark.parametrize(
    "damage, message",
    [
        (lambda h: h["params/scaling/node_std"].__setitem__(0, 0.0), "scale must be > 0"),
        (lambda h: h.attrs.__setitem__("slots", 6.7), "integer"),
        (lambda h: h.attrs.__setitem__("calibration_scale", -1.0), "calibration_scale"),
        (lambda h: h.attrs.__setitem__("threshold", 0.99), "threshold"),
        (lambda h: h.__delitem__("layout/centers"), "layout/centers: missing"),
        (lambda h: h.__delitem__("features/edge"), "features/edge: missing"),
    ],
)
def test_a_damaged_model_file_is_refused(tmp_path, small_model, damage, message):
    swarm = _embedded(slice(0, 1))
    path = tmp_path / "m.h5"
    write_model(path, small_model, swarm.centers, _geometry(swarm), {"seed": 0})
    with h5py.File(path, "a") as handle:
        damage(handle)
    with pytest.raises(DatasetError, match=message):
        read_model(path)


def test_calibration_stays_sane_on_a_tiny_validation_split():
    """Two configurations (one for validation): the Platt fit backtracks instead of diverging
    (plain Newton steps from (1, 0) reached scale ~1e7 here)."""
    trained = fit(_embedded(slice(0, 2)), 0, TrainConfig(epochs=1))
    assert 0.0 < trained.calibration.scale < 100.0
    assert abs(trained.calibration.offset) < 100.0


def test_an_unassigned_robot_is_folded_whatever_its_target():
    swarm = _embedded(slice(0, 2))
    assigned = np.ones((2, swarm.n_robots), bool)
    assigned[:, 0] = False
    targets = np.stack([swarm.targets[0], swarm.targets[0]])
    targets[1, 0] += 3.0  # only robot 0's stored target moves; it is unassigned in both
    parity, priority = np.ones((2, swarm.n_robots)), np.ones((2, swarm.n_robots))
    x = features(graph_of(swarm), targets, parity, priority, assigned)
    np.testing.assert_array_equal(np.asarray(x.nodes[0]), np.asarray(x.nodes[1]))
    np.testing.assert_array_equal(np.asarray(x.edges[0]), np.asarray(x.edges[1]))


def test_a_swarm_file_is_not_a_model():
    with pytest.raises(DatasetError, match="schema"):
        read_model(default_dataset_path())


def _planted(n_configs: int, seed: int) -> Swarm:
    """Converged iff exactly one of the +x and -x neighbours' targets lies more than 30 mm from
    the robot's own target (a missing neighbour counts as far): a function of neighbour
    geometry only, an exclusive-or that proximity in the space of targets does not see."""
    centers = hex_lattice(37, PITCH)
    targets = np.asarray(random_targets(jax.random.key(seed), centers, L1, L2, (n_configs,)))
    index, mask = slot_neighbours(centers, PITCH, 57.5)
    far = [np.where(mask[:, s], np.linalg.norm(targets[:, index[:, s]] - targets, axis=-1) > 30.0,
                    True) for s in (0, 3)]  # fmt: skip
    converged = far[0] ^ far[1]
    return Swarm(targets=targets.astype(np.float64), centers=centers, pitch_mm=PITCH,
                 alpha_arm_mm=L1, beta_arm_mm=L2, converged=converged)  # fmt: skip


def _balanced_accuracy(prediction: np.ndarray, truth: np.ndarray) -> float:
    return float((prediction[truth].mean() + (~prediction[~truth]).mean()) / 2)


@pytest.mark.slow  # long: `pytest -m slow` runs it
def test_planted_neighbour_geometry_is_learned_where_the_knn_fails():
    from jaxknn.experiments.knn import predict_plan
    from jaxknn.layout import neighbourhoods
    from jaxknn.predict import Setting
    from jaxknn.search import history_from_arrays, neighbour_arrays

    history, plan = _planted(400, 1), _planted(100, 2)
    trained = fit(history, 0, TrainConfig(epochs=15))
    learned = _balanced_accuracy(predict_swarm(trained, plan)[1], plan.converged)
    neighbours = neighbour_arrays(neighbourhoods(history.centers, PITCH))
    arrays = history_from_arrays(history.targets, history.converged, history.assigned)
    knn = predict_plan(arrays, neighbours, plan.targets, Setting(13))[1]
    knn_ba = _balanced_accuracy(knn, plan.converged)
    assert learned > 0.9 and knn_ba < learned - 0.15, (learned, knn_ba)


def _small_files(tmp_path, n_history: int = 60, n_plan: int = 8):
    source = read_swarm(default_dataset_path())
    from jaxknn.io.dataset import write_swarm

    history, plan = tmp_path / "history.h5", tmp_path / "plan.h5"
    write_swarm(history, source.rows(slice(0, n_history)))
    write_swarm(plan, source.rows(slice(n_history, n_history + n_plan)))
    return history, plan


def test_train_then_predict_with_the_model(tmp_path, capsys):
    history, plan = _small_files(tmp_path)
    model, out = tmp_path / "model.h5", tmp_path / "p.json"
    assert main(["train", str(history), "-o", str(model), "--epochs", "2", "--quiet"]) == 0
    code = main(["predict", "--model", str(model), "--plan", str(plan), "--min-rate", "0.7",
                 "--json", str(out), "--quiet"])  # fmt: skip
    assert code == 0
    payload = json.loads(out.read_text())
    for key in ("probability", "prediction", "predicted_rate", "expected_rate",
                "meets_min_rate", "metrics"):  # fmt: skip
        assert key in payload
    assert np.array(payload["probability"]).shape == (8, 116)
    assert payload["provenance"]["datasets"]["model"]["sha256"]


def test_evaluate_runs_the_learned_predictor_on_the_same_splits(tmp_path):
    history, _ = _small_files(tmp_path, n_history=80)
    out = tmp_path / "e.json"
    argv = ["evaluate", str(history), "--predictor", "learned", "--iterations", "2",
            "--test-size", "10", "--epochs", "1", "--no-baselines", "--quiet", "--json", str(out),
            "--plots", str(tmp_path)]  # fmt: skip
    assert main(argv) == 0
    payload = json.loads(out.read_text())
    learned = payload["learned"]
    assert learned["iterations"] == 2 and learned["epochs"] == 1
    assert learned["metrics"]["pooled"]["tp"] + learned["metrics"]["pooled"]["fn"] == (
        payload["metrics"]["pooled"]["tp"] + payload["metrics"]["pooled"]["fn"]
    )  # the same test rows: the same positives
    assert 0.0 <= learned["observation"]["expected_calibration_error"] <= 1.0
    assert (tmp_path / "calibration_learned_vs_knn.png").stat().st_size > 0
