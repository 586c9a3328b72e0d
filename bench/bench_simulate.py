"""Simulator throughput: configurations per second on MOONS lattice discs (116 and 487 robots).

Usage: PYTHONPATH=. python bench/bench_simulate.py [--order sequential synchronous native]
       [--batch N] [--repeats 3] [--sizes 116 487] [--no-priority-layer] [--threads T]

Engines (``--order``): the JAX orders ``sequential`` and ``synchronous`` (float32),
``sequential-float64`` (the JAX sequential order in float64) and ``native`` (the C++ sequential
controller in float64, ``jaxknn.simulator.native``, on ``--threads`` threads, default all this
process may use; priority layer on only).  Compilation (for ``native``: building or loading the
library) is timed apart; the throughput is the median of ``--repeats`` runs of one batch of
``--batch`` random configurations (default: each JAX order's ``BATCH``, the width ``jaxknn
simulate`` uses; 64 for ``native``, whose speed does not depend on it).  All engines run in the
same process, one after the other, so their ratios are from one run.  Prints a markdown snippet
for bench/RESULTS.md.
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
from jaxknn.simulator.native import default_threads, simulate_native
from jaxknn.simulator.options import SimulationOptions

PITCH, L1, L2 = 25.26, 8.0, 17.0
ENGINES = (*sim.ORDERS, "sequential-float64", "native")
NATIVE_BATCH = 64


def runner(engine: str, layer: bool, threads: int | None):
    """``simulate(targets, centers)`` of one engine."""
    if engine == "native":
        if not layer:
            raise SystemExit("the native engine runs with the priority layer only")
        return lambda tg, c: simulate_native(tg, c, L1, L2, threads=threads)
    order, _, precision = engine.partition("-")
    kw = dict(
        options=SimulationOptions(
            priority_layer=layer, order=order, precision=precision or "float32", engine="jax"
        )
    )
    return lambda tg, c: sim.simulate_batch(tg, c, L1, L2, **kw)


def bench(n: int, batch: int, repeats: int, simulate) -> tuple[float, float, float]:
    c = hex_lattice(n)
    tg = sim.random_configurations(0, 0, batch, c, L1, L2)
    t0 = time.perf_counter()
    jax.block_until_ready(simulate(tg, c))
    first = time.perf_counter() - t0
    times = []
    for k in range(repeats):
        tg = sim.random_configurations(k + 1, 0, batch, c, L1, L2)
        t0 = time.perf_counter()
        r = simulate(tg, c)
        jax.block_until_ready(r)
        times.append(time.perf_counter() - t0)
    med = statistics.median(times)
    return first - med, batch / med, float(np.mean(np.asarray(r.converged)))


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--order", nargs="+", default=[*sim.ORDERS, "native"], choices=ENGINES)
    p.add_argument("--batch", type=int)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--sizes", type=int, nargs="+", default=[116, 487])
    p.add_argument("--no-priority-layer", action="store_true")
    p.add_argument("--threads", type=int, help="native engine's threads (default: all cores)")
    args = p.parse_args()
    layer = not args.no_priority_layer
    rows = []
    for order in args.order:
        default = NATIVE_BATCH if order == "native" else sim.BATCH[order.partition("-")[0]]
        batch = args.batch or default
        simulate = runner(order, layer, args.threads)
        for n in args.sizes:
            compile_s, cps, rate = bench(n, batch, args.repeats, simulate)
            rows.append((order, batch, n, compile_s, cps, rate))
    print("### Simulator (`bench/bench_simulate.py`)\n")
    print(
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; "
        f"jax {jax.__version__}, backend {jax.default_backend()}; "
        f"priority layer {'on' if layer else 'off'}; {sim.N_STEPS} steps; "
        f"median of {args.repeats} runs after compilation, all engines in one process; "
        f"native on {args.threads or default_threads()} threads; load average "
        f"{' / '.join(f'{x:.2f}' for x in os.getloadavg())} at the end.\n"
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
