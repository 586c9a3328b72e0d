"""The native kernels, built on first use: the fused CPU search kernel (``native/nearest.cc``,
called through XLA FFI) and the sequential controller (``native/sequential.cc``, called through
ctypes by :mod:`jaxknn.simulator.native`).

On a CPU, XLA runs the search as separate passes over (n, N) arrays (distances, one gather per
neighbourhood member, the mask) and a single-threaded TopK; the kernel does distances,
neighbourhood sums and a per-neighbourhood heap of the k best rows in one pass over cache-sized
tiles of the training axis, with the same result (ties to the lower row; tested against the
XLA path and the reference). Accelerators keep the XLA path.

Each kernel is compiled once per machine with the C++ compiler found (``$CXX``, else ``c++``)
for this CPU (``-march=native``) into :func:`build_dir`, named after its source file and by a
hash of the source, the flags, the FFI headers and the CPU's features, and of the compiler. A
build in the cache is used even where no compiler is on PATH. A library is loaded only from a
folder that this user owns and no one else can write (the cache is created 0700), and only if it
is this user's and writable by no one else; otherwise the kernel is built in a fresh private
folder (a warning says why).
``JAXKNN_NATIVE=off`` (or no working compiler: a warning says why) keeps the XLA path (and the
JAX simulator).
"""

from __future__ import annotations

import atexit
import ctypes
import hashlib
import os
import platform
import shlex
import shutil
import stat
import subprocess
import tempfile
import warnings
from functools import cache
from pathlib import Path

import jax
import numpy as np

SOURCE = Path(__file__).with_name("native") / "nearest.cc"
SEQUENTIAL_SOURCE = SOURCE.with_name("sequential.cc")
FLAGS = ("-O3", "-march=native", "-fno-math-errno", "-ffp-contract=off", "-std=c++17")
TARGETS = {np.dtype(np.float32): "jaxknn_nearest_f32", np.dtype(np.float64): "jaxknn_nearest_f64"}
_SYMBOLS = {
    "jaxknn_nearest_f32": "JaxknnNearestF32",
    "jaxknn_nearest_f64": "JaxknnNearestF64",
    "jaxknn_sweep_grid_f32": "JaxknnSweepGridF32",
    "jaxknn_sweep_grid_f64": "JaxknnSweepGridF64",
}


class NativeBuildError(RuntimeError):
    """The kernel could not be compiled or loaded (the message says why)."""


def enabled() -> bool:
    """Whether the kernel is wanted at all (``JAXKNN_NATIVE`` is not ``off``)."""
    return os.environ.get("JAXKNN_NATIVE", "auto").lower() not in ("off", "0", "false", "no")


