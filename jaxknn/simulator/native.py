"""The sequential controller in C++ (``jaxknn/native/sequential.cc``), float64, on the host.

A scalar port of :func:`jaxknn.simulator.sequential.simulate_sequential` with
``precision="float64"``: the same rules in the same order, one configuration at a time, the
configurations spread over threads.  It computes without fused multiply-adds, as the original's
Python floats do, where XLA fuses some, so its angles differ from the JAX run's in the last bits
and its labels can differ on the rare robots whose outcome hangs on them.  Where the scalar
code can prove that a neighbour slot cannot reach any zone, it skips that slot's geometry (see
the source's header); the result is the same.

The library is built on first use by :mod:`jaxknn.kernels` (its cache and checks);
:class:`jaxknn.kernels.NativeBuildError` says why it cannot be (no compiler, ``JAXKNN_NATIVE=off``).
"""

from __future__ import annotations

import ctypes
import os
from functools import cache, lru_cache

import numpy as np

from jaxknn import kernels
from jaxknn.simulator.constants import N_STEPS, neighbour_radius
from jaxknn.simulator.context import SimulationResult
from jaxknn.simulator.sequential import original_neighbour_order

__all__ = ["simulate_native", "default_threads"]

_I32 = np.ctypeslib.ndpointer(np.int32, flags="C_CONTIGUOUS")
_F64 = np.ctypeslib.ndpointer(np.float64, flags="C_CONTIGUOUS")
_U8 = np.ctypeslib.ndpointer(np.uint8, flags="C_CONTIGUOUS")


@cache
def _entry() -> ctypes._CFuncPtr:
    """``jaxknn_sequential_f64`` of the library, built and loaded once per process."""
    function = kernels.load(kernels.SEQUENTIAL_SOURCE).jaxknn_sequential_f64
    c_int, c_double = ctypes.c_int, ctypes.c_double
    function.argtypes = [
        c_int,
        c_int,
        c_int,
        _I32,
        _I32,
        _F64,
        _F64,
        _I32,
        _I32,
        _U8,
        c_double,
        c_double,
        c_int,
        c_int,
        c_int,
        _U8,
        _F64,
        _I32,
        _F64,
        _I32,
    ]
    function.restype = c_int
    return function


@lru_cache(maxsize=4096)
def _neighbour_slots(centers: bytes, n: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The original's neighbour order of a layout (``original_neighbour_order``) as the library
    reads it, ``(idx (n, K) int32, count (n,) int32)``, kept for the layouts of recent calls
    (a re-planner simulates the same patches many times)."""
    c = np.frombuffer(centers, np.float64).reshape(n, 2)
    nbr, mask = original_neighbour_order(c, radius)
    nbr = np.ascontiguousarray(nbr, np.int32)
    count = np.ascontiguousarray(mask.sum(1, dtype=np.int32))
    nbr.flags.writeable = count.flags.writeable = False
    return nbr, count


def default_threads() -> int:
    """The cores this process may run on (``os.sched_getaffinity``, else ``os.cpu_count``)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _per_robot(x: object, shape: tuple[int, int], default: int, name: str) -> np.ndarray:
    """An optional ``(B, n)`` argument as int32 (its default where None)."""
    if x is None:
        return np.full(shape, default, np.int32)
    a = np.asarray(x)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite")
    return np.ascontiguousarray(a.astype(np.int32))


def _checked(targets, centers, l1, l2, priority, parity, assigned, n_steps) -> tuple:
    """The arrays as the library reads them (float64, int32, uint8, C order), each checked."""
    tg = np.ascontiguousarray(np.asarray(targets, np.float64))
    if tg.ndim != 3 or tg.shape[-1] != 2:
        raise ValueError(f"targets must have shape (B, n, 2), got {tg.shape}")
    B, n, _ = tg.shape
    c = np.ascontiguousarray(np.asarray(centers, np.float64))
    if c.shape != (n, 2) or n == 0:
        raise ValueError(f"centers must have shape ({n}, 2) with n >= 1, got {c.shape}")
    l1, l2 = float(l1), float(l2)
    if not (np.isfinite([l1, l2]).all() and l1 > 0 and l2 > 0):
        raise ValueError(f"arm lengths must be positive and finite, got l1={l1}, l2={l2}")
    if int(n_steps) < 0:
        raise ValueError(f"n_steps must be >= 0, got {n_steps}")
    pri = _per_robot(priority, (B, n), 1, "priority")
    par = _per_robot(parity, (B, n), 1, "parity")
    asg = np.ascontiguousarray(_per_robot(assigned, (B, n), 1, "assigned") != 0).view(np.uint8)
    if not np.isfinite(c).all():
        raise ValueError("centers must be finite")
    if not np.isfinite(tg[asg.view(bool)]).all():
        raise ValueError("targets of assigned robots must be finite")
    return tg, c, pri, par, asg


def simulate_native(
    targets: np.ndarray,
    centers: np.ndarray,
    l1: float,
    l2: float,
    priority: np.ndarray | None = None,
    parity: np.ndarray | None = None,
    assigned: np.ndarray | None = None,
    *,
    n_steps: int = N_STEPS,
    symmetric_dead_band: bool = False,
    threads: int | None = None,
) -> SimulationResult:
    """Run ``B`` configurations in the original's order, in float64; arguments as
    ``simulate_batch`` (``targets (B, n, 2)`` mm, ``centers (n, 2)``, ``priority``, ``parity``,
    ``assigned`` ``(B, n)``), ``threads`` workers (default: :func:`default_threads`).

    Returns a ``SimulationResult`` of NumPy arrays (float64 angles and distances), as
    ``simulate_sequential(..., precision="float64")``.  Raises ``ValueError`` on inputs of the
    wrong shape or non-finite ones, :class:`jaxknn.kernels.NativeBuildError` where the library
    cannot be built or loaded.
    """
    tg, c, pri, par, asg = _checked(targets, centers, l1, l2, priority, parity, assigned, n_steps)
    B, n, _ = tg.shape
    l1, l2 = float(l1), float(l2)
    nbr, count = _neighbour_slots(c.tobytes(), n, neighbour_radius(l1, l2))
    workers = default_threads() if threads is None else int(threads)
    if workers < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    out = SimulationResult(
        np.zeros((B, n), np.uint8),
        np.zeros((B, n, 2)),
        np.zeros((B, n), np.int32),
        np.zeros(B),
        np.zeros(B, np.int32),
    )
    _entry()(
        B,
        n,
        nbr.shape[1],
        nbr,
        count,
        c,
        tg,
        pri,
        par,
        asg,
        l1,
        l2,
        int(n_steps),
        int(bool(symmetric_dead_band)),
        workers,
        *out,
    )
    return out._replace(converged=out.converged.view(bool))
