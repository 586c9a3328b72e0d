"""The command handlers: each reads its inputs, refuses bad settings in one line, runs an
experiment of :mod:`jaxknn.experiments`, renders it (:mod:`jaxknn.report`) and returns its JSON
payload with the datasets it read (for the provenance block)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from jaxknn import limits
from jaxknn.cli.parser import UsageError

MAX_JSON_POINTS = 200_000


class Output(NamedTuple):
    """What a command hands back: its JSON payload and the datasets it read, by role."""

    payload: dict
    datasets: dict


def dataset_arg(args: argparse.Namespace) -> Path:
    from jaxknn.io.dataset import default_dataset_path

    return Path(args.data) if args.data is not None else default_dataset_path()


def check_memory(what: str, estimate: float) -> None:
    """Refuse work whose memory estimate exceeds ``--memory-limit`` (before it starts)."""
    try:
        limits.check(what, estimate)
    except limits.ResourceError as error:
        raise UsageError(str(error)) from None


def _itemsize(args) -> int:
    return 8 if getattr(args, "float64", False) else 4


def _options(args, **changes):
    import jax.numpy as jnp

    from jaxknn.experiments.knn import SearchOptions, prepare

    dtype = jnp.float64 if args.float64 else jnp.float32
    options = SearchOptions(localised=not args.global_distance, chunk=args.chunk)
    return options._replace(**changes), lambda swarm: prepare(swarm, args.radius_factor, dtype)


def _check_k(k: int, n_train: int, what: str) -> None:
    if k > n_train:
        raise UsageError(f"--k {k} is larger than the training set ({n_train} {what})")


def baseline_level(args) -> str:
    """``--baselines`` (default ``cheap``); the older ``--no-baselines`` meant ``cheap``."""
    return "cheap" if args.no_baselines else args.baselines


def cmd_info(args) -> Output:
    from jaxknn.experiments.summary import dataset_summary
    from jaxknn.io.dataset import read_meta, read_swarm
    from jaxknn.layout import neighbourhoods
    from jaxknn.report.tables import print_info

    path = dataset_arg(args)
    swarm = read_swarm(path)
    nb = neighbourhoods(swarm.centers, swarm.pitch_mm, args.radius_factor)
    payload = dataset_summary(swarm, nb.neighbour_count, read_meta(path, "meta/min_distance",
                                                                   (None,)))  # fmt: skip
    print_info(path, payload, quiet=args.quiet)
    return Output({"dataset": payload}, {"data": path})


def _evaluation_data(args, path: Path):
    from jaxknn.io.dataset import read_swarm

    if args.predictor == "knn" and args.plots is None:  # targets and labels are all it needs
        from jaxknn.io.history_cache import read_history, to_swarm

        swarm = to_swarm(read_history(path))
    else:
        swarm = read_swarm(path, require_labels=True)
    if args.test_size >= swarm.n_configs:
        raise UsageError(f"--test-size {args.test_size} leaves no training set "
                         f"({swarm.n_configs} configurations in the dataset)")  # fmt: skip
    _check_k(args.k, swarm.n_configs - args.test_size, "configurations after the test set")
    runs = 2 if baseline_level(args) == "all" and not args.global_distance else 1
    check_memory(
        f"--iterations {args.iterations} --test-size {args.test_size}: the cross-validation",
        limits.cross_validation_bytes(swarm.n_configs, swarm.n_robots, args.iterations,
                                      args.test_size, min(args.chunk, args.iterations *
                                      args.test_size), _itemsize(args), runs),
    )  # fmt: skip
    return swarm


def cmd_evaluate(args) -> Output:
    from jaxknn.experiments.cv import monte_carlo_splits
    from jaxknn.experiments.evaluate import Progress, evaluate
    from jaxknn.predict import Setting
    from jaxknn.report.tables import print_evaluation, progress

    path = dataset_arg(args)
    swarm = _evaluation_data(args, path)
    options, prepare = _options(args)
    prepared = prepare(swarm)
    splits = monte_carlo_splits(args.seed, swarm.n_configs, args.iterations, args.test_size)
    total = args.iterations * args.test_size
    with progress("cross-validation", total, args.quiet) as tick, \
         progress("baseline: global distance", total, args.quiet) as baseline:  # fmt: skip
        found = evaluate(prepared, Setting(args.k, args.alpha, args.beta, args.q), splits,
                         options=options, baselines=baseline_level(args),
                         progress=Progress(tick, baseline))  # fmt: skip
    payload = {**found.as_json(), "robots": swarm.n_robots, "configurations": swarm.n_configs,
               "seconds": found.knn.seconds}  # fmt: skip
    if args.plots is not None:
        from jaxknn.report.plots import write_evaluation_plots

        payload["plots"] = [
            str(p) for p in write_evaluation_plots(args.plots, swarm, found.knn.cv, payload)
        ]
    if args.predictor == "learned":
        from jaxknn.cli.learned import evaluate_learned

        payload["learned"] = evaluate_learned(args, swarm, splits, prepared.neighbourhoods)
        if args.plots is not None:
            from jaxknn.report.plots import calibration_plot

            payload["plots"].append(str(calibration_plot(args.plots, payload)))
    print_evaluation(path, swarm, payload, quiet=args.quiet)
    return Output(payload, {"data": path})


def cmd_predict(args) -> Output:
    from jaxknn.cli.learned import model_prediction
    from jaxknn.experiments.summary import plan_summary
    from jaxknn.io.dataset import read_swarm
    from jaxknn.layout import neighbourhoods
    from jaxknn.report.tables import plot_prediction, print_prediction

    plan_path = Path(args.plan)
    plan = read_swarm(plan_path)
    if args.model is not None:
        prediction, setting = model_prediction(args, plan, plan_path)
        datasets = {"model": Path(args.model), "plan": plan_path}
    else:
        prediction, setting = _knn_prediction(args, plan, plan_path)
        datasets = {"history": Path(args.history), "plan": plan_path}
    nb = neighbourhoods(plan.centers, plan.pitch_mm, args.radius_factor)
    payload = {"setting": setting, **plan_summary(plan, prediction, nb.neighbour_count,
                                                  args.min_priority, args.min_rate)}  # fmt: skip
    if args.plot is not None:
        label = " (learned model)" if args.model is not None else f", k={args.k}"
        plot_prediction(args.plot, plan, plan_path, prediction.gamma, label)
    print_prediction(plan_path, payload, args.min_rate, quiet=args.quiet)
    return Output(payload, datasets)


def check_layout(plan, plan_path: Path, centers, geometry: dict, whose: str) -> None:
    from jaxknn.experiments.checks import ExperimentError, check_same_layout

    try:
        check_same_layout(plan, centers, geometry, whose)
    except ExperimentError as error:
        raise UsageError(f"{plan_path}: {error}") from None


def _knn_prediction(args, plan, plan_path: Path):
    """(prediction, setting) of a plan by the k-NN against a history (read through
    :mod:`jaxknn.io.history_cache`: a large history read before is not decompressed again)."""
    from jaxknn.experiments.knn import predict_plan
    from jaxknn.io.history_cache import read_history, to_swarm
    from jaxknn.predict import Setting
    from jaxknn.report.tables import progress

    history_path = Path(args.history)
    swarm = to_swarm(read_history(history_path))
    geometry = {n: getattr(swarm, n) for n in ("pitch_mm", "alpha_arm_mm", "beta_arm_mm")}
    check_layout(plan, plan_path, swarm.centers, geometry, f"history's ({history_path})")
    _check_k(args.k, swarm.n_configs, "configurations in the history")
    check_memory(f"--plan {plan_path} ({plan.n_configs} configurations): the prediction",
                 limits.prediction_bytes(swarm.n_configs, plan.n_configs, swarm.n_robots,
                                         args.chunk, _itemsize(args)))  # fmt: skip
    options, prepare = _options(args)
    prepared = prepare(swarm)
    setting = Setting(args.k, args.alpha, args.beta, args.q)
    with progress("prediction", plan.n_configs, args.quiet) as tick:
        found = predict_plan(prepared.history, prepared.neighbours, plan.targets, setting,
                             options, tick)  # fmt: skip
    return found, setting._asdict()


def _grid_from_args(args):
    from jaxknn.experiments.sweep import Grid, parse_range

    def axis(flag: str, text: str, integer: bool = False) -> list:
        try:
            return parse_range(text, integer=integer)
        except ValueError as error:
            raise UsageError(f"{flag}: {error}") from None

    if args.alpha_equals_beta and args.beta is not None:
        raise UsageError("--alpha-equals-beta sweeps beta with alpha: drop --beta")
    k, alpha = axis("--k", args.k, integer=True), axis("--alpha", args.alpha)
    beta = alpha if args.alpha_equals_beta else axis("--beta", args.beta or "1")
    q = axis("--q", args.q)
    if min(k) < 1:
        raise UsageError(f"--k {args.k}: every k must be >= 1")
    for name, values in (("--alpha", alpha), ("--beta", beta)):
        if not all(np.isfinite(v) and v > 0 for v in values):
            raise UsageError(f"{name}: every value must be a finite number > 0")
    if not all(0.0 <= v <= 1.0 for v in q):
        raise UsageError("--q: every value must lie in [0, 1]")
    return Grid(*(np.array(v) for v in (k, alpha, beta, q)), paired=args.alpha_equals_beta)


def _check_sweep(args, swarm, grid) -> None:
    from jaxknn.experiments.sweep import Groups, make_groups  # noqa: F401
    from jaxknn.layout import neighbourhoods

    if args.test_size >= swarm.n_configs:
        raise UsageError(f"--test-size {args.test_size} leaves no training set")
    _check_k(int(grid.k.max()), swarm.n_configs - args.test_size, "configurations")
    nb = neighbourhoods(swarm.centers, swarm.pitch_mm, args.radius_factor)
    groups = make_groups(nb.neighbour_count, nb.total)
    check_memory(
        f"--iterations {args.iterations} over the grid {'x'.join(map(str, grid.shape))}: the sweep",
        limits.sweep_bytes(
            swarm.n_configs, swarm.n_robots, args.iterations, args.test_size,
            min(args.chunk, args.test_size), _itemsize(args), grid.shape,
            max(len(grid.alpha), len(grid.beta)),
            max(groups.total_onehot.shape[1], groups.partial_onehot.shape[1]),
            int(np.prod(grid.shape)) if args.json is not None else 0,
        ),
    )  # fmt: skip


def cmd_sweep(args) -> Output:
    from jaxknn.experiments.cv import monte_carlo_splits
    from jaxknn.experiments.sweep import SweepDetail, run_sweep
    from jaxknn.io.dataset import read_swarm
    from jaxknn.report.tables import print_sweep, progress, sweep_payload

    grid = _grid_from_args(args)
    points = int(np.prod(grid.shape))
    if args.json is not None and points > MAX_JSON_POINTS:
        raise UsageError(
            f"--json: the grid has {points} points; JSON records are written for "
            f"at most {MAX_JSON_POINTS} (use --out FILE.h5 for larger grids)"
        )
    path = dataset_arg(args)
    swarm = read_swarm(path, require_labels=True)
    _check_sweep(args, swarm, grid)
    options, prepare = _options(args)
    splits = monte_carlo_splits(args.seed, swarm.n_configs, args.iterations, args.test_size)
    detail = SweepDetail(records=args.json is not None,
                         spread=args.json is not None or args.out is not None)  # fmt: skip
    total = args.iterations * args.test_size
    with progress("sweep", total, args.quiet) as tick, \
         progress("baseline: global distance", total, args.quiet) as baseline:  # fmt: skip
        result = run_sweep(prepare(swarm), grid, splits, tpr_floor=args.tpr_floor, detail=detail,
                           options=options, baselines=baseline_level(args), on_chunk=tick,
                           on_baseline=baseline)  # fmt: skip
    if args.out is not None:
        from jaxknn.io.sweep_file import write_sweep

        write_sweep(args.out, result.summary)
    plots = []
    if args.plots is not None:
        from jaxknn.report.plots import write_sweep_plots

        plots = [str(p) for p in write_sweep_plots(args.plots, result, grid)]
    payload = sweep_payload(result, points, args.iterations, args.test_size, plots)
    print_sweep(path, payload, args.tpr_floor, quiet=args.quiet)
    return Output(payload, {"data": path})


def cmd_tune(args) -> Output:
    from jaxknn.experiments.checks import ExperimentError
    from jaxknn.experiments.tune import Progress, Protocol, heldout_tuning, holdout_size
    from jaxknn.io.dataset import read_swarm
    from jaxknn.report.tables import print_tune, progress
    from jaxknn.tune import TuneConfig, TuningDiverged

    path = dataset_arg(args)
    swarm = read_swarm(path, require_labels=True)
    if not 0.0 < args.holdout < 1.0:
        raise UsageError(f"--holdout {args.holdout}: the held-out fraction must lie in (0, 1)")
    held = holdout_size(args.holdout, swarm.n_configs)
    n_tuning = swarm.n_configs - held
    if held >= swarm.n_configs:
        raise UsageError(f"--holdout {args.holdout} holds out all {swarm.n_configs} configurations")
    if args.test_size >= n_tuning:
        raise UsageError(
            f"--test-size {args.test_size} leaves no training set ({swarm.n_configs} "
            f"configurations less {held} held out leave {n_tuning} to tune on)"
        )
    if n_tuning - args.test_size < args.k:
        raise UsageError(
            f"--k {args.k} is larger than the training set: {swarm.n_configs} "
            f"configurations less {held} held out less --test-size {args.test_size}"
        )
    jobs = args.iterations * args.test_size
    check_memory(f"--iterations {args.iterations} --test-size {args.test_size}: the tuning",
                 limits.tuning_bytes(n_tuning, swarm.n_robots, args.iterations, args.test_size,
                                     min(args.chunk, jobs), _itemsize(args), 16))  # fmt: skip
    options, prepare = _options(args)
    config = TuneConfig(args.params, args.objective, args.tpr_floor, args.steps, args.learning_rate)
    protocol = Protocol(args.holdout, args.iterations, args.test_size, args.seed)
    with progress("search", jobs, args.quiet) as search, \
         progress("grid on the tuning splits", jobs, args.quiet) as grid:  # fmt: skip
        try:
            result = heldout_tuning(swarm, args.k, config, protocol, prepare=prepare,
                                    options=options, progress=Progress(search, grid))  # fmt: skip
        except TuningDiverged as error:
            raise UsageError(f"--learning-rate {args.learning_rate:g}: {error} (try a smaller one)"
                             ) from None  # fmt: skip
        except ExperimentError as error:
            raise UsageError(str(error)) from None
    payload = result.as_json()
    print_tune(path, payload, quiet=args.quiet)
    return Output(payload, {"data": path})


def cmd_merge(args) -> Output:
    from jaxknn.io.dataset import merge_swarms, read_swarm, write_swarm
    from jaxknn.report.tables import console

    paths = [Path(p) for p in args.inputs]
    merged = merge_swarms([read_swarm(p) for p in paths], [str(p) for p in paths])
    write_swarm(args.output, merged)
    if not args.quiet:
        console().print(f"merged {len(paths)} files, {merged.n_configs} configurations of "
                        f"{merged.n_robots} robots → [bold]{args.output}[/]")  # fmt: skip
    payload = {"output": str(args.output), "configurations": merged.n_configs,
               "robots": merged.n_robots}  # fmt: skip
    return Output(payload, {f"input_{i}": p for i, p in enumerate(paths)})


_ = (time, Any)