def build_dir() -> Path:
    """``$JAXKNN_NATIVE_DIR``, else ``$XDG_CACHE_HOME/jaxknn/native`` (``~/.cache``)."""
    if "JAXKNN_NATIVE_DIR" in os.environ:
        return Path(os.environ["JAXKNN_NATIVE_DIR"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "jaxknn" / "native"


def cpu_signature() -> str:
    """The CPU's feature flags: what ``-march=native`` and XLA's CPU code are built for."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("flags", "Features")):
                return line
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _headers() -> bytes:
    """The FFI headers the kernel is compiled against (they come with jaxlib)."""
    folder = Path(jax.ffi.include_dir()) / "xla" / "ffi" / "api"
    return b"".join(path.read_bytes() for path in sorted(folder.glob("*.h")))


def source_key(source: Path = SOURCE) -> str:
    """What the library is built from and for: the source, the FFI headers, the flags and this
    CPU's features (``-march=native``: a cache shared with another CPU is never mixed up)."""
    key = hashlib.sha256()
    for part in (source.read_bytes(), _headers(), " ".join(FLAGS).encode()):
        key.update(part)
    key.update(cpu_signature().encode())
    return key.hexdigest()[:16]


def untrusted_folder(folder: Path) -> str | None:
    """Why a library in ``folder`` must not be loaded (None: it may be): the folder must be
    owned by this user and writable by no one else; each folder above it owned by this user or
    root and writable by no one else unless sticky (as /tmp)."""
    uid = os.getuid()
    path = Path(os.path.realpath(folder))
    for level, current in enumerate([path, *path.parents]):
        try:
            info = os.stat(current)
        except OSError as error:
            return f"{current}: {error.strerror}"
        if (level == 0 and info.st_uid != uid) or info.st_uid not in (uid, 0):
            return f"{current} is owned by another user (uid {info.st_uid})"
        sticky = level > 0 and info.st_mode & stat.S_ISVTX
        if info.st_mode & 0o022 and not sticky:
            return f"{current} is writable by other users (mode {stat.filemode(info.st_mode)})"
    return None


def untrusted_library(library: Path) -> str | None:
    """Why ``library`` must not be loaded (None: it may be): a regular file (not a link) owned
    by this user, writable by no one else, in a folder :func:`untrusted_folder` accepts."""
    try:
        info = os.lstat(library)
    except OSError as error:
        return f"{library}: {error.strerror}"
    if not stat.S_ISREG(info.st_mode):
        return f"{library} is not a regular file"
    if info.st_uid != os.getuid():
        return f"{library} is owned by another user (uid {info.st_uid})"
    if info.st_mode & 0o022:
        return f"{library} is writable by other users (mode {stat.filemode(info.st_mode)})"
    return untrusted_folder(library.parent)


def _private_folder(reason: str) -> Path:
    """A fresh folder only this user can use (removed at exit), with a warning saying why."""
    warnings.warn(
        f"jaxknn: not using the kernel cache ({reason}); building in a fresh private folder",
        RuntimeWarning,
        stacklevel=3,
    )
    folder = Path(tempfile.mkdtemp(prefix="jaxknn-native-"))
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    return folder


def _cache_folder() -> Path:
    """:func:`build_dir`, created private (0700) where missing, or a fresh private folder
    where it is not trusted (see :func:`untrusted_folder`)."""
    folder = build_dir()
    if not folder.exists():
        problem = untrusted_folder(_existing_ancestor(folder))
        if problem is not None:
            return _private_folder(problem)
        try:
            folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        except OSError as error:
            return _private_folder(f"{folder}: {error.strerror}")
    problem = untrusted_folder(folder)
    return folder if problem is None else _private_folder(problem)


def _existing_ancestor(folder: Path) -> Path:
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    return folder


def cached_library(key: str | None = None, source: Path = SOURCE) -> Path | None:
    """A trusted library built earlier from ``source`` for this CPU (by any compiler), so no
    compiler is needed to use it; None where there is none."""
    folder = build_dir()
    if untrusted_folder(folder) is not None:
        return None
    built = sorted(
        folder.glob(f"{source.stem}-{key or source_key(source)}-*.so"),
        key=lambda p: p.stat().st_mtime,
    )
    trusted = [path for path in built if untrusted_library(path) is None]
    return trusted[-1] if trusted else None


def build(compiler: str | None = None, source: Path = SOURCE) -> Path:
    """The shared library of ``source``: an identical trusted build from the cache, else compiled
    now (into the cache, or a fresh private folder where the cache cannot be trusted)."""
    cxx = shlex.split(compiler or os.environ.get("CXX") or "c++")  # "ccache g++" works too
    key = source_key(source)
    if not cxx or shutil.which(cxx[0]) is None:
        cached = cached_library(key, source)
        if cached is not None:
            return cached
        raise NativeBuildError(f"no C++ compiler {' '.join(cxx)!r} on PATH")
    try:
        version = subprocess.run([*cxx, "--version"], capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError) as error:
        raise NativeBuildError(f"{' '.join(cxx)} --version failed: {error}") from None
    compiler_key = hashlib.sha256(version.stdout.encode()).hexdigest()[:8]
    name = f"{source.stem}-{key}-{compiler_key}.so"
    folder = _cache_folder()
    library = folder / name
    if library.exists():
        problem = untrusted_library(library)
        if problem is None:
            return library
        library = _private_folder(problem) / name
    return _compile(cxx, library, source)


def _compile(cxx: list[str], library: Path, source: Path) -> Path:
    with tempfile.TemporaryDirectory(dir=library.parent) as scratch:
        partial = Path(scratch) / library.name
        command = [*cxx, *FLAGS, "-shared", "-fPIC", f"-I{jax.ffi.include_dir()}"]
        command += [str(source), "-o", str(partial)]
        done = subprocess.run(command, capture_output=True, text=True)
        if done.returncode != 0:
            raise NativeBuildError(f"{' '.join(command)} failed:\n{done.stderr[-2000:]}")
        os.chmod(partial, 0o755)  # whatever the umask: writable by this user only
        os.replace(partial, library)  # atomic: concurrent builds leave one complete file
    return library


def load(source: Path = SOURCE) -> ctypes.CDLL:
    """Build (see :func:`build`) and load the library of ``source``, checking it is trusted
    right before loading; :class:`NativeBuildError` where that fails or ``JAXKNN_NATIVE=off``."""
    if not enabled():
        raise NativeBuildError("the native kernels are off (JAXKNN_NATIVE)")
    path = build(source=source)
    problem = untrusted_library(path)
    if problem is not None:
        raise NativeBuildError(f"refusing to load {path}: {problem}")
    try:
        return ctypes.cdll.LoadLibrary(str(path))
    except OSError as error:
        raise NativeBuildError(f"cannot load {path}: {error}") from None


@cache
def only_cpus() -> bool:
    """Whether the CPU is the only backend JAX has in this process (no accelerator at all)."""
    from jax.extend.backend import backends

    try:
        return set(backends()) == {"cpu"}
    except RuntimeError:
        return False


@cache
def available() -> bool:
    """Build, load and register the kernel once per process; False (with a warning) if that
    fails, and False without building where it would not be used: ``JAXKNN_NATIVE=off``, or a
    default backend other than the CPU (an accelerator keeps the XLA path)."""
    if not enabled() or jax.default_backend() != "cpu":
        return False
    try:
        library = load(SOURCE)
        for target, symbol in _SYMBOLS.items():
            handler = jax.ffi.pycapsule(getattr(library, symbol))
            jax.ffi.register_ffi_target(target, handler, platform="cpu")
    except Exception as error:  # any failure here only means: use the XLA path
        warnings.warn(
            f"jaxknn: the fused CPU kernel is unavailable, using the XLA path ({error})",
            RuntimeWarning,
            stacklevel=2,
        )
        return False
    return True


def nearest_rows(
    test_targets: jax.Array,
    train_mask: jax.Array,
    x: jax.Array,
    y: jax.Array,
    index: jax.Array,
    slot_mask: jax.Array,
    k: int,
) -> jax.Array:
    """Rows (n, k) of the k smallest Delta_p per neighbourhood, ascending, ties to the lower row
    (see :func:`jaxknn.search.search`). CPU only; ``vmap`` passes batches to the kernel whole.
    Rows are integers, so no gradient flows through them (the inputs are stop_gradient'ed, and
    ``grad`` of anything computed from the rows sees zero, as through ``lax.top_k``)."""
    dtype = np.dtype(x.dtype)
    n = x.shape[0]
    call = jax.ffi.ffi_call(
        TARGETS[dtype],
        jax.ShapeDtypeStruct((n, k), np.int32),
        vmap_method="expand_dims",
    )
    inputs = (test_targets.astype(dtype), train_mask, x, y, index, slot_mask)
    return call(*(jax.lax.stop_gradient(a) for a in inputs))


def sweep_grid(
    hits: jax.Array,
    valid: jax.Array,
    weights: jax.Array,
    correctors: jax.Array,
    q: jax.Array,
    grid_k: jax.Array,
    robots: jax.Array,
    eta: jax.Array,
    slot_mask: jax.Array,
    code: jax.Array,
    real: jax.Array,
    n_codes: int,
) -> jax.Array:
    """counts[k, a, code, bin] of one part of the robots over a chunk of jobs, from the
    robot-view cumulative counts ``hits``, ``valid`` (C, n, M, k_max) and the weights (C, n):
    Gamma of every robot at every (k, corrector) and its q bin, as
    :mod:`jaxknn.experiments.sweep` computes
    them (the same floating-point operations, so the same bins), counted. CPU only."""
    dtype = np.dtype(weights.dtype)
    call = jax.ffi.ffi_call(
        f"jaxknn_sweep_grid_{'f32' if dtype == np.float32 else 'f64'}",
        jax.ShapeDtypeStruct(
            (grid_k.shape[0], correctors.shape[0], n_codes, q.shape[0] + 1), np.int32
        ),
        vmap_method="sequential",
    )
    ints = (hits, valid)
    return call(
        *(a.astype(np.int32) for a in ints),
        weights,
        correctors.astype(dtype),
        q.astype(dtype),
        grid_k.astype(np.int32),
        robots.astype(np.int32),
        eta.astype(np.int32),
        slot_mask.astype(bool),
        code.astype(np.int32),
        real.astype(bool),
    )
