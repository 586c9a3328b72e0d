"""Reproduce the paper's experiments on simulated paper-scale datasets and write results/paper/.

    python scripts/reproduce_paper.py [--datasets datasets] [--out results/paper] [--only 116|487]

Simulates (or reuses) the 116- and 487-robot datasets of 10100 configurations
(scripts/make_datasets.py), then, with 15 iterations x 51 test configurations and seed 0:
confusion matrices at k in {3, 13, 25, 39}; the k sweep 1..64; alpha = beta from 0.8 to 1.2 at
k = 13 (with ROC); the settings of the paper's Table 1. Writes ``results/paper/README.md`` (our
numbers beside the paper's) and the figures as PNG.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from jaxknn.experiments.cv import monte_carlo_splits
from jaxknn.experiments.evaluate import evaluate
from jaxknn.experiments.knn import SearchOptions, prepare
from jaxknn.experiments.sweep import grid_from_ranges, run_sweep
from jaxknn.io.dataset import read_swarm
from jaxknn.predict import Setting
from jaxknn.report import figures
from jaxknn.report.plots import write_sweep_plots

ROOT = Path(__file__).resolve().parent.parent
ITERATIONS, TEST_SIZE, SEED = 15, 51, 0
CONFUSION_K = (3, 13, 25, 39)
# swarm, k, alpha, beta, TPR, TNR, balanced accuracy, precision, F1 (the paper's Table 1)
PAPER_TABLE = [
    ("116", 31, 1.0, 0.9, 79.3, 64.7, 72.0, 91.51, 84.97),
    ("116", 39, 1.0, 0.85, 80.44, 63.23, 71.83, 91.4, 85.57),
    ("116", 39, 1.0, 1.0, 77.2, 68.51, 72.85, 92.22, 84.04),
    ("487", 39, 1.0, 0.9, 79.94, 60.73, 70.33, 89.51, 84.45),
    ("487", 51, 1.0, 0.88, 80.20, 60.97, 70.59, 89.52, 84.61),
    ("487", 51, 1.0, 1.0, 78.23, 63.0, 70.62, 89.78, 83.61),
]
METRICS = ("tpr", "tnr", "balanced_accuracy", "precision", "f1")


def percent(value: float | None) -> str:
    return "—" if value is None else f"{100 * value:.2f}"


def pooled(prepared, splits, setting: Setting) -> dict:
    """The k-NN's pooled metrics at ``setting`` (``jaxknn evaluate``'s, without baselines)."""
    return evaluate(prepared, setting, splits, baselines="none").knn.metrics["pooled"]


def confusion_rows(prepared, splits, folder: Path) -> list[str]:
    """The confusion-matrix settings: a table row and ``confusion_k{k}.png`` each."""
    rows = []
    for k in CONFUSION_K:
        setting = Setting(k)
        found = pooled(prepared, splits, setting)
        label = f"k={k}, alpha={setting.alpha:g}, beta={setting.beta:g}"
        title = f"pooled confusion matrix, {label}, q={setting.q:g}"  # as `evaluate --plots`
        figures.save(figures.confusion_figure(found, title), folder / f"confusion_k{k}.png")
        rows.append(f"| {k} | " + " | ".join(percent(found[m]) for m in METRICS) + " |")
    return rows


def sweep(prepared, splits, folder: Path, k: str, alpha: str, q: str, paired: bool):
    """A sweep (``jaxknn sweep``'s, its default chunk) with its figures in ``folder``."""
    grid = grid_from_ranges(k, alpha, None if paired else "1", q, paired=paired)
    result = run_sweep(prepared, grid, splits, options=SearchOptions(chunk=4), baselines="none")
    write_sweep_plots(folder, result, grid)
    return result


def reproduce(swarm: str, data: Path, out: Path) -> list[str]:
    """All experiments of one swarm; returns the markdown rows of the Table-1 comparison."""
    folder = out / f"moons{swarm}"
    folder.mkdir(parents=True, exist_ok=True)
    history = read_swarm(data, require_labels=True)
    prepared = prepare(history)
    splits = monte_carlo_splits(SEED, history.n_configs, ITERATIONS, TEST_SIZE)
    lines = [f"\n### {swarm} robots ({data.name}, generator: {history.generator})\n"]
    lines.append("| k | TPR % | TNR % | balanced acc. % | precision % | F1 % |")
    lines.append("| --- | --- | --- | --- | --- | --- |")
    lines += confusion_rows(prepared, splits, folder)
    sweep_k = sweep(prepared, splits, folder / "k_sweep", "1:64", "1", "0.3:0.7:0.05", False)
    sweep_ab = sweep(prepared, splits, folder / "alpha_beta_sweep", "13", "0.8:1.2:0.02", "0.5",
                     paired=True)  # fmt: skip
    best = sweep_k.summary.best["balanced_accuracy"]
    lines.append(
        f"\nk sweep (alpha = beta = 1, q from 0.3 to 0.7): best balanced accuracy "
        f"{percent(best['metrics']['pooled']['balanced_accuracy'])} % at k = {best['k']}, "
        f"q = {best['q']:g} (chosen on the test folds, as the paper did); the alpha = beta sweep "
        f"at k = 13 has ROC AUC {sweep_ab.auc.get('varying alpha = beta', float('nan')):.3f}.\n"
    )
    rows = []
    for table_swarm, k, alpha, beta, *paper in PAPER_TABLE:
        if table_swarm != swarm:
            continue
        found = pooled(prepared, splits, Setting(k, alpha, beta))
        ours = " | ".join(percent(found[m]) for m in METRICS)
        theirs = " | ".join(f"{v:g}" for v in paper)
        rows.append(f"| {swarm} | {k} | {alpha:g} | {beta:g} | {ours} | {theirs} |")
    return lines + ["", *rows]


def generators(datasets: Path) -> list[str]:
    """One line per paper-scale file present: the simulator that made it."""
    lines = []
    for swarm in ("116", "487"):
        data = datasets / f"moons{swarm}_10100.h5"
        if data.exists():
            lines.append(f"- `{data.name}`: {read_swarm(data).generator}")
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", type=Path, default=ROOT / "datasets")
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "paper")
    parser.add_argument("--only", choices=("116", "487"))
    args = parser.parse_args()
    swarms = [args.only] if args.only else ["116", "487"]
    sections, table = [], []
    for swarm in swarms:
        data = args.datasets / f"moons{swarm}_10100.h5"
        if not data.exists():
            make = [sys.executable, str(ROOT / "scripts" / "make_datasets.py")]
            subprocess.run([*make, "--out", str(args.datasets), "--only", swarm], check=True)
        lines = reproduce(swarm, data, args.out)
        (args.out / f"moons{swarm}" / "report.json").write_text(json.dumps(lines) + "\n")
    for swarm in ("116", "487"):  # every swarm reproduced so far, by this run or an earlier one
        cached = args.out / f"moons{swarm}" / "report.json"
        if not cached.exists():
            continue
        lines = json.loads(cached.read_text())
        split = lines.index("")
        sections += lines[:split]
        table += lines[split + 1 :]
    header = [
        "# The paper's experiments on our simulated data",
        "",
        "Made by `python scripts/reproduce_paper.py`: 15 iterations x 51 test configurations,",
        "seed 0, random targets on the MOONS lattice-disc presets simulated by `jaxknn simulate`",
        "(the generator of each file is in its section's heading).",
        "",
        *generators(args.datasets),
        "",
        "## Table 1 settings: ours (pooled over iterations) beside the paper's",
        "",
        "| swarm | k | alpha | beta | TPR | TNR | bal. acc. | precision | F1 | paper TPR | "
        "paper TNR | paper bal. acc. | paper precision | paper F1 |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        *table,
        "",
        "The paper's 88.44 % TPR for (116, k = 39, beta = 0.85) contradicts its own balanced",
        "accuracy and F1, which both imply 80.44 %; the table shows 80.44. Precision and F1 depend",
        "on the base rate (about 81-83 % converged in the paper's data, 73 % in ours), so balanced",
        "accuracy is the comparable figure. The paper chose its best rows on the test folds.",
        "",
        "## Confusion-matrix settings (alpha = beta = 1, q = 0.5)",
        *sections,
    ]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "README.md").write_text("\n".join(header) + "\n")
    print(f"wrote {args.out / 'README.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
