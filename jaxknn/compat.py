"""The JAX APIs whose home moved within the supported jax versions (>= 0.6.0), in one place.

- :func:`shard_map`: ``jax.shard_map`` (later jax, ``check_vma``) or
  ``jax.experimental.shard_map.shard_map`` (older, ``check_rep``); the check is always off here.
- :func:`enable_x64`: ``jax.enable_x64`` (newer jax) or ``jax.experimental.enable_x64``.

The kernel's ``jax.ffi`` is in every supported jax (on an older one, :mod:`jaxknn.kernels` warns
and keeps the XLA path).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable

import jax

__all__ = ["enable_x64", "shard_map"]

try:
    _shard_map = jax.shard_map
except AttributeError:  # jax 0.6.0
    from jax.experimental.shard_map import shard_map as _shard_map

_CHECK = "check_vma" if "check_vma" in inspect.signature(_shard_map).parameters else "check_rep"


def shard_map(function: Callable, *, mesh, in_specs, out_specs) -> Callable:
    """``shard_map`` with the replication / varying-manual-axes check off (whatever its name)."""
    return _shard_map(
        function, mesh=mesh, in_specs=in_specs, out_specs=out_specs, **{_CHECK: False}
    )


try:
    enable_x64 = jax.enable_x64
except AttributeError:
    from jax.experimental import enable_x64
