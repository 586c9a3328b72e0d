"""The compiled-program cache (``jaxknn.io.program_cache``): the same results as a plain
``jax.jit`` call, a program loaded across processes without tracing, a new key for every change
of what the program is made of, and nothing used while JAX's persistent cache is off."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.experimental.compilation_cache.compilation_cache import reset_cache

from jaxknn.io import program_cache


@partial(jax.jit, static_argnames="k")
def _top(x: jax.Array, mask: jax.Array, k: int) -> tuple[jax.Array, jax.Array]:
    """A small program with fusions and a reduction, returning a tuple."""
    kept = jnp.where(mask, x, -jnp.inf)
    return jnp.cumsum(jnp.where(mask, x, 0.0), axis=-1)[:, :k] * 2.0, jnp.argmax(kept, axis=-1)


@pytest.fixture
def cache_dir(tmp_path):
    """JAX's persistent cache (and so the program cache) on in ``tmp_path`` for one test."""
    if not program_cache.supported():
        pytest.skip("this jax cannot load a program onto chosen devices")
    jax.config.update("jax_compilation_cache_dir", str(tmp_path))
    program_cache._loaded.clear()
    yield tmp_path
    jax.config.update("jax_compilation_cache_dir", None)
    reset_cache()
    program_cache._loaded.clear()


def _inputs(n: int = 40, seed: int = 0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(3, n)), rng.uniform(size=(3, n)) < 0.7


