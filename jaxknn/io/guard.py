"""The one place that checks every output path of a command before any work is done.

Commands name their files through argparse attributes, whatever the command:

- inputs: ``data`` (the embedded dataset when it is None), ``history``, ``plan``, ``inputs``,
  ``model``;
- file outputs: ``json``, ``output``, ``out``, ``plot``; directory outputs: ``plots``.

Every writer goes through ``NAME.partial`` and a rename, so an output ``X`` writes ``X`` and
``X.partial``. Refused: an output that resolves to an input or to an input's ``.partial``
(``os.path.realpath``, and ``os.path.samefile`` for hard links), two outputs that write the same
file, an ``X.partial`` that is an unfinished simulation (except for the ``simulate`` that owns
it), an output that is a directory, a file output whose folder does not exist, a directory
output that is a file or lies under one, and a finished HDF5 output (:data:`HDF5_OUTPUTS`)
without ``--overwrite``.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable, Iterator
from pathlib import Path

from jaxknn.io.atomic import partial_path

INPUT_ATTRIBUTES = ("data", "history", "plan", "inputs", "model")
FILE_OUTPUT_ATTRIBUTES = ("json", "output", "out", "plot")
DIRECTORY_OUTPUT_ATTRIBUTES = ("plots",)
# The HDF5 outputs, by command: a finished one is replaced only with --overwrite (astropy's
# writeto(overwrite=False)); JSON reports and figures are replaced as before.
HDF5_OUTPUTS = {"simulate": "output", "train": "output", "merge": "output", "replan": "output",
                "sweep": "out"}  # fmt: skip
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


class PathError(ValueError):
    """An output path refused before the work (one line: ``path: problem``)."""


def _values(args: argparse.Namespace, name: str) -> list[Path]:
    """The paths of a flag (a marker such as the shipped model's is no path)."""
    value = getattr(args, name, None)
    values = value if isinstance(value, (list, tuple)) else [value]
    return [Path(v) for v in values if isinstance(v, (str, os.PathLike))]


def input_paths(args: argparse.Namespace, default_data: Callable[[], Path]) -> list[Path]:
    """Every input file the command reads (``data`` None: the embedded dataset)."""
    paths = []
    for name in INPUT_ATTRIBUTES:
        if name == "data" and hasattr(args, "data") and args.data is None:
            paths.append(default_data())
        paths.extend(_values(args, name))
    return paths


def output_paths(args: argparse.Namespace) -> list[tuple[str, Path]]:
    """``(attribute, path)`` of every output the command writes (files and directories)."""
    names = FILE_OUTPUT_ATTRIBUTES + DIRECTORY_OUTPUT_ATTRIBUTES
    return [(name, path) for name in names for path in _values(args, name)]


def _same(a: Path, b: Path) -> bool:
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist: not the same file
        return False


def _written(path: Path) -> list[Path]:
    return [path, partial_path(path)]


def unfinished_simulation(path: Path) -> bool:
    """Whether ``path`` is an HDF5 file with a simulation's progress record (or one that
    cannot be opened, as while another process writes it)."""
    try:
        with open(path, "rb") as handle:
            if handle.read(len(HDF5_SIGNATURE)) != HDF5_SIGNATURE:
                return False
    except OSError:
        return False
    import h5py

    try:
        with h5py.File(path, "r") as handle:
            return "completed_configs" in handle.attrs
    except Exception:  # locked by a writer, or damaged: not ours to truncate
        return True


def _check_file_output(flag: str, path: Path, own_partial: bool) -> None:
    if path.is_dir():
        raise PathError(f"{path}: --{flag} is a directory, not a file")
    if path.exists() and not path.is_file():
        raise PathError(f"{path}: --{flag} is not a regular file (it would be replaced)")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise PathError(f"{path}: --{flag}: cannot write: no such folder {folder}")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise PathError(f"{path}: --{flag}: cannot write: the folder {folder} is not writable")
    partial = partial_path(path)
    if not own_partial and unfinished_simulation(partial):
        raise PathError(
            f"{partial}: an unfinished simulation is in the way of --{flag} {path}: "
            "finish it (rerun its simulate command) or delete it"
        )


def _check_existing(args: argparse.Namespace, flag: str, path: Path) -> None:
    """Refuse to replace a finished HDF5 output (:data:`HDF5_OUTPUTS`) without --overwrite."""
    hdf5 = HDF5_OUTPUTS.get(args.command) == flag.replace("-", "_")
    if hdf5 and path.exists() and not getattr(args, "overwrite", False):
        raise PathError(f"{path}: --{flag}: the file exists (give --overwrite to replace it)")


def _check_directory_output(flag: str, path: Path, inputs: list[Path]) -> None:
    ancestor = path
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise PathError(f"{path}: --{flag}: {ancestor} is a file, not a directory")
    for source in inputs:
        if source.suffix == ".png" and _same(source.parent, path):
            raise PathError(f"{path}: --{flag} would write figures beside the input {source}")


def _pairs(items: list[tuple[str, Path]]) -> Iterator[tuple[tuple[str, Path], tuple[str, Path]]]:
    for i, first in enumerate(items):
        for second in items[i + 1 :]:
            yield first, second


def check_outputs(args: argparse.Namespace, default_data: Callable[[], Path]) -> None:
    """Refuse (:class:`PathError`) any output path that would overwrite an input, an
    unfinished simulation or another output, or cannot be written; before any work."""
    inputs = input_paths(args, default_data)
    protected = [p for source in inputs for p in _written(source)]
    outputs = output_paths(args)
    for flag, path in outputs:
        flag = flag.replace("_", "-")
        for target in _written(path):
            for source in protected:
                if _same(target, source):
                    raise PathError(f"{path}: --{flag} would overwrite the input {source}")
        if flag in DIRECTORY_OUTPUT_ATTRIBUTES:
            _check_directory_output(flag, path, inputs)
        else:
            own = args.command == "simulate" and flag == "output"
            _check_file_output(flag, path, own_partial=own)
            _check_existing(args, flag, path)
    for (flag_a, a), (flag_b, b) in _pairs(outputs):
        if any(_same(x, y) for x in _written(a) for y in _written(b)):
            raise PathError(f"{b}: --{flag_b} and --{flag_a} {a} would write the same file")
