"""Atomic HDF5 outputs streamed to disk as they grow.

Every ``STREAM_BYTES`` written (where pages can be dropped: not on macOS), a file's pages are
sent to disk and dropped from the page cache, so a 0.6 GB sweep file needs about 32 MiB of
fresh cache memory (plus the largest array written at once), not 0.6 GB of it. On a virtual
machine that hands free memory back to its host, fresh page-cache memory is slow after a pause,
and streaming is many times faster than writing into the cache (``python
bench/fresh_memory.py``, in bench/RESULTS.md). The price: the command waits for the disk
(the file is on disk before its rename, :func:`jaxknn.io.atomic.atomic_output`), which on a
slow or network disk can take longer than leaving the kernel to write it out later.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import h5py

from jaxknn.io.atomic import atomic_output, can_drop_pages, to_disk

STREAM_BYTES = 32 << 20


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
        if self._pending >= STREAM_BYTES and can_drop_pages():
            self._flush()
            to_disk(self._fd)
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
