"""The command handlers: each reads its inputs, runs an experiment of :mod:`jaxknn.experiments`
(which checks its own arguments, see :func:`jaxknn.report.messages.flag_namer`), renders it
(:mod:`jaxknn.report`) and returns its JSON payload with the datasets it read (for the
provenance block). Imported once a command is parsed (``--help`` imports no JAX); what only one
command needs is imported by that command (``predict`` stays quick)."""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from jaxknn import limits
from jaxknn.cli.parser import SHIPPED, UsageError
from jaxknn.experiments.cv import monte_carlo_splits
from jaxknn.experiments.knn import SearchOptions, history_prediction, prepare
from jaxknn.experiments.summary import describe_dataset, plan_summary
from jaxknn.io import history_cache
from jaxknn.io.dataset import default_dataset_path, merge_swarms, read_swarm, write_swarm
from jaxknn.layout import neighbour_counts
from jaxknn.predict import Setting
from jaxknn.progress import Progress
from jaxknn.report import tables

MAX_JSON_POINTS = 200_000


class Output(NamedTuple):
    """What a command hands back: its JSON payload and the datasets it read, by role."""

    payload: dict
    datasets: dict


def _shown(args) -> tables.Reporter:
    """The command's terminal output: nothing but errors with ``--quiet``."""
    return tables.Reporter(args.quiet)


def dataset_arg(args) -> Path:
    return Path(args.data) if args.data is not None else default_dataset_path()


def labelled(path: Path, cached: bool = False):
    """(path, labelled swarm); ``cached``: targets and labels only, through
    :mod:`jaxknn.io.history_cache` (a large history read before is not decompressed again)."""
    if cached:
        return path, history_cache.to_swarm(history_cache.read_history(path))
    return path, read_swarm(path, require_labels=True)


def _dtype(args):
    return jnp.float64 if args.float64 else jnp.float32


def _search(args):
    """(SearchOptions, prepare) of the search flags: the distance, chunk, precision, radius."""
    options = SearchOptions(localised=not args.global_distance, chunk=args.chunk)
    return options, lambda swarm: prepare(swarm, args.radius_factor, _dtype(args))


def _setting(args) -> Setting:
    return Setting(args.k, args.alpha, args.beta, args.q)


def baseline_level(args) -> str:
    """``--baselines`` (default ``cheap``); the older ``--no-baselines`` meant ``cheap``."""
    return "cheap" if args.no_baselines else args.baselines


def cmd_info(args) -> Output:
    if args.model is not None:
        return _model_info(args)
    path = dataset_arg(args)
    payload = describe_dataset(path, args.radius_factor)
    _shown(args).show(tables.print_info, path, payload)
    return Output({"dataset": payload}, {"data": path})


def _model_path(given) -> Path:
    """``--model``'s file; the shipped model where none was given (None, or ``SHIPPED``)."""
    from jaxknn.learned.model_file import shipped_model_path

    return shipped_model_path() if given is None or given is SHIPPED else Path(given)


def _model_info(args) -> Output:
    from jaxknn.experiments.training import describe_model

    if args.data is not None:
        raise UsageError("--model describes a model file: drop the dataset")
    path = _model_path(args.model)
    payload = describe_model(path)
    _shown(args).show(tables.print_model_info, payload)
    return Output({"model": payload}, {"model": path})


def cmd_evaluate(args) -> Output:
    from jaxknn.experiments.evaluate import evaluate
    from jaxknn.report import plots

    knn_only = args.predictor == "knn" and args.plots is None  # targets and labels suffice
    path, swarm = labelled(dataset_arg(args), cached=knn_only)
    options, prepare_swarm = _search(args)
    prepared = prepare_swarm(swarm)
    splits = monte_carlo_splits(args.seed, swarm.n_configs, args.iterations, args.test_size)
    names = ("cross-validation", "baseline: global distance")
    bars = _shown(args).progress_bars(args.iterations * args.test_size, *names)
    with bars as (tick, baseline):
        found = evaluate(prepared, _setting(args), splits, options=options,
                         baselines=baseline_level(args),
                         progress=Progress(tick, baseline))  # fmt: skip
    payload = {**found.as_json(), "robots": swarm.n_robots, "configurations": swarm.n_configs,
               "seconds": found.knn.seconds}  # fmt: skip
    if args.plots is not None:
        written = plots.write_evaluation_plots(args.plots, swarm, found.knn.cv, payload)
        payload["plots"] = [str(p) for p in written]
    if args.predictor == "learned":
        from jaxknn.experiments import training

        nb, bar = prepared.neighbourhoods, _bar(args)
        found = training.evaluate_learned(swarm, splits, nb.neighbour_count, args.seed,
                                         args.epochs, bar)  # fmt: skip
        payload["learned"] = found
        if args.plots is not None:
            payload["plots"].append(str(plots.calibration_plot(args.plots, payload)))
    _shown(args).show(tables.print_evaluation, path, swarm, payload)
    return Output(payload, {"data": path})


