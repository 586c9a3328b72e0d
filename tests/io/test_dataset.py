"""The ``jaxknn.swarm/1`` HDF5 format (jaxknn/io/dataset.py) against spec/dataset-format.md.

Files that stand for "a file another tool wrote" are written here with plain h5py, never through
write_swarm: :func:`valid_fields` builds a valid full dataset (7 robots on hex_lattice(7), N = 5,
every target inside its robot's reach) as two dicts, a test mutates one thing, and
:func:`write_raw` writes it.
"""

from __future__ import annotations

import hashlib
import os
import warnings

import h5py
import numpy as np
import pytest

from jaxknn.io import hdf5_output
from jaxknn.io.dataset import (
    SCHEMA,
    DatasetError,
    Swarm,
    file_sha256,
    merge_swarms,
    read_swarm,
    write_swarm,
)
from jaxknn.layout import MOONS, hex_lattice

N_CONFIGS, N_ROBOTS = 5, 7
CONFIG_DATASETS = ("converged", "parity", "priority", "assigned")
FILE_NAME = "swarm_under_test.h5"


def valid_fields(n_configs: int = N_CONFIGS, n: int = N_ROBOTS, seed: int = 0):
    """(datasets, attrs) of a valid full dataset; every assigned target is within reach."""
    rng = np.random.default_rng(seed)
    centers = hex_lattice(n)
    radius = rng.uniform(10.0, 24.0, size=(n_configs, n))
    angle = rng.uniform(0.0, 2 * np.pi, size=(n_configs, n))
    targets = centers[None] + radius[..., None] * np.stack([np.cos(angle), np.sin(angle)], -1)
    assigned = np.ones((n_configs, n), dtype=bool)
    if n_configs and n > 1:
        assigned[0, 1] = assigned[-1, -1] = False
        # an unassigned robot's target is its folded tip: |beta - alpha| = 9 mm from its centre
        targets[0, 1] = centers[1] + [9.0, 0.0]
        targets[-1, -1] = centers[-1] + [0.0, -9.0]
    converged = (rng.random((n_configs, n)) < 0.7).astype(np.int8)
    if converged.size:
        converged.flat[0], converged.flat[-1] = 1, 0
    datasets = {
        "targets": targets,
        "layout/centers": centers,
        "converged": converged,
        "parity": rng.choice(np.array([-1, 1], dtype=np.int8), size=(n_configs, n)),
        "priority": rng.integers(1, 5, size=(n_configs, n)).astype(np.int8),
        "assigned": assigned,
    }
    attrs = {
        "schema": SCHEMA,
        "pitch_mm": MOONS.pitch_mm,
        "alpha_arm_mm": MOONS.alpha_arm_mm,
        "beta_arm_mm": MOONS.beta_arm_mm,
        "generator": "other-tool 2.1 (test fixture)",
        "seed": 1234,
    }
    return datasets, attrs


def write_raw(path, datasets: dict, attrs: dict):
    with h5py.File(path, "w") as h5:
        for key, value in attrs.items():
            h5.attrs[key] = value
        for key, value in datasets.items():
            h5.create_dataset(key, data=value)
    return path


@pytest.fixture
def raw_file(tmp_path):
    """``raw_file(mutate=None)``: write the valid dataset after ``mutate(datasets, attrs)``."""

    def make(mutate=None, name: str = FILE_NAME):
        datasets, attrs = valid_fields()
        if mutate is not None:
            mutate(datasets, attrs)
        return write_raw(tmp_path / name, datasets, attrs)

    return make


# --------------------------------------------------------------------------- mutations


def drop_dataset(name):
    return lambda d, a: d.pop(name)


def drop_attr(*names):
    def mutate(d, a):
        for name in names:
            a.pop(name)

    return mutate


def set_attr(name, value):
    return lambda d, a: a.__setitem__(name, value)


def replace_dataset(name, make):
    return lambda d, a: d.__setitem__(name, make(d[name]))


def put_value(name, index, value):
    def mutate(d, a):
        array = d[name].copy()
        array[index] = value
        d[name] = array

    return mutate


def zero_configs(d, a):
    for key in ("targets", *CONFIG_DATASETS):
        d[key] = d[key][:0]


def zero_robots(d, a):
    d["layout/centers"] = d["layout/centers"][:0]
    for key in ("targets", *CONFIG_DATASETS):
        d[key] = d[key][:, :0]


