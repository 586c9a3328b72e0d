"""Swarm datasets in the ``jaxknn.swarm/1`` HDF5 format: read, validate, write.

Readers accept exactly what dataset-format.md allows (unknown groups and attributes are ignored)
and refuse what it forbids with a :class:`DatasetError` naming the file, the HDF5 path and the
problem. Writers go through ``NAME.partial`` and rename, so a half-written file never sits under
the final name.
"""

from __future__ import annotations

import contextlib
import hashlib
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from jaxknn import limits
from jaxknn.io.hdf5_output import atomic_hdf5
from jaxknn.layout import duplicate_center

SCHEMA = "jaxknn.swarm/1"
GEOMETRY = ("pitch_mm", "alpha_arm_mm", "beta_arm_mm")  # a layout's geometry (mm), by name
REQUIRED_ATTRIBUTES = ("schema", *GEOMETRY)
MAX_COORDINATE_MM = 1e6  # no focal plane is a kilometre across; float32 holds this exactly enough
MAX_LINKS = 100_000  # links walked to prove a file self-contained
SEED_RANGE = (-(2**63), 2**64)


class DatasetError(ValueError):
    """A dataset file that the format refuses: ``file: path: problem``."""

    def __init__(self, file: str | Path, h5path: str, problem: str):
        self.file, self.h5path, self.problem = str(file), h5path, problem
        super().__init__(f"{file}: {h5path}: {problem}")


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


def _attribute(file: Path, attrs: h5py.AttributeManager, name: str) -> Any:
    """An attribute's value; one that h5py cannot decode is refused."""
    try:
        return attrs[name]
    except (OSError, TypeError, ValueError, KeyError) as error:  # UnicodeDecodeError included
        raise DatasetError(
            file, f"/@{name}", f"unreadable attribute ({_one_line(error)})"
        ) from None


def _one_line(error: BaseException) -> str:
    return " ".join(str(error).split()) or type(error).__name__


def _attribute_number(file: Path, attrs: h5py.AttributeManager, name: str) -> float:
    value = _attribute(file, attrs, name)
    try:
        number = _real(value)
    except (TypeError, ValueError):
        raise DatasetError(file, f"/@{name}", f"expected a number, got {value!r}") from None
    if not (np.isfinite(number) and number > 0):
        raise DatasetError(file, f"/@{name}", f"expected a finite number > 0, got {number!r}")
    if number > MAX_COORDINATE_MM:
        raise DatasetError(
            file,
            f"/@{name}",
            f"{number:g} mm is not a robot's size (at most {MAX_COORDINATE_MM:g})",
        )
    return number


def _real(value: Any) -> float:
    """A real scalar (int or float, not bool, text or complex) as a float."""
    item = np.asarray(value)
    if item.size != 1 or not (
        np.issubdtype(item.dtype, np.integer) or np.issubdtype(item.dtype, np.floating)
    ):
        raise TypeError("not a real number")
    return float(item.reshape(()).item())


def _attribute_text(file: Path, attrs: h5py.AttributeManager, name: str) -> str:
    value = _attribute(file, attrs, name)
    if isinstance(value, np.ndarray) and value.shape == ():
        value = value.item()
    try:
        if isinstance(value, bytes):
            return value.decode()
        text = str(value)
        text.encode()  # h5py hands invalid UTF-8 over as surrogate escapes
        return text
    except UnicodeError:
        raise DatasetError(file, f"/@{name}", "text that is not UTF-8") from None


def _seed(file: Path, attrs: h5py.AttributeManager) -> int | None:
    """The optional ``seed``: an integer (an integral float is accepted), in the int64 /
    uint64 range; 1.5, inf, NaN, text are refused."""
    if "seed" not in attrs:
        return None
    value = _attribute(file, attrs, "seed")
    item = np.asarray(value)
    if item.size == 1 and np.issubdtype(item.dtype, np.integer):
        seed = int(item.reshape(()).item())
    elif item.size == 1 and np.issubdtype(item.dtype, np.floating):
        number = float(item.reshape(()).item())
        if not (np.isfinite(number) and number.is_integer()):
            raise DatasetError(file, "/@seed", f"expected an integer, got {number!r}")
        seed = int(number)
    else:
        raise DatasetError(file, "/@seed", f"expected an integer, got {value!r}")
    if not SEED_RANGE[0] <= seed < SEED_RANGE[1]:
        raise DatasetError(file, "/@seed", f"{seed} is outside the 64-bit range")
    return seed


