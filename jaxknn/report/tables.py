"""Rich tables and progress bars for the CLI (no numerics here)."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from jaxknn.metrics import RATE_NAMES

_CONSOLE: Console | None = None


def console() -> Console:
    global _CONSOLE
    if _CONSOLE is None:
        _CONSOLE = Console()
    return _CONSOLE


@contextlib.contextmanager
def progress(
    description: str, total: int, quiet: bool, unit: str = "configs"
) -> Iterator[Callable[[int, int], None]]:
    """A progress bar (terminal only, not with ``--quiet``); yields ``tick(done, total)``."""
    if quiet or not console().is_terminal:
        yield lambda done, total: None
        return
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeElapsedColumn(),
        TextColumn("left"),
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=console(), transient=True) as bar:
        task = bar.add_task(description, total=total, rate="")

        def tick(done: int, total: int) -> None:
            elapsed = bar.tasks[0].elapsed or 0.0
            rate = f"{done / elapsed:.1f} {unit}/s" if elapsed > 0 else ""
            bar.update(task, completed=done, total=total, rate=rate)

        yield tick


def _fmt(value: Any, percent: bool = True) -> str:
    if value is None:
        return "—"
    if isinstance(value, float):
        return f"{100 * value:.2f} %" if percent else f"{value:.4f}"
    return str(value)


def print_info(path: Path, info: dict, quiet: bool) -> None:
    if quiet:
        return
    table = Table(title=f"{path}", show_header=False)
    table.add_row("robots", str(info["robots"]))
    table.add_row("configurations", str(info["configurations"]))
    table.add_row("kind", "plan (no labels)" if info["plan"] else "labelled history")
    geometry = info["geometry"]
    table.add_row(
        "geometry",
        f"pitch {geometry['pitch_mm']:g} mm, arms {geometry['alpha_arm_mm']:g} / "
        f"{geometry['beta_arm_mm']:g} mm",
    )
    table.add_row("generator", str(info["generator"]))
    table.add_row("seed", str(info["seed"]))
    table.add_row("assigned", _fmt(info["assigned_fraction"]))
    if "convergence_rate" in info:
        table.add_row("convergence rate", _fmt(info["convergence_rate"]))
    clearance = info.get("clearance")
    if clearance is not None:
        table.add_row(
            f"closest approach < {clearance['clearance_mm']:g} mm",
            f"{_fmt(clearance['configurations_below_clearance'])} of configurations (median "
            f"{clearance['closest_approach_median_mm']:.2f} mm)",
        )
    console().print(table)
    groups = Table(title="by neighbour count")
    groups.add_column("neighbours", justify="right")
    groups.add_column("robots", justify="right")
    if "convergence_rate" in info:
        groups.add_column("convergence rate", justify="right")
    for count, robots in info["robots_by_neighbour_count"].items():
        row = [count, str(robots)]
        if "convergence_rate" in info:
            row.append(_fmt(info["convergence_rate_by_neighbour_count"][count]))
        groups.add_row(*row)
    console().print(groups)


def confusion_table(pooled: dict, title: str) -> Table:
    table = Table(title=title)
    table.add_column("")
    table.add_column("predicted converged", justify="right")
    table.add_column("predicted not", justify="right")
    table.add_row("converged", str(pooled["tp"]), str(pooled["fn"]))
    table.add_row("not converged", str(pooled["fp"]), str(pooled["tn"]))
    return table


def rates_table(metrics: dict) -> Table:
    table = Table(title="rates (pooled; mean ± std over iterations)")
    table.add_column("metric")
    table.add_column("pooled", justify="right")
    table.add_column("mean ± std", justify="right")
    for name in RATE_NAMES:
        mean, std = metrics["mean"][name], metrics["std"][name]
        spread = _fmt(mean) + ("" if std is None else f" ± {100 * std:.2f}")
        table.add_row(name, _fmt(metrics["pooled"][name]), spread)
    return table


def neighbour_table(metrics: dict) -> Table:
    table = Table(title="by neighbour count (pooled; robot mean)")
    for column in ("neighbours", "robots", "TPR", "TNR", "balanced acc.", "robot-mean bal. acc."):
        table.add_column(column, justify="right")
    for count, group in metrics["by_neighbour_count"].items():
        table.add_row(
            count,
            str(group["robots"]),
            _fmt(group["tpr"]),
            _fmt(group["tnr"]),
            _fmt(group["balanced_accuracy"]),
            _fmt(group["robot_mean"]["balanced_accuracy"]),
        )
    return table


def baseline_rows(baselines: dict) -> list[tuple[str, dict]]:
    """(label, metric block) of each baseline (none with ``--baselines none``)."""
    if not baselines:
        return []
    rows = [("always converges", baselines["always_converges"]["metrics"])]
    rate = baselines["training_rate"]
    rows.append((f"robot's training rate > {rate['q']:g}", rate["metrics"]))
    if "global_distance" in baselines:
        rows.append(("global distance (paper's Delta)", baselines["global_distance"]["metrics"]))
    return rows


def baseline_table(metrics: dict, baselines: dict) -> Table:
    table = Table(title="the method beside baselines on the same splits (pooled)")
    for column in ("predictor", "TPR", "TNR", "balanced acc.", "precision", "F1"):
        table.add_column(column, justify="right")
    rows = [("this method", metrics), *baseline_rows(baselines)]
    for label, block in rows:
        pooled = block["pooled"]
        table.add_row(
            label,
            *(_fmt(pooled[m]) for m in ("tpr", "tnr", "balanced_accuracy", "precision", "f1")),
        )
    return table


def print_evaluation(path: Path, swarm, payload: dict, quiet: bool) -> None:
    if quiet:
        return
    setting = payload["setting"]
    console().print(
        f"[bold]{path}[/]: {swarm.n_robots} robots, {swarm.n_configs} configurations; "
        f"k={setting['k']} alpha={setting['alpha']:g} beta={setting['beta']:g} "
        f"q={setting['q']:g}; {payload['iterations']} iterations × {payload['test_size']} test "
        f"configurations ({payload['seconds']:.2f} s)"
    )
    metrics = payload["metrics"]
    console().print(confusion_table(metrics["pooled"], "confusion matrix (pooled)"))
    console().print(rates_table(metrics))
    console().print(neighbour_table(metrics))
    console().print(baseline_table(metrics, payload["baselines"]))
    observation = payload["observation"]
    console().print(
        "per configuration: predicted rate MAE "
        f"{_fmt(observation['predicted_rate_mae'])}, correlation "
        f"{_fmt(observation['predicted_rate_correlation'], percent=False)}; expected rate MAE "
        f"{_fmt(observation['expected_rate_mae'])}"
    )
    if "learned" in payload:
        console().print(comparison_table(payload))


MIN_RATE_SHOWN = 0.7  # the min-rate decision's accuracy over plans in the comparison table


def comparison_table(payload: dict) -> Table:
    """The learned predictor beside the k-NN and the baselines, pooled over the same splits."""
    learned = payload["learned"]
    table = Table(title=f"predictors on the same {learned['iterations']} splits (pooled)")
    columns = ("predictor", "TPR", "TNR", "balanced acc.", "F1", "rate MAE", "ECE",
               f"rate >= {MIN_RATE_SHOWN:g} right")  # fmt: skip
    for column in columns:
        table.add_column(column, justify="right")
    rows: list[tuple[str, dict, Any]] = [
        ("learned", learned["metrics"], learned["observation"]),
        (f"k-NN, k={payload['setting']['k']}", payload["metrics"], payload["observation"]),
    ]
    rows += [(label, block, None) for label, block in baseline_rows(payload["baselines"])]
    for label, block, observation in rows:
        pooled = block["pooled"]
        extra = ("", "", "") if observation is None else (
            _fmt(observation["expected_rate_mae"]),
            _fmt(observation["expected_calibration_error"]),
            _fmt(observation["min_rate_decision_accuracy"][f"{MIN_RATE_SHOWN:.2f}"]),
        )  # fmt: skip
        table.add_row(label, *(_fmt(pooled[m]) for m in ("tpr", "tnr", "balanced_accuracy", "f1")),
                      *extra)  # fmt: skip
    return table


def print_prediction(path: Path, payload: dict, min_rate: float | None, quiet: bool) -> None:
    if quiet:
        return
    table = Table(title=f"{path}: predicted convergence per configuration")
    table.add_column("configuration", justify="right")
    table.add_column("predicted rate", justify="right")
    table.add_column("expected rate", justify="right")
    if min_rate is not None:
        table.add_column(f"≥ {100 * min_rate:.1f} %?", justify="center")
    rows = list(enumerate(zip(payload["predicted_rate"], payload["expected_rate"], strict=True)))
    shown = rows if len(rows) <= 40 else rows[:20] + rows[-20:]
    for i, (predicted, expected) in shown:
        row = [str(i), _fmt(predicted), _fmt(expected)]
        if min_rate is not None:
            row.append("yes" if payload["meets_min_rate"][i] else "no")
        table.add_row(*row)
    console().print(table)
    if len(rows) > 40:
        console().print(f"({len(rows) - 40} configurations not shown; see --json)")
    if "metrics" in payload:
        console().print(confusion_table(payload["metrics"]["pooled"], "against the plan's labels"))


def write_sweep(path: Path, summary: dict) -> None:
    """Sweep metrics as HDF5 arrays over the grid's axes, atomically (NAME.partial, rename).

    Layout: ``axes/<name>`` the swept values; ``pooled/<metric>``, ``mean/<metric>``,
    ``std/<metric>`` and ``by_neighbour_count/<c>/<metric>`` arrays of the grid's shape, with
    attribute ``axes`` naming the dimensions; undefined rates are NaN.
    """
    import h5py

    partial = path.with_name(path.name + ".partial")
    try:
        with h5py.File(partial, "w") as handle:
            handle.attrs["schema"] = "jaxknn.sweep/1"
            axes = list(summary["axes"])
            handle.attrs["axes"] = axes
            for name, values in summary["axes"].items():
                handle[f"axes/{name}"] = values
            blocks = {part: summary["arrays"][part] for part in ("pooled", "mean", "std")}
            for count, group in summary["by_neighbour_count"].items():
                blocks[f"by_neighbour_count/{count}"] = group
                handle.require_group(f"by_neighbour_count/{count}").attrs["robots"] = summary[
                    "group_sizes"
                ][count]
            for prefix, arrays in blocks.items():
                for metric, array in arrays.items():
                    handle.create_dataset(
                        f"{prefix}/{metric}", data=array, compression="gzip", shuffle=True
                    )
        partial.replace(path)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise


def print_sweep(path: Path, payload: dict, tpr_floor: float, quiet: bool) -> None:
    if quiet:
        return
    console().print(
        f"[bold]{path}[/]: {payload['points']} grid points, {payload['iterations']} iterations × "
        f"{payload['test_size']} test configurations ({payload['seconds']:.2f} s)"
    )
    table = Table(title="best settings (pooled over iterations)")
    for column in ("objective", "k", "alpha", "beta", "q", "TPR", "TNR", "balanced acc.", "F1"):
        table.add_column(column, justify="right")
    labels = {
        "balanced_accuracy": "max balanced accuracy",
        "balanced_accuracy_at_tpr_floor": f"max bal. acc., TPR ≥ {100 * tpr_floor:g} %",
        "f1": "max F1",
    }
    for key, label in labels.items():
        record = payload["best"][key]
        if record is None:
            table.add_row(label, *["—"] * 8)
            continue
        pooled = record["metrics"]["pooled"]
        table.add_row(
            label,
            str(record["k"]),
            f"{record['alpha']:g}",
            f"{record['beta']:g}",
            f"{record['q']:g}",
            _fmt(pooled["tpr"]),
            _fmt(pooled["tnr"]),
            _fmt(pooled["balanced_accuracy"]),
            _fmt(pooled["f1"]),
        )
    console().print(table)
    if not payload["baselines"]:
        return
    base = Table(title="baselines on the same splits (pooled)")
    for column in ("baseline", "TPR", "TNR", "balanced acc.", "F1"):
        base.add_column(column, justify="right")
    for label, block in baseline_rows(payload["baselines"]):
        pooled = block["pooled"]
        base.add_row(label, *(_fmt(pooled[m]) for m in ("tpr", "tnr", "balanced_accuracy", "f1")))
    console().print(base)


def write_evaluation_plots(directory: Path, swarm, result, payload: dict, neighbour_count) -> list:
    """The evaluate figures as PNG files in ``directory``; returns their paths."""
    import numpy as np

    from jaxknn.cli import figures
    from jaxknn.metrics import confusion_counts, rate_arrays

    directory.mkdir(parents=True, exist_ok=True)
    metrics, observation = payload["metrics"], payload["observation"]
    setting = payload["setting"]
    label = f"k={setting['k']}, alpha={setting['alpha']:g}, beta={setting['beta']:g}"
    written = []

    def save(fig, name):
        figures.save(fig, directory / name)
        written.append(directory / name)

    save(
        figures.confusion_figure(
            metrics["pooled"], f"pooled confusion matrix, {label}, q={setting['q']:g}"
        ),
        "confusion.png",
    )
    save(
        figures.neighbour_count_figure(
            metrics["by_neighbour_count"], f"by neighbour count, {label}"
        ),
        "by_neighbour_count.png",
    )
    per_robot = confusion_counts(result.prediction, result.truth, result.counted, axis=(0, 1))
    robot_ba = rate_arrays(*(per_robot[n] for n in ("tp", "fp", "tn", "fn")))["balanced_accuracy"]
    save(
        figures.focal_plane_values_figure(
            swarm.centers, robot_ba, "balanced accuracy", f"per-robot balanced accuracy, {label}"
        ),
        "focal_plane_balanced_accuracy.png",
    )
    minimums = [float(r) for r in observation["min_rate_decision_accuracy"]]
    save(
        figures.observation_figure(
            observation["predicted_rate"],
            observation["true_rate"],
            minimums,
            list(observation["min_rate_decision_accuracy"].values()),
            f"observation level, {label}",
        ),
        "observation.png",
    )
    calibration = observation["calibration"]
    edges = np.array(calibration["bin_edges"])
    observed = [np.nan if v is None else v for v in calibration["observed_rate"]]
    save(
        figures.calibration_figure(
            (edges[1:] + edges[:-1]) / 2,
            observed,
            calibration["robots"],
            f"calibration of Gamma, {label}",
        ),
        "calibration.png",
    )
    qs = np.linspace(0.0, 1.0, 21)
    gamma = result.gamma[result.counted]
    truth = result.truth[result.counted]
    tpr = [np.mean(gamma[truth] > q) if truth.any() else np.nan for q in qs]
    fpr = [np.mean(gamma[~truth] > q) if (~truth).any() else np.nan for q in qs]
    fig, _ = figures.roc_figure({"varying q": (fpr, tpr, qs)}, f"ROC by q, {label}")
    save(fig, "roc_q.png")
    return written


def write_sweep_plots(directory: Path, summary: dict, grid) -> list:
    """Sweep figures: curves against k and alpha = beta at the best balanced-accuracy setting,
    ROC curves traced by alpha = beta and by q, with AUC."""
    import numpy as np

    from jaxknn.cli import figures

    directory.mkdir(parents=True, exist_ok=True)
    best = summary["best"]["balanced_accuracy"]
    if best is None:
        return []
    axes = summary["axes"]
    pooled = summary["arrays"]["pooled"]
    index = {name: axes[name].index(best[name]) for name in axes if name != "alpha_beta"}
    if grid.paired:
        index["alpha_beta"] = axes["alpha_beta"].index(best["alpha"])
    written = []

    def save(fig, name):
        figures.save(fig, directory / name)
        written.append(directory / name)

    def along(axis: str, metric: str, fixed: dict) -> np.ndarray:
        selector = tuple(slice(None) if a == axis else fixed[a] for a in grid.axes)
        return pooled[metric][selector]

    def diagonal(metric: str, fixed: dict) -> tuple[list, np.ndarray] | None:
        if grid.paired:
            return axes["alpha_beta"], along("alpha_beta", metric, fixed)
        common = [v for v in axes["alpha"] if v in axes["beta"]]
        if len(common) < 2:
            return None
        values = [
            pooled[metric][fixed["k"], axes["alpha"].index(v), axes["beta"].index(v), fixed["q"]]
            for v in common
        ]
        return common, np.array(values)

    where = ", ".join(f"{n}={best[n]:g}" for n in ("alpha", "beta", "q"))
    if len(axes["k"]) > 1:
        save(
            figures.sweep_curve_figure(
                axes["k"],
                {
                    "TPR": along("k", "tpr", index),
                    "TNR": along("k", "tnr", index),
                    "balanced accuracy": along("k", "balanced_accuracy", index),
                },
                "k (neighbours)",
                f"against k at {where}",
            ),
            "rates_vs_k.png",
        )
        save(
            figures.sweep_curve_figure(
                axes["k"],
                {
                    "precision": along("k", "precision", index),
                    "recall (TPR)": along("k", "tpr", index),
                    "F1": along("k", "f1", index),
                },
                "k (neighbours)",
                f"against k at {where}",
            ),
            "precision_recall_f1_vs_k.png",
        )
    at_k = f"k={best['k']}, q={best['q']:g}"
    curves = {
        name: diagonal(key, index)
        for name, key in (
            ("TPR", "tpr"),
            ("TNR", "tnr"),
            ("balanced accuracy", "balanced_accuracy"),
        )
    }
    roc = {}
    if all(c is not None for c in curves.values()):
        values = curves["TPR"][0]
        save(
            figures.sweep_curve_figure(
                values,
                {n: c[1] for n, c in curves.items()},
                "alpha = beta",
                f"against alpha = beta at {at_k}",
            ),
            "rates_vs_alpha_beta.png",
        )
        roc["varying alpha = beta"] = (diagonal("fpr", index)[1], curves["TPR"][1], values)
    if len(axes["q"]) > 1:
        roc["varying q"] = (along("q", "fpr", index), along("q", "tpr", index), axes["q"])
    if roc:
        fig, aucs = figures.roc_figure(roc, f"ROC at k={best['k']}")
        save(fig, "roc.png")
        summary["auc"] = aucs
    return written


def print_tune(path: Path, payload: dict, quiet: bool) -> None:
    if quiet:
        return
    console().print(
        f"[bold]{path}[/]: tuned {payload['params']} for {payload['objective']} at "
        f"k={payload['k']} on {payload['tuning_configurations']} configurations; scored on "
        f"{payload['heldout_configurations']} held-out configurations"
    )
    table = Table(title="held-out split (never seen by tuning or the grid choice)")
    for column in ("chosen by", "values", "TPR", "TNR", "balanced acc.", "F1"):
        table.add_column(column, justify="right")
    rows = [("grid (best on tuning splits)", payload["grid_best"])]
    rows.append((f"optax, {payload['params']}", payload["tuned"]))
    if "abq" in payload:
        rows.append(("optax, abq", payload["abq"]))
    for label, result in rows:
        values = result["values"]
        shown = ", ".join(f"{k}={v:.3g}" for k, v in values.items() if isinstance(v, float))
        if "corrector_by_neighbour_count" in values:
            shown += ", c=" + " ".join(
                f"{c}:{v:.2f}" for c, v in values["corrector_by_neighbour_count"].items()
            )
        if "corrector_summary" in values:
            summary = values["corrector_summary"]
            shown += f", c in [{summary['min']:.2f}, {summary['max']:.2f}]"
        pooled = result["heldout"]["pooled"]
        table.add_row(
            label, shown, *(_fmt(pooled[m]) for m in ("tpr", "tnr", "balanced_accuracy", "f1"))
        )
    console().print(table)
