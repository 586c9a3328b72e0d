"""The ``jaxknn`` command: info, evaluate, predict, sweep, tune, train, merge, simulate, show.

Bad input (a malformed file, an impossible setting) ends in one line on stderr and exit code 2;
``--json FILE`` on every command writes what it printed, with a ``provenance`` block.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import warnings
from collections.abc import Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from jaxknn import __version__, limits
from jaxknn.io import guard

EXIT_USAGE = 2
DEFAULT_DATASET = "moons116.h5"
MAX_JSON_POINTS = 200_000
SEED_RANGE = (-(2**63), 2**63 - 1)  # what jax.random.key takes
MAX_DPI = 1200


class UsageError(ValueError):
    """Input the command refuses: reported as one line with exit code 2."""


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line and exit code 2 (no usage dump)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_USAGE)


def default_dataset_path() -> Path:
    """The dataset shipped inside the package (116 robots, MOONS geometry)."""
    return Path(str(resources.files("jaxknn") / "data" / DEFAULT_DATASET))


# ----------------------------------------------------------------------------- argument checks
def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def positive_finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def seed_int(text: str) -> int:
    """A PRNG seed: an integer in the signed 64-bit range."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not SEED_RANGE[0] <= value <= SEED_RANGE[1]:
        raise argparse.ArgumentTypeError(f"{text} is outside the 64-bit range of a seed")
    return value


def dpi_int(text: str) -> int:
    """A figure resolution: 1 .. MAX_DPI dots per inch."""
    value = positive_int(text)
    if value > MAX_DPI:
        raise argparse.ArgumentTypeError(f"expected at most {MAX_DPI} dots per inch, got {text}")
    return value


def unit_interval(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}")
    return value


# ----------------------------------------------------------------------------- shared plumbing
def provenance(args: argparse.Namespace, datasets: dict[str, Path]) -> dict[str, Any]:
    """Versions, backend, arguments, seed and the SHA-256 of every input dataset."""
    import jax

    from jaxknn.io.dataset import file_sha256

    arguments = {
        key: json_ready(value)
        for key, value in vars(args).items()
        if key not in ("handler", "argv_text")
    }
    return {
        "jaxknn_version": __version__,
        "jax_version": jax.__version__,
        "backend": jax.default_backend(),
        "command": args.command,
        "arguments": arguments,
        "seed": getattr(args, "seed", None),
        "datasets": {
            role: {"path": str(path), "sha256": file_sha256(path)}
            for role, path in datasets.items()
        },
    }


