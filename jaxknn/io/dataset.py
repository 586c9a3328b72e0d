"""Swarm datasets in the ``jaxknn.swarm/1`` HDF5 format: read, validate, write.

Readers accept exactly what dataset-format.md allows (unknown groups and attributes are ignored)
and refuse what it forbids with a :class:`DatasetError` naming the file, the HDF5 path and the
problem. Writers go through ``NAME.partial`` and rename, so a half-written file never sits under
the final name.
"""

from __future__ import annotations

import hashlib
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from jaxknn.io.checked import (
    DatasetError,
    attribute_number,
    attribute_text,
    check_coordinates,
    check_shape,
    check_size,
    dataset_node,
    guarded,
    open_swarm_file,
    read_float,
    read_integer,
    read_seed,
)
from jaxknn.io.hdf5_output import atomic_hdf5
from jaxknn.layout import duplicate_center

SCHEMA = "jaxknn.swarm/1"
GEOMETRY = ("pitch_mm", "alpha_arm_mm", "beta_arm_mm")  # a layout's geometry (mm), by name
REQUIRED_ATTRIBUTES = ("schema", *GEOMETRY)


@dataclass(frozen=True)
class Swarm:
    """One swarm layout and N configurations of it (arrays are NumPy, configuration-major).

    ``converged`` is ``None`` for a plan. ``parity``, ``priority`` and ``assigned`` always hold
    arrays; their format defaults (+1, 1, true) are filled in when the file lacks them.
    """

    targets: np.ndarray  # (N, n, 2) float
    centers: np.ndarray  # (n, 2) float
    pitch_mm: float
    alpha_arm_mm: float
    beta_arm_mm: float
    converged: np.ndarray | None = None  # (N, n) bool
    parity: np.ndarray | None = None  # (N, n) int8, +1 / -1
    priority: np.ndarray | None = None  # (N, n) int8, 1..4
    assigned: np.ndarray | None = None  # (N, n) bool
    generator: str | None = None
    seed: int | None = None
    attrs: dict[str, Any] = field(default_factory=dict)  # further root attributes to keep

    def __post_init__(self) -> None:
        shape = self.targets.shape[:2]
        defaults = {
            "parity": np.ones(shape, np.int8),
            "priority": np.ones(shape, np.int8),
            "assigned": np.ones(shape, bool),
        }
        for name, default in defaults.items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, default)

    @property
    def n_configs(self) -> int:
        return int(self.targets.shape[0])

    @property
    def n_robots(self) -> int:
        return int(self.targets.shape[1])

    @property
    def is_plan(self) -> bool:
        return self.converged is None

    def rows(self, index: np.ndarray | slice) -> Swarm:
        """The same swarm restricted to some configurations."""
        converged = None if self.converged is None else self.converged[index]
        return replace(
            self,
            targets=self.targets[index],
            converged=converged,
            parity=self.parity[index],
            priority=self.priority[index],
            assigned=self.assigned[index],
        )


def geometry(layout) -> dict[str, float]:
    """The :data:`GEOMETRY` of a swarm (or of anything with those attributes), by name."""
    return {name: getattr(layout, name) for name in GEOMETRY}


def default_dataset_path() -> Path:
    """The dataset shipped inside the package (116 robots, MOONS geometry)."""
    from importlib import resources

    return Path(str(resources.files("jaxknn") / "data" / "moons116.h5"))


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes, for provenance."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def read_swarm(path: str | Path, require_labels: bool = False) -> Swarm:
    """Read and validate a ``jaxknn.swarm/1`` file.

    With ``require_labels`` the file must be a full dataset (``converged`` and ``generator``);
    otherwise a plan is accepted and labels are read when present.
    """
    file = Path(path)
    with open_swarm_file(file) as handle:
        return guarded(file, lambda: _read_open(file, handle, require_labels))


