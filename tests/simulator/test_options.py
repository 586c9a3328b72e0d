"""One SimulationOptions, checked once, for the API and the command line alike."""

from __future__ import annotations

import pytest

from jaxknn.cli import main
from jaxknn.simulator.options import OptionError, SimulationOptions


def test_the_default_is_the_original_controller_in_float64():
    options = SimulationOptions().checked()
    assert options.layered_sequential and options.resolved_precision == "float64"
    assert SimulationOptions(order="synchronous").resolved_precision == "float32"
    assert SimulationOptions(priority_layer=False).resolved_precision == "float32"


@pytest.mark.parametrize(
    "options, option, needle",
    [
        (SimulationOptions(order="parallel"), "order", "sequential, synchronous"),
        (SimulationOptions(precision="float16"), "precision", "float32, float64"),
        (SimulationOptions(engine="cuda"), "engine", "auto, native, jax"),
        (SimulationOptions(order="synchronous", precision="float64"), "precision",
         "needs the sequential order with the priority layer"),
        (SimulationOptions(priority_layer=False, precision="float64"), "precision",
         "needs the sequential order"),
        (SimulationOptions(engine="native", precision="float32"), "engine", "in float64"),
        (SimulationOptions(engine="native", order="synchronous"), "engine", "in float64"),
        (SimulationOptions(anti_stall="second_joint"), "anti_stall", "original's rule only"),
        (SimulationOptions(n_steps=0), "n_steps", "at least one update"),
    ],
)  # fmt: skip
def test_every_rule_is_checked_in_one_place(options, option, needle):
    with pytest.raises(OptionError, match=needle) as refused:
        options.checked()
    assert refused.value.option == option


def test_the_command_line_names_the_flag_of_a_refused_option(tmp_path, capsys):
    argv = ["simulate", "--swarm", "7", "--configs", "2", "--no-priority-layer",
            "--engine", "native", "-o", str(tmp_path / "x.h5"), "--quiet"]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("--engine native: runs the sequential order, priority layer, in float64")
    assert len(err.splitlines()) == 1 and not (tmp_path / "x.h5").exists()
