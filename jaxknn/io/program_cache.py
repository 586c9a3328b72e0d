"""Compiled programs kept across processes, so that a warm command does not trace again.

JAX's persistent compilation cache skips compiling, but it finds its entry by tracing and
lowering the function first, which is most of what a warm ``jaxknn predict`` adds to starting
Python (bench/RESULTS.md). This cache keeps the compiled executable itself
(``jax.experimental.serialize_executable``) under a key of everything the program is made of:

    key = sha256(the program's name and static arguments; the arguments' tree and each leaf's
                 type and sharding; jax's and jaxlib's versions; the devices and the CPU's
                 features; JAX's settings; XLA_FLAGS; whether the native kernels are
                 registered, for a program that may call them; the jaxknn source)

so a changed input, setting, version or line of jaxknn gives another key, never a stale
program. Entries live in ``programs/`` inside JAX's cache folder (``jax_compilation_cache_dir``),
only while that cache is on, and only in a folder owned by this user and not writable by others
(an entry is machine code, in the format of ``serialize_executable``: a pickle of JAX's wrapper
around XLA's serialized executable, so each file is read only if it is this user's own, as the
native kernel library is). A program over several devices runs as a plain ``jax.jit`` call;
one whose output tree protobuf cannot hold (a custom node) is kept in memory only. A file is
``MAGIC``, the sha256 of the rest, the output tree's length (8 bytes, little-endian) and
protobuf, then the serialized executable.
"""

from __future__ import annotations

import hashlib
import inspect
import os
import tempfile
from collections.abc import Callable
from functools import cache
from pathlib import Path
from typing import Any

import jax
import numpy as np
from jax.experimental import serialize_executable
from jax.experimental.compilation_cache.compilation_cache import reset_cache

MAGIC = b"jaxknn-program/2\n"
MAX_ENTRIES = 64  # beyond this many files, writing one removes the least recently used
PLAIN = (type(None), bool, int, float, str, np.dtype, type)  # static arguments a key can name

_loaded: dict[str, Callable] = {}


def stored_call(jitted, name: str, *args, kernels: bool = False, **static) -> Any:
    """``jitted(*args, **static)``, its compiled program loaded from (or saved to) the cache
    where one can be used; ``name`` names the program (e.g. its module and function),
    ``kernels`` says it may call the native kernels (their state is then in the key, and they
    are registered before a stored program runs). A stored program that fails on its first run
    is removed and compiled again."""
    key = program_key(name, args, static, kernels)
    if key is None:
        return jitted(*args, **static)
    if key in _loaded:
        return _loaded[key](*args)
    path = _folder() / f"{key}.program"
    stored = _read(path, args)
    if stored is not None:
        try:
            result = jax.block_until_ready(stored(*args))
        except Exception:  # a broken entry (e.g. code missing from it): replace it
            path.unlink(missing_ok=True)
        else:
            _loaded[key] = stored
            return result
    program = _loaded[key] = _fresh_compile(jitted, args, static)
    _write(path, program)
    return program(*args)


def program_key(name: str, args: tuple, static: dict, kernels: bool = False) -> str | None:
    """The key of a program for these arguments; None where the cache is not used: it is off,
    jit is disabled, a mesh is set, or an argument is not an array on one device (a tracer,
    a Python scalar) or a static one not a plain value (a Mesh: a program over devices)."""
    if _folder() is None or jax.config.jax_disable_jit:
        return None
    if not jax.sharding.get_abstract_mesh().empty:
        return None
    if not all(isinstance(value, PLAIN) for value in static.values()):
        return None
    leaves, tree = jax.tree_util.tree_flatten(args)
    described = [_leaf(leaf) for leaf in leaves]
    if any(d is None for d in described):
        return None
    settings = sorted((name, repr(value)) for name, value in jax.config.values.items())
    native = _kernels() if kernels else None
    text = repr((name, sorted(static.items()), str(tree), described, settings, native,
                 _environment()))  # fmt: skip
    return hashlib.sha256(text.encode()).hexdigest()


def _leaf(leaf) -> tuple | None:
    """A leaf's type, and its sharding on one device; None for anything else."""
    if isinstance(leaf, jax.core.Tracer):
        return None
    if isinstance(leaf, jax.Array):
        if len(leaf.sharding.device_set) != 1:
            return None
        return str(jax.typeof(leaf)), str(leaf.sharding)
    if isinstance(leaf, np.ndarray):
        return leaf.shape, leaf.dtype.str
    return None


@cache
def _kernels() -> tuple[bool, bool]:
    """Whether the native kernels are registered (registering them) and the CPU is the only
    backend: what decides whether a traced search calls them."""
    from jaxknn import kernels

    return kernels.available(), kernels.only_cpus()


