"""The learned model against the amount of training data, and its transfer to other layouts
(issue 26).

    python bench/learned.py --scaling TRAIN.h5 [TRAIN2.h5 ...] --held-out A.h5 [B.h5 ...]
        [--sizes 1000,3000,10000,30000,100000] [--max-steps S] [--rounds R] [--slots K]
        [--seed S] --out bench/learned_scaling.json
    python bench/scaling.py --transfer MODEL.h5 --held-out A.h5 [B.h5 ...] --out JSON
    python bench/scaling.py --figure PNG --results-md RESULTS.md JSON [JSON ...]

``--scaling``: for each size N, a model is trained (``jaxknn.learned.fit``, seed S) on the
first N configurations of the training files together (taken from each file in proportion to
its configurations), then scored on every held-out file, over its assigned robots:
balanced accuracy, the expected-rate MAE (mean over configurations of |mean Gamma - true
rate|) and the constant's (the training rate). Training seconds are wall seconds of ``fit``,
compilation included. ``--transfer`` scores one model file on the held-out files the same
way, refusals included (a file of another geometry is refused, and recorded as such). The
ceilings drawn beside the curve are the majority-vote oracle at 10 and 100 µm of
``bench/ceiling_<n>.json`` for the closest robot count (``bench/ceiling.py``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))

from learned import machine, score  # noqa: E402

from jaxknn.io.dataset import Swarm, file_sha256, read_swarm  # noqa: E402

CEILINGS = {116: BENCH / "ceiling_116.json", 487: BENCH / "ceiling_487.json"}


def first_rows(swarms: list[Swarm], total: int) -> list[Swarm]:
    """The first configurations of each swarm, ``total`` in all, in proportion to their
    sizes (at least 2 of each)."""
    sizes = np.array([s.n_configs for s in swarms], float)
    if total > sizes.sum():
        raise SystemExit(f"--sizes {total}: the training files hold {int(sizes.sum())}")
    take = np.maximum(2, np.round(total * sizes / sizes.sum())).astype(int)
    return [s.rows(np.arange(k)) for s, k in zip(swarms, take, strict=True)]


def held_out_scores(trained, held_out: dict[str, Swarm]) -> dict:
    """``score`` of the model on every held-out set, against the model's training rate."""
    from jaxknn.learned import predict_swarm

    rate = trained.record["training_rate"]
    found = {}
    for name, swarm in held_out.items():
        started = time.perf_counter()
        gamma, decision = predict_swarm(trained, swarm)
        found[name] = {**score(np.asarray(gamma, float), np.asarray(decision, bool), swarm, rate),
                       "robots": swarm.n_robots, "configurations": swarm.n_configs,
                       "inference_seconds": time.perf_counter() - started}  # fmt: skip
    return found


def scaling(args) -> dict:
    from jaxknn.learned import TrainConfig, fit

    swarms = [read_swarm(p, require_labels=True) for p in args.paths]
    held_out = {p.name: read_swarm(p, require_labels=True) for p in args.held_out}
    config = TrainConfig(max_steps=args.max_steps, rounds=args.rounds, slots=args.slots)
    rows = []
    for size in args.sizes:
        parts = first_rows(swarms, size)
        started = time.perf_counter()
        trained = fit(parts, args.seed, config)
        seconds = time.perf_counter() - started
        record = trained.record
        rows.append({"configurations": size, "train_seconds": seconds,
                     "steps_run": record["history"][-1]["step"],
                     "best_step": record["history"][record["best_check"] - 1]["step"],
                     "held_out": held_out_scores(trained, held_out)})  # fmt: skip
        bas = {k: round(v["balanced_accuracy"], 4) for k, v in rows[-1]["held_out"].items()}
        print(f"{size} configurations: {seconds:.0f} s, {bas}", file=sys.stderr, flush=True)
    return {"mode": "scaling", "train": [str(p) for p in args.paths],
            "train_sha256": [file_sha256(p) for p in args.paths],
            "config": config._asdict(), "seed": args.seed, "rows": rows}  # fmt: skip


def transfer(args) -> dict:
    from jaxknn.experiments.checks import ExperimentError, check_same_geometry
    from jaxknn.learned.model_file import read_model

    found = read_model(args.transfer)
    results = {}
    for path in args.held_out:
        swarm = read_swarm(path, require_labels=True)
        try:
            check_same_geometry(swarm, found.geometry, "model's")
        except ExperimentError as error:
            results[path.name] = {"refused": str(error)}
            continue
        results.update(held_out_scores(found.trained, {path.name: swarm}))
    return {"mode": "transfer", "model": str(args.transfer),
            "model_sha256": file_sha256(args.transfer), "held_out": results}  # fmt: skip