def cmd_predict(args) -> Output:
    plan_path = Path(args.plan)
    plan = read_swarm(plan_path)
    learned = args.history is None
    if learned:
        from jaxknn.experiments.training import model_prediction

        model = _model_path(args.model)
        (prediction, setting), source = model_prediction(model, plan), {"model": model}
    else:
        setting, source = _setting(args), {"history": Path(args.history)}
        with _shown(args).progress("prediction", plan.n_configs) as tick:
            prediction = history_prediction(Path(args.history), plan, setting, _search(args)[0],
                                            args.radius_factor, _dtype(args), tick)  # fmt: skip
        setting = setting._asdict()
    counts = None if plan.is_plan else neighbour_counts(plan.centers, plan.pitch_mm,
                                                        args.radius_factor)  # fmt: skip
    summary = plan_summary(plan, prediction, counts, args.min_priority, args.min_rate)
    payload = {"setting": setting, **summary}
    if args.plot is not None:
        label = " (learned model)" if learned else f", k={args.k}"
        from jaxknn.report.plots import plot_prediction

        plot_prediction(args.plot, plan, plan_path, prediction.gamma, label)
    _shown(args).show(tables.print_prediction, plan_path, payload, args.min_rate)
    return Output(payload, {**source, "plan": plan_path})


def cmd_sweep(args) -> Output:
    from jaxknn.experiments.sweep import SweepDetail, grid_from_ranges, run_sweep
    from jaxknn.io.sweep_file import write_sweep
    from jaxknn.report import plots

    if args.alpha_equals_beta and args.beta is not None:
        raise UsageError("--alpha-equals-beta sweeps beta with alpha: drop --beta")
    grid = grid_from_ranges(args.k, args.alpha, args.beta, args.q, args.alpha_equals_beta)
    points = int(np.prod(grid.shape))
    if args.json is not None and points > MAX_JSON_POINTS:
        raise UsageError(f"--json: the grid has {points} points; JSON records are written "
                         f"for at most {MAX_JSON_POINTS} (use --out FILE.h5 for larger "
                         "grids)")  # fmt: skip
    path, swarm = labelled(dataset_arg(args), cached=True)  # the k-NN's arrays only
    options, prepare_swarm = _search(args)
    splits = monte_carlo_splits(args.seed, swarm.n_configs, args.iterations, args.test_size)
    detail = SweepDetail(records=args.json is not None,
                         spread=args.json is not None or args.out is not None)  # fmt: skip
    names = ("sweep", "baseline: global distance")
    bars = _shown(args).progress_bars(args.iterations * args.test_size, *names)
    with bars as (tick, baseline):
        result = run_sweep(prepare_swarm(swarm), grid, splits, tpr_floor=args.tpr_floor,
                           detail=detail, options=options, baselines=baseline_level(args),
                           progress=Progress(tick, baseline))  # fmt: skip
    if args.out is not None:
        write_sweep(args.out, result.summary)
    written = [] if args.plots is None else plots.write_sweep_plots(args.plots, result, grid)
    payload = tables.sweep_payload(result, points, args.iterations, args.test_size,
                                   [str(p) for p in written])  # fmt: skip
    _shown(args).show(tables.print_sweep, path, payload, args.tpr_floor)
    return Output(payload, {"data": path})


def cmd_tune(args) -> Output:
    from jaxknn.experiments.tuning import TuningProtocol, heldout_tuning
    from jaxknn.tune import TuneConfig

    path, swarm = labelled(dataset_arg(args), cached=True)  # the k-NN's arrays only
    options, prepare_swarm = _search(args)
    config = TuneConfig(args.params, args.objective, args.tpr_floor, args.steps, args.learning_rate)
    protocol = TuningProtocol(args.holdout, args.iterations, args.test_size, args.seed)
    names = ("search", "grid on the tuning splits")
    bars = _shown(args).progress_bars(args.iterations * args.test_size, *names)
    with bars as (search, grid):
        result = heldout_tuning(swarm, args.k, config, protocol, prepare=prepare_swarm,
                                options=options, progress=Progress(search, grid))  # fmt: skip
    payload = result.as_json()
    _shown(args).show(tables.print_tune, path, payload)
    return Output(payload, {"data": path})


def cmd_merge(args) -> Output:
    paths = [Path(p) for p in args.inputs]
    merged = merge_swarms([read_swarm(p) for p in paths], [str(p) for p in paths])
    write_swarm(args.output, merged)
    payload = {"output": str(args.output), "configurations": merged.n_configs,
               "robots": merged.n_robots}  # fmt: skip
    _shown(args).show(tables.print_written, payload, before=f"merged {len(paths)} files, ")
    return Output(payload, {f"input_{i}": p for i, p in enumerate(paths)})


def _bar(args):
    """A progress bar over one fit's checks of the learned predictor, by the fit's name."""
    return lambda name: _shown(args).progress(name, 1, unit="checks")