def _read_open(file: Path, handle: h5py.File, require_labels: bool) -> Swarm:
    for name in REQUIRED_ATTRIBUTES:
        if name not in handle.attrs:
            raise DatasetError(file, f"/@{name}", "required attribute is missing")
    schema = attribute_text(file, handle.attrs, "schema")
    if schema != SCHEMA:
        raise DatasetError(file, "/@schema", f"expected {SCHEMA!r}, got {schema!r}")
    pitch, alpha_arm, beta_arm = (
        attribute_number(file, handle.attrs, name) for name in REQUIRED_ATTRIBUTES[1:]
    )
    centers = read_float(file, handle, "layout/centers", (None, 2))
    check_coordinates(file, "layout/centers", centers)
    n = centers.shape[0]
    if n == 0:
        raise DatasetError(file, "/layout/centers", "the layout has no robots (n = 0)")
    targets_node = dataset_node(file, handle, "targets")
    check_shape(file, "targets", targets_node.shape, (None, n, 2))
    check_size(file, "targets", targets_node, copies=4)
    targets = read_float(file, handle, "targets", (None, n, 2))
    check_coordinates(file, "targets", targets)
    n_configs = targets.shape[0]
    if n_configs == 0:
        raise DatasetError(file, "/targets", "the file has no configurations (N = 0)")
    duplicate = duplicate_center(centers)
    if duplicate is not None:
        raise DatasetError(file, "/layout/centers", f"two robots share the centre {duplicate}")
    shape = (n_configs, n)
    converged = read_integer(file, handle, "converged", shape, {0, 1}, "0 or 1")
    if require_labels and converged is None:
        raise DatasetError(file, "/converged", "required dataset is missing (not a plan here)")
    generator = None
    if "generator" in handle.attrs:
        generator = attribute_text(file, handle.attrs, "generator")
    elif converged is not None:
        raise DatasetError(file, "/@generator", "required attribute is missing with converged")
    parity = read_integer(file, handle, "parity", shape, {1, -1}, "+1 or -1")
    priority = read_integer(file, handle, "priority", shape, {1, 2, 3, 4}, "in 1..4")
    assigned = read_integer(file, handle, "assigned", shape, {0, 1}, "true or false")
    seed = read_seed(file, handle.attrs)
    swarm = Swarm(
        targets=targets,
        centers=centers,
        pitch_mm=pitch,
        alpha_arm_mm=alpha_arm,
        beta_arm_mm=beta_arm,
        converged=None if converged is None else converged.astype(bool),
        parity=None if parity is None else parity.astype(np.int8),
        priority=None if priority is None else priority.astype(np.int8),
        assigned=None if assigned is None else assigned.astype(bool),
        generator=generator,
        seed=seed,
        attrs=_extra_attributes(handle.attrs),
    )
    _warn_unreachable(file, swarm)
    return swarm


def _extra_attributes(attrs: h5py.AttributeManager) -> dict[str, Any]:
    """Further root attributes to keep; one that cannot be read is ignored (the format lets
    readers ignore unknown attributes)."""
    known = set(REQUIRED_ATTRIBUTES) | {"generator", "seed"}
    extra = {}
    try:
        names = [k for k in attrs if k not in known]
    except (OSError, TypeError, ValueError, KeyError):
        return {}
    for key in names:
        try:
            extra[key] = attrs[key]
        except (OSError, TypeError, ValueError, KeyError):
            continue
    return extra


def read_meta(
    path: str | Path, name: str, shape: tuple, rows: slice | int | None = None
) -> np.ndarray | None:
    """An optional numeric ``meta/`` dataset of ``shape`` (None: any size), validated as the
    rest of the file: None where it is absent or of another shape or kind (another tool's
    ``meta/`` content, ignored), a :class:`DatasetError` where it cannot be read. ``rows``
    reads only some configurations."""
    file = Path(path)
    with open_swarm_file(file) as handle:
        return guarded(file, lambda: _read_meta_open(file, handle, name, shape, rows))


def read_final_angles(path: str | Path, swarm: Swarm, config: int) -> np.ndarray:
    """The joint angles (n, 2) that configuration ``config`` of the simulated file ``path``
    (holding ``swarm``) ended in; a :class:`DatasetError` where ``meta/final_angles`` is
    missing, of another shape or not finite."""
    shape = (swarm.n_configs, swarm.n_robots, 2)
    angles = read_meta(path, "meta/final_angles", shape, rows=config)
    if angles is None:
        problem = f"missing, or not numbers of shape {shape} (the file was not simulated by jaxknn)"
        raise DatasetError(path, "/meta/final_angles", problem)
    if not np.all(np.isfinite(angles)):
        problem = f"non-finite angles in configuration {config}"
        raise DatasetError(path, "/meta/final_angles", problem)
    return angles


def _read_meta_open(file, handle, name: str, shape: tuple, rows) -> np.ndarray | None:
    node = handle.get(name)
    if not isinstance(node, h5py.Dataset) or node.shape is None:
        return None
    real = np.issubdtype(node.dtype, np.integer) or np.issubdtype(node.dtype, np.floating)
    expected = len(node.shape) == len(shape) and all(
        e is None or a == e for a, e in zip(node.shape, shape, strict=True)
    )
    if not (real and expected) or 0 in node.shape:
        return None
    check_size(file, name, node)
    return node[()] if rows is None else node[rows]


