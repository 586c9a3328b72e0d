"""The fused CPU kernel: its build and fallback, and batching under vmap (its rows are held to a
plain lax.top_k in test_search_exact.py and to the reference everywhere else)."""

from __future__ import annotations

import hashlib
import os
import shutil
import stat
import subprocess
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxknn import kernels
from jaxknn.layout import neighbourhoods
from jaxknn.search import (
    history_from_arrays,
    neighbour_arrays,
    robot_distances,
    search,
    xla_nearest_rows,
)
from tests.helpers import PITCH, history, layout

needs_kernel = pytest.mark.skipif(not kernels.available(), reason="no C++ compiler here")


@pytest.fixture
def fresh_available(monkeypatch):
    """kernels.available() re-evaluated under the test's environment, then restored."""
    kernels.available.cache_clear()
    yield monkeypatch
    kernels.available.cache_clear()


def test_off_switch_keeps_the_xla_path(fresh_available):
    fresh_available.setenv("JAXKNN_NATIVE", "off")
    assert kernels.available() is False


def test_missing_compiler_warns_and_falls_back(fresh_available, tmp_path):
    fresh_available.setenv("CXX", "no-such-compiler-jaxknn")
    fresh_available.setenv("JAXKNN_NATIVE_DIR", str(tmp_path))
    with pytest.warns(RuntimeWarning, match="no-such-compiler-jaxknn"):
        assert kernels.available() is False
    assert list(tmp_path.iterdir()) == []


@needs_kernel
def test_build_is_reused_and_named_by_its_inputs(monkeypatch, tmp_path):
    monkeypatch.setenv("JAXKNN_NATIVE_DIR", str(tmp_path))
    first = kernels.build()
    stamp = first.stat().st_mtime_ns
    assert kernels.build() == first and first.stat().st_mtime_ns == stamp
    assert [p.name for p in tmp_path.iterdir()] == [first.name]  # no scratch left behind


@needs_kernel
@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_batches_of_any_shape(dtype):
    rng = np.random.default_rng(7)
    centers = layout("holes", 21, rng)
    targets, converged, assigned = history(centers, 150, rng, duplicates=20)
    hist = history_from_arrays(targets, converged, assigned, dtype=dtype)
    nb = neighbour_arrays(neighbourhoods(centers, PITCH))
    tests = jnp.asarray(targets[rng.integers(0, 150, size=(2, 3))], dtype)  # (2, 3, n, 2)
    masks = jnp.asarray(rng.random((2, 3, 150)) > 0.3)

    def fused(t, m):
        return kernels.nearest_rows(t, m, hist.x, hist.y, nb.index, nb.mask, 9)

    def plain(t, m):
        return xla_nearest_rows(t, m, hist, nb, 9)

    nested = jax.jit(jax.vmap(jax.vmap(fused)))(tests, masks)
    np.testing.assert_array_equal(nested, jax.vmap(jax.vmap(plain))(tests, masks))
    shared = jax.jit(jax.vmap(fused, in_axes=(0, None)))(tests[0], masks[0, 0])
    np.testing.assert_array_equal(shared, jax.vmap(plain, in_axes=(0, None))(tests[0], masks[0, 0]))
    single = jax.jit(fused)(tests[1, 2], masks[1, 2])
    np.testing.assert_array_equal(single, plain(tests[1, 2], masks[1, 2]))


@needs_kernel
def test_a_batched_history_is_refused():
    x = jnp.zeros((2, 4, 10), jnp.float32)
    index = jnp.zeros((4, 1), jnp.int32)
    call = jax.vmap(
        lambda x: kernels.nearest_rows(
            jnp.zeros((4, 2)), jnp.ones(10, bool), x, x, index, jnp.ones((4, 1), bool), 3
        )
    )
    with pytest.raises(Exception, match="must not be batched"):
        jax.block_until_ready(call(x))


