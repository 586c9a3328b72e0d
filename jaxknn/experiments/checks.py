"""Arguments checked on entry to an experiment, as scikit-learn's ``_validate_params``: an
:class:`ExperimentError` naming the parameter, the value and the problem.

The error keeps the three apart, so that the command line can name its own flag for the
parameter (``--test-size 80: leaves no training set ...``) where the API says
``test_size=80: leaves no training set ...``; the checks live here and in the experiments only.
"""

from __future__ import annotations

import math
import numbers
import warnings
from collections.abc import Callable
from typing import Any, get_args

from jaxknn import limits


def _short(value: Any) -> str:
    text = repr(value.tolist() if hasattr(value, "tolist") else value)
    return text if len(text) <= 60 else text[:57] + "..."


class ExperimentError(ValueError):
    """An argument an experiment refuses, or a question it cannot answer on this data.

    ``parameter``: the parameter's name (``test_size``, ``grid.q``, ``protocol.holdout``), a
    dict {name: value} of several, or None where no single argument is at fault; ``value``: its
    value (None: not worth repeating); ``problem``: what is wrong, after the names. A single
    text, ``ExperimentError("message")``, is a problem naming no parameter."""

    def __init__(self, parameter: str | dict | None, value: Any = None, problem: str = ""):
        if isinstance(parameter, str) and value is None and not problem:
            parameter, problem = None, parameter
        if isinstance(parameter, dict):
            self.parameters = dict(parameter)
        else:
            self.parameters = {} if parameter is None else {parameter: value}
        self.problem = problem
        super().__init__(self.render(lambda n, v: n if v is None else f"{n}={_short(v)}", ", "))

    def render(self, name: Callable[[str, Any], str], separator: str = " ") -> str:
        """The message with each parameter written ``name(parameter, value)``."""
        named = separator.join(name(key, value) for key, value in self.parameters.items())
        return f"{named}: {self.problem}" if named else self.problem


class GridTooLarge(ValueError):
    """A sweep grid whose histogram would not fit 32-bit segment indices."""


def check_positive_int(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ExperimentError(name, value, "expected a positive integer")


def check_unit_interval(name: str, value: Any, open_: bool = False) -> None:
    inside = isinstance(value, (int, float)) and math.isfinite(value)
    inside = inside and ((0 < value < 1) if open_ else (0 <= value <= 1))
    if not inside:
        raise ExperimentError(
            name, value, f"expected a number in {'(0, 1)' if open_ else '[0, 1]'}"
        )


def check_positive_finite(name: str, value: Any) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ExperimentError(name, value, "expected a finite number > 0")


def check_choice(name: str, value: Any, options: Any) -> None:
    """``options``: a tuple, or a ``Literal`` type whose arguments are the choices."""
    choices = get_args(options) or tuple(options)
    if value not in choices:
        raise ExperimentError(name, value, f"expected one of {', '.join(map(repr, choices))}")


def check_k(k: int, n_train: int, what: str, name: str = "k") -> None:
    """k in 1 .. the training rows (``what`` says what they are, e.g. ``70 configurations
    after the test set``)."""
    check_positive_int(name, k)
    if k > n_train:
        raise ExperimentError(name, k, f"larger than the training set ({what})")


def check_memory(what: str, estimate: float, parameters: dict) -> None:
    """Refuse work whose memory estimate (:mod:`jaxknn.limits`) exceeds the limit, naming the
    ``parameters`` {name: value} that drive it."""
    try:
        limits.check(what, estimate)
    except limits.ResourceError as error:
        raise ExperimentError(parameters, None, str(error)) from None


def check_same_layout(plan, centers, geometry: dict, whose: str) -> None:
    """Refuse a plan whose centres (to 1 µm) or geometry (to 1e-9 relative) differ from
    ``whose`` (a history's or a model's)."""
    import numpy as np

    same = plan.centers.shape == np.shape(centers) and np.allclose(
        plan.centers, centers, rtol=0, atol=1e-6
    )
    if not same:
        raise ExperimentError("plan", None, f"the plan's layout differs from the {whose}")
    for name, value in geometry.items():
        if not math.isclose(getattr(plan, name), value, rel_tol=1e-9):
            raise ExperimentError("plan", None, f"the plan's {name} differs from the {whose}")


PITCH_MARGIN = 0.03  # relative pitch drift a model tolerates (bench/pitch_drift.py, RESULTS.md)


def check_same_geometry(plan, geometry: dict, whose: str, what: str = "plan") -> None:
    """Refuse a plan whose arm lengths differ from ``whose`` beyond rounding (1e-6 relative);
    warn (``UserWarning``) where its pitch is more than :data:`PITCH_MARGIN` apart. The
    layout itself may differ: a model's features are local. ``what``: the parameter that
    names ``plan``."""
    for name in ("alpha_arm_mm", "beta_arm_mm"):
        if not math.isclose(getattr(plan, name), geometry[name], rel_tol=1e-6):
            raise ExperimentError(what, None, f"its {name} differs from the {whose}")
    drift = plan.pitch_mm / geometry["pitch_mm"] - 1.0
    if abs(drift) > PITCH_MARGIN:
        warnings.warn(f"{what}: its pitch_mm ({plan.pitch_mm:g}) is {drift:+.1%} from the "
                      f"{whose} ({geometry['pitch_mm']:g}): beyond {PITCH_MARGIN:.0%}, its "
                      "predictions are less accurate", stacklevel=2)  # fmt: skip
