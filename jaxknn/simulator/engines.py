"""Which program runs a simulation: the C++ port of the sequential order, or the JAX one.

The sequential order in float64 has two engines with the same rules in the same order:
``native`` (``jaxknn/native/sequential.cc``, scalar, threaded over configurations; the
fastest on a CPU, bench/RESULTS.md) and ``jax`` (``jaxknn.simulator.sequential``,
batched; the one that runs on an accelerator and inside a user's ``jit``). They agree on every
label of the original's reference sets; their angles differ in the last bits (XLA fuses
multiply-adds, the C++ code does not, as the original's Python floats do not), so a robot whose
outcome hangs on the last bit can differ. Every other order or precision has the JAX engine only.

``engine="auto"`` takes ``native`` where it can run (the sequential order with the priority
layer in float64, the CPU as JAX's default backend, concrete arrays, the library built) and
``jax`` elsewhere, with a one-time warning where only the build failed (no compiler,
``JAXKNN_NATIVE=off``).
"""

from __future__ import annotations

import warnings
from functools import cache
from typing import Literal, get_args

import jax

from jaxknn import kernels

Engine = Literal["auto", "native", "jax"]
ENGINES: tuple[Engine, ...] = get_args(Engine)


def check_engine(engine: str) -> None:
    """A one-line ValueError for an engine that is not one of :data:`ENGINES`."""
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")


def traced(arrays: tuple) -> bool:
    """Whether any of ``arrays`` is a tracer (the call is inside a user's ``jit`` / ``vmap``)."""
    return any(isinstance(a, jax.core.Tracer) for a in arrays)


def native_runs(order: str, precision: str, priority_layer: bool) -> bool:
    """Whether the native engine implements this controller (sequential, layer, float64)."""
    return order == "sequential" and bool(priority_layer) and precision == "float64"


@cache
def _native_failure() -> str | None:
    """Why the native simulator cannot be loaded in this process, or None when it can."""
    try:
        kernels.load(kernels.SEQUENTIAL_SOURCE)
    except kernels.NativeBuildError as error:
        return str(error)
    return None


def resolve_engine(
    engine: Engine, *, order: str, precision: str, priority_layer: bool, arrays: tuple = ()
) -> Literal["native", "jax"]:
    """The engine that runs: ``engine`` itself, or for ``auto`` the rule of the module."""
    check_engine(engine)
    if engine == "jax":
        return "jax"
    implemented = native_runs(order, precision, priority_layer)
    if engine == "native":
        if not implemented:
            raise ValueError(
                "engine='native' runs the sequential order with the priority layer in float64 only"
            )
        failure = _native_failure()
        if failure is not None:
            raise kernels.NativeBuildError(f"the native simulator is unavailable: {failure}")
        return "native"
    if not implemented or traced(arrays) or jax.default_backend() != "cpu":
        return "jax"
    failure = _native_failure()
    if failure is not None:
        _warn_fallback(failure)
        return "jax"
    return "native"


@cache
def _warn_fallback(reason: str) -> None:
    warnings.warn(
        f"jaxknn: the native simulator is unavailable, using the JAX sequential order ({reason})",
        RuntimeWarning,
        stacklevel=4,
    )
