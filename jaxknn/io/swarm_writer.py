"""``SwarmWriter``: the writer of ``jaxknn.swarm/1`` files that grow chunk by chunk, resumably.

A simulation writes ``NAME.partial`` (``jaxknn.io.atomic.partial_path``): the header first
(``dataset.write_header``, then every dataset over configurations from
``dataset.create_config_dataset``), the ``completed_configs`` count last, so that a header
interrupted before it was complete is dropped, not resumed.  Each ``append`` writes the next
rows and records the new count; ``finish`` renames the file to ``NAME`` once every row is in.
``SwarmWriter.open`` resumes a partial file written with the same ``arguments`` (a JSON
record of everything that determines the content) and refuses one written with others.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, NamedTuple

import h5py
import numpy as np

from jaxknn.io.atomic import partial_path, sync_file
from jaxknn.io.dataset import Swarm, create_config_dataset, write_header

__all__ = ["PartialFileMismatchError", "SwarmHeader", "SwarmRows", "SwarmWriter"]


class PartialFileMismatchError(ValueError):
    """An existing ``OUT.partial`` was written with different arguments."""


class SwarmHeader(NamedTuple):
    """What a new file records before its rows: the layout, geometry and provenance."""

    centers: np.ndarray  # (n, 2) mm
    pitch_mm: float
    alpha_arm_mm: float
    beta_arm_mm: float
    n_configs: int
    generator: str
    seed: int | None
    command: str
    arguments: dict[str, Any]  # recorded as the JSON attribute simulate_arguments


class SwarmRows(NamedTuple):
    """Consecutive configurations of a labelled file (``m`` rows)."""

    targets: np.ndarray  # (m, n, 2) float32
    converged: np.ndarray  # (m, n) bool
    parity: np.ndarray  # (m, n) int8
    priority: np.ndarray  # (m, n) int8
    assigned: np.ndarray  # (m, n) bool
    steps_to_converge: np.ndarray  # (m, n) int32
    final_angles: np.ndarray  # (m, n, 2) float32
    min_distance: np.ndarray  # (m,) float32
    guard_hits: np.ndarray  # (m,) int32


# SwarmRows field -> (dataset, dtype, shape after (N, n) or (N,))
_DATASETS = {
    "targets": ("targets", np.float32, (2,)),
    "converged": ("converged", bool, ()),
    "parity": ("parity", np.int8, ()),
    "priority": ("priority", np.int8, ()),
    "assigned": ("assigned", bool, ()),
    "steps_to_converge": ("meta/steps_to_converge", np.int32, ()),
    "final_angles": ("meta/final_angles", np.float32, (2,)),
    "min_distance": ("meta/min_distance", np.float32, None),
    "guard_hits": ("meta/guard_hits", np.int32, None),
}
_ARGUMENTS = "simulate_arguments"
_COMPLETED = "completed_configs"


def _arguments_json(arguments: dict[str, Any]) -> str:
    return json.dumps(arguments, sort_keys=True)


def _has_progress(path: Path) -> bool:
    """Whether a ``.partial`` holds a complete header (its ``completed_configs`` record, written
    last); a file that cannot be opened as HDF5 counts as having one (it is not ours to drop)."""
    try:
        with h5py.File(path, "r") as handle:
            return _COMPLETED in handle.attrs
    except OSError:
        return True


class SwarmWriter:
    """An open ``NAME.partial`` of a labelled swarm file; ``completed`` rows are written."""

    def __init__(self, path: Path, handle: h5py.File, completed: int):
        self.path, self.handle, self.completed = path, handle, completed

    @classmethod
    def open(cls, path: str | os.PathLike, header: SwarmHeader) -> SwarmWriter:
        """Resume ``NAME.partial`` if it holds progress (refusing other arguments), else start
        it afresh (``create``)."""
        partial = partial_path(path)
        if partial.exists() and not _has_progress(partial):
            partial.unlink()  # a header interrupted before it was complete: nothing to keep
        if partial.exists():
            return cls.resume(path, header.arguments)
        return cls.create(path, header)

    @classmethod
    def create(cls, path: str | os.PathLike, header: SwarmHeader) -> SwarmWriter:
        """Write the header and the empty datasets of ``header.n_configs`` rows to
        ``NAME.partial``; a failed start leaves nothing behind."""
        partial = partial_path(path)
        n_configs, n = header.n_configs, len(header.centers)
        handle = h5py.File(partial, "w")
        try:
            swarm = Swarm(
                np.zeros((0, n, 2), np.float32),
                np.asarray(header.centers, np.float64),
                header.pitch_mm,
                header.alpha_arm_mm,
                header.beta_arm_mm,
                generator=header.generator,
                seed=header.seed,
            )
            extra = {"command": header.command, _ARGUMENTS: _arguments_json(header.arguments)}
            write_header(handle, swarm, extra)
            for name, dtype, tail in _DATASETS.values():
                shape = (n_configs,) if tail is None else (n_configs, n, *tail)
                create_config_dataset(handle, name, shape, dtype)
            handle.flush()
            handle.attrs[_COMPLETED] = 0  # last: a header that failed is removed, not resumed
        except BaseException:
            handle.close()
            partial.unlink()
            raise
        return cls(Path(path), handle, 0)

    @classmethod
    def resume(cls, path: str | os.PathLike, arguments: dict[str, Any]) -> SwarmWriter:
        """Reopen ``NAME.partial``; raises ``PartialFileMismatchError`` when it was written with
        other ``arguments`` (naming the ones that differ)."""
        partial = partial_path(path)
        handle = h5py.File(partial, "a")
        old = handle.attrs.get(_ARGUMENTS, None)
        if isinstance(old, bytes):
            old = old.decode()
        if old != _arguments_json(arguments):
            handle.close()
            try:
                recorded = json.loads(old)
                diff = [k for k in sorted(recorded) if arguments.get(k) != recorded[k]]
                diff = diff or ["(format)"]
            except (TypeError, ValueError):
                diff = ["(no recorded arguments)"]
            raise PartialFileMismatchError(
                f"{partial}: an unfinished simulation with different arguments is in the way "
                f"(differs in: {', '.join(diff)}); delete it or rerun with the arguments it "
                f"was started with"
            )
        return cls(Path(path), handle, int(handle.attrs[_COMPLETED]))

    def append(self, rows: SwarmRows) -> None:
        """Write the next ``m`` rows and record them as completed."""
        start = self.completed
        stop = start + len(rows.targets)
        for field, (name, _, _) in _DATASETS.items():
            self.handle[name][start:stop] = getattr(rows, field)
        self.handle.attrs[_COMPLETED] = stop
        self.handle.flush()
        self.completed = stop

    def close(self) -> None:
        """Close ``NAME.partial``, keeping it (a later ``open`` resumes it)."""
        self.handle.close()

    def finish(self) -> Path:
        """Close and rename ``NAME.partial`` to ``NAME``; returns ``NAME``."""
        self.close()
        partial = partial_path(self.path)
        sync_file(partial)
        os.replace(partial, self.path)
        return self.path

    def __enter__(self) -> SwarmWriter:
        return self

    def __exit__(self, *exc) -> None:
        if self.handle.id.valid:
            self.close()
