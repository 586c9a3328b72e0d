"""Atomic writes: a file appears whole under its name or not at all.

Every writer writes ``NAME.partial`` next to ``NAME`` and renames it over ``NAME`` once the
content is complete and on disk (``fsync``, then ``os.replace``, atomic on one file system); on
an error the partial file is removed and ``NAME`` is untouched. ``guard`` checks these
``.partial`` names before any work.

Large HDF5 outputs (:func:`atomic_hdf5`) are streamed: every ``STREAM_BYTES`` written, their
pages are sent to disk and dropped from the page cache, so a 0.6 GB sweep file needs 32 MiB of
fresh cache memory, not 0.6 GB of it. On this project's virtual machines fresh page-cache
memory is what writing costs: 400 MB of HDF5 took 4.5 s into the cache (then fsync) after a
pause, and 0.26 s streamed (``python bench/fresh_memory.py``, in bench/RESULTS.md).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import h5py

PARTIAL = ".partial"
STREAM_BYTES = 32 << 20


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


class _PageStream:
    """The pages of a file being written: to disk, then out of the page cache, once at least
    ``STREAM_BYTES`` have been written since the last time (``flush`` first hands them to the
    kernel)."""

    def __init__(self, path: Path, flush: Callable[[], None]):
        self._fd = os.open(path, os.O_RDONLY)
        self._flush = flush
        self._pending = 0

    def wrote(self, nbytes: int) -> None:
        self._pending += nbytes
        if self._pending >= STREAM_BYTES:
            self._flush()
            _to_disk(self._fd)
            self._pending = 0

    def close(self) -> None:
        os.close(self._fd)


@contextmanager
def atomic_hdf5(path: str | os.PathLike) -> Iterator[tuple[h5py.File, Callable[[int], None]]]:
    """``(handle, wrote)``: an HDF5 file written to ``NAME.partial`` and renamed to ``NAME``
    when complete; call ``wrote(nbytes)`` after writing a large array, to stream the file's
    pages to disk as it grows (see the module's docstring)."""
    with atomic_output(path) as partial:
        with h5py.File(partial, "w") as handle:
            stream = _PageStream(partial, handle.flush)
            try:
                yield handle, stream.wrote
            finally:
                stream.close()


def sync_file(path: str | os.PathLike) -> None:
    """``path`` on disk (and out of the page cache, which it no longer needs)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        _to_disk(fd)
    finally:
        os.close(fd)


def _to_disk(fd: int) -> None:
    os.fsync(fd)
    if hasattr(os, "posix_fadvise"):  # not on macOS: the pages stay cached
        os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_output(path) as partial:
        partial.write_text(text)