def _one_robot(x, y, mask_rows=None):
    """A one-robot history (n = 1, neighbourhood = itself) over the given rows."""
    n_rows = x.shape[-1]
    hist = history_from_arrays(
        np.stack([x, y], -1)[:, None, :], np.ones((n_rows, 1), bool), np.ones((n_rows, 1), bool),
        dtype=x.dtype,
    )  # fmt: skip
    nb = neighbour_arrays(neighbourhoods(np.zeros((1, 2)), PITCH))
    mask = np.ones(n_rows, bool) if mask_rows is None else np.isin(np.arange(n_rows), mask_rows)
    return hist, nb, jnp.asarray(mask)


def _both(target, mask, hist, nb, k):
    """Kernel and XLA rows, both jitted (XLA fuses the distance into an FMA only under jit)."""
    fused = jax.jit(lambda t, m: kernels.nearest_rows(t, m, hist.x, hist.y, nb.index, nb.mask, k))
    plain = jax.jit(lambda t, m: xla_nearest_rows(t, m, hist, nb, k))
    return np.asarray(fused(target, mask)), np.asarray(plain(target, mask))


@needs_kernel
def test_distances_round_as_xla_does():
    """Two rows one rounding apart: the kernel orders them as jitted XLA code does (which
    computes sqrt(fma(dx, dx, dy * dy)) on a CPU with FMA)."""
    rng = np.random.default_rng(3)
    x, y = (rng.random((2, 20000)) * 300).astype(np.float32)
    target = (rng.random((1, 2)) * 300).astype(np.float32)
    hist, nb, mask = _one_robot(x, y)
    xla = np.asarray(jax.jit(robot_distances)(jnp.asarray(target), hist))[0]
    dx, dy = x - target[0, 0], y - target[0, 1]
    plain = np.sqrt(dx * dx + dy * dy)
    order = np.argsort(plain, kind="stable")
    flips = [
        (a, b)
        for a, b in zip(order[:-1], order[1:], strict=True)
        if (plain[a] < plain[b]) != (xla[a] < xla[b])
    ]
    if not flips:
        pytest.skip("XLA rounds as plain arithmetic here: nothing to tell apart")
    a, b = flips[0]
    near_x = np.concatenate([x[[b, a]], x + 1000.0]).astype(np.float32)  # the pair, far rows
    near_y = np.concatenate([y[[b, a]], y]).astype(np.float32)
    hist, nb, mask = _one_robot(near_x, near_y)
    for k in (1, 2):
        fused, plain_top_k = _both(jnp.asarray(target), mask, hist, nb, k)
        np.testing.assert_array_equal(fused, plain_top_k)


@needs_kernel
@pytest.mark.parametrize("case", ["nan_row", "masked_nan_row", "nan_target"])
def test_nan_is_ranked_as_top_k_ranks_it(case):
    rng = np.random.default_rng(11)
    x, y = (rng.random((2, 600)) * 50).astype(np.float32)
    target = np.array([[25.0, 25.0]], np.float32)
    masked = None
    if case == "nan_row":  # a NaN first in its lane must not hide the lane's exact match
        x[0] = np.nan
        x[16], y[16] = target[0]
    elif case == "masked_nan_row":
        x[2] = np.nan
        masked = [0, 1, 3]  # row 2 is outside the training set: +inf, not NaN
    else:
        target[0, 0] = np.nan
    hist, nb, mask = _one_robot(x, y, masked)
    for k in (1, 4, 6):
        fused, plain_top_k = _both(jnp.asarray(target), mask, hist, nb, k)
        np.testing.assert_array_equal(fused, plain_top_k)


@needs_kernel
def test_vmap_over_the_mask_alone_and_grad_through_search():
    rng = np.random.default_rng(5)
    centers = layout("lattice", 19, rng)
    targets, converged, assigned = history(centers, 120, rng)
    hist = history_from_arrays(targets, converged, assigned, dtype=jnp.float32)
    nb = neighbour_arrays(neighbourhoods(centers, PITCH))
    test = jnp.asarray(targets[3], jnp.float32)
    masks = jnp.asarray(rng.random((3, 120)) > 0.4)
    fused = jax.vmap(lambda m: kernels.nearest_rows(test, m, hist.x, hist.y, nb.index, nb.mask, 7))
    plain = jax.vmap(lambda m: xla_nearest_rows(test, m, hist, nb, 7))
    np.testing.assert_array_equal(jax.jit(fused)(masks), plain(masks))

    def hits(t):
        return jnp.sum(search(t, masks[0], hist, nb, 7).hits).astype(jnp.float32) * t[0, 0]

    assert np.isfinite(np.asarray(jax.grad(hits)(test))).all()


