"""Model files in the ``jaxknn.model/1`` HDF5 format (never pickle): write and validate.

Layout of a file::

    /                 attrs: schema, feature_version, jaxknn_version, jax_version, seed,
                             pitch_mm, alpha_arm_mm, beta_arm_mm, slots, width, rounds,
                             calibration_scale, calibration_offset, threshold,
                             training_rate, data_sha256, data_name, epochs,
                             record (JSON text)
    /layout/centers   (n, 2) float64, the (first) layout the model was trained on
    /features/node    node feature names, in input order
    /features/edge    edge feature names, in input order
    /params/...       the parameter pytree: scaling/{node,edge}_{mean,std}, input/I/{w,b},
                      rounds/R/{slot, message/I/{w,b}, update/I/{w,b}}, output/I/{w,b},
                      float32 (float64 when trained with x64 on)

Reading checks the schema, the feature names and version against this jaxknn, every
parameter's shape against the spec, and that every number is finite; it refuses what is not
one self-contained file, as swarm files do. Writing goes through ``NAME.partial`` and a rename.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, NamedTuple

import h5py
import numpy as np

from jaxknn.io.checked import (
    DatasetError,
    attribute_number,
    attribute_text,
    guarded,
    open_swarm_file,
)
from jaxknn.io.dataset import GEOMETRY
from jaxknn.io.hdf5_output import atomic_hdf5
from jaxknn.learned.features import EDGE_FEATURES, FEATURE_VERSION, NODE_FEATURES
from jaxknn.learned.model import ModelSpec, parameter_shapes
from jaxknn.learned.train import Calibration, Trained

MODEL_SCHEMA = "jaxknn.model/1"
SHIPPED_MODEL = "moons_model.h5"  # in jaxknn/data: made by scripts/make_shipped_model.py


def shipped_model_path() -> Path:
    """The pre-trained MOONS-geometry model shipped inside the package."""
    from importlib import resources

    return Path(str(resources.files("jaxknn") / "data" / SHIPPED_MODEL))


class ModelFile(NamedTuple):
    """A model read from a file: the trained model, the layout and geometry it belongs to,
    and its provenance attributes."""

    trained: Trained
    centers: np.ndarray
    geometry: dict[str, float]
    provenance: dict[str, Any]


def _flatten(tree: Any, prefix: str = "") -> dict[str, np.ndarray]:
    """``{"a/b/0/w": array}`` for nested dicts and lists of arrays."""
    if isinstance(tree, dict):
        items = tree.items()
    elif isinstance(tree, list):
        items = ((str(i), v) for i, v in enumerate(tree))
    else:
        return {prefix: np.asarray(tree)}
    out: dict[str, np.ndarray] = {}
    for key, value in items:
        out.update(_flatten(value, f"{prefix}/{key}" if prefix else str(key)))
    return out


def write_model(
    path: str | Path,
    trained: Trained,
    centers: np.ndarray,
    geometry: dict[str, float],
    provenance: dict[str, Any],
) -> None:
    """Write a trained model atomically (``NAME.partial``, then rename)."""
    spec, calibration = trained.spec, trained.calibration
    attrs = {
        "schema": MODEL_SCHEMA,
        "feature_version": FEATURE_VERSION,
        "slots": spec.slots,
        "width": spec.width,
        "rounds": spec.rounds,
        "calibration_scale": calibration.scale,
        "calibration_offset": calibration.offset,
        "threshold": calibration.threshold,
        "training_rate": trained.record["training_rate"],
        "record": json.dumps(trained.record),
        **{name: float(geometry[name]) for name in GEOMETRY},
        **{k: v for k, v in provenance.items() if v is not None},
    }
    with atomic_hdf5(path) as (handle, _):
        handle.attrs.update(attrs)
        handle["layout/centers"] = np.asarray(centers, np.float64)
        handle["features/node"] = np.array(NODE_FEATURES, dtype=h5py.string_dtype())
        handle["features/edge"] = np.array(EDGE_FEATURES, dtype=h5py.string_dtype())
        for name, array in _flatten(trained.params).items():
            handle[f"params/{name}"] = np.asarray(array)


def read_model(path: str | Path) -> ModelFile:
    """Read and validate a model file; anything else is a one-line :class:`DatasetError`."""
    file = Path(path)
    with open_swarm_file(file) as handle:
        return guarded(file, lambda: _read_open(file, handle))


def _number(file: Path, attrs, name: str) -> float:
    if name not in attrs:
        raise DatasetError(file, "/", f"missing attribute {name!r}: not a {MODEL_SCHEMA} file")
    value = np.asarray(attrs[name])
    if value.shape != () or not np.issubdtype(value.dtype, np.number):
        raise DatasetError(file, "/", f"attribute {name!r} must be one number")
    if not np.isfinite(value):
        raise DatasetError(file, "/", f"attribute {name!r} must be finite, got {value}")
    return float(value)


def _text(value: Any) -> str:
    return value.decode("utf-8") if isinstance(value, bytes) else str(value)


def _integer(file: Path, attrs, name: str) -> int:
    value = _number(file, attrs, name)
    if not float(value).is_integer():
        raise DatasetError(file, "/", f"attribute {name!r} must be an integer, got {value}")
    return int(value)


def _array(file: Path, handle: h5py.File, name: str) -> np.ndarray:
    """The values of dataset ``name``, which must exist and be a dataset."""
    if not isinstance(handle.get(name), h5py.Dataset):
        raise DatasetError(file, f"/{name}", "missing (or not a dataset)")
    return handle[name][()]


def _read_spec(file: Path, handle: h5py.File) -> ModelSpec:
    """Schema, feature version and names, and the model's shape, each checked."""
    attrs = handle.attrs
    schema = attribute_text(file, attrs, "schema") if "schema" in attrs else ""
    if schema != MODEL_SCHEMA:
        raise DatasetError(file, "/", f"schema {schema!r} is not {MODEL_SCHEMA!r}")
    version = _integer(file, attrs, "feature_version")
    if version != FEATURE_VERSION:
        raise DatasetError(
            file, "/", f"feature version {version}, this jaxknn computes {FEATURE_VERSION}"
        )
    for group, names in (("features/node", NODE_FEATURES), ("features/edge", EDGE_FEATURES)):
        stored = np.atleast_1d(_array(file, handle, group))
        if [_text(v) for v in stored] != list(names):
            raise DatasetError(file, f"/{group}", "feature names differ from this jaxknn's")
    slots, width, rounds = (_integer(file, attrs, n) for n in ("slots", "width", "rounds"))
    if not (1 <= slots <= 18 and 1 <= width <= 4096 and 0 <= rounds <= 16):
        raise DatasetError(
            file, "/", f"impossible model (slots {slots}, width {width}, rounds {rounds})"
        )
    return ModelSpec(len(NODE_FEATURES), len(EDGE_FEATURES), slots, width, rounds)


