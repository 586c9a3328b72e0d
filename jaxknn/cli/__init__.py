"""The ``jaxknn`` command: info, evaluate, predict, sweep, tune, simulate, show, train, merge.

Bad input (a malformed file, an impossible setting) ends in one line on stderr and exit code 2;
``--json FILE`` on every command writes what it printed, with a ``provenance`` block. This
package parses and dispatches only: the experiments live in :mod:`jaxknn.experiments`, the
rendering in :mod:`jaxknn.report`.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from collections.abc import Sequence

from jaxknn import limits, runtime
from jaxknn.cli.parser import EXIT_USAGE, UsageError, build_parser
from jaxknn.io import guard
from jaxknn.report import messages

__all__ = ["EXIT_USAGE", "UsageError", "build_parser", "main"]
PARALLEL_COMMANDS = ("evaluate", "predict", "sweep", "tune")  # a CPU's cores as devices


def _handler(command: str):
    from jaxknn.cli import commands

    return getattr(commands, f"cmd_{command}")


def _run(args: argparse.Namespace) -> None:
    """Check every output path, then run the command and write its JSON."""
    from jaxknn.io.dataset import default_dataset_path

    try:
        guard.check_outputs(args, default_dataset_path)
    except guard.PathError as error:
        raise UsageError(str(error)) from None
    output = _handler(args.command)(args)
    if args.json is not None:
        from jaxknn.report.json_file import write_results

        arguments = {k: v for k, v in vars(args).items() if k != "argv_text"}
        try:
            write_results(args.json, output.payload, arguments, output.datasets)
        except OSError as error:
            raise UsageError(f"{args.json}: cannot write JSON ({error.strerror})") from None


def main(argv: Sequence[str] | None = None) -> int:
    argv_text = list(sys.argv[1:] if argv is None else argv)
    runtime.use_small_pages()
    if any(command in argv_text for command in PARALLEL_COMMANDS):
        runtime.use_every_core()  # the simulator keeps one device (its batch is one program)
    try:
        args = build_parser(__doc__.splitlines()[0]).parse_args(argv)
        args.argv_text = argv_text
    except SystemExit as exit_:  # usage errors (one line, code 2), --help, --version
        return int(exit_.code or 0)
    default_format = warnings.formatwarning
    warnings.formatwarning = messages.warning_format(args.command)
    try:
        return _main(args)
    finally:
        warnings.formatwarning = default_format


def _main(args: argparse.Namespace) -> int:
    """Run a parsed command: refusals and failures are one line on stderr and exit code 2."""
    from jaxknn.experiments.checks import ExperimentError, GridTooLarge
    from jaxknn.io.dataset import DatasetError

    limits.set_limit(getattr(args, "memory_limit", None))
    if args.command in PARALLEL_COMMANDS:
        runtime.use_compilation_cache()
    if getattr(args, "float64", False):
        runtime.use_float64()
    refused = (DatasetError, UsageError, GridTooLarge, ExperimentError, limits.ResourceError)
    try:
        _run(args)
    except KeyboardInterrupt:
        sys.stderr.write(f"jaxknn {args.command}: interrupted\n")
        return 130
    except (ArithmeticError, MemoryError, OSError, RuntimeError, TypeError, ValueError) as error:
        # OS errors: an output path, a vanished input
        line = messages.error_line(error, messages.flag_namer(args))
        if not isinstance(error, (*refused, OSError)):  # a failure that nothing checked for
            if os.environ.get("JAXKNN_DEBUG"):
                raise
            line = f"{type(error).__name__}: {line} (JAXKNN_DEBUG=1 for details)"
        sys.stderr.write(f"jaxknn {args.command}: error: {line}\n")
        return EXIT_USAGE
    finally:
        limits.set_limit(None)
    return 0
