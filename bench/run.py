"""Benchmark harness: ``python bench/run.py [--quick]`` writes bench/RESULTS.md and a PNG.

Every measurement runs in its own subprocess (``--one JSON``) so that its peak memory (ru_maxrss)
is its own. Times are medians of repeated runs after a warm-up call; the warm-up's excess over
the median is reported as compile time.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))


def workload(n, n_configs, seed=0):
    """Targets uniform by area in each robot's annulus (9..25 mm), ~75 % converged labels."""
    from jaxknn.layout import MOONS, hex_lattice, neighbourhoods

    rng = np.random.default_rng(seed)
    centers = hex_lattice(n)
    radius = np.sqrt(rng.uniform(9.0**2, 25.0**2, size=(n_configs, n)))
    angle = rng.uniform(0.0, 2 * np.pi, size=(n_configs, n))
    targets = centers[None] + np.stack([radius * np.cos(angle), radius * np.sin(angle)], -1)
    converged = rng.random((n_configs, n)) < 0.75
    assigned = np.ones((n_configs, n), bool)
    return targets, converged, assigned, centers, neighbourhoods(centers, MOONS.pitch_mm)


NOTES = """## What the profile shows

On a CPU the search runs in the fused kernel of `jaxknn/native/nearest.cc` (built on first use
with the machine's C++ compiler, called through XLA's FFI; `JAXKNN_NATIVE=off` gives the XLA
path, measured above for comparison). Per group of four test configurations it reads each tile
of 256 training rows of the history once, computes the distances (four x n x 256, in L2), sums
each neighbourhood's eight member rows in one pass, and keeps only the rows at or below a bound
per neighbourhood taken from a sample of one tile in eight (about max(3k, 128) rows expected
below it; a neighbourhood left with fewer than k is searched again keeping every row, so the
rows never depend on the sample). Per test configuration (k_max = 64, one core, n = 487,
N = 10100 uniform synthetic data, timers inside the kernel, a standalone C++ driver): the sample
and bounds 2.3 ms, the main pass 8.9 ms, the final selection of k among ~140 candidates per
neighbourhood 1.3 ms. In a `perf` profile of the pass (groups of one) the distance loop takes
~30 % of the samples (its loads of the 39 MB history, 2 x 487 short runs per tile), the
member sums ~12 % and the bound checks with candidate collection ~20 %. The same loops alone
in a minimal driver run at ~3 ms (distances) and ~2-3 ms (sums + checks): what is left is
mostly memory traffic and the bookkeeping around those loops.
Tried and not kept: a running max-heap or sorted top-k per neighbourhood (22 / 17 ms: ~190 000
insertions per test configuration), block minima over the whole row with an (n, N) store
(18 ms), software prefetch of the next tile (no change), reusing the sample's sums (no change).
"""


