"""Range parsing and the sweep's grid: ``a:b[:step]`` texts, the (k, alpha, beta, q) grid and
its checks."""

from __future__ import annotations

from decimal import Decimal, InvalidOperation
from typing import NamedTuple

import numpy as np

from jaxknn.experiments.checks import (
    ExperimentError,
)


def parse_range(text: str, integer: bool = False) -> list:
    """``a``, ``a:b`` (step 1) or ``a:b:step``, b included; decimal strings parsed exactly."""
    parts = text.split(":")
    try:
        numbers = [Decimal(part) for part in parts]
    except InvalidOperation:
        raise ValueError(f"not a number or range a:b[:step]: {text!r}") from None
    if len(numbers) > 3 or not all(n.is_finite() for n in numbers):
        raise ValueError(f"expected a, a:b or a:b:step with finite numbers, got {text!r}")
    start = numbers[0]
    stop = numbers[1] if len(numbers) > 1 else start
    step = numbers[2] if len(numbers) > 2 else Decimal(1)
    if step <= 0:
        raise ValueError(f"the step of {text!r} must be > 0")
    if stop < start:
        raise ValueError(f"the range {text!r} is empty (end before start)")
    try:
        span = (stop - start) / step
    except ArithmeticError:  # beyond Decimal's exponent range: far too many values
        span = Decimal("Infinity")
    if not span < 100_000:
        raise ValueError(f"the range {text!r} has more than 100000 values")
    count = int(span) + 1
    if count > 100_000:
        raise ValueError(f"the range {text!r} has {count} values; at most 100000")
    values = [start + i * step for i in range(count)]
    if integer:
        if not all(v == v.to_integral_value() for v in values):
            raise ValueError(f"expected integers, got {text!r}")
        return [int(v) for v in values]
    return [float(v) for v in values]


class Grid(NamedTuple):
    """The swept values; with ``paired`` alpha and beta run together (alpha = beta)."""

    k: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    q: np.ndarray
    paired: bool = False

    @property
    def shape(self) -> tuple[int, ...]:
        if self.paired:
            return (len(self.k), len(self.alpha), len(self.q))
        return (len(self.k), len(self.alpha), len(self.beta), len(self.q))

    @property
    def axes(self) -> tuple[str, ...]:
        return ("k", "alpha_beta", "q") if self.paired else ("k", "alpha", "beta", "q")


def check_grid(grid: Grid, n_train: int) -> None:
    """Every k in 1 .. the training rows, correctors finite and > 0, q in [0, 1]."""
    k = np.asarray(grid.k)
    if k.size == 0 or k.min() < 1:
        raise ExperimentError("grid.k", k, "every k must be >= 1")
    for name in ("alpha", "beta"):
        values = np.asarray(getattr(grid, name), float)
        if values.size == 0 or not np.all(np.isfinite(values) & (values > 0)):
            raise ExperimentError(f"grid.{name}", values, "every value must be a finite number > 0")
    q = np.asarray(grid.q, float)
    if q.size == 0 or not np.all((q >= 0) & (q <= 1)):
        raise ExperimentError("grid.q", q, "every value must lie in [0, 1]")
    if k.max() > n_train:
        raise ExperimentError(
            "grid.k",
            k,
            f"k = {k.max()} is larger than the training set "
            f"({n_train} configurations after the test set)",
        )


def grid_from_ranges(k: str, alpha: str, beta: str | None, q: str, paired: bool = False) -> Grid:
    """A grid from ranges ``a:b[:step]`` (:func:`parse_range`); ``paired`` sweeps beta = alpha
    (``beta`` None). A range that does not parse is refused naming its axis."""

    def axis(name: str, text: str, integer: bool = False) -> np.ndarray:
        try:
            return np.array(parse_range(text, integer=integer))
        except ValueError as error:
            raise ExperimentError(f"grid.{name}", text, str(error)) from None

    if paired and beta is not None:
        raise ExperimentError("grid.beta", beta, "a paired grid sweeps beta with alpha")
    alphas = axis("alpha", alpha)
    betas = alphas if paired else axis("beta", beta or "1")
    return Grid(axis("k", k, integer=True), alphas, betas, axis("q", q), paired=paired)