def _read_calibration(file: Path, attrs) -> Calibration:
    """Gamma = sigmoid(scale z + offset) with scale > 0, and the threshold sigmoid(offset)
    that keeps the decision z > 0."""
    names = ("calibration_scale", "calibration_offset", "threshold")
    scale, offset, threshold = (_number(file, attrs, name) for name in names)
    if scale <= 0:
        raise DatasetError(file, "/", f"calibration_scale must be > 0, got {scale}")
    if not math.isclose(threshold, 1.0 / (1.0 + math.exp(-offset)), abs_tol=1e-9):
        raise DatasetError(file, "/", "threshold is not sigmoid(calibration_offset)")
    return Calibration(scale, offset, threshold)


def _read_open(file: Path, handle: h5py.File) -> ModelFile:
    spec = _read_spec(file, handle)
    params = _read_params(file, handle, spec)
    centers = np.asarray(_array(file, handle, "layout/centers"), np.float64)
    if centers.ndim != 2 or centers.shape[1] != 2 or not np.all(np.isfinite(centers)):
        raise DatasetError(file, "/layout/centers", "must be finite (n, 2) centres")
    attrs = handle.attrs
    record = json.loads(attribute_text(file, attrs, "record")) if "record" in attrs else {}
    record["training_rate"] = _number(file, attrs, "training_rate")
    geometry = {name: attribute_number(file, attrs, name) for name in GEOMETRY}
    provenance = {
        key: (_text(value) if isinstance(value, (bytes, str)) else np.asarray(value).tolist())
        for key, value in attrs.items()
        if key != "record"
    }
    trained = Trained(spec, params, _read_calibration(file, attrs), record)
    return ModelFile(trained, centers, geometry, provenance)


def _is_shape(node) -> bool:
    return isinstance(node, tuple)


def _read_params(file: Path, handle: h5py.File, spec: ModelSpec) -> dict:
    """The parameter pytree, each array checked against the shape ``init(spec)`` gives
    (``parameter_shapes``)."""
    import jax

    template = parameter_shapes(spec)
    expected = _flatten(jax.tree_util.tree_map(np.zeros, template, is_leaf=_is_shape))
    values = {}
    for name, zeros in expected.items():
        where = f"params/{name}"
        if where not in handle or not isinstance(handle[where], h5py.Dataset):
            raise DatasetError(file, f"/{where}", "missing parameter")
        array = np.asarray(handle[where][()])
        if array.dtype not in (np.float32, np.float64):
            raise DatasetError(file, f"/{where}", f"dtype {array.dtype}, expected float32/64")
        if array.shape != zeros.shape:
            raise DatasetError(file, f"/{where}", f"shape {array.shape}, expected {zeros.shape}")
        if not np.all(np.isfinite(array)):
            raise DatasetError(file, f"/{where}", "non-finite parameter")
        if name.endswith("_std") and not np.all(array > 0):
            raise DatasetError(file, f"/{where}", "a standardisation scale must be > 0")
        values[name] = array
    leaves = [values[name] for name in expected]
    return jax.tree_util.tree_unflatten(
        jax.tree_util.tree_structure(template, is_leaf=_is_shape), leaves
    )