def _maxrss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def one(spec):
    """Run one measurement in this process and return a dict (printed as JSON)."""
    kind = spec["kind"]
    if spec.get("x64"):
        import jax

        jax.config.update("jax_enable_x64", True)
    import jax
    import jax.numpy as jnp

    from jaxknn.experiments.cv import cross_validate, gamma_for_jobs, make_splits, split_keys
    from jaxknn.predict import Setting
    from jaxknn.search import history_from_arrays, neighbour_arrays

    n, n_configs, k = spec["n"], spec["N"], spec["k"]
    targets, converged, assigned, centers, nbhd = workload(n, n_configs)
    out = {"spec": spec}
    if kind == "jax_cv":
        hist = history_from_arrays(targets, converged, assigned)
        nb = neighbour_arrays(nbhd)
        setting = Setting(k, 1.0, 1.0, 0.5)
        iters, size = spec["iterations"], spec["test_size"]
        times = []
        for _ in range(spec["reps"] + 1):
            start = time.perf_counter()
            cv = cross_validate(targets, converged, assigned, hist, nb, setting, iters, size, 0)
            times.append(time.perf_counter() - start)
        out.update(first=times[0], times=times[1:], median=float(np.median(times[1:])))
        out["y_sum"] = int(cv.prediction.sum())
    elif kind == "jax_jobs":  # time per test configuration, search + predict, chunks of 8
        hist = history_from_arrays(targets, converged, assigned)
        nb = neighbour_arrays(nbhd)
        splits = make_splits(split_keys(0, 1), n_configs, 51)
        jobs = spec["jobs"]
        rows = np.asarray(splits.test_rows)[0][:jobs] if jobs <= 51 else np.arange(jobs)
        setting = Setting(k, 1.0, 1.0, 0.5)
        times = []
        for _ in range(spec["reps"] + 1):
            start = time.perf_counter()
            gamma_for_jobs(
                hist, nb, targets[rows], np.zeros(jobs, np.int32), splits.train_mask, setting
            )
            times.append(time.perf_counter() - start)
        out.update(
            first=times[0],
            times=times[1:],
            median=float(np.median(times[1:])),
            per_config=float(np.median(times[1:])) / jobs,
        )
    elif kind == "numpy":
        from bench.numpy_vectorised import Model

        model = Model(targets, converged, assigned, nbhd)
        mask = np.ones(n_configs, bool)
        mask[:51] = False
        times = []
        for j in range(spec["jobs"]):
            start = time.perf_counter()
            model.predict(targets[51 + j], mask, k)
            times.append(time.perf_counter() - start)
        out.update(times=times, per_config=float(np.median(times)))
    elif kind == "check":  # vectorised NumPy against the plain reference on a small case
        from bench.numpy_vectorised import Model
        from jaxknn import reference

        model = Model(targets, converged, assigned, nbhd)
        mask = np.ones(n_configs, bool)
        mask[:5] = False
        ours = [model.predict(targets[t], mask, k) for t in range(5)]
        gamma_ref, y_ref = reference.predict(
            targets[mask],
            converged[mask],
            assigned[mask],
            targets[:5],
            centers,
            25.26,
            k,
            1.0,
            1.0,
            0.5,
        )
        out.update(
            max_gamma_diff=float(np.abs(np.stack([g for g, _ in ours]) - gamma_ref).max()),
            y_equal=bool((np.stack([y for _, y in ours]) == y_ref.astype(bool)).all()),
        )
    elif kind == "reference":
        from jaxknn import reference

        mask = np.ones(n_configs, bool)
        mask[:51] = False
        start = time.perf_counter()
        reference.predict(
            targets[mask],
            converged[mask],
            assigned[mask],
            targets[51:52],
            centers,
            25.26,
            k,
            1.0,
            1.0,
            0.5,
        )
        out.update(per_config=time.perf_counter() - start)
    elif kind == "f32_vs_f64":
        from jaxknn.experiments.cv import _gamma_chunk  # noqa: F401  (same program as cross_validate)
        from jaxknn.search import search

        nb = neighbour_arrays(nbhd)
        setting = Setting(k, 1.0, 1.0, 0.5)
        iters, size = spec["iterations"], spec["test_size"]
        res = {}
        for name, dtype in (("f32", jnp.float32), ("f64", jnp.float64)):
            hist = history_from_arrays(targets, converged, assigned, dtype=dtype)
            cv = cross_validate(targets, converged, assigned, hist, nb, setting, iters, size, 0)
            splits = make_splits(split_keys(0, iters), n_configs, size)
            test_rows = np.asarray(splits.test_rows)
            fn = jax.jit(jax.vmap(lambda t, m, h=hist: search(t, m, h, nb, k).rows))
            rows = [
                np.asarray(
                    fn(
                        jnp.asarray(targets[test_rows[r]], dtype),
                        jnp.broadcast_to(splits.train_mask[r], (size, n_configs)),
                    )
                )
                for r in range(iters)
            ]
            res[name] = (cv.prediction, np.stack(rows))
        (y32, r32), (y64, r64) = res["f32"], res["f64"]
        same_set = np.sort(r32, axis=-1) == np.sort(r64, axis=-1)
        out.update(
            neighbourhood_searches=int(np.prod(r32.shape[:-1])),
            topk_sets_differ=int((~same_set.all(axis=-1)).sum()),
            topk_order_differ=int((~(r32 == r64).all(axis=-1)).sum()),
            decisions=int(y32.size),
            decisions_differ=int((y32 != y64).sum()),
        )
    out["maxrss_mb"] = _maxrss_mb()
    return out


