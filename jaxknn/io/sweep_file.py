"""The sweep file, ``jaxknn.sweep/1``: a sweep's metrics as HDF5 arrays over the grid's axes.

Layout: ``axes/<name>`` the swept values; ``pooled/<metric>``, ``mean/<metric>``,
``std/<metric>`` and ``by_neighbour_count/<c>/<metric>`` arrays of the grid's shape, with the
root attribute ``axes`` naming the dimensions and each group's attribute ``robots``; undefined
rates are NaN.

Storage is chosen by what compresses: integer counts and the neighbour-count groups' arrays
(constant along the other part's corrector) are gzip-compressed (level 1, byte shuffle); the
float64 rates, means and standard deviations over the whole grid are stored contiguous, since
gzip shrinks them by only ~1.5x at ~5x the writing time (measured on issue 4's grid of 2.26 M
points).
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from jaxknn.io.atomic import atomic_output

SCHEMA = "jaxknn.sweep/1"
GZIP_LEVEL = 1


def write_sweep(path: Path, summary) -> None:
    """Write a :class:`jaxknn.experiments.sweep.SweepSummary` atomically (NAME.partial, then
    rename)."""
    with atomic_output(path) as partial, h5py.File(partial, "w") as handle:
        _write_open(handle, summary)


def _write_open(handle: h5py.File, summary) -> None:
    handle.attrs["schema"] = SCHEMA
    handle.attrs["axes"] = list(summary.axes)
    for name, values in summary.axes.items():
        handle[f"axes/{name}"] = values
    for part in ("pooled", "mean", "std"):
        for metric, array in summary.arrays[part].items():
            _write_array(handle, f"{part}/{metric}", array, compress=array.dtype.kind in "iu")
    for count, group in summary.by_neighbour_count.items():
        handle.require_group(f"by_neighbour_count/{count}").attrs["robots"] = summary.group_sizes[
            count
        ]
        for metric, array in group.items():
            _write_array(handle, f"by_neighbour_count/{count}/{metric}", array, compress=True)


def _write_array(handle: h5py.File, name: str, array: np.ndarray, compress: bool) -> None:
    """One array: gzip with byte shuffle in h5py's chunks, or contiguous."""
    array = np.ascontiguousarray(array)
    if not compress or array.ndim == 0:
        handle.create_dataset(name, data=array)
    else:
        gzip = {"compression": "gzip", "compression_opts": GZIP_LEVEL, "shuffle": True}
        handle.create_dataset(name, data=array, chunks=True, **gzip)