def _dataset(file: Path, handle: h5py.File, name: str) -> h5py.Dataset:
    if name not in handle:
        raise DatasetError(file, f"/{name}", "required dataset is missing")
    node = handle[name]
    if not isinstance(node, h5py.Dataset):
        raise DatasetError(file, f"/{name}", "expected a dataset, found a group")
    if node.shape is None:
        raise DatasetError(file, f"/{name}", "a null dataspace (no shape, no values)")
    return node


def _check_size(file: Path, name: str, node: h5py.Dataset, copies: int = 2) -> None:
    """Refuse a declared shape whose read would exceed the memory limit (before reading)."""
    estimate = copies * float(np.prod(node.shape, dtype=float)) * node.dtype.itemsize
    try:
        limits.check(f"reading its declared shape {tuple(node.shape)}", estimate)
    except limits.ResourceError as error:
        raise DatasetError(file, f"/{name}", str(error)) from None


def _read_float(file: Path, handle: h5py.File, name: str, shape: tuple) -> np.ndarray:
    node = _dataset(file, handle, name)
    if node.dtype not in (np.float32, np.float64):
        raise DatasetError(file, f"/{name}", f"expected float32 or float64, got {node.dtype}")
    _check_shape(file, name, node.shape, shape)
    _check_size(file, name, node)
    values = node[()]
    if not np.all(np.isfinite(values)):
        bad = np.argwhere(~np.isfinite(values))[0]
        raise DatasetError(file, f"/{name}", f"non-finite value at index {tuple(bad.tolist())}")
    return values


def _check_coordinates(file: Path, name: str, values: np.ndarray) -> None:
    """Refuse coordinates no focal plane has (they would also overflow float32 arithmetic)."""
    far = np.abs(values) > MAX_COORDINATE_MM
    if np.any(far):
        where = tuple(np.argwhere(far)[0].tolist())
        raise DatasetError(
            file,
            f"/{name}",
            f"coordinate {float(values[where]):g} mm at index {where} cannot lie on a focal "
            f"plane (|x|, |y| at most {MAX_COORDINATE_MM:g} mm)",
        )


def _raw_values(node: h5py.Dataset) -> np.ndarray:
    """The stored integers themselves: an enum (HDF5's bool included) is read as its base
    integer type without conversion, so a byte 2 in a bool dataset stays 2."""
    file_type = node.id.get_type()
    if file_type.get_class() != h5py.h5t.ENUM:
        return node[()]
    values = np.empty(node.shape, file_type.get_super().dtype)
    if values.size:
        node.id.read(h5py.h5s.ALL, h5py.h5s.ALL, values, mtype=file_type)
    return values


def _check_shape(file: Path, name: str, actual: tuple, expected: tuple) -> None:
    """``expected`` holds ints or None (any size); refuse any disagreement."""
    ok = len(actual) == len(expected) and all(
        e is None or a == e for a, e in zip(actual, expected, strict=True)
    )
    if not ok:
        wanted = "(" + ", ".join("*" if e is None else str(e) for e in expected) + ")"
        raise DatasetError(file, f"/{name}", f"shape {tuple(actual)} disagrees with {wanted}")


def _read_integer(
    file: Path, handle: h5py.File, name: str, shape: tuple, allowed: set[int], what: str
) -> np.ndarray | None:
    if name not in handle:
        return None
    node = _dataset(file, handle, name)
    if not (node.dtype == np.bool_ or np.issubdtype(node.dtype, np.integer)):
        raise DatasetError(file, f"/{name}", f"expected bool or integer values, got {node.dtype}")
    _check_shape(file, name, node.shape, shape)
    _check_size(file, name, node)
    values = _raw_values(node)
    bad = np.ones(values.shape, bool)  # a few comparisons: much cheaper than np.isin here
    for value in allowed:
        bad &= values != value
    if np.any(bad):
        where = tuple(np.argwhere(bad)[0].tolist())
        raise DatasetError(
            file, f"/{name}", f"value {int(values[where])} at index {where} is not {what}"
        )
    return values


def read_swarm(path: str | Path, require_labels: bool = False) -> Swarm:
    """Read and validate a ``jaxknn.swarm/1`` file.

    With ``require_labels`` the file must be a full dataset (``converged`` and ``generator``);
    otherwise a plan is accepted and labels are read when present.
    """
    file = Path(path)
    with open_swarm_file(file) as handle:
        return _guarded(file, lambda: _read_open(file, handle, require_labels))


@contextlib.contextmanager
def open_swarm_file(file: Path) -> Iterator[h5py.File]:
    """The file opened read-only, once proved one self-contained file (see
    :func:`check_self_contained`)."""
    if not file.exists():
        raise DatasetError(file, "/", "no such file")
    if file.is_dir():
        raise DatasetError(file, "/", "a directory, not an HDF5 file")
    try:
        handle = h5py.File(file, "r")
    except OSError:
        raise DatasetError(file, "/", "not an HDF5 file (or unreadable)") from None
    with handle:
        _guarded(file, lambda: check_self_contained(file, handle))
        yield handle