def _warn_unreachable(file: Path, swarm: Swarm) -> None:
    """Warn (not fail) where an assigned target lies outside its robot's reach annulus."""
    offset = swarm.targets - swarm.centers[None].astype(swarm.targets.dtype)
    squared = offset[..., 0] ** 2 + offset[..., 1] ** 2  # compared squared: no sqrt pass
    outer = swarm.alpha_arm_mm + swarm.beta_arm_mm
    inner = abs(swarm.beta_arm_mm - swarm.alpha_arm_mm)
    tolerance = 1e-3
    too_far = squared > (outer + tolerance) ** 2
    too_near = squared < max(inner - tolerance, 0.0) ** 2
    outside = (too_far | too_near) & swarm.assigned
    if np.any(outside):
        warnings.warn(
            f"{file}: /targets: {int(outside.sum())} assigned targets lie outside their robot's "
            f"reach annulus [{inner:g}, {outer:g}] mm",
            stacklevel=3,
        )


def write_swarm(path: str | Path, swarm: Swarm, extra_attrs: dict[str, Any] | None = None) -> None:
    """Write ``swarm`` atomically: to ``NAME.partial``, streamed to disk, then renamed over
    ``NAME``."""
    with atomic_hdf5(path) as (handle, wrote):
        write_header(handle, swarm, extra_attrs)
        n_configs, n = swarm.targets.shape[:2]
        arrays = {
            "targets": swarm.targets,
            "parity": swarm.parity.astype(np.int8),
            "priority": swarm.priority.astype(np.int8),
            "assigned": swarm.assigned.astype(bool),
        }
        if swarm.converged is not None:
            arrays["converged"] = swarm.converged.astype(bool)
        for name, values in arrays.items():
            create_config_dataset(handle, name, values.shape, values.dtype)[...] = values
            wrote(values.nbytes)


def write_header(h5: h5py.File, swarm: Swarm, extra_attrs: dict[str, Any] | None = None) -> None:
    """Root attributes and ``layout/centers`` of a swarm file."""
    h5.attrs["schema"] = SCHEMA
    h5.attrs["pitch_mm"] = float(swarm.pitch_mm)
    h5.attrs["alpha_arm_mm"] = float(swarm.alpha_arm_mm)
    h5.attrs["beta_arm_mm"] = float(swarm.beta_arm_mm)
    if swarm.generator is not None:
        h5.attrs["generator"] = swarm.generator
    if swarm.seed is not None:
        h5.attrs["seed"] = int(swarm.seed)
    for key, value in {**swarm.attrs, **(extra_attrs or {})}.items():
        h5.attrs[key] = value
    h5.create_dataset("layout/centers", data=np.asarray(swarm.centers, dtype=np.float64))


def create_config_dataset(
    h5: h5py.File, name: str, shape: tuple, dtype: Any, maxshape: tuple | None = None
) -> h5py.Dataset:
    """A dataset over configurations, chunked along N and gzip-compressed."""
    rows_per_chunk = max(1, min(shape[0] or 1, (1 << 18) // max(1, int(np.prod(shape[1:])))))
    return h5.create_dataset(
        name,
        shape=shape,
        dtype=dtype,
        maxshape=maxshape,
        chunks=(rows_per_chunk, *shape[1:]),
        compression="gzip",
        compression_opts=4,
        shuffle=True,
    )


def merge_swarms(swarms: list[Swarm], names: list[str]) -> Swarm:
    """Append histories of the same layout and geometry; refuse anything else."""
    first = swarms[0]
    for swarm, name in zip(swarms[1:], names[1:], strict=True):
        if swarm.centers.shape != first.centers.shape or not np.array_equal(
            swarm.centers, first.centers
        ):
            raise DatasetError(name, "/layout/centers", f"layout differs from {names[0]}'s")
        for attr in ("pitch_mm", "alpha_arm_mm", "beta_arm_mm"):
            if getattr(swarm, attr) != getattr(first, attr):
                raise DatasetError(name, f"/@{attr}", f"differs from {names[0]}'s")
        if (swarm.converged is None) != (first.converged is None):
            raise DatasetError(name, "/converged", "cannot merge a plan with a labelled dataset")
    converged = None
    if first.converged is not None:
        converged = np.concatenate([s.converged for s in swarms])
    generators = sorted({s.generator for s in swarms if s.generator})
    return Swarm(
        targets=np.concatenate([s.targets for s in swarms]).astype(
            np.result_type(*[s.targets.dtype for s in swarms])
        ),
        centers=first.centers,
        pitch_mm=first.pitch_mm,
        alpha_arm_mm=first.alpha_arm_mm,
        beta_arm_mm=first.beta_arm_mm,
        converged=converged,
        parity=np.concatenate([s.parity for s in swarms]),
        priority=np.concatenate([s.priority for s in swarms]),
        assigned=np.concatenate([s.assigned for s in swarms]),
        generator="merged: " + " + ".join(generators) if generators else None,
        attrs={"merged_from": np.array([str(n) for n in names], dtype=h5py.string_dtype())},
    )
