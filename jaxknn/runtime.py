"""Process setup before NumPy and JAX run: NumPy's arrays on small pages, every CPU core as a
host device, the persistent compilation cache (the ``jaxknn`` command does the last two for the
predictor's commands) and 64-bit types (``--float64``)."""

from __future__ import annotations

import importlib
import os
import sys


def use_small_pages() -> None:
    """Ask NumPy not to advise huge pages for its large arrays (as ``NUMPY_MADVISE_HUGEPAGE=0``
    would), unless the user set that variable (``NUMPY_MADVISE_HUGEPAGE=1`` keeps NumPy's
    default).

    Where transparent huge pages are ``madvise``, each 2 MiB page NumPy asks for must be found
    and zeroed on its first touch. On a virtual machine that hands free memory back to its
    host, that makes a fresh large array many times slower than on small pages (``python
    bench/fresh_memory.py``, in bench/RESULTS.md); the command's large
    NumPy arrays are staging copies, read or written once, where huge pages gain little."""
    if "NUMPY_MADVISE_HUGEPAGE" in os.environ:
        return
    os.environ["NUMPY_MADVISE_HUGEPAGE"] = "0"  # read when NumPy is imported
    if "numpy" in sys.modules:  # already imported: its switch, if this NumPy has one
        for name in ("numpy._core.multiarray", "numpy.core.multiarray"):  # NumPy 2, then 1
            try:
                importlib.import_module(name)._set_madvise_hugepage(False)
                return
            except (ImportError, AttributeError):
                continue


def use_every_core() -> None:
    """Expose each CPU core as a host device (test configurations are split over devices, see
    :mod:`jaxknn.parallel`), unless JAX is already running or the user set the device count."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "jax" in sys.modules or "xla_force_host_platform_device_count" in flags:
        return
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    count = f"--xla_force_host_platform_device_count={max(1, cores or 1)}"
    os.environ["XLA_FLAGS"] = f"{flags} {count}".strip()


def use_compilation_cache() -> None:
    """JAX's persistent compilation cache, on by default in a user cache folder
    (``$JAXKNN_COMPILATION_CACHE``, or ``$XDG_CACHE_HOME/jaxknn/xla``, or ``~/.cache/jaxknn/xla``;
    ``JAXKNN_COMPILATION_CACHE=off`` disables it), so repeated commands skip compilation."""
    import jax

    folder = os.environ.get("JAXKNN_COMPILATION_CACHE")
    if folder == "off" or jax.config.jax_compilation_cache_dir:
        return
    if folder is None:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        folder = os.path.join(base, "jaxknn", "xla")
    jax.config.update("jax_compilation_cache_dir", folder)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def use_float64() -> None:
    """JAX's 64-bit types (``jax_enable_x64``), for the commands' ``--float64``."""
    import jax

    jax.config.update("jax_enable_x64", True)
