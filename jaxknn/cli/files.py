"""The commands that make files other than results: ``simulate`` (a dataset, see
:mod:`jaxknn.experiments.simulation`) and ``show`` (a focal-plane figure of one configuration)."""

from __future__ import annotations

from jaxknn import limits
from jaxknn.cli.commands import Output, dataset_arg, labelled
from jaxknn.cli.parser import UsageError
from jaxknn.experiments.simulation import SwarmInput, plan_input, random_input, simulate_dataset
from jaxknn.io.dataset import read_final_angles
from jaxknn.report.figures import image_format, save_as, show_figure
from jaxknn.report.tables import print_simulated, progress


def _swarm(args) -> SwarmInput:
    """``--plan``, or ``--swarm`` with ``--configs``."""
    if args.plan is not None:
        if args.swarm is not None or args.configs is not None:
            raise UsageError("--plan simulates the plan's own targets: drop --swarm / --configs")
        return plan_input(args.plan)
    if args.configs is None or args.swarm is None:
        raise UsageError("give --swarm and --configs (or --plan PLAN.h5)")
    return random_input(args.swarm, args.geometry, args.configs, args.seed)


def cmd_simulate(args) -> Output:
    layered_sequential = args.order == "sequential" and not args.no_priority_layer
    if args.precision == "float64" and not layered_sequential:
        raise UsageError("--precision float64 needs the sequential order with the priority layer")
    if args.engine == "native" and not (layered_sequential and args.precision != "float32"):
        raise UsageError("--engine native runs the sequential order, priority layer, in float64")
    swarm = _swarm(args)
    robots = len(swarm.centers)
    estimate = limits.simulation_bytes(min(args.chunk, swarm.count), robots)
    limits.check(f"--chunk {args.chunk} of {robots} robots: the simulation", estimate)
    command = "jaxknn " + " ".join(args.argv_text)
    try:
        with progress("simulating", swarm.count, args.quiet) as tick:
            done = simulate_dataset(
                args.output,
                swarm,
                chunk=args.chunk,
                command=command,
                priority_layer=not args.no_priority_layer,
                order=args.order,
                precision=args.precision,
                engine=args.engine,
                on_chunk=tick,
            )
    except KeyboardInterrupt:
        partial = f"{args.output}.partial"
        raise UsageError(
            f"interrupted; {partial} keeps the finished chunks: rerun the same command to resume"
        ) from None
    payload = done.as_json()
    print_simulated(payload, args.quiet)
    plan = {} if args.plan is None else {"plan": args.plan}
    return Output(payload, {**plan, "output": done.output})


def cmd_show(args) -> Output:
    try:
        kind = image_format(args.output)
    except ValueError as error:
        raise UsageError(f"{args.output}: -o: {error}") from None
    path, swarm = labelled(dataset_arg(args))
    i = args.config
    if not 0 <= i < swarm.n_configs:
        raise UsageError(f"--config {i}: the file has configurations 0..{swarm.n_configs - 1}")
    final_angles = read_final_angles(path, swarm, i)
    save_as(show_figure(swarm, i, final_angles, path.name), args.output, args.dpi, kind)
    return Output({"output": str(args.output), "config": i}, {"data": path})
