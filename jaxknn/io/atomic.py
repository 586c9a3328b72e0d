"""Atomic writes: a file appears whole under its name or not at all.

A writer under :func:`atomic_output` writes ``NAME.partial`` next to ``NAME`` and renames it
over ``NAME`` once the content is complete and on disk (``fsync``, then ``os.replace``, atomic
on one file system); on an error the partial file is removed and ``NAME`` is untouched. Every
output is written so: datasets, sweep and model files, JSON results and figures (a simulation
in progress renames itself, :mod:`jaxknn.io.swarm_writer`). ``guard`` checks these
``.partial`` names before any work.

HDF5 outputs stream their pages to disk as they grow: :mod:`jaxknn.io.hdf5_output`. This
module imports no NumPy, so the command can set NumPy up before it loads (``runtime``).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

PARTIAL = ".partial"


def partial_path(path: str | os.PathLike) -> Path:
    """``NAME.partial``, the file a writer of ``NAME`` writes first."""
    path = Path(path)
    return path.with_name(path.name + PARTIAL)


@contextmanager
def atomic_output(path: str | os.PathLike) -> Iterator[Path]:
    """Yield ``NAME.partial`` to write; rename it to ``NAME`` on success, remove it on error."""
    target = Path(path)
    partial = partial_path(target)
    try:
        yield partial
        sync_file(partial)
        os.replace(partial, target)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise


def sync_file(path: str | os.PathLike) -> None:
    """``path`` on disk (and out of the page cache, which it no longer needs)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        to_disk(fd)
    finally:
        os.close(fd)


def to_disk(fd: int) -> None:
    """The open file ``fd`` on disk, and its pages dropped from the page cache."""
    os.fsync(fd)
    if can_drop_pages():
        try:
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        except OSError:  # advice only: the file is complete either way
            pass


def can_drop_pages() -> bool:
    """Whether written pages can be dropped from the page cache (``posix_fadvise``; not on
    macOS)."""
    return hasattr(os, "posix_fadvise")


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_output(path) as partial:
        partial.write_text(text)
