"""Simulator throughput: configurations per second on MOONS lattice discs (116 and 487 robots).

Usage: PYTHONPATH=. python bench/bench_simulate.py [--order sequential synchronous]
       [--batch N] [--repeats 3] [--sizes 116 487] [--no-priority-layer]

Compilation is timed apart; the throughput is the median of ``--repeats`` runs of one batch of
``--batch`` random configurations (default: each order's ``simulate.BATCH``, the width
``jaxknn simulate`` uses).  Both orders run in the same process, one after the other, so their
ratio is from one run.  Prints a markdown snippet for bench/RESULTS.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import jax
import numpy as np

from jaxknn.layout import hex_lattice
from jaxknn.simulator import controller as sim

PITCH, L1, L2 = 25.26, 8.0, 17.0


def bench(n: int, batch: int, repeats: int, layer: bool, order: str) -> tuple[float, float, float]:
    c = hex_lattice(n)
    tg = sim.random_configurations(0, 0, batch, c, L1, L2)
    t0 = time.perf_counter()
    jax.block_until_ready(sim.simulate_batch(tg, c, L1, L2, priority_layer=layer, order=order))
    first = time.perf_counter() - t0
    times = []
    for k in range(repeats):
        tg = sim.random_configurations(k + 1, 0, batch, c, L1, L2)
        t0 = time.perf_counter()
        r = sim.simulate_batch(tg, c, L1, L2, priority_layer=layer, order=order)
        jax.block_until_ready(r)
        times.append(time.perf_counter() - t0)
    med = statistics.median(times)
    return first - med, batch / med, float(np.mean(np.asarray(r.converged)))


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--order", nargs="+", default=list(sim.ORDERS), choices=sim.ORDERS)
    p.add_argument("--batch", type=int)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--sizes", type=int, nargs="+", default=[116, 487])
    p.add_argument("--no-priority-layer", action="store_true")
    args = p.parse_args()
    layer = not args.no_priority_layer
    rows = []
    for order in args.order:
        batch = args.batch or sim.BATCH[order]
        for n in args.sizes:
            compile_s, cps, rate = bench(n, batch, args.repeats, layer, order)
            rows.append((order, batch, n, compile_s, cps, rate))
    print("### Simulator (`bench/bench_simulate.py`)\n")
    print(
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; "
        f"jax {jax.__version__}, backend {jax.default_backend()}; "
        f"priority layer {'on' if layer else 'off'}; {sim.N_STEPS} steps; "
        f"median of {args.repeats} runs after compilation, both orders in one process.\n"
    )
    print("| order | batch | robots | compile (s) | configs / s | 10100 configs | converged |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for order, batch, n, c, cps, rate in rows:
        print(
            f"| {order} | {batch} | {n} | {c:.1f} | {cps:.2f} | {10100 / cps / 60:.1f} min | "
            f"{100 * rate:.1f} % |"
        )


if __name__ == "__main__":
    main()
