"""Arguments checked on entry to an experiment, as scikit-learn's ``_validate_params``: a
:class:`ValueError` naming the parameter, the value and what was expected."""

from __future__ import annotations

import math
from typing import Any, get_args


class ExperimentError(ValueError):
    """An argument an experiment refuses, or a question it cannot answer on this data."""


def check_positive_int(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ExperimentError(f"{name}={value!r}: expected a positive integer")


def check_unit_interval(name: str, value: Any, open_: bool = False) -> None:
    inside = isinstance(value, (int, float)) and math.isfinite(value)
    inside = inside and ((0 < value < 1) if open_ else (0 <= value <= 1))
    if not inside:
        interval = "(0, 1)" if open_ else "[0, 1]"
        raise ExperimentError(f"{name}={value!r}: expected a number in {interval}")


def check_positive_finite(name: str, value: Any) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ExperimentError(f"{name}={value!r}: expected a finite number > 0")


def check_choice(name: str, value: Any, options: Any) -> None:
    """``options``: a tuple, or a ``Literal`` type whose arguments are the choices."""
    choices = get_args(options) or tuple(options)
    if value not in choices:
        raise ExperimentError(f"{name}={value!r}: expected one of {', '.join(map(repr, choices))}")


def check_same_layout(plan, centers, geometry: dict, whose: str) -> None:
    """Refuse a plan whose centres (to 1 µm) or geometry (to 1e-9 relative) differ from
    ``whose`` (a history's or a model's)."""
    import numpy as np

    same = plan.centers.shape == np.shape(centers) and np.allclose(
        plan.centers, centers, rtol=0, atol=1e-6
    )
    if not same:
        raise ExperimentError(f"the plan's layout differs from the {whose}")
    for name, value in geometry.items():
        if not math.isclose(getattr(plan, name), value, rel_tol=1e-9):
            raise ExperimentError(f"the plan's {name} differs from the {whose}")
