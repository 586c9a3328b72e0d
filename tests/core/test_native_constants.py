"""The constants that ``jaxknn/native/sequential.cc`` re-declares are the simulator's own
(``jaxknn.simulator.constants``): parsed from the source and compared, bit for bit."""

from __future__ import annotations

import math
import re

from jaxknn import kernels
from jaxknn.simulator import constants, visit

OWN = {"kPi", "BUFFER", "BOUND_SLACK"}  # the C++ code's own: pi, the speed buffer, a slack
DECLARED = re.compile(r"^constexpr (?:double|int) (\w+) = ([^;]+);", re.MULTILINE)


def _declared() -> dict[str, float]:
    """Every top-level ``constexpr`` of the source, evaluated as C++ does (left to right in
    double), in the order declared."""
    values: dict[str, float] = {"kPi": math.pi}
    for name, expression in DECLARED.findall(kernels.SEQUENTIAL_SOURCE.read_text()):
        if name != "kPi":
            values[name] = eval(expression, {"__builtins__": {}}, dict(values))  # noqa: S307
    return values


def test_every_constant_of_the_native_controller_is_the_simulators():
    declared = _declared()
    compared = {name: value for name, value in declared.items() if name not in OWN}
    assert len(compared) >= 25
    for name, value in compared.items():
        source = visit if name == "CHAIN_DEPTH_SEQ" else constants
        assert getattr(source, name) == value, name
    assert declared["BUFFER"] == constants.MEAN_WINDOW + 1


def test_the_parser_sees_a_changed_constant():
    text = kernels.SEQUENTIAL_SOURCE.read_text().replace(
        "constexpr double CSTE_FORCE = 6.2;", "constexpr double CSTE_FORCE = 6.25;"
    )
    assert dict(DECLARED.findall(text))["CSTE_FORCE"] == "6.25"