def test_a_stored_program_gives_the_plain_call_s_results(cache_dir, monkeypatch):
    x, mask = _inputs()
    plain = _top(x, mask, k=5)
    first = program_cache.stored_call(_top, "test.top", x, mask, k=5)
    assert len(list((cache_dir / "programs").glob("*.program"))) == 1
    program_cache._loaded.clear()  # as a new process: the program comes from the file

    def no_compile(*_):
        raise AssertionError("compiled again")

    monkeypatch.setattr(program_cache, "_fresh_compile", no_compile)
    again = program_cache.stored_call(_top, "test.top", x, mask, k=5)
    for a, b, c in zip(plain, first, again, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        np.testing.assert_array_equal(np.asarray(a), np.asarray(c))


def test_every_change_gives_another_key(cache_dir):
    x, mask = _inputs()
    key = program_cache.program_key("test.top", (x, mask), {"k": 5})
    assert len(key) == 64
    others = [
        program_cache.program_key("test.other", (x, mask), {"k": 5}),  # another program
        program_cache.program_key("test.top", (x, mask), {"k": 6}),  # a static argument
        program_cache.program_key("test.top", _inputs(41), {"k": 5}),  # a shape
        program_cache.program_key("test.top", (x.astype(np.float32), mask), {"k": 5}),  # dtype
        program_cache.program_key("test.top", ((x, mask),), {"k": 5}),  # the argument tree
    ]
    assert len({key, *others}) == 6
    assert program_cache.program_key("test.top", _inputs(seed=1), {"k": 5}) == key  # values
    with jax.default_matmul_precision("highest"):  # a JAX setting
        assert program_cache.program_key("test.top", (x, mask), {"k": 5}) != key


def test_off_with_jax_s_cache_and_for_other_leaves(tmp_path, monkeypatch):
    x, mask = _inputs()
    assert jax.config.jax_compilation_cache_dir is None  # tests run with the cache off
    assert program_cache.program_key("test.top", (x, mask), {"k": 5}) is None
    np.testing.assert_array_equal(
        np.asarray(program_cache.stored_call(_top, "test.top", x, mask, k=5)[0]),
        np.asarray(_top(x, mask, k=5)[0]),
    )
    jax.config.update("jax_compilation_cache_dir", str(tmp_path))
    try:
        assert program_cache.program_key("test.top", (x, 3.0), {}) is None  # a Python scalar
        monkeypatch.setattr(program_cache, "supported", lambda: False)  # jax 0.6.0
        assert program_cache.program_key("test.top", (x, mask), {"k": 5}) is None
    finally:
        jax.config.update("jax_compilation_cache_dir", None)
        reset_cache()


def test_a_program_that_cannot_be_serialized_runs_from_memory(cache_dir, monkeypatch):
    """As XLA's CPU sort with its built-in comparator ("`LessThan` is not serializable")."""

    def refuse(_):
        raise jax.errors.JaxRuntimeError("UNIMPLEMENTED: `LessThan` is not serializable.")

    monkeypatch.setattr(program_cache.serialize_executable, "serialize", refuse)
    x, mask = _inputs()
    found = program_cache.stored_call(_top, "test.top", x, mask, k=5)
    np.testing.assert_array_equal(np.asarray(found[0]), np.asarray(_top(x, mask, k=5)[0]))
    assert not list((cache_dir / "programs").glob("*.program"))
    again = program_cache.stored_call(_top, "test.top", x, mask, k=5)  # kept in memory
    np.testing.assert_array_equal(np.asarray(again[1]), np.asarray(found[1]))


def test_a_damaged_entry_is_compiled_again(cache_dir):
    x, mask = _inputs()
    program_cache.stored_call(_top, "test.top", x, mask, k=5)
    (entry,) = (cache_dir / "programs").glob("*.program")
    entry.write_bytes(entry.read_bytes()[:200])
    program_cache._loaded.clear()
    again = program_cache.stored_call(_top, "test.top", x, mask, k=5)
    np.testing.assert_array_equal(np.asarray(again[1]), np.asarray(_top(x, mask, k=5)[1]))
    assert entry.stat().st_size > 200  # replaced by a whole one


SCRIPT = """
import json, sys
import jax, numpy as np
sys.path.insert(0, sys.argv[3])
jax.config.update("jax_compilation_cache_dir", sys.argv[1])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
from jaxknn.io import program_cache
from tests.io.test_program_cache import _inputs, _top
x, mask = _inputs()
if sys.argv[2] == "plain":
    values, index = _top(x, mask, k=5)
else:
    values, index = program_cache.stored_call(_top, "test.top", x, mask, k=5)
print(json.dumps([np.asarray(values).tolist(), np.asarray(index).tolist()]))
"""


def test_a_program_runs_in_another_process(tmp_path):
    """JAX's cache already holding the program (a plain call first) must not leave a stored
    executable without its code: on the CPU one re-serialized from JAX's cache failed to run in
    the next process ("Function ... not found")."""
    if not program_cache.supported():
        pytest.skip("this jax cannot load a program onto chosen devices")
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

    def run(mode: str) -> list:
        args = [sys.executable, "-c", SCRIPT, str(tmp_path), mode, root]
        done = subprocess.run(args, capture_output=True, text=True, check=True)
        return json.loads(done.stdout)

    plain = run("plain")  # fills JAX's persistent cache
    stored = run("stored")  # stores the program
    assert len(list((tmp_path / "programs").glob("*.program"))) == 1
    assert run("stored") == stored == plain  # loaded from the file, and run


def test_only_the_most_recently_used_entries_are_kept(cache_dir, monkeypatch):
    monkeypatch.setattr(program_cache, "MAX_ENTRIES", 2)
    for n in (10, 11, 12):
        program_cache.stored_call(_top, "test.top", *_inputs(n), k=5)
        entries = list((cache_dir / "programs").glob("*.program"))
        for age, entry in enumerate(sorted(entries, key=lambda e: e.stat().st_mtime)):
            os.utime(entry, (1000 + age, 1000 + age))  # distinct times, in order
    kept = {e.name for e in (cache_dir / "programs").glob("*.program")}
    keys = [program_cache.program_key("test.top", _inputs(n), {"k": 5}) for n in (10, 11, 12)]
    assert kept == {f"{keys[1]}.program", f"{keys[2]}.program"}


def test_no_key_for_what_a_stored_program_cannot_stand_for(cache_dir):
    """A mesh (a program over devices), a tracer, disabled jit: a plain call, and the same
    results inside jit."""
    x, mask = _inputs()
    mesh = jax.sharding.Mesh(np.array(jax.devices()[:1]), ("jobs",))
    assert program_cache.program_key("test.top", (x, mask), {"k": 5, "mesh": mesh}) is None
    with jax.disable_jit():
        assert program_cache.program_key("test.top", (x, mask), {"k": 5}) is None

    @jax.jit
    def outer(x, mask):  # the arguments are tracers here
        return program_cache.stored_call(_top, "test.top", x, mask, k=5)[0]

    np.testing.assert_array_equal(np.asarray(outer(x, mask)), np.asarray(_top(x, mask, k=5)[0]))
    assert not list((cache_dir / "programs").glob("*.program"))


def test_an_entry_that_fails_to_run_or_was_altered_is_replaced(cache_dir, monkeypatch):
    x, mask = _inputs()
    expected = np.asarray(_top(x, mask, k=5)[0])
    program_cache.stored_call(_top, "test.top", x, mask, k=5)
    (entry,) = (cache_dir / "programs").glob("*.program")
    data = bytearray(entry.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one byte changed: the checksum refuses it
    entry.write_bytes(bytes(data))
    program_cache._loaded.clear()
    compiled = []
    fresh = program_cache._fresh_compile
    monkeypatch.setattr(program_cache, "_fresh_compile", lambda *a: compiled.append(1) or fresh(*a))
    np.testing.assert_array_equal(
        np.asarray(program_cache.stored_call(_top, "test.top", x, mask, k=5)[0]), expected
    )
    assert compiled == [1]

    def broken(*_):
        raise jax.errors.JaxRuntimeError("NOT_FOUND: Function convert_reduce_fusion not found")

    program_cache._loaded.clear()
    monkeypatch.setattr(program_cache, "_read", lambda path, args: broken)
    np.testing.assert_array_equal(
        np.asarray(program_cache.stored_call(_top, "test.top", x, mask, k=5)[0]), expected
    )
    assert compiled == [1, 1]
    assert entry.exists()  # removed, then written again


def test_another_cpu_or_source_gives_another_key(cache_dir, monkeypatch):
    """An entry made for one CPU's features (or one jaxknn source) is never loaded on another."""
    from jaxknn import kernels

    x, mask = _inputs()
    key = program_cache.program_key("test.top", (x, mask), {"k": 5})
    for name, value in (("cpu_signature", lambda: "flags : sse2"), ("_source_hash", lambda: "0")):
        with monkeypatch.context() as patch:
            patch.setattr(kernels if name == "cpu_signature" else program_cache, name, value)
            program_cache._environment.cache_clear()
            assert program_cache.program_key("test.top", (x, mask), {"k": 5}) != key
    program_cache._environment.cache_clear()
    assert program_cache.program_key("test.top", (x, mask), {"k": 5}) == key