def cmd_train(args) -> Output:
    from jaxknn.experiments import training
    from jaxknn.learned import TrainConfig

    paths = [Path(p) for p in args.data] or [default_dataset_path()]
    swarms = [labelled(path)[1] for path in paths]
    config = TrainConfig(epochs=args.epochs, max_steps=args.max_steps, rounds=args.rounds)
    done = training.train_model(args.output, paths, swarms, args.seed, config, _bar(args))
    payload = tables.training_payload(args.output, done.trained, done.seconds)
    _shown(args).show(tables.print_training, args.output, done.trained.record, payload)
    read = {"data": paths[0]} if len(paths) == 1 else {f"data_{i}": p for i, p in enumerate(paths)}
    return Output(payload, read)


def _swarm(args):
    """What ``simulate`` runs: ``--plan``, or ``--swarm`` with ``--configs``."""
    from jaxknn.experiments.simulation import plan_input, random_input

    if args.plan is not None:
        if args.swarm is not None or args.configs is not None:
            raise UsageError("--plan simulates the plan's own targets: drop --swarm / --configs")
        return plan_input(args.plan)
    if args.configs is None or args.swarm is None:
        raise UsageError("give --swarm and --configs (or --plan PLAN.h5)")
    return random_input(args.swarm, args.geometry, args.configs, args.seed)


def cmd_simulate(args) -> Output:
    """A dataset (see :mod:`jaxknn.experiments.simulation`)."""
    from jaxknn.experiments.simulation import simulate_dataset
    from jaxknn.simulator.options import SimulationOptions

    options = SimulationOptions(priority_layer=not args.no_priority_layer, order=args.order,
                                precision=args.precision, engine=args.engine)  # fmt: skip
    swarm = _swarm(args)
    robots = len(swarm.centers)
    estimate = limits.simulation_bytes(min(args.chunk, swarm.count), robots)
    limits.check(f"--chunk {args.chunk} of {robots} robots: the simulation", estimate)
    command = "jaxknn " + " ".join(args.argv_text)
    try:
        with _shown(args).progress("simulating", swarm.count) as tick:
            done = simulate_dataset(args.output, swarm, options=options, chunk=args.chunk,
                                    command=command, on_chunk=tick)  # fmt: skip
    except KeyboardInterrupt:
        raise UsageError(f"interrupted; {args.output}.partial keeps the finished chunks: rerun "
                         "the same command to resume") from None  # fmt: skip
    payload = done.as_json()
    _shown(args).show(tables.print_simulated, payload)
    plan = {} if args.plan is None else {"plan": args.plan}
    return Output(payload, {**plan, "output": done.output})


def cmd_show(args) -> Output:
    """A focal-plane figure of one configuration."""
    from jaxknn.io.dataset import read_final_angles
    from jaxknn.report.figures import image_format, save_as, show_figure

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


def cmd_replan(args) -> Output:
    """A re-planned plan (see :mod:`jaxknn.replan`)."""
    import time

    from jaxknn.replan import ReplanOptions, replan
    from jaxknn.report import replan as report

    started = time.perf_counter()
    options = ReplanOptions(budget_s=args.budget, moves=args.moves, allow_park=args.allow_park,
                            robust_mm=args.robust, draws=args.draws, seed=args.seed,
                            ranker=args.ranker)  # fmt: skip
    plan_path = Path(args.plan)
    plan = read_swarm(plan_path)
    model = None if args.model is None else _replan_model(args.model, plan)
    with _shown(args).progress("re-planning", plan.n_configs) as tick:
        tick(0, plan.n_configs)
        result = replan(plan, options, model=model,
                        on_config=lambda c, _: tick(c + 1, plan.n_configs))  # fmt: skip
    write_swarm(args.output, result.plan, _provenance(plan_path, args, result))
    payload = report.replan_payload(result, plan_path, args.output, time.perf_counter() - started)
    if args.plots is not None:
        written = report.replan_figures(args.plots, plan, result.plan, result)
        payload["plots"] = [str(p) for p in written]
    _shown(args).show(report.print_replan, payload)
    model_file = {} if args.model is None else {"model": args.model}
    return Output(payload, {"plan": plan_path, **model_file})


def _replan_model(path: Path, plan):
    """The trained model of ``path``, refused for a plan of another geometry."""
    from jaxknn.experiments.checks import check_same_geometry
    from jaxknn.learned.model_file import read_model

    found = read_model(path)
    check_same_geometry(plan, found.geometry, f"model's ({path})")
    return found.trained


def _provenance(plan_path: Path, args, result) -> dict:
    """The root attributes that say where a re-planned plan comes from."""
    import json

    from jaxknn import __version__
    from jaxknn.io.dataset import file_sha256
    from jaxknn.report.replan import moves_json

    moves = moves_json(result.outcomes)
    return {"replan_input_sha256": file_sha256(plan_path), "replan_seed": int(args.seed),
            "replan_version": __version__, "replan_moves": json.dumps(moves),
            "replan_command": "jaxknn " + " ".join(args.argv_text)}  # fmt: skip
