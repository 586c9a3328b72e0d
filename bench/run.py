"""Benchmark harness: ``python bench/run.py [--quick]`` writes bench/RESULTS.md and a PNG.

Every measurement runs in its own subprocess (``--one JSON``) so that its peak memory (ru_maxrss)
is its own. Times are medians of repeated runs after a warm-up call; the warm-up's excess over
the median is reported as compile time. The measurements are in bench/measure.py, the markdown
in bench/results_md.py; ``--commands`` rewrites only the whole-commands section.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # jaxknn and bench.* from this tree

from bench import measure, results_md  # noqa: E402

RESULTS = HERE / "RESULTS.md"
workload = measure.workload  # bench/gpu.py: ``from run import workload``


def parse_args():
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true")
    parser.add_argument(
        "--devices",
        type=int,
        default=os.cpu_count() or 1,
        help="host devices for JAX (test configurations are split over them; default: cores)",
    )
    parser.add_argument("--one")
    parser.add_argument(
        "--commands",
        action="store_true",
        help="only the whole commands at paper scale (datasets/moons487_10100.h5): their section "
        "of RESULTS.md",
    )
    parser.add_argument("--repeats", type=int, default=3, help="runs per command (--commands)")
    return parser.parse_args()


def full_run(quick, devices):
    """Every measurement of the full (or quick) run, as plain data for results_md."""
    started = time.time()
    run = {"quick": quick, "devices": devices, "machine": measure.machine()}
    load_before = measure.load_average()
    run["limits"] = measure.machine_limits()
    run["paper"] = measure.paper_workload(quick, devices)
    run["scaling"] = measure.scaling(quick, devices)
    run["precision"] = measure.precision(quick, devices)
    with tempfile.TemporaryDirectory() as scratch:
        run["latency"] = measure.predict_latency(Path(scratch))
    run["load"] = (load_before, measure.load_average())
    run["simulator"] = measure.simulator(quick)
    run["sweep"] = measure.sweep_against_evaluate(devices)
    run["seconds"] = time.time() - started
    return run


def main():
    args = parse_args()
    if args.one:
        print(json.dumps(measure.one(json.loads(args.one))))
        return
    if args.commands:
        with tempfile.TemporaryDirectory() as scratch:
            measured = measure.whole_commands(
                measure.ROOT / measure.DATASET, Path(scratch), args.repeats
            )
        lines = results_md.commands_section(measured)
        results_md.write_section(lines, RESULTS)
        print("\n".join(lines))
        return
    lines = results_md.full_results(full_run(args.quick, args.devices), HERE / "scaling.png")
    results_md.write_results(lines, RESULTS)
    print("\n".join(lines))
    print(results_md.command_line(args.quick, args.devices), "done")


if __name__ == "__main__":
    main()