def _guarded(file: Path, read: Callable[[], Any]) -> Any:
    """Run ``read``; what HDF5 or NumPy raise on a damaged or hostile file becomes a
    :class:`DatasetError` naming the file (one line)."""
    try:
        return read()
    except DatasetError:
        raise
    except (OSError, RuntimeError, KeyError, TypeError, ValueError, MemoryError) as error:
        raise DatasetError(file, "/", f"cannot be read ({_one_line(error)})") from None


def check_self_contained(file: Path, handle: h5py.File) -> None:
    """A ``jaxknn.swarm/1`` file is one self-contained file: refuse external links, virtual
    datasets, external raw storage, and soft links that dangle or loop (soft links that
    resolve inside the file are fine)."""
    names: list[str] = []

    def collect(name: str) -> None:
        names.append(name)
        if len(names) > MAX_LINKS:
            raise DatasetError(file, "/", f"more than {MAX_LINKS} links: not a swarm file")

    handle.visit_links(collect)
    for name in names:
        _check_link(file, handle, name)


def _check_link(file: Path, handle: h5py.File, name: str) -> None:
    where = f"/{name}"
    link = handle.get(name, getlink=True)
    if isinstance(link, h5py.ExternalLink):
        raise DatasetError(
            file,
            where,
            f"an external link to {link.filename}:{link.path} (the format is one "
            "self-contained file)",
        )
    if not isinstance(link, (h5py.SoftLink, h5py.HardLink)):
        raise DatasetError(file, where, f"a link of an unknown kind ({type(link).__name__})")
    try:
        node = handle[name]
    except (KeyError, RuntimeError, OSError, ValueError):
        target = link.path if isinstance(link, h5py.SoftLink) else name
        raise DatasetError(
            file, where, f"a link to {target} that does not resolve (dangling or a loop)"
        ) from None
    if isinstance(node, h5py.Dataset):
        if node.is_virtual:
            raise DatasetError(
                file, where, "a virtual dataset (the format is one self-contained file)"
            )
        if node.external:
            raise DatasetError(
                file,
                where,
                "raw data stored in external files (the format is one self-contained file)",
            )


def _read_open(file: Path, handle: h5py.File, require_labels: bool) -> Swarm:
    for name in REQUIRED_ATTRIBUTES:
        if name not in handle.attrs:
            raise DatasetError(file, f"/@{name}", "required attribute is missing")
    schema = _attribute_text(file, handle.attrs, "schema")
    if schema != SCHEMA:
        raise DatasetError(file, "/@schema", f"expected {SCHEMA!r}, got {schema!r}")
    pitch, alpha_arm, beta_arm = (
        _attribute_number(file, handle.attrs, name) for name in REQUIRED_ATTRIBUTES[1:]
    )
    centers = _read_float(file, handle, "layout/centers", (None, 2))
    _check_coordinates(file, "layout/centers", centers)
    n = centers.shape[0]
    if n == 0:
        raise DatasetError(file, "/layout/centers", "the layout has no robots (n = 0)")
    targets_node = _dataset(file, handle, "targets")
    _check_shape(file, "targets", targets_node.shape, (None, n, 2))
    _check_size(file, "targets", targets_node, copies=4)
    targets = _read_float(file, handle, "targets", (None, n, 2))
    _check_coordinates(file, "targets", targets)
    n_configs = targets.shape[0]
    if n_configs == 0:
        raise DatasetError(file, "/targets", "the file has no configurations (N = 0)")
    duplicate = duplicate_center(centers)
    if duplicate is not None:
        raise DatasetError(file, "/layout/centers", f"two robots share the centre {duplicate}")
    shape = (n_configs, n)
    converged = _read_integer(file, handle, "converged", shape, {0, 1}, "0 or 1")
    if require_labels and converged is None:
        raise DatasetError(file, "/converged", "required dataset is missing (not a plan here)")
    generator = None
    if "generator" in handle.attrs:
        generator = _attribute_text(file, handle.attrs, "generator")
    elif converged is not None:
        raise DatasetError(file, "/@generator", "required attribute is missing with converged")
    parity = _read_integer(file, handle, "parity", shape, {1, -1}, "+1 or -1")
    priority = _read_integer(file, handle, "priority", shape, {1, 2, 3, 4}, "in 1..4")
    assigned = _read_integer(file, handle, "assigned", shape, {0, 1}, "true or false")
    seed = _seed(file, handle.attrs)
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
        return _guarded(file, lambda: _read_meta_open(file, handle, name, shape, rows))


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
    _check_size(file, name, node)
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
