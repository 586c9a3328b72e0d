"""Rich tables and progress bars of the commands (rendering only: every number comes computed).
rich is imported on first use, so a ``--quiet`` command never loads it."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

from jaxknn.metrics import RATE_NAMES
from jaxknn.progress import Tick

if TYPE_CHECKING:
    from rich.console import Console
    from rich.table import Table

_CONSOLE: Console | None = None


def console() -> Console:
    global _CONSOLE
    if _CONSOLE is None:
        from rich.console import Console

        _CONSOLE = Console()
    return _CONSOLE


def _table(**settings) -> Table:
    from rich.table import Table

    return Table(**settings)


class _Bars:
    """Progress bars shown one after another (rich allows one live display at a time): a
    tick of another description closes the bar before it."""

    def __init__(self, unit: str):
        self.unit, self.bar, self.description = unit, None, None

    def tick(self, description: str, done: int, total: int) -> None:
        if description != self.description:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self.close()
            columns = (
                TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                TextColumn("{task.fields[rate]}"), TimeElapsedColumn(), TextColumn("left"),
                TimeRemainingColumn(),
            )  # fmt: skip
            self.bar = Progress(*columns, console=console(), transient=True)
            self.bar.start()
            self.task = self.bar.add_task(description, total=total, rate="")
            self.description = description
        elapsed = self.bar.tasks[0].elapsed or 0.0
        rate = f"{done / elapsed:.1f} {self.unit}/s" if elapsed > 0 else ""
        self.bar.update(self.task, completed=done, total=total, rate=rate)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()
        self.bar, self.description = None, None


class Reporter(NamedTuple):
    """What a command shows on the terminal: its tables (this module's ``print_*``) and
    progress bars; with ``quiet``, nothing (errors still go to stderr)."""

    quiet: bool = False

    def show(self, render: Callable[..., None], *args: Any, **kwargs: Any) -> None:
        """``render(*args, **kwargs)``, unless quiet."""
        if not self.quiet:
            render(*args, **kwargs)

    def progress(self, description: str, total: int, unit: str = "configs"):
        """A context yielding ``tick(done, total)`` of one bar (:func:`progress`)."""
        return progress(description, total, self.quiet, unit)

    def progress_bars(self, total: int, *descriptions: str):
        """A context yielding one ``tick`` per description (:func:`progress_bars`)."""
        return progress_bars(total, self.quiet, *descriptions)


@contextlib.contextmanager
def progress(description: str, total: int, quiet: bool, unit: str = "configs") -> Iterator[Tick]:
    """A progress bar (terminal only, not with ``--quiet``); yields ``tick(done, total)``.
    Bars of nested ``progress`` blocks are shown one after another, as their ticks come."""
    global _BARS
    if quiet or not console().is_terminal:
        yield lambda done, total: None
        return
    outer = _BARS is None
    _BARS = _Bars(unit) if outer else _BARS
    try:
        yield lambda done, total: _BARS.tick(description, done, total)
    finally:
        if outer:
            _BARS.close()
            _BARS = None


_BARS: _Bars | None = None


@contextlib.contextmanager
def progress_bars(total: int, quiet: bool, *descriptions: str):
    """One progress bar per description (nested, as ``with progress(a), progress(b)``)."""
    with contextlib.ExitStack() as stack:
        yield [stack.enter_context(progress(d, total, quiet)) for d in descriptions]


def _fmt(value: Any, percent: bool = True) -> str:
    if value is None:
        return "—"
    if isinstance(value, float):
        return f"{100 * value:.2f} %" if percent else f"{value:.4f}"
    return str(value)


def print_model_info(info: dict) -> None:
    """The table of ``jaxknn info --model``."""
    table = _table(title=info["model"], show_header=False)
    spec, geometry = info["spec"], info["geometry"]
    table.add_row("network", f"{spec['rounds']} round(s) over {spec['slots']} slots, "
                  f"width {spec['width']}")  # fmt: skip
    table.add_row("geometry", f"pitch {geometry['pitch_mm']:g} mm, arms "
                  f"{geometry['alpha_arm_mm']:g} / {geometry['beta_arm_mm']:g} mm")  # fmt: skip
    layouts = ", ".join(f"{x.get('configurations', '?')} x {x['robots']}"
                        for x in info["layouts"])  # fmt: skip
    table.add_row("trained on", f"{layouts} (configurations x robots)")
    table.add_row("training rate", _fmt(info["training_rate"]))
    for name, value in info["validation"].items():
        shown = f"{value:.4f}" if name.endswith("loss") else _fmt(value)
        table.add_row(name.replace("_", " "), shown)
    table.add_row("threshold", _fmt(info["calibration"]["threshold"]))
    for name, value in info["provenance"].items():
        table.add_row(name.replace("_", " "), str(value))
    console().print(table)


def print_info(path: Path, info: dict) -> None:
    table = _table(title=f"{path}", show_header=False)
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
    groups = _table(title="by neighbour count")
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
    table = _table(title=title)
    table.add_column("")
    table.add_column("predicted converged", justify="right")
    table.add_column("predicted not", justify="right")
    table.add_row("converged", str(pooled["tp"]), str(pooled["fn"]))
    table.add_row("not converged", str(pooled["fp"]), str(pooled["tn"]))
    return table


def rates_table(metrics: dict) -> Table:
    table = _table(title="rates (pooled; mean ± std over iterations)")
    table.add_column("metric")
    table.add_column("pooled", justify="right")
    table.add_column("mean ± std", justify="right")
    for name in RATE_NAMES:
        mean, std = metrics["mean"][name], metrics["std"][name]
        spread = _fmt(mean) + ("" if std is None else f" ± {100 * std:.2f}")
        table.add_row(name, _fmt(metrics["pooled"][name]), spread)
    return table


def neighbour_table(metrics: dict) -> Table:
    table = _table(title="by neighbour count (pooled; robot mean)")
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
    table = _table(title="the method beside baselines on the same splits (pooled)")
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


def print_evaluation(path: Path, swarm, payload: dict) -> None:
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
    table = _table(title=f"predictors on the same {learned['iterations']} splits (pooled)")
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


def print_prediction(path: Path, payload: dict, min_rate: float | None) -> None:
    table = _table(title=f"{path}: predicted convergence per configuration")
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


def print_sweep(path: Path, payload: dict, tpr_floor: float) -> None:
    console().print(
        f"[bold]{path}[/]: {payload['points']} grid points, {payload['iterations']} iterations × "
        f"{payload['test_size']} test configurations ({payload['seconds']:.2f} s)"
    )
    table = _table(title="best settings (pooled over iterations)")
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
    base = _table(title="baselines on the same splits (pooled)")
    for column in ("baseline", "TPR", "TNR", "balanced acc.", "F1"):
        base.add_column(column, justify="right")
    for label, block in baseline_rows(payload["baselines"]):
        pooled = block["pooled"]
        base.add_row(label, *(_fmt(pooled[m]) for m in ("tpr", "tnr", "balanced_accuracy", "f1")))
    console().print(base)


def print_tune(path: Path, payload: dict) -> None:
    console().print(
        f"[bold]{path}[/]: tuned {payload['params']} for {payload['objective']} at "
        f"k={payload['k']} on {payload['tuning_configurations']} configurations; scored on "
        f"{payload['heldout_configurations']} held-out configurations"
    )
    table = _table(title="held-out split (never seen by tuning or the grid choice)")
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


def print_written(payload: dict, before: str = "", after: str = "") -> None:
    """What ``merge`` and ``simulate`` wrote: its configurations, robots and file."""
    console().print(
        f"{before}{payload['configurations']} configurations of "
        f"{payload['robots']} robots → [bold]{payload['output']}[/]{after}"
    )


def print_simulated(payload: dict) -> None:
    """What ``simulate`` wrote, in how long, and its convergence rate."""
    rate = f"convergence rate {100 * payload['convergence_rate']:.2f} %"
    print_written(payload, after=f" ({payload['seconds']:.1f} s); {rate}")


def sweep_payload(result, points: int, iterations: int, test_size: int, plots: list) -> dict:
    """The JSON of ``jaxknn sweep`` from a :class:`jaxknn.experiments.sweep.SweepResult`."""
    summary = result.summary
    payload = {
        "grid": dict(summary.axes),
        "points": points,
        "iterations": iterations,
        "test_size": test_size,
        "seconds": result.seconds,
        "best": summary.best,
        "baselines": {} if result.baselines is None else result.baselines.as_json(),
        "auc": result.auc or None,
        "plots": plots,
    }
    if summary.records is not None:
        payload["records"] = summary.records
    return payload


def training_payload(output: Path, trained, seconds: float) -> dict:
    """The JSON of ``jaxknn train``: the run's length, its best check on the validation split,
    the training rate and the calibrated threshold."""
    record = trained.record
    best = record["history"][record["best_check"] - 1]
    return {
        "output": str(output),
        "steps_run": record["history"][-1]["step"],
        "best_step": best["step"],
        "validation": {k: v for k, v in best.items() if k != "step"},
        "training_rate": record["training_rate"],
        "threshold": trained.calibration.threshold,
        "seconds": seconds,
    }


def print_training(output: Path, record: dict, payload: dict) -> None:
    robots = " + ".join(str(layout["robots"]) for layout in record["layouts"])
    console().print(
        f"trained on {record['training_configurations']} configurations of "
        f"{robots} robots in {payload['seconds']:.1f} s ({payload['steps_run']} steps, "
        f"best at {payload['best_step']}): validation balanced accuracy "
        f"{_fmt(payload['validation']['validation_balanced_accuracy'])} → [bold]{output}[/]"
    )