def duplicate_centre(d, a):
    centers = d["layout/centers"].copy()
    centers[4] = centers[2]
    d["layout/centers"] = centers


R = pytest.param

# (mutation, require_labels, HDF5 path in the message, a word of the problem)
REFUSALS = [
    # missing required datasets and attributes
    R(drop_dataset("targets"), False, "/targets", "missing", id="missing-targets"),
    R(drop_dataset("layout/centers"), False, "/layout/centers", "missing", id="missing-centers"),
    R(drop_attr("schema"), False, "/@schema", "missing", id="missing-schema"),
    R(drop_attr("pitch_mm"), False, "/@pitch_mm", "missing", id="missing-pitch"),
    R(drop_attr("alpha_arm_mm"), False, "/@alpha_arm_mm", "missing", id="missing-alpha-arm"),
    R(drop_attr("beta_arm_mm"), False, "/@beta_arm_mm", "missing", id="missing-beta-arm"),
    R(drop_dataset("converged"), True, "/converged", "missing", id="labels-missing-converged"),
    R(drop_attr("generator"), True, "/@generator", "missing", id="labels-missing-generator"),
    R(drop_attr("generator"), False, "/@generator", "missing", id="converged-without-generator"),
    # schema
    R(set_attr("schema", "jaxknn.swarm/2"), False, "/@schema", "jaxknn.swarm/2", id="schema-v2"),
    R(set_attr("schema", "other.format/1"), False, "/@schema", "expected", id="schema-other"),
    R(set_attr("schema", ""), False, "/@schema", "expected", id="schema-empty"),
    # shapes that disagree: N
    *[
        R(replace_dataset(k, lambda x: x[:-1]), False, f"/{k}", "shape", id=f"N-differs-{k}")
        for k in CONFIG_DATASETS
    ],
    R(
        replace_dataset("converged", lambda x: np.concatenate([x, x[:1]])),
        False,
        "/converged",
        "shape",
        id="N-longer-converged",
    ),
    # shapes that disagree: n
    R(
        replace_dataset("layout/centers", lambda x: x[:-1]),
        False,
        "/targets",
        "shape",
        id="n-differs-centers-targets",
    ),
    R(
        replace_dataset("targets", lambda x: x[:, :-1]),
        False,
        "/targets",
        "shape",
        id="n-differs-targets-centers",
    ),
    *[
        R(replace_dataset(k, lambda x: x[:, :-1]), False, f"/{k}", "shape", id=f"n-differs-{k}")
        for k in CONFIG_DATASETS
    ],
    # last axis / rank
    R(
        replace_dataset("targets", lambda x: np.concatenate([x, x[..., :1]], axis=-1)),
        False,
        "/targets",
        "shape",
        id="targets-last-axis-3",
    ),
    R(
        replace_dataset("targets", lambda x: x[..., :1]),
        False,
        "/targets",
        "shape",
        id="targets-last-axis-1",
    ),
    R(
        replace_dataset("layout/centers", lambda x: np.concatenate([x, x[:, :1]], axis=-1)),
        False,
        "/layout/centers",
        "shape",
        id="centers-last-axis-3",
    ),
    R(
        replace_dataset("targets", lambda x: x.reshape(x.shape[0], -1)),
        False,
        "/targets",
        "shape",
        id="targets-rank-2",
    ),
    R(
        replace_dataset("converged", lambda x: x[..., None]),
        False,
        "/converged",
        "shape",
        id="converged-rank-3",
    ),
    # non-finite
    R(put_value("targets", (2, 3, 0), np.nan), False, "/targets", "non-finite", id="targets-nan"),
    R(put_value("targets", (4, 6, 1), np.inf), False, "/targets", "non-finite", id="targets-inf"),
    R(put_value("targets", (0, 0, 0), -np.inf), False, "/targets", "non-finite", id="targets-ninf"),
    R(
        put_value("layout/centers", (3, 1), np.nan),
        False,
        "/layout/centers",
        "non-finite",
        id="centers-nan",
    ),
    R(
        put_value("layout/centers", (0, 0), np.inf),
        False,
        "/layout/centers",
        "non-finite",
        id="centers-inf",
    ),
    # values out of their domain
    R(put_value("converged", (1, 2), 2), False, "/converged", "0 or 1", id="converged-2"),
    R(put_value("converged", (3, 0), -1), False, "/converged", "0 or 1", id="converged-minus-1"),
    R(put_value("parity", (2, 2), 0), False, "/parity", "+1 or -1", id="parity-0"),
    R(put_value("parity", (0, 5), 2), False, "/parity", "+1 or -1", id="parity-2"),
    R(put_value("priority", (1, 1), 0), False, "/priority", "1..4", id="priority-0"),
    R(put_value("priority", (4, 3), 5), False, "/priority", "1..4", id="priority-5"),
    # empty and degenerate
    R(zero_configs, False, "/targets", "N = 0", id="N-zero"),
    R(zero_robots, False, "/layout/centers", "n = 0", id="n-zero"),
    R(duplicate_centre, False, "/layout/centers", "share", id="duplicate-centre"),
    R(
        put_value("layout/centers", 3, [-0.0, 0.0]),
        False,
        "/layout/centers",
        "share",
        id="duplicate-centre-signed-zero",
    ),
]


