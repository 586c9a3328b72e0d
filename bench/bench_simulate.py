"""Simulator throughput: configurations per second on MOONS lattice discs (116 and 487 robots).

Usage: PYTHONPATH=. python bench/bench_simulate.py [--batch 32] [--repeats 3] [--no-priority-layer]

Compilation is timed apart; the throughput is the median of ``--repeats`` runs of one batch of
``--batch`` random configurations.  Prints a markdown snippet for bench/RESULTS.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import jax
import numpy as np

from jaxknn import simulate as sim
from jaxknn.layout import hex_lattice

PITCH, L1, L2 = 25.26, 8.0, 17.0


def bench(n: int, batch: int, repeats: int, layer: bool) -> tuple[float, float, float]:
    c = hex_lattice(n)
    tg = sim.random_configurations(0, 0, batch, c, L1, L2)
    t0 = time.perf_counter()
    jax.block_until_ready(sim.simulate_batch(tg, c, L1, L2, priority_layer=layer))
    first = time.perf_counter() - t0
    times = []
    for k in range(repeats):
        tg = sim.random_configurations(k + 1, 0, batch, c, L1, L2)
        t0 = time.perf_counter()
        r = sim.simulate_batch(tg, c, L1, L2, priority_layer=layer)
        jax.block_until_ready(r)
        times.append(time.perf_counter() - t0)
    med = statistics.median(times)
    return first - med, batch / med, float(np.mean(np.asarray(r.converged)))


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--no-priority-layer", action="store_true")
    args = p.parse_args()
    layer = not args.no_priority_layer
    rows = []
    for n in (116, 487):
        compile_s, cps, rate = bench(n, args.batch, args.repeats, layer)
        rows.append((n, compile_s, cps, rate))
    cps487 = rows[-1][2]
    print(f"### Simulator (`bench/bench_simulate.py --batch {args.batch}`)\n")
    print(
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; "
        f"jax {jax.__version__}, backend {jax.default_backend()}; "
        f"priority layer {'on' if layer else 'off'}; {sim.N_STEPS} steps; "
        f"median of {args.repeats} runs after compilation.\n"
    )
    print("| robots | compile (s) | configs / s | converged (this batch) |")
    print("| ---: | ---: | ---: | ---: |")
    for n, c, cps, rate in rows:
        print(f"| {n} | {c:.1f} | {cps:.1f} | {100 * rate:.1f} % |")
    proj = 10100 / cps487
    print(f"\nProjected 10100 configurations x 487 robots: {proj / 60:.1f} min.")


if __name__ == "__main__":
    main()
