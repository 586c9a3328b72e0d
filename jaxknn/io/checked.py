"""The checks every reader of a jaxknn HDF5 file makes: one self-contained file, attributes and
datasets of the right kind, shape and size, finite values; what HDF5 raises on a damaged file
turned into one line (:class:`DatasetError`). Shared by the swarm files
(:mod:`jaxknn.io.dataset`) and the model files (:mod:`jaxknn.learned.model_file`).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from jaxknn import limits

MAX_COORDINATE_MM = 1e6  # no focal plane is a kilometre across; float32 holds this exactly enough
MAX_LINKS = 100_000  # links walked to prove a file self-contained
SEED_RANGE = (-(2**63), 2**64)


class DatasetError(ValueError):
    """A dataset file that the format refuses: ``file: path: problem``."""

    def __init__(self, file: str | Path, h5path: str, problem: str):
        self.file, self.h5path, self.problem = str(file), h5path, problem
        super().__init__(f"{file}: {h5path}: {problem}")


def attribute(file: Path, attrs: h5py.AttributeManager, name: str) -> Any:
    """An attribute's value; one that h5py cannot decode is refused."""
    try:
        return attrs[name]
    except (OSError, TypeError, ValueError, KeyError) as error:  # UnicodeDecodeError included
        raise DatasetError(file, f"/@{name}", f"unreadable attribute ({one_line(error)})") from None


def one_line(error: BaseException) -> str:
    return " ".join(str(error).split()) or type(error).__name__


def attribute_number(file: Path, attrs: h5py.AttributeManager, name: str) -> float:
    value = attribute(file, attrs, name)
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


def attribute_text(file: Path, attrs: h5py.AttributeManager, name: str) -> str:
    value = attribute(file, attrs, name)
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


def read_seed(file: Path, attrs: h5py.AttributeManager) -> int | None:
    """The optional ``seed``: an integer (an integral float is accepted), in the int64 /
    uint64 range; 1.5, inf, NaN, text are refused."""
    if "seed" not in attrs:
        return None
    value = attribute(file, attrs, "seed")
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


def dataset_node(file: Path, handle: h5py.File, name: str) -> h5py.Dataset:
    if name not in handle:
        raise DatasetError(file, f"/{name}", "required dataset is missing")
    node = handle[name]
    if not isinstance(node, h5py.Dataset):
        raise DatasetError(file, f"/{name}", "expected a dataset, found a group")
    if node.shape is None:
        raise DatasetError(file, f"/{name}", "a null dataspace (no shape, no values)")
    return node


def check_size(file: Path, name: str, node: h5py.Dataset, copies: int = 2) -> None:
    """Refuse a declared shape whose read would exceed the memory limit (before reading)."""
    estimate = copies * float(np.prod(node.shape, dtype=float)) * node.dtype.itemsize
    try:
        limits.check(f"reading its declared shape {tuple(node.shape)}", estimate)
    except limits.ResourceError as error:
        raise DatasetError(file, f"/{name}", str(error)) from None


def read_float(file: Path, handle: h5py.File, name: str, shape: tuple) -> np.ndarray:
    node = dataset_node(file, handle, name)
    if node.dtype not in (np.float32, np.float64):
        raise DatasetError(file, f"/{name}", f"expected float32 or float64, got {node.dtype}")
    check_shape(file, name, node.shape, shape)
    check_size(file, name, node)
    values = node[()]
    if not np.all(np.isfinite(values)):
        bad = np.argwhere(~np.isfinite(values))[0]
        raise DatasetError(file, f"/{name}", f"non-finite value at index {tuple(bad.tolist())}")
    return values


def check_coordinates(file: Path, name: str, values: np.ndarray) -> None:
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


def raw_values(node: h5py.Dataset) -> np.ndarray:
    """The stored integers themselves: an enum (HDF5's bool included) is read as its base
    integer type without conversion, so a byte 2 in a bool dataset stays 2."""
    file_type = node.id.get_type()
    if file_type.get_class() != h5py.h5t.ENUM:
        return node[()]
    values = np.empty(node.shape, file_type.get_super().dtype)
    if values.size:
        node.id.read(h5py.h5s.ALL, h5py.h5s.ALL, values, mtype=file_type)
    return values


def check_shape(file: Path, name: str, actual: tuple, expected: tuple) -> None:
    """``expected`` holds ints or None (any size); refuse any disagreement."""
    ok = len(actual) == len(expected) and all(
        e is None or a == e for a, e in zip(actual, expected, strict=True)
    )
    if not ok:
        wanted = "(" + ", ".join("*" if e is None else str(e) for e in expected) + ")"
        raise DatasetError(file, f"/{name}", f"shape {tuple(actual)} disagrees with {wanted}")


def read_integer(
    file: Path, handle: h5py.File, name: str, shape: tuple, allowed: set[int], what: str
) -> np.ndarray | None:
    if name not in handle:
        return None
    node = dataset_node(file, handle, name)
    if not (node.dtype == np.bool_ or np.issubdtype(node.dtype, np.integer)):
        raise DatasetError(file, f"/{name}", f"expected bool or integer values, got {node.dtype}")
    check_shape(file, name, node.shape, shape)
    check_size(file, name, node)
    values = raw_values(node)
    bad = np.ones(values.shape, bool)  # a few comparisons: much cheaper than np.isin here
    for value in allowed:
        bad &= values != value
    if np.any(bad):
        where = tuple(np.argwhere(bad)[0].tolist())
        raise DatasetError(
            file, f"/{name}", f"value {int(values[where])} at index {where} is not {what}"
        )
    return values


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
        guarded(file, lambda: check_self_contained(file, handle))
        yield handle


def guarded(file: Path, read: Callable[[], Any]) -> Any:
    """Run ``read``; what HDF5 or NumPy raise on a damaged or hostile file becomes a
    :class:`DatasetError` naming the file (one line)."""
    try:
        return read()
    except DatasetError:
        raise
    except (OSError, RuntimeError, KeyError, TypeError, ValueError, MemoryError) as error:
        raise DatasetError(file, "/", f"cannot be read ({one_line(error)})") from None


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
