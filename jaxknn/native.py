"""The fused CPU search kernel (``native/nearest.cc``), built on first use, called through XLA FFI.

On a CPU, XLA runs the search as separate passes over (n, N) arrays (distances, one gather per
neighbourhood member, the mask) and a single-threaded TopK; the kernel does distances,
neighbourhood sums and a per-neighbourhood heap of the k best rows in one pass over cache-sized
tiles of the training axis, with the same result (ties to the lower row; tested against the
XLA path and the reference). Accelerators keep the XLA path.

The kernel is compiled once per machine with the C++ compiler found (``$CXX``, else ``c++``) for
this CPU (``-march=native``) into :func:`build_dir`,
named by a hash of the source, the flags, the compiler, JAX and the CPU. ``JAXKNN_NATIVE=off``
(or no working compiler: a warning says why) keeps the XLA path everywhere.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shlex
import shutil
import subprocess
import tempfile
import warnings
from functools import cache
from pathlib import Path

import jax
import numpy as np

SOURCE = Path(__file__).with_name("native") / "nearest.cc"
FLAGS = ("-O3", "-march=native", "-fno-math-errno", "-ffp-contract=off", "-std=c++17")
TARGETS = {np.dtype(np.float32): "jaxknn_nearest_f32", np.dtype(np.float64): "jaxknn_nearest_f64"}
_SYMBOLS = {"jaxknn_nearest_f32": "JaxknnNearestF32", "jaxknn_nearest_f64": "JaxknnNearestF64"}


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


def _cpu_signature() -> str:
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


def build(compiler: str | None = None) -> Path:
    """Compile the kernel (unless an identical build exists) and return the shared library."""
    cxx = shlex.split(compiler or os.environ.get("CXX") or "c++")  # "ccache g++" works too
    if not cxx or shutil.which(cxx[0]) is None:
        raise NativeBuildError(f"no C++ compiler {' '.join(cxx)!r} on PATH")
    try:
        version = subprocess.run([*cxx, "--version"], capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError) as error:
        raise NativeBuildError(f"{' '.join(cxx)} --version failed: {error}") from None
    key = hashlib.sha256()
    for part in (
        SOURCE.read_bytes(),
        _headers(),
        " ".join(FLAGS).encode(),
        version.stdout.encode(),
    ):
        key.update(part)
    key.update(_cpu_signature().encode())
    library = build_dir() / f"nearest-{key.hexdigest()[:16]}.so"
    if library.exists():
        return library
    library.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=library.parent) as scratch:
        partial = Path(scratch) / library.name
        command = [*cxx, *FLAGS, "-shared", "-fPIC", f"-I{jax.ffi.include_dir()}"]
        command += [str(SOURCE), "-o", str(partial)]
        done = subprocess.run(command, capture_output=True, text=True)
        if done.returncode != 0:
            raise NativeBuildError(f"{' '.join(command)} failed:\n{done.stderr[-2000:]}")
        os.replace(partial, library)  # atomic: concurrent builds leave one complete file
    return library


@cache
def available() -> bool:
    """Build, load and register the kernel once per process; False (with a warning) if that
    fails, and False without building where it would not be used: ``JAXKNN_NATIVE=off``, or a
    default backend other than the CPU (an accelerator keeps the XLA path)."""
    if not enabled() or jax.default_backend() != "cpu":
        return False
    try:
        library = ctypes.cdll.LoadLibrary(str(build()))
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