def json_ready(value: Any) -> Any:
    """``value`` as plain JSON: paths as text, NumPy scalars as numbers, NaN and infinities
    (undefined values) as null."""
    if isinstance(value, dict):
        return {
            json_ready(key) if isinstance(key, (Path, np.generic)) else key: json_ready(item)
            for key, item in value.items()
        }
    if isinstance(value, (list, tuple)):
        return [json_ready(item) for item in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_json(path: Path, payload: dict) -> None:
    """Write JSON atomically (NAME.partial, then rename)."""
    partial = path.with_name(path.name + ".partial")
    text = json.dumps(json_ready(payload), indent=2, allow_nan=False, default=str) + "\n"
    try:
        partial.write_text(text)
        partial.replace(path)
    except OSError as error:
        partial.unlink(missing_ok=True)
        raise UsageError(f"{path}: cannot write JSON ({error.strerror})") from None


def _dataset_arg(args: argparse.Namespace) -> Path:
    path = args.data if args.data is not None else default_dataset_path()
    return Path(path)


def _prepare(swarm, args: argparse.Namespace):
    """Device arrays of a history and its neighbourhoods, in the precision asked for."""
    import jax.numpy as jnp

    from jaxknn.layout import neighbourhoods
    from jaxknn.search import history_from_arrays, neighbour_arrays

    dtype = jnp.float64 if args.float64 else jnp.float32
    nb = neighbourhoods(swarm.centers, swarm.pitch_mm, args.radius_factor)
    history = history_from_arrays(swarm.targets, swarm.converged, swarm.assigned, dtype)
    return nb, neighbour_arrays(nb), history


def _itemsize(args: argparse.Namespace) -> int:
    return 8 if getattr(args, "float64", False) else 4


def _check_memory(what: str, estimate: float) -> None:
    """Refuse work whose memory estimate exceeds ``--memory-limit`` (before it starts)."""
    try:
        limits.check(what, estimate)
    except limits.ResourceError as error:
        raise UsageError(str(error)) from None


def _check_setting(args: argparse.Namespace, n_train: int, what: str) -> None:
    if args.k > n_train:
        raise UsageError(f"--k {args.k} is larger than the training set ({n_train} {what})")


# ----------------------------------------------------------------------------- commands
FIBRE_CLEARANCE_MM = 4.0  # MOONS MINDIST: fibres no closer than this (simulator.md)


def _clearance(path: Path) -> dict | None:
    """From a jaxknn-simulated file: how often the closest approach of two robots' collision
    points fell below the physical clearance (a diagnostic of the controller)."""
    from jaxknn.io.dataset import read_meta

    closest = read_meta(path, "meta/min_distance", (None,))
    if closest is None:
        return None  # another tool's meta/ content: ignored, never an error
    closest = closest[np.isfinite(closest)]
    if closest.size == 0:
        return None
    return {
        "clearance_mm": FIBRE_CLEARANCE_MM,
        "configurations_below_clearance": float(np.mean(closest < FIBRE_CLEARANCE_MM)),
        "closest_approach_median_mm": float(np.median(closest)),
        "closest_approach_min_mm": float(closest.min()),
    }


def cmd_info(args: argparse.Namespace) -> dict:
    from jaxknn.cli.report import print_info
    from jaxknn.io.dataset import read_swarm
    from jaxknn.layout import neighbourhoods

    path = _dataset_arg(args)
    swarm = read_swarm(path)
    nb = neighbourhoods(swarm.centers, swarm.pitch_mm, args.radius_factor)
    payload: dict[str, Any] = {
        "robots": swarm.n_robots,
        "configurations": swarm.n_configs,
        "plan": swarm.is_plan,
        "geometry": {
            "pitch_mm": swarm.pitch_mm,
            "alpha_arm_mm": swarm.alpha_arm_mm,
            "beta_arm_mm": swarm.beta_arm_mm,
        },
        "generator": swarm.generator,
        "seed": swarm.seed,
        "assigned_fraction": float(swarm.assigned.mean()),
        "robots_by_neighbour_count": {
            str(int(c)): int(np.sum(nb.neighbour_count == c)) for c in np.unique(nb.neighbour_count)
        },
    }
    if not swarm.is_plan:
        counted = swarm.assigned
        converged = swarm.converged & counted
        payload["convergence_rate"] = float(converged.sum() / max(1, counted.sum()))
        payload["convergence_rate_by_neighbour_count"] = {
            str(int(c)): float(
                converged[:, nb.neighbour_count == c].sum()
                / max(1, counted[:, nb.neighbour_count == c].sum())
            )
            for c in np.unique(nb.neighbour_count)
        }
    payload["clearance"] = _clearance(path)
    print_info(path, payload, quiet=args.quiet)
    return {"dataset": payload, "_datasets": {"data": path}}


def cmd_evaluate(args: argparse.Namespace) -> dict:
    from jaxknn.cli.report import print_evaluation, progress
    from jaxknn.experiments.cv import cross_validate
    from jaxknn.io.dataset import read_swarm
    from jaxknn.metrics import metric_block, observation_summary
    from jaxknn.predict import Setting

    path = _dataset_arg(args)
    if args.predictor == "knn" and args.plots is None:  # targets and labels are all it needs
        from jaxknn.io.history_cache import read_history, to_swarm

        swarm = to_swarm(read_history(path))
    else:
        swarm = read_swarm(path, require_labels=True)
    if args.test_size >= swarm.n_configs:
        raise UsageError(
            f"--test-size {args.test_size} leaves no training set ({swarm.n_configs} "
            "configurations in the dataset)"
        )
    _check_setting(args, swarm.n_configs - args.test_size, "configurations after the test set")
    runs = 2 if baseline_level(args) == "all" and not args.global_distance else 1
    _check_memory(
        f"--iterations {args.iterations} --test-size {args.test_size}: the cross-validation",
        limits.cross_validation_bytes(
            swarm.n_configs, swarm.n_robots, args.iterations, args.test_size,
            min(args.chunk, args.iterations * args.test_size), _itemsize(args), runs,
        ),
    )  # fmt: skip
    nb, neighbours, history = _prepare(swarm, args)
    setting = Setting(args.k, args.alpha, args.beta, args.q)
    started = time.perf_counter()
    with progress("cross-validation", args.iterations * args.test_size, args.quiet) as tick:
        result = cross_validate(
            swarm.targets,
            swarm.converged,
            swarm.assigned,
            history,
            neighbours,
            setting,
            args.iterations,
            args.test_size,
            args.seed,
            localised=not args.global_distance,
            chunk=args.chunk,
            on_chunk=tick,
        )
    elapsed = time.perf_counter() - started
    metrics = metric_block(result.prediction, result.truth, result.counted, nb.neighbour_count)
    n = swarm.n_robots
    observation = observation_summary(
        result.prediction.reshape(-1, n),
        result.gamma.reshape(-1, n),
        result.truth.reshape(-1, n),
        result.counted.reshape(-1, n),
    )
    baselines = compute_baselines(
        args, swarm, nb, neighbours, history, result.test_rows, setting, baseline_level(args)
    )
    payload = {
        "setting": setting._asdict(),
        "iterations": args.iterations,
        "test_size": args.test_size,
        "localised": not args.global_distance,
        "metrics": metrics,
        "observation": observation,
        "baselines": baselines,
        "robots": swarm.n_robots,
        "configurations": swarm.n_configs,
        "seconds": elapsed,
    }
    if args.plots is not None:
        from jaxknn.cli.report import write_evaluation_plots

        payload["plots"] = [
            str(p)
            for p in write_evaluation_plots(args.plots, swarm, result, payload, nb.neighbour_count)
        ]
    if args.predictor == "learned":
        from jaxknn.cli.learned import calibration_plot, evaluate_learned

        payload["learned"] = evaluate_learned(args, swarm, result.test_rows, nb.neighbour_count)
        if args.plots is not None:
            payload["plots"].append(str(calibration_plot(args.plots, payload)))
    print_evaluation(path, swarm, payload, quiet=args.quiet)
    return {**payload, "_datasets": {"data": path}}


def cmd_predict(args: argparse.Namespace) -> dict:
    from jaxknn.cli.report import print_prediction
    from jaxknn.io.dataset import read_swarm
    from jaxknn.layout import neighbourhoods
    from jaxknn.metrics import metric_block, rate_summary

    plan_path = Path(args.plan)
    plan = read_swarm(plan_path)
    if args.model is not None:
        from jaxknn.cli.learned import model_prediction

        gamma, prediction, setting = model_prediction(args, plan, plan_path)
        datasets = {"model": Path(args.model), "plan": plan_path}
    else:
        gamma, prediction, setting = _knn_prediction(args, plan, plan_path)
        datasets = {"history": Path(args.history), "plan": plan_path}
    neighbour_count = neighbourhoods(plan.centers, plan.pitch_mm, args.radius_factor)
    neighbour_count = neighbour_count.neighbour_count
    counted = plan.assigned.copy()
    if args.min_priority is not None:
        counted &= plan.priority >= args.min_priority
    predicted_rate, expected_rate = rate_summary(prediction, gamma, counted)
    payload: dict[str, Any] = {
        "setting": setting,
        "probability": gamma.astype(float).tolist(),
        "prediction": prediction.astype(int).tolist(),
        "predicted_rate": predicted_rate,
        "expected_rate": expected_rate,
    }
    if args.min_rate is not None:
        payload["meets_min_rate"] = [r is not None and r >= args.min_rate for r in predicted_rate]
    if not plan.is_plan:
        payload["metrics"] = metric_block(
            prediction[None], plan.converged[None], plan.assigned[None], neighbour_count
        )
    if args.plot is not None:
        from jaxknn.cli import figures

        single = plan.n_configs == 1
        figures.save(
            figures.focal_plane_values_figure(
                plan.centers,
                gamma[0] if single else gamma.mean(axis=0),
                "predicted probability Gamma" if single else "mean Gamma over the plan",
                f"{plan_path.name}: predicted probability of convergence"
                + (" (learned model)" if args.model is not None else f", k={args.k}"),
            ),
            args.plot,
        )
    print_prediction(plan_path, payload, args.min_rate, quiet=args.quiet)
    return {**payload, "_datasets": datasets}


GEOMETRY_ATTRIBUTES = ("pitch_mm", "alpha_arm_mm", "beta_arm_mm")


def check_same_layout(plan, plan_path: Path, centers, geometry: dict, whose: str) -> None:
    """Refuse a plan whose centres (to 1 µm) or geometry (to 1e-9 relative) differ from
    ``whose`` (a history's or a model's)."""
    same = plan.centers.shape == centers.shape and np.allclose(
        plan.centers, centers, rtol=0, atol=1e-6
    )
    if not same:
        raise UsageError(f"{plan_path}: the plan's layout differs from the {whose}")
    for name, value in geometry.items():
        if not math.isclose(getattr(plan, name), value, rel_tol=1e-9):
            raise UsageError(f"{plan_path}: the plan's {name} differs from the {whose}")


def _knn_prediction(args: argparse.Namespace, plan, plan_path: Path):
    """(Gamma, y, setting) of a plan by the k-NN against a history (read through
    :mod:`jaxknn.io.history_cache`: a large history read before is not decompressed again)."""
    import jax.numpy as jnp

    from jaxknn.cli.report import progress
    from jaxknn.experiments.cv import predict_plan
    from jaxknn.io.history_cache import read_history
    from jaxknn.layout import neighbourhoods
    from jaxknn.predict import Setting
    from jaxknn.search import History, neighbour_arrays

    history_path = Path(args.history)
    swarm = read_history(history_path)
    geometry = {name: getattr(swarm, name) for name in GEOMETRY_ATTRIBUTES}
    check_same_layout(plan, plan_path, swarm.centers, geometry, f"history's ({history_path})")
    _check_setting(args, swarm.n_configs, "configurations in the history")
    _check_memory(
        f"--plan {plan_path} ({plan.n_configs} configurations): the prediction",
        limits.prediction_bytes(
            swarm.n_configs, plan.n_configs, swarm.n_robots, args.chunk, _itemsize(args)
        ),
    )
    dtype = np.float64 if args.float64 else np.float32
    nb = neighbourhoods(swarm.centers, swarm.pitch_mm, args.radius_factor)
    arrays = ((swarm.x, dtype), (swarm.y, dtype), (swarm.converged, bool), (swarm.assigned, bool))
    history = History(*(jnp.asarray(np.asarray(a, t)) for a, t in arrays))
    setting = Setting(args.k, args.alpha, args.beta, args.q)
    with progress("prediction", plan.n_configs, args.quiet) as tick:
        gamma, prediction = predict_plan(
            history,
            neighbour_arrays(nb),
            plan.targets,
            setting,
            localised=not args.global_distance,
            chunk=args.chunk,
            on_chunk=tick,
        )
    return gamma, prediction, setting._asdict()


def _grid_from_args(args: argparse.Namespace):
    from jaxknn.experiments.sweep import Grid, parse_range

    def axis(flag: str, text: str, integer: bool = False) -> list:
        try:
            return parse_range(text, integer=integer)
        except ValueError as error:
            raise UsageError(f"{flag}: {error}") from None

    k = axis("--k", args.k, integer=True)
    alpha = axis("--alpha", args.alpha)
    if args.alpha_equals_beta and args.beta is not None:
        raise UsageError("--alpha-equals-beta sweeps beta with alpha: drop --beta")
    beta = alpha if args.alpha_equals_beta else axis("--beta", args.beta or "1")
    q = axis("--q", args.q)
    if min(k) < 1:
        raise UsageError(f"--k {args.k}: every k must be >= 1")
    for name, values in (("--alpha", alpha), ("--beta", beta)):
        if not all(math.isfinite(v) and v > 0 for v in values):
            raise UsageError(f"{name}: every value must be a finite number > 0")
    if not all(0.0 <= v <= 1.0 for v in q):
        raise UsageError("--q: every value must lie in [0, 1]")
    arrays = (np.array(k), np.array(alpha), np.array(beta), np.array(q))
    return Grid(*arrays, paired=args.alpha_equals_beta)


BASELINE_LEVELS = ("all", "cheap", "none")


def baseline_level(args: argparse.Namespace) -> str:
    """``--baselines`` (default ``cheap``); the older ``--no-baselines`` meant ``cheap``."""
    return "cheap" if args.no_baselines else args.baselines


def compute_baselines(
    args, swarm, nb, neighbours, history, test_rows, setting, level: str = "cheap"
) -> dict:
    """The baselines on the method's own splits (``test_rows`` (I, S)), each
    ``{"metrics": block, ...}``. ``cheap`` (arithmetic on the labels): always converges; each
    robot's training convergence rate against its own best threshold in 0:1:0.01 (chosen by
    pooled balanced accuracy on these same folds, which can only flatter it). ``all`` adds the
    paper's global distance at ``setting`` (a second full search; not with ``setting`` None or
    ``--global-distance``); ``none`` gives ``{}``."""
    if level == "none":
        return {}
    from jaxknn.cli.report import progress
    from jaxknn.experiments.baselines import best_training_rate_threshold, training_rate_prediction
    from jaxknn.experiments.cv import cross_validate
    from jaxknn.experiments.sweep import parse_range
    from jaxknn.metrics import metric_block

    test_rows = np.asarray(test_rows)
    truth, counted = swarm.converged[test_rows], swarm.assigned[test_rows]

    def block(prediction):
        return metric_block(prediction, truth, counted, nb.neighbour_count)

    thresholds = np.array(parse_range("0:1:0.01"))
    best_q = best_training_rate_threshold(swarm.converged, swarm.assigned, test_rows, thresholds)
    rate_prediction = training_rate_prediction(swarm.converged, swarm.assigned, test_rows, best_q)
    baselines = {
        "always_converges": {"metrics": block(np.ones_like(truth))},
        "training_rate": {"q": best_q, "metrics": block(rate_prediction)},
    }
    if level == "all" and setting is not None and not args.global_distance:
        iterations, test_size = test_rows.shape
        with progress("baseline: global distance", test_rows.size, args.quiet) as tick:
            unlocalised = cross_validate(
                swarm.targets, swarm.converged, swarm.assigned, history, neighbours, setting,
                iterations, test_size, args.seed, localised=False, chunk=args.chunk,
                on_chunk=tick,
            )  # fmt: skip
        baselines["global_distance"] = {
            "setting": setting._asdict(),
            "metrics": block(unlocalised.prediction),
        }
    return baselines


def cmd_sweep(args: argparse.Namespace) -> dict:
    from jaxknn.cli.report import print_sweep, progress, write_sweep
    from jaxknn.experiments.cv import make_splits, split_keys
    from jaxknn.experiments.sweep import make_groups, sweep_counts, sweep_summary
    from jaxknn.io.dataset import read_swarm
    from jaxknn.predict import Setting

    grid = _grid_from_args(args)
    points = int(np.prod(grid.shape))
    if args.json is not None and points > MAX_JSON_POINTS:
        raise UsageError(
            f"--json: the grid has {points} points; JSON records are written for at most "
            f"{MAX_JSON_POINTS} (use --out FILE.h5 for larger grids)"
        )
    path = _dataset_arg(args)
    swarm = read_swarm(path, require_labels=True)
    if args.test_size >= swarm.n_configs:
        raise UsageError(f"--test-size {args.test_size} leaves no training set")
    args_k = int(grid.k.max())
    n_train = swarm.n_configs - args.test_size
    if args_k > n_train:
        raise UsageError(f"--k {args_k} is larger than the training set ({n_train} configurations)")
    nb, neighbours, history = _prepare(swarm, args)
    groups = make_groups(nb.neighbour_count, nb.total)
    _check_memory(
        f"--iterations {args.iterations} over the grid {'x'.join(map(str, grid.shape))}: the sweep",
        limits.sweep_bytes(
            swarm.n_configs, swarm.n_robots, args.iterations, args.test_size,
            min(args.chunk, args.test_size), _itemsize(args), grid.shape,
            max(len(grid.alpha), len(grid.beta)),
            max(groups.total_onehot.shape[1], groups.partial_onehot.shape[1]),
            points if args.json is not None else 0,
        ),
    )  # fmt: skip
    splits = make_splits(split_keys(args.seed, args.iterations), swarm.n_configs, args.test_size)
    started = time.perf_counter()
    with progress("sweep", args.iterations * args.test_size, args.quiet) as tick:
        counts = sweep_counts(
            history,
            neighbours,
            groups,
            swarm.targets,
            swarm.converged,
            swarm.assigned,
            splits,
            grid,
            localised=not args.global_distance,
            chunk=args.chunk,
            on_chunk=tick,
        )
    seconds = time.perf_counter() - started
    summary = sweep_summary(
        counts, grid, groups, args.tpr_floor, records=args.json is not None,
        spread=args.json is not None or args.out is not None,
    )  # fmt: skip
    best = summary["best"]["balanced_accuracy"]
    summary["baselines"] = compute_baselines(
        args, swarm, nb, neighbours, history, splits.test_rows,
        Setting(best["k"], best["alpha"], best["beta"], best["q"]) if best else None,
        baseline_level(args),
    )  # fmt: skip
    if args.out is not None:
        write_sweep(args.out, summary)
    plots = []
    if args.plots is not None:
        from jaxknn.cli.report import write_sweep_plots

        plots = [str(p) for p in write_sweep_plots(args.plots, summary, grid)]
    payload = {
        "grid": {axis: values for axis, values in summary["axes"].items()},
        "points": points,
        "iterations": args.iterations,
        "test_size": args.test_size,
        "seconds": seconds,
        "best": summary["best"],
        "baselines": summary["baselines"],
        "auc": summary.get("auc"),
        "plots": plots,
    }
    if args.json is not None:
        payload["records"] = summary["records"]
    print_sweep(path, payload, args.tpr_floor, quiet=args.quiet)
    return {**payload, "_datasets": {"data": path}}


def _swarm_centers(spec: str, geometry) -> tuple[np.ndarray, str]:
    """``--swarm``: 116, 487, any robot count (a lattice disc), or a CSV file of centres."""
    from jaxknn.layout import hex_lattice, read_centers_csv

    if spec.isdigit():
        count = int(spec)
        if count < 1:
            raise UsageError(f"--swarm {spec}: need at least one robot")
        _check_memory(f"--swarm {spec}: the layout", limits.simulation_bytes(1, count))
        return hex_lattice(count, geometry.pitch_mm), f"hex_lattice({count})"
    try:
        return read_centers_csv(spec), f"csv:{spec}"
    except ValueError as error:
        raise UsageError(str(error)) from None


def cmd_simulate(args: argparse.Namespace) -> dict:
    from jaxknn.cli.report import console, progress
    from jaxknn.io.dataset import read_swarm
    from jaxknn.layout import GEOMETRIES
    from jaxknn.simulator.controller import PartialFileMismatchError, simulate_to_file

    output = Path(args.output)
    if args.precision == "float64" and (args.order != "sequential" or args.no_priority_layer):
        raise UsageError("--precision float64 needs the sequential order with the priority layer")
    command = "jaxknn " + " ".join(args.argv_text)
    common = dict(
        priority_layer=not args.no_priority_layer,
        chunk=args.chunk,
        command=command,
        order=args.order,
        precision=args.precision,
    )
    datasets: dict[str, Path] = {}
    if args.plan is not None:
        if args.swarm is not None or args.configs is not None:
            raise UsageError("--plan simulates the plan's own targets: drop --swarm / --configs")
        plan = read_swarm(args.plan)
        datasets["plan"] = Path(args.plan)
        n_configs = plan.n_configs
        centers = plan.centers
        arguments = dict(
            centers=centers,
            l1=plan.alpha_arm_mm,
            l2=plan.beta_arm_mm,
            pitch=plan.pitch_mm,
            targets=plan.targets,
            parity=plan.parity,
            priority=plan.priority,
            assigned=plan.assigned,
        )
    else:
        if args.configs is None or args.swarm is None:
            raise UsageError("give --swarm and --configs (or --plan PLAN.h5)")
        geometry = GEOMETRIES[args.geometry]
        centers, _ = _swarm_centers(args.swarm, geometry)
        n_configs = args.configs
        arguments = dict(
            centers=centers,
            l1=geometry.alpha_arm_mm,
            l2=geometry.beta_arm_mm,
            pitch=geometry.pitch_mm,
            n_configs=n_configs,
            seed=args.seed,
        )
    _check_memory(
        f"--chunk {args.chunk} of {len(centers)} robots: the simulation",
        limits.simulation_bytes(min(args.chunk, n_configs), len(centers)),
    )
    started = time.perf_counter()
    try:
        with progress("simulating", n_configs, args.quiet) as tick:
            simulate_to_file(output, **arguments, **common, on_chunk=tick)
    except PartialFileMismatchError as error:
        raise UsageError(str(error)) from None
    except KeyboardInterrupt:
        raise UsageError(
            f"interrupted; {output}.partial keeps the finished chunks: rerun the same command "
            "to resume"
        ) from None
    seconds = time.perf_counter() - started
    swarm = read_swarm(output, require_labels=True)
    rate = float(swarm.converged[swarm.assigned].mean())
    if not args.quiet:
        console().print(
            f"{swarm.n_configs} configurations of {swarm.n_robots} robots → [bold]{output}[/] "
            f"({seconds:.1f} s); convergence rate {100 * rate:.2f} %"
        )
    datasets["output"] = output
    return {
        "output": str(output),
        "configurations": swarm.n_configs,
        "robots": swarm.n_robots,
        "convergence_rate": rate,
        "seconds": seconds,
        "_datasets": datasets,
    }


def _figure_format(output: Path) -> str:
    """The image format of ``-o`` (its suffix; PNG without one), refused if matplotlib cannot
    write it."""
    from matplotlib.figure import Figure

    kind = output.suffix.lstrip(".").lower() or "png"
    supported = Figure().canvas.get_supported_filetypes()
    if kind not in supported:
        raise UsageError(
            f"{output}: -o: cannot write a .{kind} image (formats: {', '.join(sorted(supported))})"
        )
    return kind


def cmd_show(args: argparse.Namespace) -> dict:
    from jaxknn.cli.figures import focal_plane_figure
    from jaxknn.io.dataset import read_meta, read_swarm

    kind = _figure_format(Path(args.output))
    path = _dataset_arg(args)
    swarm = read_swarm(path, require_labels=True)
    if not 0 <= args.config < swarm.n_configs:
        raise UsageError(
            f"--config {args.config}: the file has configurations 0..{swarm.n_configs - 1}"
        )
    shape = (swarm.n_configs, swarm.n_robots, 2)
    final_angles = read_meta(path, "meta/final_angles", shape, rows=args.config)
    if final_angles is None:
        raise UsageError(
            f"{path}: /meta/final_angles: missing, or not numbers of shape {shape} (the file "
            "was not simulated by jaxknn)"
        )
    if not np.all(np.isfinite(final_angles)):
        raise UsageError(
            f"{path}: /meta/final_angles: non-finite angles in configuration {args.config}"
        )
    i = args.config
    rate = swarm.converged[i][swarm.assigned[i]].mean()
    figure = focal_plane_figure(
        swarm.centers,
        swarm.targets[i],
        final_angles,
        swarm.converged[i],
        swarm.alpha_arm_mm,
        swarm.beta_arm_mm,
        assigned=swarm.assigned[i],
        title=f"{path.name}, configuration {i}: {100 * rate:.1f} % converged",
    )
    output = Path(args.output)
    partial = output.with_name(output.name + ".partial")
    try:
        figure.savefig(partial, dpi=args.dpi, format=kind)
        partial.replace(output)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    return {"output": str(output), "config": i, "_datasets": {"data": path}}


def cmd_tune(args: argparse.Namespace) -> dict:
    import jax
    import jax.numpy as jnp

    from jaxknn.cli.report import print_tune, progress
    from jaxknn.experiments.cv import (
        counts_for_jobs,
        holdout_rows,
        make_splits,
        predict_plan,
        split_keys,
    )
    from jaxknn.experiments.sweep import Grid, make_groups, parse_range, sweep_counts, sweep_summary
    from jaxknn.io.dataset import read_swarm
    from jaxknn.metrics import metric_block
    from jaxknn.predict import Setting, training_weights
    from jaxknn.tune import TuningCounts, TuningDiverged, describe, robot_corrector, tune

    path = _dataset_arg(args)
    swarm = read_swarm(path, require_labels=True)
    if not 0.0 < args.holdout < 1.0:
        raise UsageError(f"--holdout {args.holdout}: the held-out fraction must lie in (0, 1)")
    holdout_size = max(1, int(round(args.holdout * swarm.n_configs)))
    n_tuning = swarm.n_configs - holdout_size
    if holdout_size >= swarm.n_configs:
        raise UsageError(f"--holdout {args.holdout} holds out all {swarm.n_configs} configurations")
    if args.test_size >= n_tuning:
        raise UsageError(
            f"--test-size {args.test_size} leaves no training set ({swarm.n_configs} "
            f"configurations less {holdout_size} held out leave {n_tuning} to tune on)"
        )
    if n_tuning - args.test_size < args.k:
        raise UsageError(
            f"--k {args.k} is larger than the training set: {swarm.n_configs} configurations "
            f"less {holdout_size} held out less --test-size {args.test_size}"
        )
    held = holdout_rows(args.seed, swarm.n_configs, holdout_size)
    tuning_rows = np.setdiff1d(np.arange(swarm.n_configs), held)
    tuning, heldout = swarm.rows(tuning_rows), swarm.rows(held)
    jobs = args.iterations * args.test_size
    _check_memory(
        f"--iterations {args.iterations} --test-size {args.test_size}: the tuning",
        limits.tuning_bytes(
            n_tuning, swarm.n_robots, args.iterations, args.test_size,
            min(args.chunk, jobs), _itemsize(args), 16,
        ),
    )  # fmt: skip
    nb, neighbours, history = _prepare(tuning, args)
    dtype = history.x.dtype
    splits = make_splits(split_keys(args.seed, args.iterations), n_tuning, args.test_size)
    test_rows = np.asarray(splits.test_rows).reshape(-1)
    job_split = np.repeat(np.arange(args.iterations), args.test_size)
    with progress("search", len(test_rows), args.quiet) as tick:
        hits, valid = counts_for_jobs(
            history, neighbours, tuning.targets[test_rows], job_split, splits.train_mask,
            args.k, localised=not args.global_distance, chunk=min(args.chunk, jobs),
            on_chunk=tick,
        )  # fmt: skip
    weights = jax.vmap(lambda mask: training_weights(history, mask, dtype))(splits.train_mask)
    counts = TuningCounts(
        hits=jnp.asarray(hits, dtype),
        valid=jnp.asarray(valid, dtype),
        weights=weights[jnp.asarray(job_split)],
        truth=jnp.asarray(tuning.converged[test_rows]),
        counted=jnp.asarray(tuning.assigned[test_rows]),
    )

    def score(alpha, beta, q) -> dict:
        gamma, prediction = predict_plan(
            history, neighbours, heldout.targets, Setting(args.k, alpha, beta, q),
            localised=not args.global_distance, chunk=args.chunk,
        )  # fmt: skip
        return metric_block(
            prediction[None], heldout.converged[None], heldout.assigned[None], nb.neighbour_count
        )

    group = jnp.asarray(np.minimum(nb.neighbour_count, 6), jnp.int32)
    results = {}
    kinds = [args.params] if args.params == "abq" else [args.params, "abq"]
    for kind in kinds:
        try:
            params, history_values = tune(
                counts, neighbours, nb.neighbour_count, kind, args.objective, args.tpr_floor,
                steps=args.steps, learning_rate=args.learning_rate,
            )  # fmt: skip
        except TuningDiverged as error:
            raise UsageError(
                f"--learning-rate {args.learning_rate:g}: {error} (try a smaller one)"
            ) from None
        corrector = np.asarray(robot_corrector(kind, params, neighbours.total, group))
        q = float(jax.nn.sigmoid(params["logit_q"]))
        results[kind] = {
            "values": describe(kind, params, nb.neighbour_count),
            "surrogate_objective_first_last": [history_values[0], history_values[-1]],
            "heldout": score(corrector, corrector, q),
        }
    grid = Grid(
        np.array([args.k]),
        np.array(parse_range("0.8:1.2:0.05")),
        np.array(parse_range("0.8:1.2:0.05")),
        np.array(parse_range("0.3:0.7:0.02")),
    )
    with progress("grid on the tuning splits", len(test_rows), args.quiet) as tick:
        grid_counts = sweep_counts(
            history, neighbours, make_groups(nb.neighbour_count, nb.total), tuning.targets,
            tuning.converged, tuning.assigned, splits, grid,
            localised=not args.global_distance, chunk=args.chunk, on_chunk=tick,
        )  # fmt: skip
    summary = sweep_summary(grid_counts, grid, make_groups(nb.neighbour_count, nb.total),
                            args.tpr_floor, records=False)  # fmt: skip
    key = {"balanced_accuracy_at_tpr": "balanced_accuracy_at_tpr_floor"}.get(
        args.objective, args.objective
    )
    best = summary["best"][key]
    if best is None:
        raise UsageError(f"no grid point meets the objective {args.objective} on the tuning splits")
    grid_result = {
        "values": {"alpha": best["alpha"], "beta": best["beta"], "q": best["q"]},
        "tuning_splits": best["metrics"]["pooled"],
        "heldout": score(best["alpha"], best["beta"], best["q"]),
        "grid": "alpha, beta 0.8:1.2:0.05, q 0.3:0.7:0.02",
    }
    payload = {
        "k": args.k,
        "objective": args.objective,
        "params": args.params,
        "heldout_configurations": int(holdout_size),
        "tuning_configurations": int(n_tuning),
        "tuned": results[args.params],
        "grid_best": grid_result,
    }
    if args.params != "abq":
        payload["abq"] = results["abq"]
    print_tune(path, payload, quiet=args.quiet)
    return {**payload, "_datasets": {"data": path}}


def cmd_merge(args: argparse.Namespace) -> dict:
    from jaxknn.cli.report import console
    from jaxknn.io.dataset import merge_swarms, read_swarm, write_swarm

    paths = [Path(p) for p in args.inputs]
    swarms = [read_swarm(p) for p in paths]
    merged = merge_swarms(swarms, [str(p) for p in paths])
    write_swarm(args.output, merged)
    if not args.quiet:
        console().print(
            f"merged {len(paths)} files, {merged.n_configs} configurations of "
            f"{merged.n_robots} robots → [bold]{args.output}[/]"
        )
    return {
        "output": str(args.output),
        "configurations": merged.n_configs,
        "robots": merged.n_robots,
        "_datasets": {f"input_{i}": p for i, p in enumerate(paths)},
    }


# ----------------------------------------------------------------------------- the parser
def _add_common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write the results as JSON")
    parser.add_argument("--quiet", action="store_true", help="print nothing but errors")
    parser.add_argument(
        "--memory-limit",
        type=positive_finite,
        metavar="GB",
        help=f"refuse work estimated to need more (default {limits.DEFAULT_SHARE:.0%}% of memory)",
    )


def _add_numerics(parser: argparse.ArgumentParser, with_cv: bool) -> None:
    parser.add_argument("--k", type=positive_int, default=13, help="neighbours (default 13)")
    parser.add_argument("--alpha", type=positive_finite, default=1.0, help="total corrector")
    parser.add_argument("--beta", type=positive_finite, default=1.0, help="partial corrector")
    parser.add_argument("--q", type=unit_interval, default=0.5, help="decision threshold")
    if with_cv:
        parser.add_argument("--iterations", type=positive_int, default=15)
        parser.add_argument("--test-size", type=positive_int, default=51)
        parser.add_argument("--seed", type=seed_int, default=0)
    parser.add_argument(
        "--global-distance", action="store_true", help="the paper's unlocalised Delta"
    )
    parser.add_argument("--float64", action="store_true", help="compute in float64")
    parser.add_argument(
        "--chunk", type=positive_int, default=8, help="test configurations per step"
    )


def _add_radius(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--radius-factor",
        type=positive_finite,
        default=1.5,
        help="neighbours are closer than this many pitches (default 1.5)",
    )


def _add_baselines(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--baselines", choices=BASELINE_LEVELS, default="cheap",
        help="cheap (default): always converges and the training rate, from label counts; all: "
        "also the paper's global distance (a second full search); none",
    )  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    from jaxknn.cli.learned import PREDICTORS, add_epochs, add_train_parser

    parser = OneLineParser(prog="jaxknn", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"jaxknn {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)

    info = commands.add_parser("info", help="describe a dataset")
    info.add_argument("data", nargs="?", type=Path, help="dataset (default: the embedded one)")
    _add_radius(info)
    _add_common(info)
    info.set_defaults(handler=cmd_info)

    evaluate = commands.add_parser("evaluate", help="Monte Carlo cross-validation")
    evaluate.add_argument("data", nargs="?", type=Path, help="dataset (default: the embedded one)")
    _add_numerics(evaluate, with_cv=True)
    evaluate.add_argument("--plots", type=Path, metavar="DIR", help="write PNG figures here")
    evaluate.add_argument(
        "--no-baselines", action="store_true", help=argparse.SUPPRESS
    )  # before --baselines: it skipped the global distance, now the default
    _add_baselines(evaluate)
    evaluate.add_argument(
        "--predictor", choices=PREDICTORS, default="knn",
        help="learned: also train the learned predictor on every split, beside the k-NN",
    )  # fmt: skip
    add_epochs(evaluate, positive_int)
    _add_radius(evaluate)
    _add_common(evaluate)
    evaluate.set_defaults(handler=cmd_evaluate)

    predict = commands.add_parser("predict", help="predict a plan from a history or a model")
    source = predict.add_mutually_exclusive_group(required=True)
    source.add_argument("--history", type=Path, help="labelled history (the k-NN)")
    source.add_argument("--model", type=Path, help="model file of `jaxknn train`")
    predict.add_argument("--plan", required=True, type=Path)
    _add_numerics(predict, with_cv=False)
    predict.add_argument("--plot", type=Path, metavar="FILE", help="focal-plane map (PNG)")
    predict.add_argument("--min-rate", type=unit_interval, help="worth executing at this rate")
    predict.add_argument(
        "--min-priority", type=int, choices=(1, 2, 3, 4), help="count only priority >= P"
    )
    _add_radius(predict)
    _add_common(predict)
    predict.set_defaults(handler=cmd_predict)

    sweep = commands.add_parser("sweep", help="grid over k, alpha, beta, q from one search")
    sweep.add_argument("data", nargs="?", type=Path, help="dataset (default: the embedded one)")
    sweep.add_argument("--k", default="1:64", help="range a:b[:step], b included (default 1:64)")
    sweep.add_argument("--alpha", default="1", help="range (default 1)")
    sweep.add_argument("--beta", help="range (default 1)")
    sweep.add_argument("--q", default="0.5", help="range (default 0.5)")
    sweep.add_argument("--alpha-equals-beta", action="store_true", help="sweep alpha = beta")
    sweep.add_argument("--iterations", type=positive_int, default=15)
    sweep.add_argument("--test-size", type=positive_int, default=51)
    sweep.add_argument("--seed", type=seed_int, default=0)
    sweep.add_argument("--tpr-floor", type=unit_interval, default=0.8)
    sweep.add_argument("--out", type=Path, metavar="FILE.h5", help="metrics as HDF5 grid arrays")
    sweep.add_argument("--plots", type=Path, metavar="DIR", help="write PNG figures here")
    sweep.add_argument(
        "--no-baselines", action="store_true", help=argparse.SUPPRESS
    )  # before --baselines: it skipped the global distance, now the default
    _add_baselines(sweep)
    sweep.add_argument("--global-distance", action="store_true")
    sweep.add_argument("--float64", action="store_true")
    sweep.add_argument("--chunk", type=positive_int, default=4)
    _add_radius(sweep)
    _add_common(sweep)
    sweep.set_defaults(handler=cmd_sweep)

    simulate = commands.add_parser("simulate", help="simulate the DNF controller to a dataset")
    simulate.add_argument("--swarm", help="116, 487, a robot count (lattice disc) or a CSV file")
    simulate.add_argument("--geometry", choices=("moons", "sdss"), default="moons")
    simulate.add_argument("--configs", type=positive_int, help="number of random configurations")
    simulate.add_argument("--seed", type=seed_int, default=0)
    simulate.add_argument("--plan", type=Path, help="simulate this plan's own targets instead")
    simulate.add_argument("--no-priority-layer", action="store_true")
    simulate.add_argument(
        "--order",
        choices=("sequential", "synchronous"),
        default="sequential",
        help="update order: the original's robot by robot (default), or all at once",
    )
    simulate.add_argument(
        "--precision",
        choices=("float32", "float64"),
        default="float32",
        help="float64 (sequential order only) agrees with the original on a few more robots",
    )
    simulate.add_argument("--chunk", type=positive_int, default=256, help="configs per write")
    simulate.add_argument("-o", "--output", required=True, type=Path)
    _add_common(simulate)
    simulate.set_defaults(handler=cmd_simulate)

    show = commands.add_parser("show", help="draw one configuration's focal plane")
    show.add_argument("data", nargs="?", type=Path, help="dataset (default: the embedded one)")
    show.add_argument("--config", type=int, default=0)
    show.add_argument("-o", "--output", required=True, type=Path)
    show.add_argument("--dpi", type=dpi_int, default=150, help=f"at most {MAX_DPI}")
    _add_common(show)
    show.set_defaults(handler=cmd_show)

    tune = commands.add_parser("tune", help="gradient tuning (optax) scored on a held-out split")
    tune.add_argument("data", nargs="?", type=Path, help="dataset (default: the embedded one)")
    tune.add_argument("--k", type=positive_int, default=13)
    tune.add_argument(
        "--objective",
        choices=("balanced_accuracy", "f1", "balanced_accuracy_at_tpr"),
        default="balanced_accuracy",
    )
    tune.add_argument("--tpr-floor", type=unit_interval, default=0.8)
    tune.add_argument(
        "--params", choices=("abq", "per-neighbour-count", "per-robot"), default="abq"
    )
    tune.add_argument("--holdout", type=unit_interval, default=0.2, help="held-out fraction")
    tune.add_argument("--iterations", type=positive_int, default=15)
    tune.add_argument("--test-size", type=positive_int, default=51)
    tune.add_argument("--seed", type=seed_int, default=0)
    tune.add_argument("--steps", type=positive_int, default=300)
    tune.add_argument("--learning-rate", type=positive_finite, default=0.05)
    tune.add_argument("--global-distance", action="store_true")
    tune.add_argument("--float64", action="store_true")
    tune.add_argument("--chunk", type=positive_int, default=8)
    _add_radius(tune)
    _add_common(tune)
    tune.set_defaults(handler=cmd_tune)

    add_train_parser(commands, _add_common, seed_int, positive_int)

    merge = commands.add_parser("merge", help="append histories of the same layout")
    merge.add_argument("inputs", nargs="+", type=Path)
    merge.add_argument("-o", "--output", required=True, type=Path)
    _add_common(merge)
    merge.set_defaults(handler=cmd_merge)
    return parser


PARALLEL_COMMANDS = ("evaluate", "predict", "sweep", "tune")


def use_every_core(argv: Sequence[str]) -> None:
    """Expose each CPU core as a host device for the predictor's commands (test configurations
    are split over devices, see jaxknn.parallel), unless JAX is already running or the user set
    the device count. The simulator keeps one device (its batch is one program)."""
    if "jax" in sys.modules or not any(command in argv for command in PARALLEL_COMMANDS):
        return
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        count = f"--xla_force_host_platform_device_count={max(1, cores or 1)}"
        os.environ["XLA_FLAGS"] = f"{flags} {count}".strip()


def use_compilation_cache() -> None:
    """JAX's persistent compilation cache, on by default in a user cache folder
    (``$JAXKNN_COMPILATION_CACHE``, or ``$XDG_CACHE_HOME/jaxknn/xla``, or ``~/.cache/jaxknn/xla``;
    ``JAXKNN_COMPILATION_CACHE=off`` disables it), so repeated commands skip compilation."""
    import jax

    folder = os.environ.get("JAXKNN_COMPILATION_CACHE")
    if folder == "off" or jax.config.jax_compilation_cache_dir:
        return
    if folder is None:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        folder = os.path.join(base, "jaxknn", "xla")
    jax.config.update("jax_compilation_cache_dir", folder)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def _one_line_warning(command: str):
    """A ``warnings.formatwarning`` of one line: ``jaxknn CMD: warning: message`` (formatting
    only, so whoever records warnings still gets them)."""

    def format_warning(message, category, filename, lineno, line=None) -> str:
        return f"jaxknn {command}: warning: {' '.join(str(message).split())}\n"

    return format_warning


def _error_line(error: BaseException) -> str:
    """One line for an error: the path an OS error names (no ``file:``), no line breaks."""
    text = str(error)
    if isinstance(error, OSError) and error.strerror:
        text = error.strerror
        if error.filename:
            text = f"{error.filename}: {text}"
    return " ".join(text.split()) or type(error).__name__


def _run(args: argparse.Namespace) -> None:
    """Check every output path, then run the command and write its JSON."""
    try:
        guard.check_outputs(args, default_dataset_path)
    except guard.PathError as error:
        raise UsageError(str(error)) from None
    payload = args.handler(args)
    datasets = payload.pop("_datasets", {})
    if args.json is not None:
        write_json(args.json, {"provenance": provenance(args, datasets), **payload})


def main(argv: Sequence[str] | None = None) -> int:
    use_every_core(list(sys.argv[1:] if argv is None else argv))
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        args.argv_text = list(sys.argv[1:] if argv is None else argv)
    except SystemExit as exit_:  # usage errors (one line, code 2), --help, --version
        return int(exit_.code or 0)
    default_format = warnings.formatwarning
    warnings.formatwarning = _one_line_warning(args.command)
    try:
        return _main(args)
    finally:
        warnings.formatwarning = default_format


def _main(args: argparse.Namespace) -> int:
    """Run a parsed command: refusals and failures are one line on stderr and exit code 2."""
    from jaxknn.experiments.sweep import GridTooLarge
    from jaxknn.io.dataset import DatasetError

    limits.set_limit(getattr(args, "memory_limit", None))
    if args.command in PARALLEL_COMMANDS:
        use_compilation_cache()
    if getattr(args, "float64", False):
        import jax

        jax.config.update("jax_enable_x64", True)
    prefix = f"jaxknn {args.command}: error:"
    try:
        _run(args)
    except (DatasetError, UsageError, GridTooLarge, limits.ResourceError) as error:
        sys.stderr.write(f"{prefix} {' '.join(str(error).split())}\n")
        return EXIT_USAGE
    except OSError as error:  # an output path that cannot be written, a vanished input
        sys.stderr.write(f"{prefix} {_error_line(error)}\n")
        return EXIT_USAGE
    except KeyboardInterrupt:
        sys.stderr.write(f"jaxknn {args.command}: interrupted\n")
        return 130
    except (ArithmeticError, MemoryError, RuntimeError, TypeError, ValueError) as error:
        if os.environ.get("JAXKNN_DEBUG"):
            raise
        name = type(error).__name__
        sys.stderr.write(f"{prefix} {name}: {_error_line(error)} (JAXKNN_DEBUG=1 for details)\n")
        return EXIT_USAGE
    finally:
        limits.set_limit(None)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
