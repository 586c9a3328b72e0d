"""Make the pre-trained MOONS-geometry model shipped in the package (``jaxknn/data``).

    python scripts/make_shipped_model.py [--work datasets/shipped] [--seed 100]
                                         [--out jaxknn/data/moons_model.h5] [--overwrite]

It simulates the training layouts with ``jaxknn simulate`` (the native engine on a CPU) into
WORK: hexagonal patches of 116 and 487 robots and the 1001-robot full plane (its edge), with
seeds SEED + 1, 2, 3, and trains one model on all of them (``jaxknn.experiments.training``,
seed SEED, :data:`CONFIG`). Each file is resumable: an interrupted run leaves
``NAME.h5.partial`` and the same command continues it; finished files are reused. The same
seed gives the same files and, on the same machine, the same model (XLA's float32 code
differs by CPU, so another machine's model differs in its last bits).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from jaxknn.cli import main as jaxknn
from jaxknn.experiments.training import train_model
from jaxknn.io.dataset import read_swarm
from jaxknn.learned import TrainConfig
from jaxknn.report.tables import Reporter

LAYOUTS = {"116": 100_000, "487": 10_000, "1001": 2_000}  # robots: configurations
CONFIG = TrainConfig(epochs=30, max_steps=60_000, patience=6, rounds=2)


def simulated(work: Path, swarm: str, configs: int, seed: int) -> Path:
    """The file of ``configs`` configurations of ``swarm``, simulated unless it exists."""
    path = work / f"moons{swarm}_{configs}_seed{seed}.h5"
    if not path.exists():
        argv = ["simulate", "--swarm", swarm, "--configs", str(configs), "--seed", str(seed),
                "-o", str(path)]  # fmt: skip
        if jaxknn(argv):
            raise SystemExit(f"jaxknn {' '.join(argv)} failed")
    return path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("datasets/shipped"))
    parser.add_argument("--out", type=Path, default=Path("jaxknn/data/moons_model.h5"))
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--overwrite", action="store_true")
    args = parser.parse_args()
    if args.out.exists() and not args.overwrite:
        parser.error(f"{args.out} exists: give --overwrite to replace it")
    args.work.mkdir(parents=True, exist_ok=True)
    paths = [simulated(args.work, swarm, configs, args.seed + i)
             for i, (swarm, configs) in enumerate(LAYOUTS.items(), start=1)]  # fmt: skip
    swarms = [read_swarm(p, require_labels=True) for p in paths]
    made_by = "scripts/make_shipped_model.py " + " ".join(sys.argv[1:])

    def bar(name: str):
        return Reporter().progress(name, 1, unit="checks")

    done = train_model(args.out, paths, swarms, args.seed, CONFIG, bar, made_by)
    best = done.trained.record["history"][done.trained.record["best_check"] - 1]
    print(f"{args.out}: {done.seconds:.0f} s, validation balanced accuracy "
          f"{best['validation_balanced_accuracy']:.4f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
