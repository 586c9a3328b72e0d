"""Test configurations split over local devices (the cores of a CPU, or several accelerators).

Every job (one test configuration) is independent, so a chunk of jobs is split evenly over a
one-axis mesh with ``shard_map``; the history and the other shared arrays are replicated once.
XLA's CPU TopK runs on one thread, so on a CPU exposed as several host devices
(``--xla_force_host_platform_device_count``, which the ``jaxknn`` command sets to the number of
cores) the cores work on different test configurations at once. Each job runs the same program
as on one device, so results do not depend on the device count (tested).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxknn.compat import shard_map

JOBS = "jobs"


def job_mesh(devices: int | None = None) -> Mesh | None:
    """A mesh over the first ``devices`` local devices (default all); None for a single one."""
    local = jax.local_devices()
    count = len(local) if devices is None else max(1, min(devices, len(local)))
    return None if count == 1 else Mesh(np.asarray(local[:count]), (JOBS,))


def device_count(mesh: Mesh | None) -> int:
    return 1 if mesh is None else mesh.devices.size


def replicate(tree, mesh: Mesh | None):
    """Put shared arrays on every device of the mesh once (not once per chunk)."""
    if mesh is None:
        return tree
    return jax.device_put(tree, NamedSharding(mesh, PartitionSpec()))


def round_to_devices(chunk: int, mesh: Mesh | None) -> int:
    """``chunk`` rounded up to a multiple of the mesh's devices (each gets the same share)."""
    return -(-chunk // device_count(mesh)) * device_count(mesh)


def over_jobs(function: Callable, mesh: Mesh | None) -> Callable:
    """``function(shared, per_job)`` with two pytrees: ``shared`` replicated on every device,
    the leading (job) axis of every leaf of ``per_job`` split over the mesh; outputs are split
    the same way."""
    if mesh is None:
        return function
    specs = (PartitionSpec(), PartitionSpec(JOBS))  # a prefix of each pytree: all its leaves
    return shard_map(function, mesh=mesh, in_specs=specs, out_specs=PartitionSpec(JOBS))