@pytest.mark.parametrize(("mutate", "require_labels", "h5path", "word"), REFUSALS)
def test_refusal(raw_file, mutate, require_labels, h5path, word):
    path = raw_file(mutate)
    with pytest.raises(DatasetError) as info:
        read_swarm(path, require_labels=require_labels)
    message = str(info.value)
    assert FILE_NAME in message
    assert h5path in message
    assert word in message
    assert info.value.h5path == h5path


def test_refusal_labels_required_on_a_plan(raw_file):
    """A plan (no converged, no generator) is refused where a full dataset is needed."""
    path = raw_file(lambda d, a: (d.pop("converged"), a.pop("generator")))
    with pytest.raises(DatasetError) as info:
        read_swarm(path, require_labels=True)
    assert FILE_NAME in str(info.value)
    assert "/converged" in str(info.value)


# Refusals the type table implies (not in the "must refuse" list, but the reader does refuse).
TYPE_REFUSALS = [
    R(
        replace_dataset("targets", lambda x: x.round().astype(np.int32)),
        "/targets",
        "int32",
        id="integer-targets",
    ),
    R(
        replace_dataset("layout/centers", lambda x: x.astype(np.float16)),
        "/layout/centers",
        "float16",
        id="float16-centers",
    ),
    R(
        replace_dataset("converged", lambda x: x.astype(np.float64)),
        "/converged",
        "float64",
        id="float-converged",
    ),
    R(set_attr("pitch_mm", "wide"), "/@pitch_mm", "number", id="text-pitch"),
    R(set_attr("alpha_arm_mm", -8.0), "/@alpha_arm_mm", "> 0", id="negative-arm"),
    R(set_attr("beta_arm_mm", np.nan), "/@beta_arm_mm", "finite", id="nan-arm"),
    R(set_attr("seed", "abc"), "/@seed", "integer", id="text-seed"),
]


@pytest.mark.parametrize(("mutate", "h5path", "word"), TYPE_REFUSALS)
def test_type_refusal(raw_file, mutate, h5path, word):
    with pytest.raises(DatasetError) as info:
        read_swarm(raw_file(mutate))
    assert info.value.h5path == h5path
    assert FILE_NAME in str(info.value)
    assert word in str(info.value)


def test_refusal_group_where_a_dataset_belongs(raw_file):
    path = raw_file(drop_dataset("targets"))
    with h5py.File(path, "a") as h5:
        h5.create_group("targets")
    with pytest.raises(DatasetError) as info:
        read_swarm(path)
    assert info.value.h5path == "/targets"
    assert "group" in str(info.value)


def test_refusal_not_hdf5(tmp_path):
    path = tmp_path / FILE_NAME
    path.write_bytes(b"x_mm,y_mm\n0,0\nthis is not an HDF5 file\n")
    with pytest.raises(DatasetError) as info:
        read_swarm(path)
    message = str(info.value)
    assert FILE_NAME in message
    assert info.value.h5path == "/"
    assert "HDF5" in message


def test_refusal_empty_file(tmp_path):
    path = tmp_path / FILE_NAME
    path.write_bytes(b"")
    with pytest.raises(DatasetError, match="HDF5"):
        read_swarm(path)


def test_refusal_missing_file(tmp_path):
    with pytest.raises(DatasetError) as info:
        read_swarm(tmp_path / FILE_NAME)
    message = str(info.value)
    assert FILE_NAME in message
    assert info.value.h5path == "/"
    assert "no such file" in message


