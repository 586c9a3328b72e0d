"""The learned predictor against the k-NN, a GBM anchor and the measured ceiling (issue 10).

    python bench/learned.py DATA [--train-rows N_TRAIN] [--seed S] [--only knn_paper,learned,...]
                            [--out bench/learned_NAME.json]
    python bench/learned.py --figure PNG RESULT.json [RESULT.json ...]   (and their tables)
    python bench/learned.py --scaling ...   (the data-scaling curve: bench/scaling.py)

The first ``N_TRAIN`` configurations of ``DATA`` (default: 80 % of the file) are the training
history, the rest a labelled plan. Every predictor is trained on the history only and scored on
the plan, over the assigned robots:

* ``knn_paper``: the paper's k-NN at k = 13, alpha = beta = 1, q = 0.5;
* ``knn_tuned``: the k-NN at the (k, alpha = beta, q) of best balanced accuracy in a sweep over
  the history alone (``jaxknn.experiments.sweep``: Monte Carlo splits of the history, as
  ``jaxknn sweep``);
* ``learned``: ``jaxknn.learned.fit`` then ``predict_swarm`` (Gamma is Platt-calibrated);
* ``gbm``: scikit-learn ``HistGradientBoostingClassifier`` (class-balanced) over 22 plain
  per-robot features (:func:`gbm_features`); its probabilities are class-balanced, hence not
  calibrated, and its ECE is reported as it is.

Metrics: balanced accuracy, TPR, TNR, F1; the expected-rate MAE (mean over plan configurations
of |mean Gamma over assigned robots - true rate|) beside the constant baseline's (always
answering the history's rate); ECE (``jaxknn.metrics.calibration_error``). Times are wall
seconds (``time.perf_counter``) and include JAX compilation. The oracle ceiling at 10 and
100 µm is read from ``bench/ceiling_<n>.json`` (``bench/ceiling.py``) for the swarm's size.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

import jax
import numpy as np

from jaxknn.experiments.cv import make_splits, split_keys
from jaxknn.experiments.knn import predict_plan
from jaxknn.experiments.sweep import Grid, make_groups, parse_range, sweep_counts, sweep_summary
from jaxknn.io.dataset import Swarm, file_sha256, read_swarm
from jaxknn.layout import neighbourhoods
from jaxknn.metrics import calibration_error, confusion_counts, rates
from jaxknn.predict import Setting
from jaxknn.search import history_from_arrays, neighbour_arrays

BENCH = Path(__file__).resolve().parent
PAPER_SETTING = Setting(13, 1.0, 1.0, 0.5)
SWEEP = {"k": "1:64", "alpha_beta": "0.8:1.2:0.05", "q": "0.3:0.7:0.02"}
SWEEP_ITERATIONS, SWEEP_TEST_SIZE = 15, 51
CEILING_EPS_MM = (0.01, 0.1)
LABELS = {
    "knn_paper": "k-NN, paper default",
    "knn_tuned": "k-NN, best tuned",
    "learned": "learned (jaxknn.learned)",
    "gbm": "GBM anchor",
}


# ----------------------------------------------------------------------------- scoring


def score(gamma: np.ndarray, decision: np.ndarray, plan: Swarm, train_rate: float) -> dict:
    """BA, TPR, TNR, F1, expected-rate MAE (and the constant's), ECE over assigned robots."""
    truth, counted = plan.converged, plan.assigned
    counts = confusion_counts(decision, truth, counted)
    values = {name: int(counts[name]) for name in ("tp", "fp", "tn", "fn")}
    metric = rates(*values.values())
    number = counted.sum(axis=1)
    rows = number > 0
    expected = np.where(counted, gamma, 0.0).sum(axis=1)[rows] / number[rows]
    predicted = (decision & counted).sum(axis=1)[rows] / number[rows]
    true_rate = (truth & counted).sum(axis=1)[rows] / number[rows]
    return {
        **values,
        "balanced_accuracy": metric["balanced_accuracy"],
        "tpr": metric["tpr"],
        "tnr": metric["tnr"],
        "f1": metric["f1"],
        "expected_rate_mae": float(np.abs(expected - true_rate).mean()),
        "predicted_rate_mae": float(np.abs(predicted - true_rate).mean()),
        "constant_rate_mae": float(np.abs(train_rate - true_rate).mean()),
        "ece": calibration_error(gamma[counted], truth[counted]),
    }


def timed(function: Callable, *args):
    """(result, wall seconds) of one call."""
    started = time.perf_counter()
    result = function(*args)
    return result, time.perf_counter() - started


# ----------------------------------------------------------------------------- k-NN


def knn_history(history: Swarm):
    """Device arrays of the history and its layout's neighbourhoods (float32, as the CLI)."""
    nb = neighbourhoods(history.centers, history.pitch_mm)
    arrays = history_from_arrays(history.targets, history.converged, history.assigned)
    return nb, neighbour_arrays(nb), arrays


def sweep_grid() -> Grid:
    """The tuning grid of :data:`SWEEP`, alpha = beta."""
    alpha = np.array(parse_range(SWEEP["alpha_beta"]))
    return Grid(
        np.array(parse_range(SWEEP["k"], integer=True)),
        alpha,
        alpha,
        np.array(parse_range(SWEEP["q"])),
        paired=True,
    )


def tune_knn(history: Swarm, seed: int) -> dict:
    """The (k, alpha = beta, q) of best pooled balanced accuracy over Monte Carlo splits of
    the history alone (``jaxknn sweep``'s path: ``sweep_counts`` then ``sweep_summary``)."""
    nb, neighbours, arrays = knn_history(history)
    grid = sweep_grid()
    splits = make_splits(split_keys(seed, SWEEP_ITERATIONS), history.n_configs, SWEEP_TEST_SIZE)
    groups = make_groups(nb.neighbour_count, nb.total)
    counts = sweep_counts(arrays, neighbours, groups, history, splits, grid)
    best = sweep_summary(counts, grid, groups, 0.8, records=False).best["balanced_accuracy"]
    return {
        "setting": {name: best[name] for name in ("k", "alpha", "beta", "q")},
        "sweep_balanced_accuracy": best["metrics"]["pooled"]["balanced_accuracy"],
    }


def run_knn(history: Swarm, plan: Swarm, setting: Setting) -> tuple[np.ndarray, np.ndarray, float]:
    """(Gamma, y, seconds) of the k-NN at ``setting`` for the plan against the whole history."""
    started = time.perf_counter()
    _, neighbours, arrays = knn_history(history)
    gamma, decision = predict_plan(arrays, neighbours, plan.targets, setting)
    return np.asarray(gamma, float), np.asarray(decision, bool), time.perf_counter() - started


# ----------------------------------------------------------------------------- GBM anchor


def direction_neighbours(centers: np.ndarray, pitch: float) -> np.ndarray:
    """(n, 6) index of the neighbour at lattice direction 0, 60, ..., 300 degrees (the robot
    whose centre lies within 0.25 pitch of centre + pitch (cos, sin)), -1 where none."""
    angles = np.deg2rad(np.arange(6) * 60.0)
    offsets = pitch * np.stack([np.cos(angles), np.sin(angles)], axis=1)  # (6, 2)
    spots = centers[:, None, :] + offsets[None, :, :]  # (n, 6, 2)
    distance = np.linalg.norm(spots[:, :, None, :] - centers[None, None, :, :], axis=-1)
    nearest = distance.argmin(axis=-1)
    return np.where(distance.min(axis=-1) < 0.25 * pitch, nearest, -1)


def gbm_features(swarm: Swarm) -> np.ndarray:
    """(N * n, 22) per-robot features, configuration-major: the robot's target relative to
    its centre (x, y, r); per lattice direction the neighbour's target relative to the
    robot's centre (x, y) and its distance to the robot's target (NaN without a neighbour);
    the neighbour count."""
    centers, targets = swarm.centers, swarm.targets.astype(np.float64)
    own = targets - centers[None]  # (N, n, 2)
    columns = [own[..., 0], own[..., 1], np.linalg.norm(own, axis=-1)]
    for j in direction_neighbours(centers, swarm.pitch_mm).T:  # (n,) per direction
        present = j >= 0
        other = targets[:, np.where(present, j, 0)]  # (N, n, 2)
        relative = np.where(present[None, :, None], other - centers[None], np.nan)
        gap = np.where(present[None], np.linalg.norm(other - targets, axis=-1), np.nan)
        columns += [relative[..., 0], relative[..., 1], gap]
    count = neighbourhoods(centers, swarm.pitch_mm).neighbour_count
    columns.append(np.broadcast_to(count[None].astype(np.float64), own.shape[:2]))
    return np.stack(columns, axis=-1).reshape(-1, len(columns))


def fit_gbm(history: Swarm, seed: int):
    """A class-balanced ``HistGradientBoostingClassifier`` on the assigned history robots."""
    from sklearn.ensemble import HistGradientBoostingClassifier

    counted = history.assigned.reshape(-1)
    model = HistGradientBoostingClassifier(class_weight="balanced", max_iter=300, random_state=seed)
    return model.fit(gbm_features(history)[counted], history.converged.reshape(-1)[counted])


def predict_gbm(model, plan: Swarm) -> tuple[np.ndarray, np.ndarray]:
    """(Gamma = P(converged), y = predict), each (T, n)."""
    x = gbm_features(plan)
    shape = plan.assigned.shape
    gamma = model.predict_proba(x)[:, list(model.classes_).index(True)].reshape(shape)
    return gamma, np.asarray(model.predict(x), bool).reshape(shape)


# ----------------------------------------------------------------------------- predictors


def knn_paper_row(history: Swarm, plan: Swarm, seed: int, train_rate: float) -> dict:
    gamma, decision, seconds = run_knn(history, plan, PAPER_SETTING)
    return {
        "setting": PAPER_SETTING._asdict(), "train_seconds": 0.0, "inference_seconds": seconds,
        **score(gamma, decision, plan, train_rate),
    }  # fmt: skip


def knn_tuned_row(history: Swarm, plan: Swarm, seed: int, train_rate: float) -> dict:
    tuned, tune_seconds = timed(tune_knn, history, seed)
    gamma, decision, seconds = run_knn(history, plan, Setting(**tuned["setting"]))
    return {
        **tuned, "train_seconds": tune_seconds, "inference_seconds": seconds,
        **score(gamma, decision, plan, train_rate),
    }  # fmt: skip


def learned_row(history: Swarm, plan: Swarm, seed: int, train_rate: float) -> dict:
    from jaxknn.learned import fit, predict_swarm

    trained, fit_seconds = timed(fit, history, seed)
    (gamma, decision), seconds = timed(predict_swarm, trained, plan)
    return {
        "train_seconds": fit_seconds, "inference_seconds": seconds,
        "spec": trained.spec._asdict(), "checks_run": trained.record["checks_run"],
        **score(np.asarray(gamma, float), np.asarray(decision, bool), plan, train_rate),
    }  # fmt: skip


def gbm_row(history: Swarm, plan: Swarm, seed: int, train_rate: float) -> dict:
    model, fit_seconds = timed(fit_gbm, history, seed)
    (gamma, decision), seconds = timed(predict_gbm, model, plan)
    return {
        "features": 22, "train_seconds": fit_seconds, "inference_seconds": seconds,
        "calibrated": False, **score(gamma, decision, plan, train_rate),
    }  # fmt: skip


ROWS = {"knn_paper": knn_paper_row, "knn_tuned": knn_tuned_row, "learned": learned_row,
        "gbm": gbm_row}  # fmt: skip


def predictor_rows(history: Swarm, plan: Swarm, seed: int, only: list[str]) -> dict:
    """The chosen predictors' scores on the plan, with training and inference seconds."""
    train_rate = float(history.converged[history.assigned].mean())
    rows = {}
    for name in only:
        started = time.perf_counter()
        rows[name] = ROWS[name](history, plan, seed, train_rate)
        print(f"{LABELS[name]}: {time.perf_counter() - started:.1f} s", file=sys.stderr)
    return rows


def ceiling(n_robots: int) -> dict | None:
    """The majority-vote oracle at 10 and 100 µm from ``bench/ceiling_<n>.json``, if any."""
    path = BENCH / f"ceiling_{n_robots}.json"
    if not path.exists():
        return None
    data = json.loads(path.read_text())
    picked = {
        f"{round(r['eps_mm'] * 1000)}um": {
            "eps_mm": r["eps_mm"],
            "oracle_ba": r["oracle_ba"],
            "oracle_ba_ci95": r["ci95"]["oracle_ba"],
            "flip_share": r["flip_share"],
        }
        for r in data["results"]
        if any(np.isclose(r["eps_mm"], eps) for eps in CEILING_EPS_MM)
    }
    return {"file": str(path.relative_to(BENCH.parent)), "command": data["command"],
            "plans": data["plans"], "runs": data["runs"], **picked}  # fmt: skip


# ----------------------------------------------------------------------------- output


def markdown_table(result: dict) -> str:
    """One Markdown table of a result: a row per predictor and the ceiling rows."""

    def cell(value, digits: int = 3) -> str:
        return "–" if value is None else f"{value:.{digits}f}"

    lines = [
        "| predictor | BA | TPR | TNR | F1 | expected-rate MAE | constant MAE "
        "| predicted-rate MAE | ECE | train s | inference s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, row in result["predictors"].items():
        label = LABELS[name]
        if name == "knn_tuned":
            s = row["setting"]
            label += f" (k = {s['k']}, alpha = beta = {s['alpha']:.2f}, q = {s['q']:.2f})"
        lines.append(
            f"| {label} | {cell(row['balanced_accuracy'])} | {cell(row['tpr'])} "
            f"| {cell(row['tnr'])} | {cell(row['f1'])} | {cell(row['expected_rate_mae'])} "
            f"| {cell(row['constant_rate_mae'])} | {cell(row['predicted_rate_mae'])} "
            f"| {cell(row['ece'])} "
            f"| {cell(row['train_seconds'], 1)} | {cell(row['inference_seconds'], 1)} |"
        )
    top = result["ceiling"]
    for key in ("10um", "100um") if top else ():
        low, high = top[key]["oracle_ba_ci95"]
        lines.append(
            f"| majority-vote oracle ceiling, {key.replace('um', ' µm')} (M = {top['plans']}, "
            f"R = {top['runs']}) | {top[key]['oracle_ba']:.3f} [{low:.3f}, {high:.3f}] "
            "| | | | | | | | | |"
        )
    return "\n".join(lines)


def write_figure(png: Path, results: list[dict]) -> None:
    """Balanced accuracy bars per predictor per dataset; the ceiling as horizontal lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(5.2 * len(results), 4.4), squeeze=False)
    for axis, result in zip(axes[0], results, strict=True):
        names = list(result["predictors"])
        values = [result["predictors"][n]["balanced_accuracy"] for n in names]
        bars = axis.bar(range(len(names)), values, color=["#999", "#666", "#1f77b4", "#ff7f0e"])
        axis.bar_label(bars, fmt="%.3f", fontsize=8)
        for key, style in (("10um", "--"), ("100um", ":")):
            if result["ceiling"]:
                level = result["ceiling"][key]["oracle_ba"]
                label = f"oracle ceiling {key.replace('um', ' µm')} ({level:.3f})"
                axis.axhline(level, color="crimson", ls=style, lw=1.2, label=label)
        axis.set_xticks(range(len(names)), [LABELS[n].replace(", ", "\n") for n in names],
                        fontsize=8)  # fmt: skip
        axis.set_ylim(0.5, 1.0)
        axis.set_ylabel("balanced accuracy on the plan")
        axis.set_title(f"{Path(result['data']).name}: {result['train_rows']} history / "
                       f"{result['plan_rows']} plan", fontsize=9)  # fmt: skip
        axis.legend(fontsize=8, loc="upper left")
        axis.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=120)


def machine() -> dict:
    """The platform, the CPU model (from /proc/cpuinfo where readable), cores and backend."""
    model = ""
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        names = [line.split(":", 1)[1].strip() for line in cpuinfo.read_text().splitlines()
                 if line.startswith("model name")]  # fmt: skip
        model = names[0] if names else ""
    return {"platform": platform.platform(), "cpu_model": model, "cpu_count": os.cpu_count(),
            "backend": jax.default_backend()}  # fmt: skip


def run(data: Path, train_rows: int | None, seed: int, only: list[str]) -> dict:
    """The whole benchmark on one dataset, as a JSON-ready record."""
    swarm = read_swarm(data, require_labels=True)
    n_train = int(0.8 * swarm.n_configs) if train_rows is None else train_rows
    if not 0 < n_train < swarm.n_configs:
        raise SystemExit(f"--train-rows {n_train}: need 0 < N_TRAIN < {swarm.n_configs}")
    history, plan = swarm.rows(slice(0, n_train)), swarm.rows(slice(n_train, None))
    import sklearn

    return {
        "command": "python " + " ".join(sys.argv),
        "data": str(data),
        "data_sha256": file_sha256(data),
        "robots": swarm.n_robots,
        "train_rows": n_train,
        "plan_rows": swarm.n_configs - n_train,
        "seed": seed,
        "sweep": {
            **SWEEP,
            "iterations": SWEEP_ITERATIONS,
            "test_size": SWEEP_TEST_SIZE,
            "objective": "pooled balanced accuracy",
        },  # fmt: skip
        "timing": "wall seconds (time.perf_counter), JAX compilation included",
        "machine": machine(),
        "versions": {
            "jax": jax.__version__,
            "sklearn": sklearn.__version__,
            "numpy": np.__version__,
        },  # fmt: skip
        "predictors": predictor_rows(history, plan, seed, only),
        "ceiling": ceiling(swarm.n_robots),
    }


def main(argv: list[str] | None = None) -> None:
    if "--scaling" in (sys.argv[1:] if argv is None else argv):
        from scaling import main as scaling_main  # bench/scaling.py: the data-scaling curve

        return scaling_main(argv)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paths", nargs="+", type=Path, help="DATA, or result JSONs with --figure")
    parser.add_argument("--train-rows", type=int, default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--figure", type=Path, default=None, help="PNG from result JSONs")
    parser.add_argument("--only", default=",".join(ROWS), help="predictors, comma-separated")
    args = parser.parse_args(argv)
    only = args.only.split(",")
    if not set(only) <= set(ROWS):
        parser.error(f"--only: choose from {', '.join(ROWS)}")
    if args.figure is not None:
        results = [json.loads(p.read_text()) for p in args.paths]
        write_figure(args.figure, results)
        for path, result in zip(args.paths, results, strict=True):
            print(f"{path}: {result['command']}\n\n{markdown_table(result)}\n")
        return
    if len(args.paths) != 1:
        parser.error("give one DATA file (or --figure PNG with result JSONs)")
    result = run(args.paths[0], args.train_rows, args.seed, only)
    if args.out is not None:
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(markdown_table(result))


if __name__ == "__main__":
    main()
