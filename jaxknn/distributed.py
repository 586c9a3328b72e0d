"""Scale-out: the training set sharded over devices, exact top-k merge.

The history's row axis N is split over the devices of a one-axis ``Mesh`` ("train"); with
``shard_map`` each device computes Delta_p for its own rows, keeps its local top-k (values, global
row indices, and the labels of those rows for every member of the neighbourhood), and the
candidates of all devices are gathered and merged by one more top-k. Candidates are laid out in
device order, and each device's in (value, row) order, so among equal distances a lower position
is a lower global row: the merge keeps ties to the lower row index and the result is *identical*
to :func:`jaxknn.search.search` on one device. Rows are padded to a multiple of the device count
with masked rows.

Multi-host: call ``jax.distributed.initialize()`` on every host first; ``jax.devices()`` then
lists all hosts' accelerators and the same program runs over them (see the README).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxknn.compat import shard_map
from jaxknn.search import (
    History,
    NeighbourArrays,
    SearchResult,
    masked_distances,
)

AXIS = "train"


def training_mesh(devices: list | None = None) -> Mesh:
    """A one-axis mesh named "train" over ``devices`` (default: all of them)."""
    devices = jax.devices() if devices is None else devices
    return Mesh(np.asarray(devices), (AXIS,))


def shard_history(history: History, masks: jax.Array, mesh: Mesh) -> tuple[History, jax.Array]:
    """Pad N to a multiple of the device count (padding rows masked out) and shard the row axis.

    ``masks`` (I, N) are the training masks of the splits; returns the sharded history and masks.
    """
    devices = mesh.devices.size
    n_configs = history.x.shape[1]
    pad = (-n_configs) % devices
    rows = NamedSharding(mesh, PartitionSpec(None, AXIS))

    def place(array: jax.Array, fill) -> jax.Array:
        padded = jnp.pad(array, ((0, 0), (0, pad)), constant_values=fill)
        return jax.device_put(padded, rows)

    sharded = History(
        x=place(history.x, 0.0),
        y=place(history.y, 0.0),
        converged=place(history.converged, False),
        assigned=place(history.assigned, False),
    )
    return sharded, place(masks, False)


def sharded_search(
    test_targets: jax.Array,
    train_masks: jax.Array,
    history: History,
    neighbours: NeighbourArrays,
    k_max: int,
    mesh: Mesh,
    localised: bool = True,
) -> SearchResult:
    """:func:`jaxknn.search.search` for a batch (C, n, 2) of test configurations, each with its
    own training mask (C, N), over a history whose rows are sharded on ``mesh`` (see
    :func:`shard_history`). Returns a batched SearchResult, replicated on every device."""
    return _sharded(test_targets, train_masks, history, neighbours, k_max, mesh, localised)


@partial(jax.jit, static_argnames=("k_max", "mesh", "localised"))
def _sharded(test_targets, train_masks, history, neighbours, k_max, mesh, localised):
    devices = mesh.devices.size
    local_rows = history.x.shape[1] // devices
    k_local = min(k_max, local_rows)
    spec_rows = PartitionSpec(None, AXIS)

    def local(test_targets, train_masks, history, neighbours):
        offset = jax.lax.axis_index(AXIS) * local_rows

        def one(targets, mask):
            delta = masked_distances(targets, mask, history, neighbours, localised)
            values, rows = jax.lax.top_k(-delta, k_local)
            rows = jnp.broadcast_to(rows, (targets.shape[0], k_local))
            values = jnp.broadcast_to(values, rows.shape)
            members = neighbours.index[:, :, None]
            assigned = history.assigned[members, rows[:, None, :]]
            converged = history.converged[members, rows[:, None, :]] & assigned
            return values, rows + offset, converged, assigned

        parts = jax.vmap(one)(test_targets, train_masks)
        gathered = [jax.lax.all_gather(p, AXIS, axis=-1, tiled=True) for p in parts]
        values, rows, converged, assigned = gathered
        _, position = jax.lax.top_k(values, k_max)
        take = partial(jnp.take_along_axis, axis=-1)
        rows = take(rows, position)
        converged = take(converged, position[:, :, None, :])
        assigned = take(assigned, position[:, :, None, :])
        return SearchResult(
            rows=rows,
            hits=jnp.cumsum(converged, axis=-1, dtype=jnp.int32),
            valid=jnp.cumsum(assigned, axis=-1, dtype=jnp.int32),
        )

    replicated = PartitionSpec()
    history_spec = History(spec_rows, spec_rows, spec_rows, spec_rows)
    neighbour_spec = NeighbourArrays(*(replicated,) * len(NeighbourArrays._fields))
    return shard_map(
        local,
        mesh=mesh,
        in_specs=(replicated, spec_rows, history_spec, neighbour_spec),
        out_specs=SearchResult(replicated, replicated, replicated),
    )(test_targets, train_masks, history, neighbours)
