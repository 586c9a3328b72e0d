"""The accelerator run of bench/gpu.sh: exactness against the CPU, then whole-command times.

    python bench/gpu.py --out DIR

1. A synthetic 487 x 10100 history (bench/run.py's workload) and a one-configuration plan.
2. Exactness: the top-64 rows of one split's 51 test configurations and the decisions of a
   15 x 51 cross-validation (k 64), computed on the accelerator (XLA path) and, in a child
   process with ``JAX_PLATFORMS=cpu``, on this machine's CPU (fused kernel): counts of rows and
   decisions that differ.
3. Whole commands (wall time from outside, as a user runs them; ``python -m jaxknn.cli``):
   evaluate (k 64), issue 4's sweep, predict of one plan configuration (warm, median of 3),
   train (2 epochs) and simulate (256 configurations of 487 robots).
4. A "## GPU run" section (device named) into bench/RESULTS.md and DIR/gpu_section.md.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

SECTION = "## GPU run"
GRID = ["--k", "1:64", "--alpha", "0.8:1.2:0.01", "--beta", "0.8:1.2:0.01", "--q", "0.4:0.6:0.01"]


def exact_arrays(history: Path, out: Path) -> None:
    """Rows (51, n, 64) of split 0 and the CV decisions (15, 51, n) on this process's backend."""
    import jax
    import jax.numpy as jnp

    from jaxknn.experiments.cv import cross_validate, make_splits, monte_carlo_splits, split_keys
    from jaxknn.experiments.knn import knn_predictor, prepare
    from jaxknn.io.dataset import read_swarm
    from jaxknn.predict import Setting
    from jaxknn.search import search

    swarm = read_swarm(history, require_labels=True)
    prepared = prepare(swarm)
    neighbours, arrays = prepared.neighbours, prepared.history
    splits = make_splits(split_keys(0, 1), swarm.n_configs, 51)
    rows_of = jax.jit(
        jax.vmap(lambda t: search(t, splits.train_mask[0], arrays, neighbours, 64).rows)
    )
    test = jnp.asarray(swarm.targets[np.asarray(splits.test_rows[0])], jnp.float32)
    rows = np.asarray(rows_of(test))
    predictor = knn_predictor(arrays, neighbours, Setting(64))
    cv = cross_validate(predictor, swarm, monte_carlo_splits(0, swarm.n_configs, 15, 51))
    np.savez(out, rows=rows, decisions=cv.prediction, backend=jax.default_backend())


