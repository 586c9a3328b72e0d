"""How the controller runs: one typed :class:`SimulationOptions`, checked once.

``simulate_batch``, ``simulate_to_file`` and ``jaxknn simulate`` take the same object, and
:meth:`SimulationOptions.checked` holds every rule about the combination (scikit-learn's
``_parameter_constraints`` in spirit): the choices, the float64 precision that only the
sequential order with the priority layer has, and the native engine that only runs that
controller. A refusal is a :class:`OptionError` naming the option and its value, so that the
command line can name its flag.
"""

from __future__ import annotations

from typing import NamedTuple

from jaxknn.simulator.constants import (
    N_STEPS,
    AntiStall,
    Order,
    Precision,
    check_anti_stall,
    check_order,
    check_precision,
    default_precision,
)
from jaxknn.simulator.engines import Engine, check_engine, native_runs


class OptionError(ValueError):
    """A simulation option refused: its ``option`` name, its ``value`` and the ``problem``."""

    def __init__(self, option: str, value, problem: str):
        self.option, self.value, self.problem = option, value, problem
        super().__init__(f"{option}={value!r}: {problem}")


class SimulationOptions(NamedTuple):
    """The controller's options.

    ``priority_layer``: the original's priority layer (on); ``order``: ``sequential`` (robot by
    robot, as the original) or ``synchronous``; ``precision``: ``float64`` (the sequential order
    with the layer only), ``float32``, or None for float64 where it runs and float32 elsewhere
    (and inside a user's ``jit``); ``engine``: ``auto``, ``native`` or ``jax``
    (:mod:`jaxknn.simulator.engines`); ``n_steps`` updates; ``symmetric_dead_band`` and
    ``anti_stall``: variants of two rules (:mod:`jaxknn.simulator.rules`).
    """

    priority_layer: bool = True
    order: Order = "sequential"
    precision: Precision | None = None
    engine: Engine = "auto"
    n_steps: int = N_STEPS
    symmetric_dead_band: bool = False
    anti_stall: AntiStall = "original"

    @property
    def layered_sequential(self) -> bool:
        """Whether this is the original's controller: the sequential order with the layer."""
        return self.order == "sequential" and bool(self.priority_layer)

    def checked(self) -> SimulationOptions:
        """The same options, refused (:class:`OptionError`) where no engine runs them."""
        for option, check in (("order", check_order), ("anti_stall", check_anti_stall),
                              ("engine", check_engine)):  # fmt: skip
            try:
                check(getattr(self, option))
            except ValueError as error:
                raise OptionError(option, getattr(self, option), str(error)) from None
        if self.precision is not None:
            try:
                check_precision(self.precision)
            except ValueError as error:
                raise OptionError("precision", self.precision, str(error)) from None
        if self.precision == "float64" and not self.layered_sequential:
            raise OptionError("precision", "float64",
                              "needs the sequential order with the priority layer")  # fmt: skip
        if self.anti_stall != "original" and self.layered_sequential:
            raise OptionError("anti_stall", self.anti_stall,
                              "the sequential order runs the original's rule only")  # fmt: skip
        if self.engine == "native" and not native_runs(
            self.order, self.resolved_precision, self.priority_layer
        ):
            raise OptionError("engine", "native",
                              "runs the sequential order, priority layer, in float64")  # fmt: skip
        if int(self.n_steps) < 1:
            raise OptionError("n_steps", self.n_steps, "needs at least one update")
        return self

    @property
    def resolved_precision(self) -> Precision:
        """The precision that runs on concrete arrays: the given one, else the default."""
        if self.precision is not None:
            return self.precision
        return default_precision(self.order, self.priority_layer)


DEFAULT_OPTIONS = SimulationOptions()