def ceiling_levels(n_robots: int) -> dict[str, float]:
    """{"10 µm": BA, "100 µm": BA} of the ceiling file of the closest robot count."""
    closest = min(CEILINGS, key=lambda n: abs(n - n_robots))
    data = json.loads(CEILINGS[closest].read_text())
    return {f"{round(r['eps_mm'] * 1000)} µm": r["oracle_ba"] for r in data["results"]
            if round(r["eps_mm"] * 1000) in (10, 100)}  # fmt: skip


def write_figure(png: Path, result: dict) -> None:
    """Balanced accuracy against training configurations, one panel per held-out set, with
    the ceilings as horizontal lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(result["rows"][0]["held_out"])
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.8), squeeze=False)
    sizes = [row["configurations"] for row in result["rows"]]
    for axis, name in zip(axes[0], names, strict=True):
        values = [row["held_out"][name]["balanced_accuracy"] for row in result["rows"]]
        axis.plot(sizes, values, "o-", color="#1f77b4", label="learned model")
        robots = result["rows"][0]["held_out"][name]["robots"]
        for (label, level), style in zip(ceiling_levels(robots).items(), ("--", ":"),
                                         strict=True):  # fmt: skip
            axis.axhline(level, color="crimson", ls=style, lw=1.2,
                         label=f"oracle ceiling {label} ({level:.3f})")  # fmt: skip
        axis.set_xscale("log")
        axis.set_xlabel("training configurations")
        axis.set_title(f"{name} ({robots} robots)", fontsize=9)
        axis.grid(alpha=0.3)
        axis.legend(fontsize=7, loc="lower right")
    axes[0][0].set_ylabel("balanced accuracy")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=120)


def markdown(result: dict) -> str:
    """The table of a scaling or transfer result."""
    if result["mode"] == "transfer":
        lines = ["| held-out set | robots | configurations | BA | expected-rate MAE | "
                 "constant MAE | ratio |", "|---|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
        for name, r in result["held_out"].items():
            if "refused" in r:
                lines.append(f"| {name} | | | refused: {r['refused']} | | | |")
                continue
            ratio = r["expected_rate_mae"] / r["constant_rate_mae"]
            lines.append(f"| {name} | {r['robots']} | {r['configurations']} | "
                         f"{r['balanced_accuracy']:.4f} | {r['expected_rate_mae']:.4f} | "
                         f"{r['constant_rate_mae']:.4f} | {ratio:.2f} |")  # fmt: skip
        return "\n".join(lines)
    names = list(result["rows"][0]["held_out"])
    lines = ["| configurations | train s | steps | " + " | ".join(f"BA {n}" for n in names) + " |",
             "|---:|---:|---:|" + "---:|" * len(names)]  # fmt: skip
    for row in result["rows"]:
        bas = " | ".join(f"{row['held_out'][n]['balanced_accuracy']:.4f}" for n in names)
        lines.append(f"| {row['configurations']} | {row['train_seconds']:.0f} | "
                     f"{row['steps_run']} | {bas} |")  # fmt: skip
    return "\n".join(lines)


def parse(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paths", nargs="*", type=Path, help="training files, or result JSONs")
    parser.add_argument("--scaling", action="store_true")
    parser.add_argument("--transfer", type=Path, metavar="MODEL.h5")
    parser.add_argument("--held-out", nargs="+", type=Path, default=[])
    parser.add_argument("--sizes", default="1000,3000,10000,30000,100000")
    parser.add_argument("--max-steps", type=int, default=12000)
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--slots", type=int, default=6)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path)
    parser.add_argument("--figure", type=Path, metavar="PNG")
    args = parser.parse_args(argv)
    args.sizes = [int(s) for s in args.sizes.split(",")]
    return args


def main(argv: list[str] | None = None) -> None:
    args = parse(argv)
    if args.figure is not None:
        for path in args.paths:
            result = json.loads(path.read_text())
            if result["mode"] == "scaling":
                write_figure(args.figure, result)
            print(f"{path}: {result['command']}\n\n{markdown(result)}\n")
        return
    started = time.perf_counter()
    result = transfer(args) if args.transfer is not None else scaling(args)
    result.update(command=f"python bench/{Path(sys.argv[0]).name} " + " ".join(sys.argv[1:]),
                  machine=machine(), seconds=time.perf_counter() - started)  # fmt: skip
    if args.out is not None:
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(markdown(result))


if __name__ == "__main__":
    main()
