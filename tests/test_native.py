"""The fused CPU kernel: its build and fallback, and batching under vmap (its rows are held to a
plain lax.top_k in test_search_exact.py and to the reference everywhere else)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxknn import native
from jaxknn.layout import neighbourhoods
from jaxknn.search import history_from_arrays, neighbour_arrays, xla_nearest_rows
from tests.helpers import PITCH, history, layout

needs_kernel = pytest.mark.skipif(not native.available(), reason="no C++ compiler here")


@pytest.fixture
def fresh_available(monkeypatch):
    """native.available() re-evaluated under the test's environment, then restored."""
    native.available.cache_clear()
    yield monkeypatch
    native.available.cache_clear()


def test_off_switch_keeps_the_xla_path(fresh_available):
    fresh_available.setenv("JAXKNN_NATIVE", "off")
    assert native.available() is False


def test_missing_compiler_warns_and_falls_back(fresh_available, tmp_path):
    fresh_available.setenv("CXX", "no-such-compiler-jaxknn")
    fresh_available.setenv("JAXKNN_NATIVE_DIR", str(tmp_path))
    with pytest.warns(RuntimeWarning, match="no-such-compiler-jaxknn"):
        assert native.available() is False
    assert list(tmp_path.iterdir()) == []


@needs_kernel
def test_build_is_reused_and_named_by_its_inputs(monkeypatch, tmp_path):
    monkeypatch.setenv("JAXKNN_NATIVE_DIR", str(tmp_path))
    first = native.build()
    stamp = first.stat().st_mtime_ns
    assert native.build() == first and first.stat().st_mtime_ns == stamp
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
        return native.nearest_rows(t, m, hist.x, hist.y, nb.index, nb.mask, 9)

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
        lambda x: native.nearest_rows(
            jnp.zeros((4, 2)), jnp.ones(10, bool), x, x, index, jnp.ones((4, 1), bool), 3
        )
    )
    with pytest.raises(Exception, match="must not be batched"):
        jax.block_until_ready(call(x))
