"""Sweep against evaluate, measured in one run (issue: a sweep costs about one evaluation).

    python bench/bench_sweep.py DATA [--repeats 3] [--grid full|small]

Times, after compilation, (a) one cross-validation at k = 64, alpha = beta = 1, q = 0.5 and
(b) the sweep --k 1:64 --alpha 0.8:1.2:0.01 --beta 0.8:1.2:0.01 --q 0.4:0.6:0.01 (64 x 41 x 41 x
21 = 2 259 264 points) on the same 15 x 51 splits: the counts and, separately, the metric
arrays over the grid. Writing files is excluded. Prints medians and the ratio as markdown.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import jax
import numpy as np

from jaxknn.experiments.cv import cross_validate, make_splits, split_keys
from jaxknn.experiments.knn import knn_predictor, prepare
from jaxknn.experiments.sweep import Grid, grid_metrics, make_groups, parse_range, sweep_counts
from jaxknn.io.dataset import read_swarm
from jaxknn.predict import Setting


def timed(fn, repeats: int) -> tuple[float, list[float]]:
    start = time.perf_counter()
    fn()
    first = time.perf_counter() - start
    runs = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        runs.append(time.perf_counter() - start)
    return first, runs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--grid", choices=("full", "small"), default="full")
    args = parser.parse_args()
    swarm = read_swarm(args.data, require_labels=True)
    prepared = prepare(swarm)
    nb, neighbours, history = prepared.neighbourhoods, prepared.neighbours, prepared.history
    step = "0.01" if args.grid == "full" else "0.1"
    grid = Grid(
        np.array(parse_range("1:64", integer=True)),
        np.array(parse_range(f"0.8:1.2:{step}")),
        np.array(parse_range(f"0.8:1.2:{step}")),
        np.array(parse_range(f"0.4:0.6:{step}")),
    )
    splits = make_splits(split_keys(0, 15), swarm.n_configs, 51)
    groups = make_groups(nb.neighbour_count, nb.total)

    predictor = knn_predictor(history, neighbours, Setting(64, 1.0, 1.0, 0.5))

    def evaluate():
        cross_validate(predictor, swarm, splits)

    counts_holder = {}

    def sweep():
        counts_holder["counts"] = sweep_counts(history, neighbours, groups, swarm, splits, grid)

    def metrics():
        grid_metrics(counts_holder["counts"], grid, spread=False)

    def metrics_spread():
        grid_metrics(counts_holder["counts"], grid, spread=True)

    rows = []
    for name, fn in (("evaluate, k = 64", evaluate), ("sweep counts", sweep),
                     ("sweep pooled metrics over the grid", metrics),
                     ("mean / std arrays over the grid (for --out)", metrics_spread)):  # fmt: skip
        first, runs = timed(fn, args.repeats)
        rows.append((name, first, statistics.median(runs), runs))
    points = int(np.prod(grid.shape))
    print(f"`python bench/bench_sweep.py {args.data} --repeats {args.repeats} --grid {args.grid}`"
          f" — {swarm.n_robots} robots, {swarm.n_configs} configurations, 15 x 51, "
          f"{points} grid points; {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, JAX {jax.__version__}\n")  # fmt: skip
    print("| step | first call (s, incl. compile) | median (s) | runs (s) |")
    print("| --- | --- | --- | --- |")
    for name, first, median, runs in rows:
        print(f"| {name} | {first:.2f} | {median:.2f} | {', '.join(f'{r:.2f}' for r in runs)} |")
    evaluate_s = rows[0][2]
    sweep_s = rows[1][2] + rows[2][2]
    print(f"\nsweep / evaluate = {sweep_s / evaluate_s:.2f} (counts and pooled metrics; "
          f"counts alone {rows[1][2] / evaluate_s:.2f}; with the mean / std arrays of --out "
          f"{(sweep_s + rows[3][2]) / evaluate_s:.2f})")  # fmt: skip


if __name__ == "__main__":
    main()