def test_dataset_error_is_a_value_error():
    error = DatasetError("f.h5", "/targets", "broken")
    assert isinstance(error, ValueError)
    assert str(error) == "f.h5: /targets: broken"
    assert (error.file, error.h5path, error.problem) == ("f.h5", "/targets", "broken")


# --------------------------------------------------------------------------- accepted


@pytest.mark.filterwarnings("error")
def test_full_dataset_values(raw_file):
    datasets, attrs = valid_fields()
    swarm = read_swarm(raw_file(), require_labels=True)
    assert isinstance(swarm, Swarm)
    assert (swarm.n_configs, swarm.n_robots) == (N_CONFIGS, N_ROBOTS)
    assert not swarm.is_plan
    np.testing.assert_array_equal(swarm.targets, datasets["targets"])
    np.testing.assert_array_equal(swarm.centers, datasets["layout/centers"])
    assert swarm.converged.dtype == np.bool_
    np.testing.assert_array_equal(swarm.converged, datasets["converged"].astype(bool))
    np.testing.assert_array_equal(swarm.parity, datasets["parity"])
    np.testing.assert_array_equal(swarm.priority, datasets["priority"])
    np.testing.assert_array_equal(swarm.assigned, datasets["assigned"])
    assert (swarm.pitch_mm, swarm.alpha_arm_mm, swarm.beta_arm_mm) == (25.26, 8.0, 17.0)
    assert swarm.generator == attrs["generator"]
    assert swarm.seed == 1234


@pytest.mark.filterwarnings("error")
def test_plan_accepted(raw_file):
    datasets, _ = valid_fields()
    path = raw_file(lambda d, a: (d.pop("converged"), a.pop("generator")))
    swarm = read_swarm(path, require_labels=False)
    assert swarm.is_plan
    assert swarm.converged is None
    assert swarm.generator is None
    np.testing.assert_array_equal(swarm.targets, datasets["targets"])


def test_plan_with_generator_accepted(raw_file):
    swarm = read_swarm(raw_file(drop_dataset("converged")))
    assert swarm.is_plan
    assert swarm.generator is not None


def test_full_dataset_read_as_plan_keeps_labels(raw_file):
    swarm = read_swarm(raw_file(), require_labels=False)
    assert swarm.converged is not None


@pytest.mark.parametrize("dtype", [np.bool_, np.int8, np.uint8, np.int32, np.int64])
def test_converged_dtypes(raw_file, dtype):
    datasets, _ = valid_fields()
    path = raw_file(replace_dataset("converged", lambda x: x.astype(dtype)))
    swarm = read_swarm(path, require_labels=True)
    assert swarm.converged.dtype == np.bool_
    np.testing.assert_array_equal(swarm.converged, datasets["converged"].astype(bool))


@pytest.mark.parametrize("targets_dtype", [np.float32, np.float64])
@pytest.mark.parametrize("centers_dtype", [np.float32, np.float64])
def test_float_dtypes(raw_file, targets_dtype, centers_dtype):
    datasets, _ = valid_fields()

    def mutate(d, a):
        d["targets"] = d["targets"].astype(targets_dtype)
        d["layout/centers"] = d["layout/centers"].astype(centers_dtype)

    swarm = read_swarm(raw_file(mutate))
    np.testing.assert_array_equal(swarm.targets, datasets["targets"].astype(targets_dtype))
    np.testing.assert_array_equal(swarm.centers, datasets["layout/centers"].astype(centers_dtype))


@pytest.mark.parametrize("dtype", [np.int16, np.int64])
def test_parity_priority_integer_dtypes(raw_file, dtype):
    datasets, _ = valid_fields()

    def mutate(d, a):
        d["parity"] = d["parity"].astype(dtype)
        d["priority"] = d["priority"].astype(dtype)

    swarm = read_swarm(raw_file(mutate))
    np.testing.assert_array_equal(swarm.parity, datasets["parity"])
    np.testing.assert_array_equal(swarm.priority, datasets["priority"])


