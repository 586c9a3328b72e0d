"""A validated history kept robot-major on disk, so that repeated ``jaxknn predict`` commands
skip decompressing and validating the same HDF5 file.

The first read of a history goes through :func:`jaxknn.io.dataset.read_swarm` (every check of the
format) and stores the arrays the k-NN needs, robot-major ``(n, N)`` in the file's own dtype, as
plain ``.npy`` files (no pickle) under a key of the file's identity:

    key = SHA-256(realpath, device, inode, size, mtime_ns, ctime_ns, CACHE_VERSION),

so a file that is rewritten, replaced or touched is read again. Later reads load the arrays
(memory-mapped) and give the same values. The cache folder is ``$JAXKNN_HISTORY_CACHE``, else
``$XDG_CACHE_HOME/jaxknn/history`` (``~/.cache``); ``JAXKNN_HISTORY_CACHE=off`` turns it off.
In the default folder only histories of at least ``MIN_ELEMENTS`` robot entries are kept (small
ones read fast anyway); a folder named by the variable keeps every history. At most
``MAX_ENTRIES`` histories are kept (the oldest go). A folder that is not this user's own
(:func:`jaxknn.kernels.untrusted_folder`) is never read from.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np

CACHE_VERSION = 1
MIN_ELEMENTS = 1_000_000  # n * N; 487 x 10100 is 4.9 million
MAX_ENTRIES = 8
ARRAYS = ("centers", "x", "y", "converged", "assigned")


class RobotMajor(NamedTuple):
    """What the k-NN needs of a labelled history: the layout, the geometry and robot-major
    ``x``, ``y`` (n, N) target coordinates (the file's dtype), ``converged``, ``assigned``
    (n, N) bool."""

    centers: np.ndarray
    pitch_mm: float
    alpha_arm_mm: float
    beta_arm_mm: float
    x: np.ndarray
    y: np.ndarray
    converged: np.ndarray
    assigned: np.ndarray

    @property
    def n_robots(self) -> int:
        return int(self.x.shape[0])

    @property
    def n_configs(self) -> int:
        return int(self.x.shape[1])


def from_swarm(swarm) -> RobotMajor:
    """The robot-major arrays of a :class:`jaxknn.io.dataset.Swarm` with labels."""
    return RobotMajor(
        centers=np.asarray(swarm.centers),
        pitch_mm=float(swarm.pitch_mm),
        alpha_arm_mm=float(swarm.alpha_arm_mm),
        beta_arm_mm=float(swarm.beta_arm_mm),
        x=np.ascontiguousarray(swarm.targets[..., 0].T),
        y=np.ascontiguousarray(swarm.targets[..., 1].T),
        converged=np.ascontiguousarray(swarm.converged.T),
        assigned=np.ascontiguousarray(swarm.assigned.T),
    )


def to_swarm(history: RobotMajor):
    """A labelled :class:`jaxknn.io.dataset.Swarm` of the same targets and labels (configuration-
    major again), for the k-NN's cross-validation. Parity and priority are not kept in the
    cache: they take their format defaults here, so use :func:`jaxknn.io.dataset.read_swarm`
    where they matter (the learned predictor, figures)."""
    from jaxknn.io.dataset import Swarm

    return Swarm(
        targets=np.stack([history.x.T, history.y.T], axis=-1),
        centers=np.asarray(history.centers),
        pitch_mm=history.pitch_mm,
        alpha_arm_mm=history.alpha_arm_mm,
        beta_arm_mm=history.beta_arm_mm,
        converged=np.ascontiguousarray(history.converged.T),
        assigned=np.ascontiguousarray(history.assigned.T),
        generator="(read through jaxknn.io.history_cache)",
    )


def cache_folder() -> tuple[Path | None, bool]:
    """(folder, keep every size): ``$JAXKNN_HISTORY_CACHE`` (every size) or the default folder
    (large histories only); ``(None, False)`` when turned off."""
    chosen = os.environ.get("JAXKNN_HISTORY_CACHE")
    if chosen is not None:
        return (
            (None, False) if chosen.lower() in ("off", "0", "false", "no") else (Path(chosen), True)
        )
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "jaxknn" / "history", False


def file_key(path: Path) -> str:
    """The file's identity: its resolved path, device, inode, size and both timestamps."""
    info = os.stat(path)
    parts = (
        os.path.realpath(path),
        info.st_dev,
        info.st_ino,
        info.st_size,
        info.st_mtime_ns,
        info.st_ctime_ns,
        CACHE_VERSION,
    )
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:32]


def _load(entry: Path) -> RobotMajor | None:
    try:
        meta = json.loads((entry / "meta.json").read_text())
        arrays = {name: np.load(entry / f"{name}.npy", mmap_mode="r") for name in ARRAYS}
    except (OSError, ValueError):
        return None
    for message in meta.get("warnings", []):
        warnings.warn(message, stacklevel=3)
    return RobotMajor(
        pitch_mm=meta["pitch_mm"],
        alpha_arm_mm=meta["alpha_arm_mm"],
        beta_arm_mm=meta["beta_arm_mm"],
        **arrays,
    )


def _store(folder: Path, key: str, history: RobotMajor, messages: list[str]) -> None:
    """Write one entry atomically (a scratch folder renamed into place); drop the oldest."""
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=".partial-", dir=folder))
    try:
        for name in ARRAYS:
            np.save(scratch / f"{name}.npy", getattr(history, name), allow_pickle=False)
        meta = {
            name: getattr(history, name) for name in ("pitch_mm", "alpha_arm_mm", "beta_arm_mm")
        }
        (scratch / "meta.json").write_text(json.dumps({**meta, "warnings": messages}))
        os.rename(scratch, folder / key)
    except OSError:  # a full disk, or another process stored the same key first
        shutil.rmtree(scratch, ignore_errors=True)
        return
    entries = sorted(
        (p for p in folder.iterdir() if not p.name.startswith(".")), key=lambda p: p.stat().st_mtime
    )
    for old in entries[:-MAX_ENTRIES]:
        shutil.rmtree(old, ignore_errors=True)


def _existing(folder: Path) -> Path:
    """``folder``, or its nearest existing parent (where it would be created)."""
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    return folder


def read_history(path: str | Path) -> RobotMajor:
    """A labelled history, robot-major: from the cache when this very file was read before,
    else read and validated by :func:`jaxknn.io.dataset.read_swarm` (and stored when large)."""
    from jaxknn.io.dataset import read_swarm
    from jaxknn.kernels import untrusted_folder

    file = Path(path)
    folder, every_size = cache_folder()
    trusted = folder is not None and untrusted_folder(_existing(folder)) is None
    key = file_key(file) if trusted and file.is_file() else None
    if key is not None and (folder / key).is_dir():
        cached = _load(folder / key)
        if cached is not None:
            os.utime(folder / key)  # the newest entries are kept
            return cached
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        swarm = read_swarm(file, require_labels=True)
    for warning in caught:
        warnings.warn_explicit(warning.message, warning.category, warning.filename, warning.lineno)
    history = from_swarm(swarm)
    if key is not None and (every_size or history.x.size >= MIN_ELEMENTS):
        _store(folder, key, history, [str(w.message) for w in caught])
    return history
