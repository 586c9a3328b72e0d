"""Agreement with the original MOONS simulator, robot by robot, and the chaos floor.

    python bench/fidelity.py [--order sequential synchronous sequential-float64 native]
                             [--sets 114 487] [--no-chaos] [--json OUT]

For each reference set of ``tests/data/reference/`` (targets and labels from the original's
``pa_dnf.py``), simulates the same targets with jaxknn and reports: the share of robots whose
label agrees, both convergence rates, the balanced accuracy of our labels as a predictor of
the original's, and the agreement by neighbour count.  The chaos floor: our own labels when
every target moves by 1 um and by 10 um in a random direction (seeded), the share that flips.
With several orders, also how often each two of them agree.  ``native`` is the C++ sequential
controller in float64 (``jaxknn.simulator.native``).  Prints a markdown section for
bench/RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax
import numpy as np

from jaxknn.io import dataset
from jaxknn.simulator import controller as sim
from jaxknn.simulator import sequential as seq
from jaxknn.simulator.native import simulate_native
from jaxknn.simulator.options import SimulationOptions

REFERENCE = Path(__file__).resolve().parents[1] / "tests" / "data" / "reference"
SETS = {"114": "moons114_original_50.h5", "487": "moons487_original_36.h5"}


def run(swarm: dataset.Swarm, targets: np.ndarray, order: str) -> tuple[np.ndarray, float]:
    """Our labels ``(B, n)`` for ``targets`` and the seconds they took (compilation included).

    ``order`` is ``sequential`` (JAX, float32), ``synchronous``, ``sequential-float64`` (JAX)
    or ``native`` (C++, float64: the default engine of ``jaxknn simulate``)."""
    t0 = time.perf_counter()
    geometry = (swarm.centers, swarm.alpha_arm_mm, swarm.beta_arm_mm)
    if order == "native":
        result = simulate_native(targets, *geometry)
    elif order == "sequential-float64":
        result = seq.simulate_sequential(targets, *geometry, precision="float64")
    elif order == "sequential":  # the JAX engine in float32 (the default before 0.3.0)
        result = sim.simulate_batch(
            targets, *geometry, options=SimulationOptions(order=order, precision="float32")
        )
    else:
        result = sim.simulate_batch(targets, *geometry, options=SimulationOptions(order=order))
    labels = np.asarray(result.converged)
    return labels, time.perf_counter() - t0


def agreement(ours: np.ndarray, theirs: np.ndarray) -> dict[str, float]:
    """Agreement, both rates, and the balanced accuracy of ``ours`` predicting ``theirs``."""
    tpr = (ours & theirs).sum() / max(1, theirs.sum())
    tnr = (~ours & ~theirs).sum() / max(1, (~theirs).sum())
    return {
        "agreement": float((ours == theirs).mean()),
        "rate_ours": float(ours.mean()),
        "rate_original": float(theirs.mean()),
        "balanced_accuracy": float((tpr + tnr) / 2),
    }


def by_neighbours(swarm: dataset.Swarm, ours: np.ndarray, theirs: np.ndarray) -> dict[int, float]:
    """Agreement by first-ring neighbour count."""
    d = np.linalg.norm(swarm.centers[:, None] - swarm.centers[None], axis=-1)
    pitch = d[d > 0].min()
    counts = ((d > 0) & (d < 1.25 * pitch)).sum(1)
    return {int(c): float((ours == theirs)[:, counts == c].mean()) for c in np.unique(counts)}


def perturbed(targets: np.ndarray, microns: float, seed: int) -> np.ndarray:
    """Every target moved by ``microns`` in a random direction."""
    angle = np.random.default_rng(seed).uniform(-np.pi, np.pi, targets.shape[:2])
    step = microns * 1e-3 * np.stack([np.cos(angle), np.sin(angle)], -1)
    return (targets + step).astype(np.float32)


def measure(name: str, order: str, chaos: bool) -> dict:
    swarm = dataset.read_swarm(REFERENCE / SETS[name], require_labels=True)
    ours, seconds = run(swarm, swarm.targets, order)
    row = {"set": name, "order": order, "configs": swarm.n_configs, "robots": swarm.n_robots}
    row |= agreement(ours, swarm.converged) | {"seconds": seconds}
    row["by_neighbours"] = by_neighbours(swarm, ours, swarm.converged)
    row["labels"] = ours
    if chaos:
        for microns in (1.0, 10.0):
            moved, _ = run(swarm, perturbed(swarm.targets, microns, seed=int(microns)), order)
            row[f"flips_{microns:g}um"] = float((moved != ours).mean())
    return row


def markdown(rows: list[dict]) -> str:
    lines = [
        "### Fidelity (`bench/fidelity.py`)\n",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; "
        f"jax {jax.__version__}. Reference: the original `pa_dnf.py` (priority layer on) on "
        "its own layouts, random right-armed targets, priorities 1.\n",
        "| set | order | configs | agreement | ours | original | BA | flips 1 um | flips 10 um |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        f1 = r.get("flips_1um")
        f10 = r.get("flips_10um")
        lines.append(
            f"| {r['robots']} | {r['order']} | {r['configs']} | {100 * r['agreement']:.1f} % | "
            f"{100 * r['rate_ours']:.1f} % | {100 * r['rate_original']:.1f} % | "
            f"{r['balanced_accuracy']:.3f} | "
            + (f"{100 * f1:.1f} % | {100 * f10:.1f} % |" if f1 is not None else "- | - |")
        )
    pairs = [(a, b) for a in rows for b in rows if a["set"] == b["set"] and a["order"] < b["order"]]
    if pairs:
        lines.append("\nAgreement between orders:\n")
    for a, b in pairs:
        share = 100 * float((a["labels"] == b["labels"]).mean())
        lines.append(f"- {a['robots']} robots, {a['order']} vs {b['order']}: {share:.2f} %")
    lines.append("\nAgreement by first-ring neighbour count:\n")
    for r in rows:
        parts = ", ".join(f"{k}: {100 * v:.1f} %" for k, v in r["by_neighbours"].items())
        lines.append(f"- {r['robots']} robots, {r['order']}: {parts}")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--order",
        nargs="+",
        default=["sequential", "synchronous"],
        choices=["sequential", "synchronous", "sequential-float64", "native"],
    )
    p.add_argument("--sets", nargs="+", default=list(SETS), choices=list(SETS))
    p.add_argument("--no-chaos", action="store_true", help="skip the perturbed runs")
    p.add_argument("--json", type=Path)
    args = p.parse_args()
    rows = [measure(s, o, not args.no_chaos) for s in args.sets for o in args.order]
    print(markdown(rows))
    if args.json:
        saved = [{k: v for k, v in row.items() if k != "labels"} for row in rows]
        args.json.write_text(json.dumps(saved, indent=1) + "\n")


if __name__ == "__main__":
    main()
