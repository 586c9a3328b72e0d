"""How far the pitch of a layout may drift from a model's before its accuracy falls (issue 26).

    python bench/pitch_drift.py [MODEL.h5] [--robots 116] [--configs 300]
                                [--factors 0.85,0.9,0.95,0.97,1,1.03,1.05,1.1,1.15] [--out JSON]

For each factor f, a lattice disc of ``--robots`` robots at f times the model's pitch (the
arms unchanged) is simulated here (``--configs`` random configurations, seed 300 + index, the
native engine), and the model (default: the shipped one) predicts it. Scores as
``bench/scaling.py``: balanced accuracy and expected-rate MAE over assigned robots, beside the
constant's (the model's training rate). :data:`jaxknn.experiments.checks.PITCH_MARGIN` is
chosen from this table.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))

from learned import machine  # noqa: E402
from scaling import held_out_scores  # noqa: E402

from jaxknn.experiments.simulation import SwarmInput, simulate_dataset  # noqa: E402
from jaxknn.io.dataset import read_swarm  # noqa: E402
from jaxknn.layout import hex_lattice  # noqa: E402
from jaxknn.learned.model_file import read_model, shipped_model_path  # noqa: E402


def drift_rows(model: Path, robots: int, configs: int, factors: list[float]) -> list[dict]:
    """One row per pitch factor: the factor, the pitch and the held-out scores."""
    found = read_model(model)
    pitch, l1, l2 = (found.geometry[k] for k in ("pitch_mm", "alpha_arm_mm", "beta_arm_mm"))
    rows = []
    with tempfile.TemporaryDirectory() as where:
        for index, factor in enumerate(factors):
            path = Path(where) / f"drift{index}.h5"
            swarm = SwarmInput(hex_lattice(robots, pitch * factor), l1, l2, pitch * factor,
                               n_configs=configs, seed=300 + index)  # fmt: skip
            simulate_dataset(path, swarm)
            scores = held_out_scores(found.trained, {"drift": read_swarm(path)})["drift"]
            rows.append({"factor": factor, "pitch_mm": pitch * factor, **scores})
            print(f"pitch x {factor}: BA {scores['balanced_accuracy']:.4f}", file=sys.stderr)
    return rows


def markdown(rows: list[dict]) -> str:
    lines = ["| pitch factor | pitch mm | BA | expected-rate MAE | constant MAE |",
             "|---:|---:|---:|---:|---:|"]  # fmt: skip
    for r in rows:
        lines.append(f"| {r['factor']:g} | {r['pitch_mm']:.3f} | {r['balanced_accuracy']:.4f} | "
                     f"{r['expected_rate_mae']:.4f} | {r['constant_rate_mae']:.4f} |")  # fmt: skip
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", nargs="?", type=Path, default=shipped_model_path())
    parser.add_argument("--robots", type=int, default=116)
    parser.add_argument("--configs", type=int, default=300)
    parser.add_argument("--factors", default="0.85,0.9,0.95,0.97,1,1.03,1.05,1.1,1.15")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    started = time.perf_counter()
    factors = [float(f) for f in args.factors.split(",")]
    rows = drift_rows(args.model, args.robots, args.configs, factors)
    result = {"command": "python bench/pitch_drift.py " + " ".join(sys.argv[1:]),
              "model": str(args.model), "robots": args.robots, "configs": args.configs,
              "rows": rows, "machine": machine(),
              "seconds": time.perf_counter() - started}  # fmt: skip
    if args.out is not None:
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(markdown(rows))


if __name__ == "__main__":
    main()