def timed(args: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(args, check=True, capture_output=True)
    return time.perf_counter() - start


def write_inputs(out: Path, small: bool) -> tuple[Path, Path, int, int]:
    """The synthetic history (bench/run.py's workload) and a one-configuration plan."""
    from run import workload

    from jaxknn.io.dataset import Swarm, write_swarm
    from jaxknn.layout import MOONS

    n, n_configs = (37, 600) if small else (487, 10100)
    targets, converged, assigned, centers, _ = workload(n, n_configs)
    geometry = dict(centers=centers, pitch_mm=MOONS.pitch_mm, alpha_arm_mm=8.0, beta_arm_mm=17.0)
    history, plan = out / "history.h5", out / "plan.h5"
    write_swarm(history, Swarm(targets=targets, converged=converged, assigned=assigned,
                               generator="bench/gpu.py workload", **geometry))  # fmt: skip
    write_swarm(plan, Swarm(targets=targets[:1], **geometry))
    return history, plan, n, n_configs


def exactness(out: Path, history: Path, n: int) -> str:
    """The exactness line: this backend's rows and decisions against a CPU child process's."""
    me = [sys.executable, str(Path(__file__).resolve())]
    subprocess.run([*me, "--out", str(out / "cpu.npz"), "--exact-only", str(history)], check=True,
                   env=dict(os.environ, JAX_PLATFORMS="cpu"))  # fmt: skip
    exact_arrays(history, out / "gpu.npz")
    cpu, gpu = np.load(out / "cpu.npz"), np.load(out / "gpu.npz")
    rows_differ = int((cpu["rows"] != gpu["rows"]).any(axis=-1).sum())
    sets_differ = int((np.sort(cpu["rows"], -1) != np.sort(gpu["rows"], -1)).any(axis=-1).sum())
    decisions_differ = int((cpu["decisions"] != gpu["decisions"]).sum())
    return (
        f"- Exactness against this machine's CPU (fused kernel), split 0's 51 test configurations, "
        f"top-64 rows of {cpu['rows'].shape[0] * n} neighbourhoods: order differs in "
        f"{rows_differ}, set in "
        f"{sets_differ}; decisions of the 15 x 51 cross-validation (k 64): {decisions_differ} of "
        f"{cpu['decisions'].size} differ."
    )


def command_times(out: Path, history: Path, plan: Path, n: int) -> tuple[dict, float]:
    """Wall times of whole commands {name: runs}, and the seconds evaluate reports."""
    cli = [sys.executable, "-m", "jaxknn.cli"]
    times = {}
    report = out / "e.json"
    evaluate = [*cli, "evaluate", str(history), "--k", "64", "--quiet", "--json", str(report)]
    times["evaluate --k 64"] = [timed(evaluate) for _ in range(2)]
    reported = json.loads(report.read_text())["seconds"]
    times["sweep (issue 4's grid)"] = [timed([*cli, "sweep", str(history), *GRID, "--quiet"])]
    predict = [*cli, "predict", "--history", str(history), "--plan", str(plan), "--quiet"]
    timed(predict)
    times["predict, one plan configuration (warm)"] = [timed(predict) for _ in range(3)]
    times["import jax"] = [timed([sys.executable, "-c", "import jax"]) for _ in range(3)]
    model = out / "model.h5"
    times["train --epochs 2"] = [timed([*cli, "train", str(history), "-o", str(model),
                                        "--epochs", "2", "--quiet"])]  # fmt: skip
    simulate = [*cli, "simulate", "--swarm", str(n), "--configs", "256", "-o", str(out / "s.h5"),
                "--quiet"]  # fmt: skip
    times[f"simulate --swarm {n} --configs 256"] = [timed(simulate)]
    return times, reported


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--exact-only", type=Path, help=argparse.SUPPRESS)  # child process
    parser.add_argument("--small", action="store_true", help="a 37 x 600 smoke test of the script")
    args = parser.parse_args()
    out = args.out
    if args.exact_only is not None:
        exact_arrays(args.exact_only, out)
        return
    import jax

    started = time.perf_counter()
    device = (
        f"{jax.devices()[0].device_kind} ({jax.default_backend()}, {len(jax.devices())} device(s))"
    )
    history, plan, n, n_configs = write_inputs(out, args.small)
    exact = exactness(out, history, n)
    times, reported = command_times(out, history, plan, n)
    lines = [
        f"{SECTION} ({device})",
        "",
        f"`bash bench/gpu.sh` ({time.strftime('%Y-%m-%d %H:%M')}, "
        f"{time.perf_counter() - started:.0f} s): synthetic {n} x {n_configs} history "
        "(bench/run.py's workload), XLA path on the device.",
        "",
        exact,
        f"- evaluate reports {reported:.2f} s of cross-validation.",
        "",
        "| whole command | median (s) | runs (s) |",
        "| --- | --- | --- |",
    ]
    for name, values in times.items():
        lines.append(
            f"| {name} | {np.median(values):.2f} | {', '.join(f'{v:.2f}' for v in values)} |"
        )
    lines.append("")
    (out / "gpu_section.md").write_text("\n".join(lines) + "\n")
    if args.small:
        print("\n".join(lines))
        return
    results = HERE / "RESULTS.md"
    text = results.read_text()
    text = text.split(f"\n{SECTION}")[0].rstrip("\n") + "\n\n" + "\n".join(lines) + "\n"
    results.write_text(text)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
