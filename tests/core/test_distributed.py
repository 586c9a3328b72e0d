"""On 4 forced host devices: the sharded search equals the single-device search exactly, and
test configurations split over devices give the numbers of one device.

JAX fixes its device count at start-up, so the check runs in a fresh interpreter with
XLA_FLAGS=--xla_force_host_platform_device_count=4 (this proves correctness, not speed).
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

SCRIPT = textwrap.dedent(
    """
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np
    from jaxknn.distributed import shard_history, sharded_search, training_mesh
    from jaxknn.experiments.cv import make_splits, split_keys
    from jaxknn.layout import neighbourhoods
    from jaxknn.search import history_from_arrays, neighbour_arrays, search
    from tests.helpers import PITCH, history, layout

    assert len(jax.devices()) == 4, jax.devices()
    mesh = training_mesh()
    for case, (kind, n, n_configs, k, tied, localised) in enumerate([
        ("lattice", 19, 101, 13, False, True),   # N not a multiple of 4
        ("holes", 30, 64, 64 - 9, True, True),    # k = the whole training set, many ties
        ("jittered", 24, 203, 7, True, False),    # the global distance
        ("loners", 12, 9, 3, False, True),        # fewer rows per device than k
    ]):
        rng = np.random.default_rng(case)
        centers = layout(kind, n, rng)
        targets, converged, assigned = history(centers, n_configs, rng, duplicates=n_configs // 3)
        if tied:
            targets = np.round(targets / 5.0) * 5.0
        hist = history_from_arrays(targets, converged, assigned, dtype=jnp.float64)
        nb = neighbour_arrays(neighbourhoods(centers, PITCH))
        splits = make_splits(split_keys(case, 3), n_configs, 9)
        rows = np.asarray(splits.test_rows).reshape(-1)
        masks = jnp.repeat(splits.train_mask, 9, axis=0)
        tests = jnp.asarray(targets[rows])
        single = jax.vmap(lambda t, m: search(t, m, hist, nb, k, localised))(tests, masks)
        sharded_hist, sharded_masks = shard_history(hist, masks, mesh)
        multi = sharded_search(tests, sharded_masks, sharded_hist, nb, k, mesh, localised)
        for a, b in zip(single, multi):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    print("SHARDED-EQUALS-SINGLE")

    # test configurations split over the 4 devices (jaxknn.parallel) give the same numbers
    from jaxknn.experiments.cv import Labelled, cross_validate
    from jaxknn.experiments.knn import SearchOptions, knn_predictor
    from jaxknn.layout import neighbourhoods as layout_neighbourhoods
    from jaxknn.predict import Setting
    from jaxknn.experiments.sweep import Grid, make_groups, sweep_counts
    rng = np.random.default_rng(9)
    centers = layout("holes", 25, rng)
    targets, converged, assigned = history(centers, 70, rng, duplicates=10)
    hist = history_from_arrays(targets, converged, assigned)
    nbh = layout_neighbourhoods(centers, PITCH)
    nb = neighbour_arrays(nbh)
    data = Labelled(targets, converged, assigned)
    cv_splits = make_splits(split_keys(2, 3), 70, 10)
    runs = [cross_validate(knn_predictor(hist, nb, Setting(7, 0.9, 1.1, 0.5),
                                         SearchOptions(chunk=6, devices=d)), data, cv_splits)
            for d in (1, None)]
    np.testing.assert_array_equal(runs[0].gamma, runs[1].gamma)
    grid = Grid(np.arange(1, 9), np.array([0.8, 1.0, 1.2]), np.array([0.9, 1.1]),
                np.array([0.4, 0.5, 0.6]))
    splits = make_splits(split_keys(2, 3), 70, 10)
    groups = make_groups(nbh.neighbour_count, nbh.total)
    counts = [sweep_counts(hist, nb, groups, data, splits, grid, SearchOptions(chunk=6, devices=d))
              for d in (1, None)]
    for a, b in zip(*(jax.tree_util.tree_leaves(c) for c in counts)):
        np.testing.assert_array_equal(a, b)
    print("PARALLEL-JOBS-EQUAL")
    """
)


def test_sharded_search_equals_single_device():
    root = Path(__file__).resolve().parents[2]
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4",
           "PYTHONPATH": str(root)}  # fmt: skip
    done = subprocess.run([sys.executable, "-c", SCRIPT], cwd=root, env=env, capture_output=True,
                          text=True, timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    assert "SHARDED-EQUALS-SINGLE" in done.stdout
    assert "PARALLEL-JOBS-EQUAL" in done.stdout
