"""The sweep file, ``jaxknn.sweep/1``: a sweep's metrics as HDF5 arrays over the grid's axes.

Layout: ``axes/<name>`` the swept values; ``pooled/<metric>``, ``mean/<metric>``,
``std/<metric>`` and ``by_neighbour_count/<c>/<metric>`` arrays of the grid's shape, with the
root attribute ``axes`` naming the dimensions and each group's attribute ``robots``; undefined
rates are NaN.
"""

from __future__ import annotations

from pathlib import Path

import h5py

SCHEMA = "jaxknn.sweep/1"


def write_sweep(path: Path, summary) -> None:
    """Write a :class:`jaxknn.experiments.sweep.SweepSummary` atomically (NAME.partial, then
    rename)."""
    path = Path(path)
    partial = path.with_name(path.name + ".partial")
    try:
        with h5py.File(partial, "w") as handle:
            _write_open(handle, summary)
        partial.replace(path)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise


def _write_open(handle: h5py.File, summary) -> None:
    handle.attrs["schema"] = SCHEMA
    handle.attrs["axes"] = list(summary.axes)
    for name, values in summary.axes.items():
        handle[f"axes/{name}"] = values
    blocks = {part: summary.arrays[part] for part in ("pooled", "mean", "std")}
    for count, group in summary.by_neighbour_count.items():
        blocks[f"by_neighbour_count/{count}"] = group
        robots = summary.group_sizes[count]
        handle.require_group(f"by_neighbour_count/{count}").attrs["robots"] = robots
    for prefix, arrays in blocks.items():
        for metric, array in arrays.items():
            handle.create_dataset(
                f"{prefix}/{metric}", data=array, compression="gzip", shuffle=True
            )