@needs_kernel
def test_an_index_out_of_range_is_refused():
    index = jnp.asarray([[0, 5], [1, 0]], jnp.int32)  # robot 5 of 2
    x = jnp.zeros((2, 10), jnp.float32)
    with pytest.raises(Exception, match="out of range"):
        jax.block_until_ready(
            kernels.nearest_rows(
                jnp.zeros((2, 2)), jnp.ones(10, bool), x, x, index, jnp.ones((2, 2), bool), 3
            )
        )


# ----------------------------------------------------------------------------- cache security
FOREIGN_SOURCE = r"""
#include <stdio.h>
#include <stdlib.h>
__attribute__((constructor)) static void foreign(void) {
    FILE *marker = fopen(getenv("JAXKNN_TEST_MARKER"), "w");
    if (marker) { fputs("loaded\n", marker); fclose(marker); }
}
"""
needs_cc = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler here")


def _foreign_library(tmp_path: Path, folder: Path) -> Path:
    """A library with only a constructor (it writes the marker file), placed in ``folder``
    under every name the kernel cache would look for."""
    source = tmp_path / "foreign.c"
    source.write_text(FOREIGN_SOURCE)
    built = tmp_path / "foreign.so"
    subprocess.run(["cc", "-shared", "-fPIC", str(source), "-o", str(built)], check=True)
    folder.mkdir(exist_ok=True)
    version = subprocess.run(["c++", "--version"], capture_output=True, text=True).stdout
    compiler_key = hashlib.sha256(version.encode()).hexdigest()[:8]
    for suffix in (compiler_key, "00000000"):
        shutil.copy(built, folder / f"nearest-{kernels.source_key()}-{suffix}.so")
    return folder


def _other_user(folder: Path) -> None:
    if os.getuid() != 0:
        pytest.skip("giving a folder to another user needs root")
    os.chown(folder, 4242, -1)


@needs_cc
@pytest.mark.parametrize(
    "make_unsafe",
    [
        lambda folder: folder.chmod(0o777),
        lambda folder: folder.chmod(0o770),
        lambda folder: folder.chmod(0o702),
        lambda folder: [p.chmod(0o777) for p in folder.iterdir()],
        _other_user,
    ],
    ids=["other-writable", "group-writable", "other-writable-only", "writable-library", "owner"],
)
def test_a_foreign_library_in_an_unsafe_cache_is_never_loaded(
    fresh_available, tmp_path, make_unsafe
):
    marker = tmp_path / "marker"
    folder = _foreign_library(tmp_path, tmp_path / "cache")
    make_unsafe(folder)
    fresh_available.setenv("JAXKNN_TEST_MARKER", str(marker))
    fresh_available.setenv("JAXKNN_NATIVE_DIR", str(folder))
    fresh_available.setenv("CXX", "no-such-compiler-jaxknn")  # only the cache could serve
    with pytest.warns(RuntimeWarning, match="XLA path"):
        assert kernels.available() is False
    assert not marker.exists()
    if make_unsafe is _other_user:
        return  # building afresh is shown by the other cases
    fresh_available.delenv("CXX")
    with pytest.warns(RuntimeWarning, match="fresh private folder"):
        library = kernels.build()  # with a compiler: built in a private folder, not loaded
    assert library.parent != folder and kernels.untrusted_library(library) is None
    assert not marker.exists()