DEVICES = [os.cpu_count() or 1]  # host devices per JAX measurement, as the jaxknn command uses


def run_one(spec, timeout=3600):
    flags = f"--xla_force_host_platform_device_count={DEVICES[0]}"
    env = dict(os.environ, PYTHONPATH=str(ROOT), XLA_FLAGS=flags)
    if spec.get("xla_path"):  # the search as XLA array operations, without the fused kernel
        env["JAXKNN_NATIVE"] = "off"
    proc = subprocess.run(
        [sys.executable, str(HERE / "run.py"), "--one", json.dumps(spec)],
        capture_output=True,
        text=True,
        env=env,
        timeout=timeout,
    )
    if proc.returncode != 0:
        return {"spec": spec, "error": proc.stderr[-2000:]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def predict_latency(folder: Path) -> dict:
    """Whole ``jaxknn predict`` commands, one plan configuration against a synthetic 487 x 10100
    history: the first ever on a machine (kernel build + XLA compilation), cold (XLA compile
    cache empty) and warm (median of 3); and ``import jax`` alone (median of 3)."""
    from jaxknn.io.dataset import Swarm, write_swarm
    from jaxknn.layout import MOONS

    targets, converged, assigned, centers, _ = workload(487, 10100)
    geometry = dict(
        centers=centers, pitch_mm=MOONS.pitch_mm, alpha_arm_mm=8.0, beta_arm_mm=17.0
    )  # fmt: skip
    history, plan = folder / "history.h5", folder / "plan.h5"
    write_swarm(history, Swarm(targets=targets, converged=converged, assigned=assigned,
                               generator="bench/run.py workload", **geometry))  # fmt: skip
    write_swarm(plan, Swarm(targets=targets[:1], **geometry))
    jaxknn = str(Path(sys.executable).with_name("jaxknn"))  # this environment's command
    command = [jaxknn, "predict", "--history", str(history), "--plan", str(plan), "--quiet"]

    def timed(args, **env):
        start = time.perf_counter()
        subprocess.run(args, check=True, capture_output=True, env=dict(os.environ, **env))
        return time.perf_counter() - start

    cache = {"JAXKNN_COMPILATION_CACHE": str(folder / "xla"), "JAXKNN_NATIVE_DIR": str(folder)}
    first = timed(command, **cache)  # both caches empty: kernel build + XLA compilation
    shutil.rmtree(folder / "xla")  # the first run filled it: empty again for a cold run
    cold = timed(command, **cache)
    warm = [timed(command, **cache) for _ in range(3)]
    imports = [timed([sys.executable, "-c", "import jax"]) for _ in range(3)]
    return {
        "history_mb": history.stat().st_size / 1e6,
        "first": first,
        "cold": cold,
        "warm": float(np.median(warm)),
        "import_jax": float(np.median(imports)),
        "command": " ".join(["jaxknn", *command[1:]]).replace(str(folder), "DIR"),
    }


SECTION = "## Whole commands at paper scale"


def _timed_command(args: list[str], env: dict | None = None) -> float:
    start = time.perf_counter()
    subprocess.run(args, check=True, capture_output=True, env=dict(os.environ, **(env or {})))
    return time.perf_counter() - start


def _median(values) -> float:
    return float(np.median(values))


def whole_commands(dataset: Path, folder: Path, repeats: int) -> list[str]:
    """Whole ``jaxknn`` commands as a user runs them (wall time of the process, from outside)
    beside the seconds they report, and the NumPy opponent, all in this one run."""
    from bench.numpy_vectorised import Model
    from jaxknn.io.dataset import Swarm, read_swarm, write_swarm
    from jaxknn.layout import neighbourhoods

    jaxknn = str(Path(sys.executable).with_name("jaxknn"))
    swarm = read_swarm(dataset, require_labels=True)
    geometry = dict(centers=swarm.centers, pitch_mm=swarm.pitch_mm,
                    alpha_arm_mm=swarm.alpha_arm_mm, beta_arm_mm=swarm.beta_arm_mm)  # fmt: skip
    plan, small = folder / "plan.h5", folder / "small.h5"
    write_swarm(plan, Swarm(targets=swarm.targets[:1], **geometry))
    write_swarm(small, swarm.rows(np.arange(300)))
    model = folder / "model.h5"
    subprocess.run([jaxknn, "train", str(small), "-o", str(model), "--epochs", "1", "--quiet"],
                   check=True, capture_output=True)  # fmt: skip
    data = str(dataset)
    lines = [SECTION, ""]
    load_before = open("/proc/loadavg").read().split()[:3]

    def evaluate(*extra) -> tuple[list, list]:
        walls, inside = [], []
        for r in range(repeats):
            out = folder / f"e{r}.json"
            walls.append(_timed_command([jaxknn, "evaluate", data, "--k", "64", "--quiet",
                                         "--json", str(out), *extra]))  # fmt: skip
            inside.append(json.loads(out.read_text())["seconds"])
        return walls, inside

    rows = []
    walls, inside = evaluate()
    rows.append(("`jaxknn evaluate DATA --k 64` (default: `--baselines cheap`)", walls, inside))
    evaluate_wall = _median(walls)
    walls, inside = evaluate("--baselines", "all")
    rows.append(("`jaxknn evaluate DATA --k 64 --baselines all`", walls, inside))
    grid = [
        "--k",
        "1:64",
        "--alpha",
        "0.8:1.2:0.01",
        "--beta",
        "0.8:1.2:0.01",
        "--q",
        "0.4:0.6:0.01",
    ]
    sweep = [jaxknn, "sweep", data, *grid, "--quiet"]
    sweep_walls = [_timed_command(sweep) for _ in range(repeats)]
    rows.append(("`jaxknn sweep DATA` issue 4's grid (2 259 264 points)", sweep_walls, None))
    out_walls = []
    for _ in range(repeats):  # one file at a time: each is about 0.4 GB
        out_walls.append(_timed_command([*sweep, "--out", str(folder / "sweep.h5")]))
        (folder / "sweep.h5").unlink()
    rows.append(("the same sweep with `--out FILE.h5` (mean / std arrays)", out_walls, None))
    tune_walls = [_timed_command([jaxknn, "tune", data, "--k", "51", "--quiet"])]
    rows.append(("`jaxknn tune DATA --k 51`", tune_walls, None))
    predict = [jaxknn, "predict", "--history", data, "--plan", str(plan), "--quiet"]
    by_model = [jaxknn, "predict", "--model", str(model), "--plan", str(plan), "--quiet"]
    _timed_command(predict), _timed_command(by_model)  # warm: caches filled once
    timings = {"predict": [], "model": [], "import": []}
    for _ in range(max(5, 2 * repeats)):  # interleaved, so load changes hit all three alike
        timings["predict"].append(_timed_command(predict))
        timings["model"].append(_timed_command(by_model))
        timings["import"].append(_timed_command([sys.executable, "-c", "import jax"]))
    nbhd = neighbourhoods(swarm.centers, swarm.pitch_mm)
    opponent = Model(swarm.targets, swarm.converged, swarm.assigned, nbhd)
    mask = np.ones(swarm.n_configs, bool)
    mask[:51] = False
    numpy_times = []
    for j in range(5):
        start = time.perf_counter()
        opponent.predict(swarm.targets[51 + j], mask, 64)
        numpy_times.append(time.perf_counter() - start)
    numpy_cv = _median(numpy_times) * 15 * 51
    load_after = open("/proc/loadavg").read().split()[:3]
    lines += [
        f"`python bench/run.py --commands` on `{dataset.name}` ({swarm.n_robots} robots, "
        f"{swarm.n_configs} configurations, 15 x 51, seed 0), {time.strftime('%Y-%m-%d %H:%M')}; "
        f"load average before / after {' '.join(load_before)} / {' '.join(load_after)}. Whole = "
        "wall time of the process measured from outside (`time.perf_counter` around "
        "`subprocess.run`), medians of the runs listed; reported = the `seconds` of the "
        "command's JSON (the cross-validation alone).",
        "",
        "| command | whole (s) | runs (s) | reported (s) | whole / reported |",
        "| --- | --- | --- | --- | --- |",
    ]
    for label, walls, inside in rows:
        reported = "" if inside is None else f"{_median(inside):.2f}"
        ratio = "" if inside is None else f"{_median(walls) / _median(inside):.2f}"
        runs = ", ".join(f"{w:.2f}" for w in walls)
        lines.append(f"| {label} | {_median(walls):.2f} | {runs} | {reported} | {ratio} |")
    diffs = {name: _median(np.subtract(timings[name], timings["import"]))
             for name in ("predict", "model")}  # fmt: skip
    lines += [
        "",
        f"- sweep / evaluate (whole commands): {_median(sweep_walls) / evaluate_wall:.2f}; with "
        f"`--out`: {_median(out_walls) / evaluate_wall:.2f}.",
        f"- `jaxknn predict --history DATA --plan PLAN --quiet` (one plan configuration, warm): "
        f"{_median(timings['predict']):.2f} s; `predict --model MODEL --plan PLAN --quiet`: "
        f'{_median(timings["model"]):.2f} s; `python -c "import jax"`: '
        f"{_median(timings['import']):.2f} s (medians of {len(timings['import'])} interleaved "
        f"runs). Median excess over `import jax`: {diffs['predict']:.2f} s (k-NN), "
        f"{diffs['model']:.2f} s (model).",
        f"- NumPy opponent (bench/numpy_vectorised.py: float32, argpartition, blocks of 512 "
        f"rows), same run: {_median(numpy_times):.3f} s per test configuration, "
        f"{numpy_cv:.0f} s for 15 x 51 (extrapolated from 5); the whole default evaluate is "
        f"{numpy_cv / evaluate_wall:.1f}x faster, its cross-validation "
        f"{numpy_cv / _median(rows[0][2]):.1f}x.",
        "",
    ]
    return lines


def write_section(lines: list[str]) -> None:
    """Replace (or append) the whole-commands section of RESULTS.md, leaving the others."""
    path = HERE / "RESULTS.md"
    text = path.read_text() if path.exists() else "# Benchmark results\n"
    if SECTION in text:
        head, rest = text.split(SECTION, 1)
        tail = rest[rest.find("\n## ") :] if "\n## " in rest else ""
        text = head + "\n".join(lines) + tail
    else:
        text = text.rstrip("\n") + "\n\n" + "\n".join(lines)
    path.write_text(text if text.endswith("\n") else text + "\n")


def machine_limits():
    a = np.ones(64 * 1024 * 1024 // 4, np.float32)  # 64 MiB
    b = np.empty_like(a)
    copies = []
    for _ in range(9):
        start = time.perf_counter()
        np.copyto(b, a)
        copies.append(time.perf_counter() - start)
    bandwidth = 2 * a.nbytes / np.median(copies) / 1e9
    m = np.random.default_rng(0).random((2048, 2048), dtype=np.float32)
    m @ m
    mm = []
    for _ in range(5):
        start = time.perf_counter()
        m @ m
        mm.append(time.perf_counter() - start)
    return bandwidth, 2 * 2048**3 / np.median(mm) / 1e9


def fit_exponent(xs, ys):
    return float(np.polyfit(np.log(xs), np.log(ys), 1)[0])


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true")
    parser.add_argument(
        "--devices", type=int, default=os.cpu_count() or 1,
        help="host devices for JAX (test configurations are split over them; default: cores)",
    )  # fmt: skip
    parser.add_argument("--one")
    parser.add_argument(
        "--commands", action="store_true",
        help="only the whole commands at paper scale (datasets/moons487_10100.h5): their section "
        "of RESULTS.md",
    )  # fmt: skip
    parser.add_argument("--repeats", type=int, default=3, help="runs per command (--commands)")
    args = parser.parse_args()
    DEVICES[0] = args.devices
    if args.one:
        print(json.dumps(one(json.loads(args.one))))
        return
    if args.commands:
        import tempfile

        with tempfile.TemporaryDirectory() as scratch:
            lines = whole_commands(ROOT / "datasets" / "moons487_10100.h5", Path(scratch),
                                   args.repeats)  # fmt: skip
        write_section(lines)
        print("\n".join(lines))
        return
    quick = args.quick
    reps = 3 if quick else 5
    iterations = 3 if quick else 15
    lines = []
    command = "python bench/run.py" + (" --quick" if quick else "") + f" --devices {args.devices}"
    started = time.time()
    import jax

    cpu = next(
        (
            ln.split(":", 1)[1].strip()
            for ln in open("/proc/cpuinfo")
            if ln.startswith("model name")
        ),
        platform.processor(),
    )
    load_before = open("/proc/loadavg").read().split()[:3]
    bandwidth, flops = machine_limits()

    # Paper-scale workload.
    from jaxknn import native

    kernel = native.available()
    paper = {}
    for label, k, xla_path in ((64, 64, False), (13, 13, False), ("64 xla", 64, True)):
        paper[label] = run_one(
            {
                "kind": "jax_cv",
                "n": 487,
                "N": 10100,
                "k": k,
                "iterations": iterations,
                "test_size": 51,
                "reps": reps,
                "xla_path": xla_path,
            }
        )
    check = run_one({"kind": "check", "n": 37, "N": 300, "k": 13})
    numpy_res = run_one(
        {"kind": "numpy", "n": 487, "N": 10100, "k": 64, "jobs": 3 if quick else 10}
    )
    ref_n = 1010 if quick else 10100
    ref = run_one({"kind": "reference", "n": 487, "N": ref_n, "k": 64})
    ref_total = ref.get("per_config", float("nan")) * (10100 / ref_n) * 765
    numpy_total = numpy_res.get("per_config", float("nan")) * 765

    # Scaling (time per test configuration, k = 13 unless varied).
    scale_jobs = 16
    by_n_configs = [
        (
            N,
            run_one(
                {"kind": "jax_jobs", "n": 487, "N": N, "k": 13, "jobs": scale_jobs, "reps": reps}
            ),
        )
        for N in ((1000, 10100, 30000, 100000) if quick else (1000, 3000, 10100, 30000, 100000))
    ]
    by_n = [
        (
            n,
            run_one(
                {"kind": "jax_jobs", "n": n, "N": 10100, "k": 13, "jobs": scale_jobs, "reps": reps}
            ),
        )
        for n in ((116, 487, 1000) if quick else (116, 487, 1000, 5000))
    ]
    by_k = [
        (
            k,
            run_one(
                {"kind": "jax_jobs", "n": 487, "N": 10100, "k": k, "jobs": scale_jobs, "reps": reps}
            ),
        )
        for k in ((1, 13, 64) if quick else (1, 13, 64, 256))
    ]
    precision = run_one(
        {
            "kind": "f32_vs_f64",
            "n": 487,
            "N": 10100,
            "k": 64,
            "x64": True,
            "iterations": 2 if quick else 15,
            "test_size": 51,
        }
    )
    import tempfile

    with tempfile.TemporaryDirectory() as scratch:
        latency = predict_latency(Path(scratch))
    load_after = open("/proc/loadavg").read().split()[:3]

    def fmt(x, unit="s", digits=3):
        return "n/a" if x is None or not np.isfinite(x) else f"{x:.{digits}g} {unit}"

    lines += [
        "# Benchmark results",
        "",
        f"Command: `{command}`"
        f" ({'quick: fewer iterations and repetitions' if quick else 'full run'}), "
        f"{time.strftime('%Y-%m-%d %H:%M')}, took {time.time() - started:.0f} s.",
        "",
        "## Machine",
        "",
        f"- CPU: {cpu}, {os.cpu_count()} cores visible; Python {platform.python_version()}, "
        f"JAX {jax.__version__}, NumPy {np.__version__}.",
        f"- Load average before / after: {' '.join(load_before)} / {' '.join(load_after)} "
        "(other jobs may share this machine: medians of repeated runs are given).",
        f"- JAX host devices: {DEVICES[0]} (test configurations split over them, as the "
        "`jaxknn` command does). Search on the CPU: "
        + ("the fused kernel (`jaxknn.native`)." if kernel else "XLA (the kernel did not build)."),
        f"- Measured limits: NumPy copy of 64 MiB {bandwidth:.1f} GB/s (read + write, one "
        f"thread); float32 2048^2 matmul {flops:.0f} GFLOP/s.",
        "- No GPU run was made (no accelerator in this session).",
        "",
        "## Paper-scale workload (487 robots, 10100 configurations, 51 test configurations per "
        f"iteration, {iterations} iterations{'; scaled to 15 below' if quick else ''})",
        "",
        "| implementation | k_max | time for 15 x 51 | per test config | compile | peak RSS |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    scale = 15 / iterations
    for res in paper.values():
        k = res["spec"]["k"]
        name = "XLA path, `JAXKNN_NATIVE=off`" if res["spec"]["xla_path"] else "fused kernel"
        if "error" in res:
            lines.append(f"| JAX cross_validate ({name}) | {k} | error | | | |")
            continue
        total = res["median"] * scale
        lines.append(
            f"| JAX `cross_validate` (float32, {name}) | {k} | {fmt(total)} | "
            f"{fmt(res['median'] / (iterations * 51) * 1e3, 'ms')} | "
            f"{fmt(res['first'] - res['median'])} | {res['maxrss_mb']:.0f} MB |"
        )
    lines.append(
        f"| vectorised NumPy (bench/numpy_vectorised.py, float64) | 64 | {fmt(numpy_total)} "
        f"(extrapolated from {len(numpy_res.get('times', []))} test configs) | "
        f"{fmt(numpy_res.get('per_config', float('nan')) * 1e3, 'ms')} | - | "
        f"{numpy_res.get('maxrss_mb', float('nan')):.0f} MB |"
    )
    lines.append(
        f"| plain reference (jaxknn/reference.py) | 64 | {fmt(ref_total)} (extrapolated from "
        f"1 test config at N = {ref_n}, linearly in N) | "
        f"{fmt(ref.get('per_config', float('nan')) * 10100 / ref_n)} | - | "
        f"{ref.get('maxrss_mb', float('nan')):.0f} MB |"
    )
    lines += [
        "",
        f"Check of the vectorised NumPy against the reference (n = 37, N = 300, k = 13, "
        f"5 test configs): decisions identical = {check.get('y_equal')}, max |Gamma diff| "
        f"= {check.get('max_gamma_diff', float('nan')):.1e}.",
    ]
    jax64 = paper[64].get("median", float("nan")) * scale
    xla64 = paper["64 xla"].get("median", float("nan")) * scale
    lines += [
        "",
        f"Ratios (k_max = 64, one run): vectorised NumPy / JAX = {numpy_total / jax64:.1f}x, "
        f"reference / JAX = {ref_total / jax64:.0f}x, XLA path / fused kernel = "
        f"{xla64 / jax64:.1f}x.",
        "",
    ]
    # Throughput context.
    per = paper[64].get("median", float("nan")) / (iterations * 51)
    reads = 487 * 10100 * 8  # x, y float32 per test configuration
    ops = 487 * 10100 * 12  # ~5 for a distance, 6 neighbour adds, 1 mask
    lines += [
        f"At k_max = 64 one test configuration takes {per * 1e3:.1f} ms: "
        f"{reads / per / 1e9:.2f} GB/s of history reads ({reads / per / 1e9 / bandwidth:.0%}"
        f" of the measured copy bandwidth) and {ops / per / 1e9:.2f} G simple ops/s "
        f"({ops / per / 1e9 / flops:.1%} of the matmul rate).",
        "",
    ]

    def table(title, name, rows, unit_key):
        out = [
            f"### {title}",
            "",
            f"| {name} | per test config | compile | peak RSS |",
            "| --- | --- | --- | --- |",
        ]
        xs, ys = [], []
        for x, res in rows:
            if "error" in res:
                out.append(f"| {x} | error: {res['error'].splitlines()[-1][:80]} | | |")
                continue
            xs.append(x)
            ys.append(res["per_config"])
            out.append(
                f"| {x} | {fmt(res['per_config'] * 1e3, 'ms')} | "
                f"{fmt(res['first'] - res['median'])} | {res['maxrss_mb']:.0f} MB |"
            )
        if len(xs) >= 2:
            fit = f"Measured exponent (log-log fit): {fit_exponent(xs, ys):.2f}"
            if len(xs) >= 4:  # fixed per-call costs flatten the small sizes
                fit += f"; over the three largest: {fit_exponent(xs[-3:], ys[-3:]):.2f}"
            out += ["", fit + ".", ""]
        return out, (xs, ys)

    lines += [
        "## Scaling (search + predict via `gamma_for_jobs`, chunks of 8, "
        f"{scale_jobs} test configurations, median of {reps})",
        "",
    ]
    t1, c1 = table("Time against N (n = 487, k = 13)", "N", by_n_configs, "N")
    t2, c2 = table("Time against n (N = 10100, k = 13)", "n", by_n, "n")
    t3, c3 = table("Time against k_max (n = 487, N = 10100)", "k_max", by_k, "k")
    lines += t1 + t2 + t3
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
        for ax, (xs, ys), label in zip(
            axes, (c1, c2, c3), ("N (configurations)", "n (robots)", "k_max"), strict=True
        ):
            ax.loglog(xs, np.asarray(ys) * 1e3, "o-")
            ax.set_xlabel(label)
            ax.set_ylabel("ms per test configuration")
            ax.grid(True, which="both", alpha=0.3)
        fig.tight_layout()
        fig.savefig(HERE / "scaling.png", dpi=110)
        lines += ["![scaling](scaling.png)", ""]
    except Exception as error:  # noqa: BLE001
        lines += [f"(plot failed: {error})", ""]
    big = dict(by_n_configs).get(100000, {})
    lines += [
        "## Memory at N = 100k, n = 487",
        "",
        f"Peak RSS of the whole process (data generation included): "
        f"{big.get('maxrss_mb', float('nan')):.0f} MB (limit 8 GB). The fused kernel "
        "streams tiles of the training axis and writes nothing (n, N)-sized; the XLA path "
        "processes the training axis in chunks of 8M / n rows and merges the partial top-k "
        "exactly.",
        "",
    ]
    lines += [
        "## Latency of the planner's question",
        "",
        f"`{latency['command']}` (one plan configuration, 487 robots, synthetic 487 x 10100 "
        f"history written by this script, {latency['history_mb']:.0f} MB gzip): first on a "
        "machine (kernel build + XLA "
        f"compilation) {fmt(latency['first'])}, cold (XLA compile cache empty) "
        f"{fmt(latency['cold'])}, warm {fmt(latency['warm'])} (median of 3). `import jax` "
        f"alone takes {fmt(latency['import_jax'])} here, so the issue's aim (warm under 1 s) "
        "cannot be met by any JAX command on this machine.",
        "",
    ]
    lines += ["## float32 against float64 (paper-scale workload, k_max = 64)", ""]
    if "error" in precision:
        lines.append(f"error: {precision['error'][-300:]}")
    else:
        lines += [
            f"- {precision['neighbourhood_searches']} neighbourhood searches "
            f"({precision['spec']['iterations']} iterations x 51 x 487): the top-64 set differs "
            f"in {precision['topk_sets_differ']}, the order within it in "
            f"{precision['topk_order_differ']}.",
            f"- {precision['decisions']} decisions (k = 64, alpha = beta = 1, q = 0.5): "
            f"{precision['decisions_differ']} differ.",
            "",
        ]
    lines += NOTES.splitlines() + [""]
    repeats = "1" if args.quick else "3"
    simulator = subprocess.run(
        [sys.executable, str(HERE / "bench_simulate.py"), "--repeats", repeats],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    lines += ["## Simulator", "", f"`python bench/bench_simulate.py --repeats {repeats}`:", ""]
    lines += (simulator.stdout or f"error: {simulator.stderr[-300:]}").splitlines() + [""]
    dataset = ROOT / "datasets" / "moons487_10100.h5"
    sweep_command = [sys.executable, str(HERE / "bench_sweep.py"), str(dataset)]
    sweep_command += ["--repeats", "1", "--grid", "full"]
    lines += ["## Sweep against evaluate (issue 4's grid on the paper-scale dataset)", ""]
    if dataset.exists():
        flags = f"--xla_force_host_platform_device_count={DEVICES[0]}"
        swept = subprocess.run(
            sweep_command, capture_output=True, text=True, check=False,
            env=dict(os.environ, XLA_FLAGS=flags),
        )  # fmt: skip
        lines += (swept.stdout or f"error: {swept.stderr[-300:]}").splitlines() + [""]
    else:
        lines += [
            f"skipped: {dataset} is not here (`python scripts/make_datasets.py` makes it).",
            "",
        ]
    (HERE / "RESULTS.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(command, "done")


if __name__ == "__main__":
    main()
