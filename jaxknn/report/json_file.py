"""The commands' JSON: plain values (paths as text, NumPy scalars as numbers, undefined values
as null), written atomically."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from jaxknn.io.atomic import write_text_atomic


def json_ready(value: Any) -> Any:
    """``value`` as plain JSON: paths as text, NumPy scalars as numbers, NaN and infinities
    (undefined values) as null."""
    if isinstance(value, dict):
        return {
            json_ready(key) if isinstance(key, (Path, np.generic)) else key: json_ready(item)
            for key, item in value.items()
        }
    if isinstance(value, (list, tuple)):
        kinds = set(map(type, value))
        if kinds <= {bool, int}:  # a row of a plan's decisions: as it is
            return list(value)
        if kinds == {float}:  # a row of a plan's probabilities: undefined values as null
            return [item if math.isfinite(item) else None for item in value]
        return [json_ready(item) for item in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


INDENTED_LEVELS = 3  # dicts this deep get a line per key; what lies below is written on one line


def json_text(value: Any, depth: int = 0) -> str:
    """JSON of a :func:`json_ready` value: a line per key in the first
    :data:`INDENTED_LEVELS` levels of dicts, and each value below them (a list of a plan's
    probabilities, a block of counts) on one line, by the C encoder (``indent`` would fall back
    to the pure-Python one, a large share of a big plan's ``predict``)."""
    if not (isinstance(value, dict) and value and depth < INDENTED_LEVELS):
        return json.dumps(value, allow_nan=False, default=str)
    pad = "  " * (depth + 1)
    items = [f"{pad}{json.dumps(str(key))}: {json_text(item, depth + 1)}"
             for key, item in value.items()]  # fmt: skip
    return "{\n" + ",\n".join(items) + "\n" + "  " * depth + "}"


def write_json(path: Path, payload: dict) -> None:
    """Write JSON atomically (:func:`jaxknn.io.atomic.write_text_atomic`): an error leaves
    nothing behind."""
    write_text_atomic(path, json_text(json_ready(payload)) + "\n")


def provenance(command: str, arguments: dict, seed: Any, datasets: dict[str, Path]) -> dict:
    """The ``provenance`` block of a command's JSON: versions, backend, the command's arguments,
    its seed and the SHA-256 of every input dataset (by role)."""
    import jax

    from jaxknn import __version__
    from jaxknn.io.dataset import file_sha256

    return {
        "jaxknn_version": __version__,
        "jax_version": jax.__version__,
        "backend": jax.default_backend(),
        "command": command,
        "arguments": {key: json_ready(value) for key, value in arguments.items()},
        "seed": seed,
        "datasets": {
            role: {"path": str(path), "sha256": file_sha256(path)}
            for role, path in datasets.items()
        },  # fmt: skip
    }


def write_results(path: Path, payload: dict, arguments: dict, datasets: dict[str, Path]) -> None:
    """A command's JSON: its ``provenance`` block (``arguments`` hold the command and any
    seed), then its ``payload``, written atomically."""
    block = provenance(arguments["command"], arguments, arguments.get("seed"), datasets)
    write_json(path, {"provenance": block, **payload})