@needs_cc
def test_a_private_cache_is_used_without_a_compiler(fresh_available, tmp_path):
    """The control: the same library in a private cache is loaded (the marker appears), with
    no compiler on PATH."""
    marker = tmp_path / "marker"
    folder = _foreign_library(tmp_path, tmp_path / "cache")
    folder.chmod(0o700)
    fresh_available.setenv("JAXKNN_TEST_MARKER", str(marker))
    fresh_available.setenv("JAXKNN_NATIVE_DIR", str(folder))
    fresh_available.setenv("CXX", "no-such-compiler-jaxknn")
    with pytest.warns(RuntimeWarning):  # loaded, but it has no kernel symbols
        assert kernels.available() is False
    assert marker.exists()


@needs_kernel
def test_the_cache_is_created_private_and_reused_without_a_compiler(monkeypatch, tmp_path):
    folder = tmp_path / "new" / "native"
    monkeypatch.setenv("JAXKNN_NATIVE_DIR", str(folder))
    library = kernels.build()
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    assert library.stat().st_mode & 0o022 == 0
    monkeypatch.setenv("CXX", "no-such-compiler-jaxknn")
    assert kernels.build() == library


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("size, groups, lowest", [(19, 3, -1), (300, 1, 0)])
def test_sweep_grid_counts_equal_the_xla_grid(dtype, size, groups, lowest):
    """The kernel's Gamma, bins and counts of a sweep equal the XLA path's (robot_probability,
    threshold_bins, segment_sum) integer for integer, on random counts with ties at every q;
    codes of few robots are counted by bins, of many (here about 105 each) by reductions
    (kLongBlock 48); code -1, not counted, in the small case."""
    from jaxknn.experiments.sweep.counts import Grid, RobotCounts, _grid_bins, _histogram

    if not kernels.available():
        pytest.skip("no C++ compiler")
    rng = np.random.default_rng(7)
    centers = layout("holes", size, rng)
    nb = neighbourhoods(centers, PITCH)
    neighbours = neighbour_arrays(nb)
    jobs, n, m_slots, k_max = 3, len(centers), nb.index.shape[1], 12
    valid = np.broadcast_to(np.arange(1, k_max + 1, dtype=np.int32), (jobs, n, m_slots, k_max))
    valid = valid - np.cumsum(rng.random(valid.shape) < 0.1, axis=-1).astype(np.int32)
    hits = np.minimum(np.cumsum(rng.random(valid.shape) < 0.6, axis=-1), valid).astype(np.int32)
    weights = rng.choice([0.0, 0.5, 1.0, 1.7, 3.0], size=n).astype(dtype)
    robots = np.flatnonzero(rng.random(n) < 0.7).astype(np.int32)
    correctors = np.array([0.8, 0.9, 1.0, 1.13], dtype)
    grid_k = np.array([1, 2, 5, 12], np.int32)
    q = np.array([0.0, 0.25, 0.5, 0.6, 0.75, 1.0], dtype)  # Gamma often lands on these
    code = rng.integers(lowest, 2 * groups, (jobs, len(robots))).astype(np.int32)
    real = np.array([True, True, False])
    kernel = kernels.sweep_grid(
        *(jnp.asarray(a) for a in (hits, valid, np.broadcast_to(weights, (jobs, n)))),
        *(jnp.asarray(a) for a in (correctors, q, grid_k, robots)),
        neighbours.eta, neighbours.mask, jnp.asarray(code), jnp.asarray(real), 2 * groups,
    )  # fmt: skip
    counts = RobotCounts(jnp.asarray(hits), jnp.asarray(valid), jnp.asarray(weights), neighbours)
    grid = Grid(k=jnp.asarray(grid_k), alpha=correctors, beta=correctors, q=jnp.asarray(q))
    bins = _grid_bins(counts, jnp.asarray(robots), jnp.asarray(correctors), grid, False)
    xla = _histogram(bins, jnp.asarray(code), jnp.asarray(real), len(correctors), groups,
                     len(q))  # fmt: skip
    np.testing.assert_array_equal(np.asarray(kernel).reshape(xla.shape), np.asarray(xla))
    assert int(np.asarray(xla).sum()) == int((code[real] >= 0).sum()) * 4 * 4
