"""Every command's --help prints and exits 0 (a stray % in a help text used to crash argparse)."""

import pytest

from jaxknn.cli import main

COMMANDS = ["info", "evaluate", "predict", "sweep", "simulate", "show", "tune", "merge", "train"]


@pytest.mark.parametrize("command", [None, *COMMANDS])
def test_help_prints(command, capsys):
    argv = ["--help"] if command is None else [command, "--help"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "usage:" in out and (command is None or command in out)
