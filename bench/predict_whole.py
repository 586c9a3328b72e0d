"""Whole-process time of ``jaxknn predict`` against ``import jax`` alone (issue 26).

    python bench/predict_whole.py PLAN.h5 [--model MODEL.h5] [--repeats 5] [--out JSON]

Runs ``python -c "import jax"`` and the installed ``jaxknn predict --plan PLAN --json J
--quiet`` (with ``--model`` where given, else the shipped model) alternately, ``--repeats``
times each after one warm-up run of each (the warm-up fills the compiled-program cache), and
reports the medians of the wall times (``time.perf_counter`` around ``subprocess.run``) and
their difference: what a user waits for beyond starting JAX.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))

from learned import machine  # noqa: E402


def wall(argv: list[str]) -> float:
    """Seconds of one whole process (it must succeed)."""
    started = time.perf_counter()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("plan", type=Path)
    parser.add_argument("--model", type=Path)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as where:
        predict = [shutil.which("jaxknn") or "jaxknn", "predict", "--plan", str(args.plan),
                   "--json", str(Path(where) / "p.json"), "--quiet"]  # fmt: skip
        if args.model is not None:
            predict += ["--model", str(args.model)]
        import_jax = [sys.executable, "-c", "import jax"]
        wall(import_jax), wall(predict)  # warm-up: page cache, compiled programs
        times: dict[str, list[float]] = {"import_jax": [], "predict": []}
        for _ in range(args.repeats):
            times["import_jax"].append(wall(import_jax))
            times["predict"].append(wall(predict))
    medians = {name: statistics.median(values) for name, values in times.items()}
    result = {"command": "python bench/predict_whole.py " + " ".join(sys.argv[1:]),
              "times_s": times, "median_s": medians,
              "predict_beyond_import_jax_s": medians["predict"] - medians["import_jax"],
              "machine": machine()}  # fmt: skip
    if args.out is not None:
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: result[k] for k in ("median_s", "predict_beyond_import_jax_s")}))


if __name__ == "__main__":
    main()