@pytest.mark.filterwarnings("error")
def test_extra_groups_and_attributes_ignored(raw_file):
    datasets, _ = valid_fields()

    def mutate(d, a):
        d["meta/foo"] = np.arange(3)
        d["meta/steps_to_converge"] = np.zeros((N_CONFIGS, N_ROBOTS), np.int32)
        d["meta/final_angles"] = np.zeros((N_CONFIGS, N_ROBOTS, 2), np.float32)
        d["unrelated/deep/thing"] = np.array([b"x"])
        d["layout/extra"] = np.ones(4)
        a["instrument"] = "MOONS lab bench"
        a["weird_number"] = 42

    path = raw_file(mutate)
    with h5py.File(path, "a") as h5:
        h5["targets"].attrs["units"] = "mm"
        h5.create_group("empty_group")
    swarm = read_swarm(path, require_labels=True)
    np.testing.assert_array_equal(swarm.targets, datasets["targets"])
    np.testing.assert_array_equal(swarm.converged, datasets["converged"].astype(bool))


def test_schema_as_fixed_length_bytes_accepted(raw_file):
    swarm = read_swarm(raw_file(set_attr("schema", np.bytes_(SCHEMA.encode()))))
    assert swarm.n_robots == N_ROBOTS


def test_attributes_as_one_element_arrays_accepted(raw_file):
    """Some writers (MATLAB) store scalar attributes as 1-element arrays."""

    def mutate(d, a):
        for key in ("pitch_mm", "alpha_arm_mm", "beta_arm_mm"):
            a[key] = np.array([a[key]])
        a["seed"] = np.array([a["seed"]], dtype=np.int64)

    swarm = read_swarm(raw_file(mutate))
    assert (swarm.pitch_mm, swarm.alpha_arm_mm, swarm.beta_arm_mm) == (25.26, 8.0, 17.0)
    assert swarm.seed == 1234


@pytest.mark.parametrize("dtype", [np.bool_, np.int8, np.uint8])
def test_assigned_dtypes(raw_file, dtype):
    datasets, _ = valid_fields()
    swarm = read_swarm(raw_file(replace_dataset("assigned", lambda x: x.astype(dtype))))
    assert swarm.assigned.dtype == np.bool_
    np.testing.assert_array_equal(swarm.assigned, datasets["assigned"])


def test_seed_optional(raw_file):
    assert read_swarm(raw_file(drop_attr("seed"))).seed is None


@pytest.mark.filterwarnings("error")
def test_optional_datasets_absent_get_defaults(raw_file):
    def mutate(d, a):
        for key in ("parity", "priority", "assigned"):
            d.pop(key)
        # with every robot assigned, its target must be within reach: undo the folded entries
        d["targets"][0, 1] = d["layout/centers"][1] + [15.0, 0.0]
        d["targets"][-1, -1] = d["layout/centers"][-1] + [15.0, 0.0]

    swarm = read_swarm(raw_file(mutate), require_labels=True)
    shape = (N_CONFIGS, N_ROBOTS)
    assert swarm.parity.shape == swarm.priority.shape == swarm.assigned.shape == shape
    np.testing.assert_array_equal(swarm.parity, 1)
    np.testing.assert_array_equal(swarm.priority, 1)
    assert swarm.assigned.dtype == np.bool_
    assert swarm.assigned.all()


@pytest.mark.parametrize(
    "offset",
    [
        pytest.param([30.0, 0.0], id="beyond-outer-rim"),
        pytest.param([0.0, 25.5], id="just-beyond-outer-rim"),
        pytest.param([0.0, 0.0], id="on-the-centre"),
        pytest.param([5.0, 0.0], id="inside-inner-rim"),
    ],
)
def test_out_of_reach_target_warns_but_loads(raw_file, offset):
    path = raw_file(lambda d, a: d["targets"].__setitem__((2, 3), d["layout/centers"][3] + offset))
    with pytest.warns(UserWarning) as record:
        swarm = read_swarm(path, require_labels=True)
    assert any(FILE_NAME in str(w.message) for w in record)
    np.testing.assert_allclose(swarm.targets[2, 3], hex_lattice(7)[3] + offset)


def test_targets_on_the_reach_rims_do_not_warn(raw_file):
    def mutate(d, a):
        d["targets"][1, 0] = d["layout/centers"][0] + [25.0, 0.0]
        d["targets"][1, 1] = d["layout/centers"][1] + [0.0, 9.0]

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_swarm(raw_file(mutate))


# --------------------------------------------------------------------------- write_swarm


