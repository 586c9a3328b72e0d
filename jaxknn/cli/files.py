"""The commands that make files other than results: ``simulate`` (a dataset) and ``show`` (a
focal-plane figure of one configuration)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from jaxknn import limits
from jaxknn.cli.commands import Output, dataset_arg, labelled
from jaxknn.cli.parser import UsageError
from jaxknn.io.dataset import read_meta, read_swarm
from jaxknn.layout import GEOMETRIES, hex_lattice, read_centers_csv
from jaxknn.report.figures import image_format, save_as, show_figure
from jaxknn.report.tables import print_written, progress
from jaxknn.simulator.controller import PartialFileMismatchError, simulate_to_file


def _swarm_centers(spec: str, geometry) -> np.ndarray:
    """``--swarm``: 116, 487, any robot count (a lattice disc), or a CSV file of centres."""
    if spec.isdigit():
        count = int(spec)
        if count < 1:
            raise UsageError(f"--swarm {spec}: need at least one robot")
        limits.check(f"--swarm {spec}: the layout", limits.simulation_bytes(1, count))
        return hex_lattice(count, geometry.pitch_mm)
    try:
        return read_centers_csv(spec)
    except ValueError as error:
        raise UsageError(str(error)) from None


def _simulation_inputs(args) -> tuple[dict, dict]:
    """(the keyword arguments of ``simulate_to_file`` for the swarm, the datasets read)."""
    if args.plan is not None:
        if args.swarm is not None or args.configs is not None:
            raise UsageError("--plan simulates the plan's own targets: drop --swarm / --configs")
        plan = read_swarm(args.plan)
        arguments = dict(centers=plan.centers, l1=plan.alpha_arm_mm, l2=plan.beta_arm_mm,
                         pitch=plan.pitch_mm, targets=plan.targets, parity=plan.parity,
                         priority=plan.priority, assigned=plan.assigned)  # fmt: skip
        return arguments, {"plan": args.plan}
    if args.configs is None or args.swarm is None:
        raise UsageError("give --swarm and --configs (or --plan PLAN.h5)")
    geometry = GEOMETRIES[args.geometry]
    centers = _swarm_centers(args.swarm, geometry)
    return dict(centers=centers, l1=geometry.alpha_arm_mm, l2=geometry.beta_arm_mm,
                pitch=geometry.pitch_mm, n_configs=args.configs, seed=args.seed), {}  # fmt: skip


def cmd_simulate(args) -> Output:
    output = Path(args.output)
    layered_sequential = args.order == "sequential" and not args.no_priority_layer
    if args.precision == "float64" and not layered_sequential:
        raise UsageError("--precision float64 needs the sequential order with the priority layer")
    if args.engine == "native" and not (layered_sequential and args.precision != "float32"):
        raise UsageError("--engine native runs the sequential order, priority layer, in float64")
    common = dict(priority_layer=not args.no_priority_layer, chunk=args.chunk,
                  command="jaxknn " + " ".join(args.argv_text), order=args.order,
                  precision=args.precision, engine=args.engine)  # fmt: skip
    arguments, datasets = _simulation_inputs(args)
    centers = arguments["centers"]
    n_configs = len(arguments["targets"]) if "targets" in arguments else arguments["n_configs"]
    limits.check(f"--chunk {args.chunk} of {len(centers)} robots: the simulation",
                 limits.simulation_bytes(min(args.chunk, n_configs), len(centers)))  # fmt: skip
    started = time.perf_counter()
    try:
        with progress("simulating", n_configs, args.quiet) as tick:
            simulate_to_file(output, **arguments, **common, on_chunk=tick)
    except PartialFileMismatchError as error:
        raise UsageError(str(error)) from None
    except KeyboardInterrupt:
        raise UsageError(f"interrupted; {output}.partial keeps the finished chunks: rerun the "
                         "same command to resume") from None  # fmt: skip
    seconds = time.perf_counter() - started
    swarm = read_swarm(output, require_labels=True)
    rate = float(swarm.converged[swarm.assigned].mean())
    payload = {"output": str(output), "configurations": swarm.n_configs,
               "robots": swarm.n_robots, "convergence_rate": rate, "seconds": seconds}  # fmt: skip
    print_written(payload, args.quiet, after=f" ({seconds:.1f} s); convergence rate "
                  f"{100 * rate:.2f} %")  # fmt: skip
    return Output(payload, {**datasets, "output": output})


def cmd_show(args) -> Output:
    output = Path(args.output)
    try:
        kind = image_format(output)
    except ValueError as error:
        raise UsageError(f"{output}: -o: {error}") from None
    path, swarm = labelled(dataset_arg(args))
    i = args.config
    if not 0 <= i < swarm.n_configs:
        raise UsageError(f"--config {i}: the file has configurations 0..{swarm.n_configs - 1}")
    shape = (swarm.n_configs, swarm.n_robots, 2)
    final_angles = read_meta(path, "meta/final_angles", shape, rows=i)
    if final_angles is None:
        raise UsageError(f"{path}: /meta/final_angles: missing, or not numbers of shape {shape} "
                         "(the file was not simulated by jaxknn)")  # fmt: skip
    if not np.all(np.isfinite(final_angles)):
        raise UsageError(f"{path}: /meta/final_angles: non-finite angles in configuration {i}")
    save_as(show_figure(swarm, i, final_angles, path.name), output, args.dpi, kind)
    return Output({"output": str(output), "config": i}, {"data": path})
