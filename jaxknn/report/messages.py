"""The command's one-line messages: an error as ``jaxknn CMD: error: ...``'s text, a warning as
``jaxknn CMD: warning: ...`` (line breaks and runs of spaces folded); a parameter by its flag."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


def one_line(text: str) -> str:
    """``text`` with its line breaks and runs of whitespace folded into single spaces."""
    return " ".join(text.split())


def error_line(error: Exception, name: Callable[[str, Any], str]) -> str:
    """One line for an error: an experiment's parameters written ``name(parameter, value)``
    (see :class:`jaxknn.experiments.checks.ExperimentError`), the path an OS error names (no
    ``file:``), the error's type where it says nothing."""
    from jaxknn.experiments.checks import ExperimentError

    text = error.render(name) if isinstance(error, ExperimentError) else str(error)
    if isinstance(error, OSError) and error.strerror:
        text = error.strerror
        if error.filename:
            text = f"{error.filename}: {text}"
    return one_line(text) or type(error).__name__


def warning_format(command: str):
    """A ``warnings.formatwarning`` of one line: ``jaxknn CMD: warning: message`` (formatting
    only, so whoever records warnings still gets them)."""

    def format_warning(message, category, filename, lineno, line=None) -> str:
        return f"jaxknn {command}: warning: {one_line(str(message))}\n"

    return format_warning


FLAG_OF = {"kind": "params"}  # experiment parameters whose flag has another name


def flag_namer(args):
    """How an :class:`~jaxknn.experiments.checks.ExperimentError` names a parameter on the
    command line (``args``: the parsed flags): as its flag with the value given
    (``protocol.test_size`` as ``--test-size 48``); a parameter without a flag as the API
    names it."""

    def name(parameter: str, value: Any) -> str:
        dest = parameter.rsplit(".", 1)[-1]
        dest = FLAG_OF.get(dest, dest)
        if not hasattr(args, dest):
            return parameter if value is None else f"{parameter}={value!r}"
        shown = value if getattr(args, dest) is None else getattr(args, dest)
        return f"--{dest.replace('_', '-')}" + ("" if shown is None else f" {shown}")

    return name