def sample_swarm(labelled: bool = True, n_configs: int = 6, seed: int = 3) -> Swarm:
    datasets, attrs = valid_fields(n_configs=n_configs, seed=seed)
    return Swarm(
        targets=datasets["targets"],
        centers=datasets["layout/centers"],
        pitch_mm=attrs["pitch_mm"],
        alpha_arm_mm=attrs["alpha_arm_mm"],
        beta_arm_mm=attrs["beta_arm_mm"],
        converged=datasets["converged"].astype(bool) if labelled else None,
        parity=datasets["parity"],
        priority=datasets["priority"],
        assigned=datasets["assigned"],
        generator=attrs["generator"] if labelled else None,
        seed=attrs["seed"] if labelled else None,
        attrs={"instrument": "bench"},
    )


def assert_same_swarm(a: Swarm, b: Swarm):
    np.testing.assert_array_equal(a.targets, b.targets)
    assert a.targets.dtype == b.targets.dtype
    np.testing.assert_array_equal(a.centers, b.centers)
    for name in ("parity", "priority", "assigned"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    if a.converged is None:
        assert b.converged is None
    else:
        np.testing.assert_array_equal(a.converged, b.converged)
    for name in ("pitch_mm", "alpha_arm_mm", "beta_arm_mm", "generator", "seed"):
        assert getattr(a, name) == getattr(b, name)


@pytest.mark.parametrize("labelled", [True, False], ids=["labelled", "plan"])
def test_write_read_round_trip(tmp_path, labelled):
    swarm = sample_swarm(labelled)
    path = tmp_path / "round.h5"
    write_swarm(path, swarm)
    back = read_swarm(path, require_labels=labelled)
    assert_same_swarm(swarm, back)
    assert back.is_plan is (not labelled)
    assert back.attrs["instrument"] == "bench"
    with h5py.File(path, "r") as h5:
        assert h5.attrs["schema"] == SCHEMA
        assert ("converged" in h5) is labelled
        assert ("generator" in h5.attrs) is labelled


def test_write_round_trip_float32_targets(tmp_path):
    swarm = sample_swarm()
    swarm = Swarm(**{**swarm.__dict__, "targets": swarm.targets.astype(np.float32)})
    path = tmp_path / "f32.h5"
    write_swarm(path, swarm)
    back = read_swarm(path)
    assert back.targets.dtype == np.float32
    np.testing.assert_array_equal(back.targets, swarm.targets)


def test_write_extra_attrs(tmp_path):
    path = tmp_path / "extra.h5"
    write_swarm(path, sample_swarm(), extra_attrs={"run": "nightly"})
    with h5py.File(path, "r") as h5:
        assert h5.attrs["run"] == "nightly"


def test_written_file_is_readable_by_plain_h5py(tmp_path):
    swarm = sample_swarm()
    path = tmp_path / "plain.h5"
    write_swarm(path, swarm)
    with h5py.File(path, "r") as h5:
        np.testing.assert_array_equal(h5["targets"][()], swarm.targets)
        np.testing.assert_array_equal(h5["layout/centers"][()], swarm.centers)
        np.testing.assert_array_equal(h5["converged"][()].astype(bool), swarm.converged)
        assert h5["targets"].dtype in (np.float32, np.float64)
        assert h5["converged"].dtype == np.bool_ or np.issubdtype(h5["converged"].dtype, np.integer)


@pytest.mark.parametrize("labelled", [True, False], ids=["labelled", "plan"])
def test_written_datasets_compressed_and_chunked_along_n(tmp_path, labelled):
    path = tmp_path / "chunks.h5"
    write_swarm(path, sample_swarm(labelled))
    names = ["targets", "parity", "priority", "assigned"] + (["converged"] if labelled else [])
    with h5py.File(path, "r") as h5:
        for name in names:
            node = h5[name]
            assert node.compression in ("gzip", "lzf"), name
            assert node.chunks is not None, name
            assert node.chunks[1:] == node.shape[1:], name  # whole configurations per chunk
            assert 1 <= node.chunks[0] <= node.shape[0], name


def test_large_file_chunks_split_n(tmp_path):
    """With many configurations a chunk holds fewer rows than N, so slices read cheaply."""
    n_configs = 20_000
    centers = hex_lattice(7)
    targets = np.broadcast_to(centers + [15.0, 0.0], (n_configs, 7, 2)).astype(np.float32)
    swarm = Swarm(
        targets=targets, centers=centers, pitch_mm=25.26, alpha_arm_mm=8.0, beta_arm_mm=17.0
    )
    path = tmp_path / "large.h5"
    write_swarm(path, swarm)
    with h5py.File(path, "r") as h5:
        assert h5["targets"].chunks[0] < n_configs
        assert h5["targets"].chunks[1:] == (7, 2)
        assert h5["targets"].compression in ("gzip", "lzf")
    assert read_swarm(path).n_configs == n_configs


def test_write_leaves_no_partial(tmp_path):
    path = tmp_path / "done.h5"
    write_swarm(path, sample_swarm())
    assert path.exists()
    assert not (tmp_path / "done.h5.partial").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["done.h5"]


def test_write_replaces_existing_file(tmp_path):
    path = tmp_path / "again.h5"
    write_swarm(path, sample_swarm(n_configs=3))
    write_swarm(path, sample_swarm(n_configs=8, seed=9))
    assert read_swarm(path).n_configs == 8
    assert sorted(p.name for p in tmp_path.iterdir()) == ["again.h5"]


@pytest.mark.skipif(not hasattr(os, "posix_fadvise"), reason="pages stay cached (macOS)")
def test_a_written_file_is_streamed_to_disk_before_its_rename(tmp_path, monkeypatch):
    """Every STREAM_BYTES written go to disk (fsync) and out of the page cache, and the whole
    file is on disk before ``NAME.partial`` becomes ``NAME``; the content is unchanged."""
    swarm = sample_swarm(n_configs=40)
    path = tmp_path / "streamed.h5"
    monkeypatch.setattr(hdf5_output, "STREAM_BYTES", swarm.targets.nbytes // 2)
    synced, original_fsync = [], os.fsync

    def recording_fsync(fd):
        synced.append(os.readlink(f"/proc/self/fd/{fd}") if os.path.exists("/proc") else fd)
        assert not path.exists()  # before the rename
        original_fsync(fd)

    dropped = []
    monkeypatch.setattr(os, "fsync", recording_fsync)
    monkeypatch.setattr(os, "posix_fadvise", lambda *args: dropped.append(args))
    write_swarm(path, swarm)
    # targets (float64, 2 per robot) alone pass half their bytes; parity, priority, assigned
    # and converged (one byte per robot each: 4 / 16 of the targets' bytes) only with the
    # final sync before the rename
    assert len(synced) == 2
    assert len(dropped) == 2 and all(args[-1] == os.POSIX_FADV_DONTNEED for args in dropped)
    if os.path.exists("/proc"):
        assert set(synced) == {str(tmp_path / "streamed.h5.partial")}
    back = read_swarm(path)
    np.testing.assert_array_equal(back.targets, swarm.targets)
    np.testing.assert_array_equal(back.assigned, swarm.assigned)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["streamed.h5"]


@pytest.mark.parametrize("error", [RuntimeError, KeyboardInterrupt])
@pytest.mark.parametrize("fail_at", ["targets", "priority"])
@pytest.mark.parametrize("existing", [True, False], ids=["over-existing", "fresh"])
def test_write_failure_midway_is_atomic(tmp_path, monkeypatch, error, fail_at, existing):
    path = tmp_path / "atomic.h5"
    partial = tmp_path / "atomic.h5.partial"
    old = b"old content, must survive\n"
    if existing:
        path.write_bytes(old)
    original = h5py.Group.create_dataset
    seen = []

    def failing(self, name, *args, **kwargs):
        seen.append(name)
        # the writer works on NAME.partial, never on NAME
        assert partial.exists()
        assert self.file.filename.endswith("atomic.h5.partial")
        if name == fail_at:
            raise error("disk on fire")
        return original(self, name, *args, **kwargs)

    monkeypatch.setattr(h5py.Group, "create_dataset", failing)
    with pytest.raises(error, match="disk on fire"):
        write_swarm(path, sample_swarm())
    assert fail_at in seen
    assert not partial.exists()
    if existing:
        assert path.read_bytes() == old
    else:
        assert not path.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == (["atomic.h5"] if existing else [])


def test_write_failure_on_bad_value(tmp_path):
    """A value h5py cannot store fails the write without touching the final name."""
    path = tmp_path / "bad.h5"
    write_swarm(path, sample_swarm(n_configs=2))
    before = path.read_bytes()
    with pytest.raises(TypeError):
        write_swarm(path, sample_swarm(), extra_attrs={"bad": object()})
    assert path.read_bytes() == before
    assert not (tmp_path / "bad.h5.partial").exists()


# --------------------------------------------------------------------------- merge_swarms


def test_merge_concatenates_in_order():
    a, b = sample_swarm(n_configs=3, seed=1), sample_swarm(n_configs=4, seed=2)
    b = Swarm(**{**b.__dict__, "generator": "sim B"})
    merged = merge_swarms([a, b], ["a.h5", "b.h5"])
    assert merged.n_configs == 7
    for name in ("targets", "converged", "parity", "priority", "assigned"):
        np.testing.assert_array_equal(getattr(merged, name)[:3], getattr(a, name))
        np.testing.assert_array_equal(getattr(merged, name)[3:], getattr(b, name))
    np.testing.assert_array_equal(merged.centers, a.centers)
    assert (merged.pitch_mm, merged.alpha_arm_mm, merged.beta_arm_mm) == (25.26, 8.0, 17.0)
    assert a.generator in merged.generator and "sim B" in merged.generator


def test_merge_three_and_reversed_order():
    swarms = [sample_swarm(n_configs=k, seed=k) for k in (2, 3, 1)]
    merged = merge_swarms(swarms[::-1], ["c", "b", "a"])
    np.testing.assert_array_equal(merged.targets, np.concatenate([s.targets for s in swarms[::-1]]))


def test_merge_plans():
    a, b = sample_swarm(False, 2, 1), sample_swarm(False, 3, 2)
    merged = merge_swarms([a, b], ["a", "b"])
    assert merged.is_plan
    np.testing.assert_array_equal(merged.targets, np.concatenate([a.targets, b.targets]))


def test_merged_swarm_writes_and_reads_back(tmp_path):
    a, b = sample_swarm(n_configs=3, seed=1), sample_swarm(n_configs=2, seed=2)
    merged = merge_swarms([a, b], ["a.h5", "b.h5"])
    path = tmp_path / "merged.h5"
    write_swarm(path, merged)
    assert_same_swarm(merged, read_swarm(path, require_labels=True))


def with_fields(swarm: Swarm, **changes) -> Swarm:
    return Swarm(**{**swarm.__dict__, **changes})


@pytest.mark.parametrize(
    ("change", "h5path"),
    [
        pytest.param(
            lambda s: with_fields(s, centers=s.centers + [0.5, 0.0]),
            "/layout/centers",
            id="centres-shifted",
        ),
        pytest.param(
            lambda s: with_fields(
                s,
                centers=hex_lattice(8),
                targets=np.concatenate([s.targets, s.targets[:, :1]], 1),
                converged=np.concatenate([s.converged, s.converged[:, :1]], 1),
                parity=None,
                priority=None,
                assigned=None,
            ),
            "/layout/centers",
            id="more-robots",
        ),
        pytest.param(lambda s: with_fields(s, pitch_mm=22.4), "/@pitch_mm", id="pitch"),
        pytest.param(lambda s: with_fields(s, alpha_arm_mm=7.4), "/@alpha_arm_mm", id="alpha"),
        pytest.param(lambda s: with_fields(s, beta_arm_mm=15.0), "/@beta_arm_mm", id="beta"),
        pytest.param(
            lambda s: with_fields(s, converged=None, generator=None), "/converged", id="plan"
        ),
    ],
)
def test_merge_refusals(change, h5path):
    a = sample_swarm(n_configs=3, seed=1)
    b = change(sample_swarm(n_configs=2, seed=2))
    with pytest.raises(DatasetError) as info:
        merge_swarms([a, b], ["first.h5", "second.h5"])
    assert info.value.h5path == h5path
    assert "second.h5" in str(info.value)
    # and the other way round: a labelled dataset after a plan, etc.
    with pytest.raises(DatasetError):
        merge_swarms([b, a], ["second.h5", "first.h5"])


# --------------------------------------------------------------------------- file_sha256


def test_file_sha256_matches_hashlib(tmp_path, raw_file):
    path = raw_file()
    assert file_sha256(path) == hashlib.sha256(path.read_bytes()).hexdigest()
    big = tmp_path / "big.bin"  # more than one 1 MiB read block
    big.write_bytes(np.random.default_rng(0).bytes(3 * (1 << 20) + 17))
    assert file_sha256(big) == hashlib.sha256(big.read_bytes()).hexdigest()
    empty = tmp_path / "empty.bin"
    empty.write_bytes(b"")
    assert file_sha256(str(empty)) == hashlib.sha256(b"").hexdigest()
