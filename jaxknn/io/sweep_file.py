"""The sweep file, ``jaxknn.sweep/1``: a sweep's metrics as HDF5 arrays over the grid's axes.

Layout: ``axes/<name>`` the swept values; ``pooled/<metric>``, ``mean/<metric>``,
``std/<metric>`` and ``by_neighbour_count/<c>/<metric>`` arrays of the grid's shape, with the
root attribute ``axes`` naming the dimensions and each group's attribute ``robots``; undefined
rates are NaN.

Storage is chosen by what compresses: integer counts and the neighbour-count groups' arrays
(constant along the other part's corrector) are gzip-compressed (level 1, byte shuffle); the
float64 rates, means and standard deviations over the whole grid are stored contiguous, since
gzip shrinks them little at several times the writing time (bench/RESULTS.md).
A group's array is constant along the other part's corrector: it is chunked 8 deep
along that axis, so its chunks repeat, and each distinct chunk is shuffled and deflated once,
here, and written to every place it repeats (the bytes HDF5's filters would write).
"""

from __future__ import annotations

import itertools
import zlib
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np

from jaxknn.io.hdf5_output import atomic_hdf5

SCHEMA = "jaxknn.sweep/1"
GZIP_LEVEL = 1
CHUNK_BYTES = 1 << 20  # k rows per repeated chunk: at most this many bytes, or one row
REPEATS = 8  # copies of a constant axis in one chunk


def write_sweep(path: Path, summary) -> None:
    """Write a :class:`jaxknn.experiments.sweep.SweepSummary` atomically (NAME.partial, then
    rename), streamed to disk as it grows."""
    with atomic_hdf5(path) as (handle, wrote):
        _write_open(handle, summary, wrote)


def _write_open(handle: h5py.File, summary, wrote: Callable[[int], None]) -> None:
    handle.attrs["schema"] = SCHEMA
    handle.attrs["axes"] = list(summary.axes)
    for name, values in summary.axes.items():
        handle[f"axes/{name}"] = values
    for part in ("pooled", "mean", "std"):
        for metric, array in summary.arrays[part].items():
            _write_array(handle, f"{part}/{metric}", array, compress=array.dtype.kind in "iu")
            wrote(array.nbytes)
    for count, group in summary.by_neighbour_count.items():
        handle.require_group(f"by_neighbour_count/{count}").attrs["robots"] = summary.group_sizes[
            count
        ]
        for metric, array in group.items():
            wrote(_write_repeated(handle, f"by_neighbour_count/{count}/{metric}", array))


def _write_array(handle: h5py.File, name: str, array: np.ndarray, compress: bool) -> None:
    """One array: gzip with byte shuffle in h5py's chunks, or contiguous."""
    array = np.ascontiguousarray(array)
    if not compress or array.ndim == 0:
        handle.create_dataset(name, data=array)
    else:
        gzip = {"compression": "gzip", "compression_opts": GZIP_LEVEL, "shuffle": True}
        handle.create_dataset(name, data=array, chunks=True, **gzip)


def _write_repeated(handle: h5py.File, name: str, array: np.ndarray) -> int:
    """An array constant along its zero-stride axes (a broadcast view), gzip-compressed with
    byte shuffle in chunks ``REPEATS`` deep along those axes (deflate finds the copies inside a
    chunk); each distinct chunk is compressed once and written wherever it repeats
    (``write_direct_chunk``; an edge chunk's padding is never read). Others: ``_write_array``.
    Returns an upper bound of the bytes written (the compressed chunks, else the array's)."""
    shape = array.shape
    repeated = [a for a, stride in enumerate(array.strides) if stride == 0 and shape[a] > 1]
    if not repeated or array.ndim == 0 or array.size == 0:
        _write_array(handle, name, array, compress=True)
        return array.nbytes
    chunk = [min(REPEATS, n) if axis in repeated else n for axis, n in enumerate(array.shape)]
    if 0 not in repeated:
        row = int(np.prod(chunk[1:])) * array.itemsize
        chunk[0] = max(1, min(array.shape[0], CHUNK_BYTES // row))
    gzip = {"compression": "gzip", "compression_opts": GZIP_LEVEL, "shuffle": True}
    dataset = handle.create_dataset(name, array.shape, array.dtype, chunks=tuple(chunk), **gzip)
    copies = [range(0, array.shape[a], chunk[a]) for a in repeated if a > 0]
    written = 0
    for start in range(0, array.shape[0], chunk[0]):
        block = np.zeros(chunk, array.dtype)  # an edge chunk is stored whole, padded
        part = array[(slice(start, start + chunk[0]), *(slice(0, c) for c in chunk[1:]))]
        block[: len(part)] = part
        data = zlib.compress(_shuffled(block), GZIP_LEVEL)
        for place in itertools.product(*copies):
            offset = [start, *[0] * (array.ndim - 1)]
            for axis, at in zip((a for a in repeated if a > 0), place, strict=True):
                offset[axis] = at
            dataset.id.write_direct_chunk(tuple(offset), data)
            written += len(data)
    return written


def _shuffled(block: np.ndarray) -> bytes:
    """HDF5's shuffle filter: byte j of every element, then byte j + 1, ..."""
    raw = np.frombuffer(np.ascontiguousarray(block).tobytes(), np.uint8)
    return raw.reshape(-1, block.itemsize).T.tobytes()