@cache
def _environment() -> str:
    """What every key of one process shares: versions, devices, CPU, flags, source."""
    import jaxlib

    from jaxknn.kernels import cpu_signature

    devices = [(d.platform, d.device_kind, d.id) for d in jax.devices()]
    flags = os.environ.get("XLA_FLAGS", "")
    return repr((jax.__version__, jaxlib.__version__, devices, cpu_signature(), flags,
                 _source_hash()))  # fmt: skip


@cache
def _source_hash() -> str:
    """sha256 of every Python and C++ file of the jaxknn package, by path."""
    package = Path(__file__).resolve().parent.parent
    digest = hashlib.sha256()
    for path in sorted(package.rglob("*")):
        if path.suffix in (".py", ".cc"):
            digest.update(str(path.relative_to(package)).encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def _folder() -> Path | None:
    """``programs/`` in JAX's cache folder; None while that cache is off or not trusted, or
    where this jax cannot load a program onto chosen devices (:func:`supported`)."""
    base = jax.config.jax_compilation_cache_dir
    return None if base is None or not supported() else _trusted(str(base))


@cache
def supported() -> bool:
    """Whether this jax's ``deserialize_and_load`` takes ``execution_devices`` (jax 0.6.0 does
    not, and loads onto every device: a one-device program then fails to run)."""
    parameters = inspect.signature(serialize_executable.deserialize_and_load).parameters
    return "execution_devices" in parameters


@cache
def _trusted(base: str) -> Path | None:
    from jaxknn.kernels import untrusted_folder

    folder = Path(base) / "programs"
    try:
        folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    except OSError:
        return None
    return None if untrusted_folder(folder) is not None else folder


def _fresh_compile(jitted, args: tuple, static: dict):
    """The program compiled now, with JAX's persistent cache set aside: on the CPU an
    executable loaded from that cache serializes without its code (on loading: "Function ...
    not found"), so only a fresh compile is stored."""
    enabled = jax.config.jax_enable_compilation_cache
    reset_cache()  # JAX decides once per process whether its cache is used
    jax.config.update("jax_enable_compilation_cache", False)
    try:
        return jitted.lower(*args, **static).compile()
    finally:
        jax.config.update("jax_enable_compilation_cache", enabled)
        reset_cache()


def _read(path: Path, args: tuple) -> Callable | None:
    """The program stored at ``path``; None where there is none, it is not this user's own
    file, or it cannot be loaded."""
    from jaxknn.kernels import untrusted_library

    if untrusted_library(path) is not None:  # also where there is no file
        return None
    try:
        data = path.read_bytes()
    except OSError:
        return None
    head = len(MAGIC) + 32
    payload = data[head:]
    if not data.startswith(MAGIC) or data[len(MAGIC) : head] != hashlib.sha256(payload).digest():
        return None  # another format, or damaged
    size = int.from_bytes(payload[:8], "little")
    try:
        out_tree = jax.tree_util.PyTreeDef.deserialize_using_proto(
            jax.tree_util.default_registry, payload[8 : 8 + size]
        )
        in_tree = jax.tree_util.tree_structure((args, {}))
        program = serialize_executable.deserialize_and_load(
            payload[8 + size :], in_tree, out_tree, execution_devices=[_device(args)]
        )
    except Exception:  # a damaged or foreign entry: compile again and replace it
        return None
    try:
        os.utime(path)  # used now: kept by _prune
    except OSError:
        pass
    return program


def _device(args: tuple) -> jax.Device:
    """The one device the arguments are on (the default device for host arrays)."""
    for leaf in jax.tree_util.tree_leaves(args):
        if isinstance(leaf, jax.Array):
            return next(iter(leaf.sharding.device_set))
    return jax.devices()[0]


def _write(path: Path, compiled) -> None:
    """Store a compiled program atomically (a temporary file, then a rename); nothing where it
    cannot be serialized (XLA's CPU sort comparators cannot, e.g. ``top_k``), its output tree
    has a custom node, or the folder cannot be written: it is then kept in memory only."""
    try:
        blob, _, out_tree = serialize_executable.serialize(compiled)
        tree = out_tree.serialize_using_proto()
    except Exception:
        return
    try:
        handle, partial = tempfile.mkstemp(dir=path.parent, suffix=".partial")
    except OSError:
        return
    try:
        with os.fdopen(handle, "wb") as file:
            payload = len(tree).to_bytes(8, "little") + tree + blob
            file.write(MAGIC + hashlib.sha256(payload).digest() + payload)
        os.replace(partial, path)
    except OSError:
        Path(partial).unlink(missing_ok=True)
        return
    _prune(path.parent)


def _prune(folder: Path) -> None:
    """Keep the ``MAX_ENTRIES`` most recently used entries (by mtime, which a load renews; a
    new jaxknn or jax leaves the old keys unused); a file already gone is skipped."""
    entries = []
    for entry in folder.glob("*.program"):
        try:
            entries.append((entry.stat().st_mtime, entry))
        except OSError:
            continue
    for _, entry in sorted(entries, reverse=True)[MAX_ENTRIES:]:
        entry.unlink(missing_ok=True)
