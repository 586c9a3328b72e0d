"""Model candidates for the shipped model, trained on the same data and scored on the same
held-out sets (issue 26).

    python bench/candidates.py TRAIN.h5 [TRAIN2.h5 ...] --held-out A.h5 [B.h5 ...]
        [--steps 12000] [--seed 100] --specs 64/1/6,128/1/6,64/2/6 --out JSON

Each spec is WIDTH/ROUNDS/SLOTS. Every candidate is ``jaxknn.learned.fit`` on all the training
files (in the order given), seed S, ``TrainConfig(epochs=30, max_steps=STEPS)`` with its width,
rounds and slots; the training seconds are wall seconds of ``fit``, compilation included.
Each is scored on every held-out file as ``bench/scaling.py`` scores (balanced accuracy over
the assigned robots), beside its last validation balanced accuracy. One line per candidate is
printed as it ends.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))

from learned import machine  # noqa: E402
from scaling import held_out_scores  # noqa: E402

from jaxknn.io.dataset import file_sha256, read_swarm  # noqa: E402
from jaxknn.learned import TrainConfig, fit  # noqa: E402


def candidate(train: list, held_out: dict, spec: str, steps: int, seed: int) -> dict:
    """Train one WIDTH/ROUNDS/SLOTS candidate and score it."""
    width, rounds, slots = (int(v) for v in spec.split("/"))
    config = TrainConfig(epochs=30, max_steps=steps, width=width, rounds=rounds, slots=slots)
    started = time.perf_counter()
    trained = fit(train, seed, config)
    seconds = time.perf_counter() - started
    scores = held_out_scores(trained, held_out)
    last = trained.record["history"][-1]
    return {
        "spec": spec,
        "steps": steps,
        "train_seconds": seconds,
        "validation_balanced_accuracy": last["validation_balanced_accuracy"],
        "held_out": {k: round(v["balanced_accuracy"], 4) for k, v in scores.items()},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paths", nargs="+", type=Path)
    parser.add_argument("--held-out", nargs="+", type=Path, required=True)
    parser.add_argument("--steps", type=int, default=12000)
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--specs", default="64/1/6,128/1/6,64/2/6")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    train = [read_swarm(p, require_labels=True) for p in args.paths]
    held_out = {p.name: read_swarm(p, require_labels=True) for p in args.held_out}
    rows = []
    for spec in args.specs.split(","):
        rows.append(candidate(train, held_out, spec, args.steps, args.seed))
        print(json.dumps(rows[-1]), flush=True)
    result = {"command": "python bench/candidates.py " + " ".join(sys.argv[1:]),
              "train": [str(p) for p in args.paths],
              "train_sha256": [file_sha256(p) for p in args.paths],
              "machine": machine(), "rows": rows}  # fmt: skip
    args.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
