"""A dataset simulated, as ``jaxknn simulate`` makes one: the swarm (a plan file's own targets,
or random configurations of a lattice disc or of a CSV file's centres) checked on entry, the
file written by :func:`jaxknn.simulator.controller.simulate_to_file`, and what it holds."""

from __future__ import annotations

import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from jaxknn import limits
from jaxknn.experiments.checks import ExperimentError, check_memory
from jaxknn.io.dataset import read_swarm
from jaxknn.layout import GEOMETRIES, Geometry, hex_lattice, read_centers_csv
from jaxknn.progress import Tick
from jaxknn.simulator.controller import PartialFileMismatchError, SwarmInput, simulate_to_file
from jaxknn.simulator.options import DEFAULT_OPTIONS, OptionError, SimulationOptions


def swarm_centers(swarm: str, geometry: Geometry) -> np.ndarray:
    """The centres of ``swarm``: a robot count (a lattice disc of ``geometry``'s pitch; 116 and
    487 are the MOONS layouts) or a CSV file of centres."""
    if swarm.isdigit():
        count = int(swarm)
        if count < 1:
            raise ExperimentError("swarm", swarm, "need at least one robot")
        check_memory("the layout", limits.simulation_bytes(1, count), {"swarm": swarm})
        return hex_lattice(count, geometry.pitch_mm)
    try:
        return read_centers_csv(swarm)
    except ValueError as error:
        raise ExperimentError(str(error)) from None


def random_input(swarm: str, geometry: str, n_configs: int, seed: int) -> SwarmInput:
    """``n_configs`` random configurations of ``seed`` for the centres of ``swarm`` (see
    :func:`swarm_centers`) and a geometry of :data:`jaxknn.layout.GEOMETRIES`."""
    shape = GEOMETRIES[geometry]
    centers = swarm_centers(swarm, shape)
    return SwarmInput(
        centers,
        shape.alpha_arm_mm,
        shape.beta_arm_mm,
        shape.pitch_mm,
        n_configs=n_configs,
        seed=seed,
    )


def plan_input(path: str | Path) -> SwarmInput:
    """The plan file ``path``'s own targets, parity, priority and assignment."""
    plan = read_swarm(path)
    return SwarmInput(
        plan.centers,
        plan.alpha_arm_mm,
        plan.beta_arm_mm,
        plan.pitch_mm,
        targets=plan.targets,
        parity=plan.parity,
        priority=plan.priority,
        assigned=plan.assigned,
    )


class Simulated(NamedTuple):
    """A simulated file: its path, its sizes, the convergence rate of its assigned robots and
    the seconds the simulation took."""

    output: Path
    configurations: int
    robots: int
    convergence_rate: float
    seconds: float

    def as_json(self) -> dict:
        return {**self._asdict(), "output": str(self.output)}


def simulate_dataset(
    output: str | Path,
    swarm: SwarmInput,
    *,
    options: SimulationOptions = DEFAULT_OPTIONS,
    chunk: int = 256,
    command: str | None = None,
    on_chunk: Tick | None = None,
) -> Simulated:
    """Simulate ``swarm`` into ``output`` (resuming its ``.partial``), as ``simulate_to_file``
    does with these options; refused options and a partial file of other arguments are an
    :class:`ExperimentError`."""
    started = time.perf_counter()
    try:  # simulate_to_file checks the options before it writes anything
        simulate_to_file(output, swarm, options, chunk=chunk, command=command, on_chunk=on_chunk)
    except OptionError as error:
        raise ExperimentError(error.option, error.value, error.problem) from None
    except PartialFileMismatchError as error:
        raise ExperimentError(str(error)) from None
    seconds = time.perf_counter() - started
    written = read_swarm(output, require_labels=True)
    rate = float(written.converged[written.assigned].mean())
    return Simulated(Path(output), written.n_configs, written.n_robots, rate, seconds)
