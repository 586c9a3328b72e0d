"""The measurements of ``bench/run.py``: each returns plain numbers (dicts, NamedTuples), no text.

A JAX measurement runs in its own subprocess (``bench/run.py --one JSON``, :func:`run_one`) so
that its peak memory (ru_maxrss) is its own. Times are medians of repeated runs after a warm-up
call; the warm-up's excess over the median is reported as compile time. Commands are run from
the repository root with paths relative to it, so what they print names no machine's folders.
"""

from __future__ import annotations

import compileall
import importlib.util
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
DATASET = Path("datasets") / "moons487_10100.h5"  # the paper-scale dataset, relative to ROOT
# issue 4's grid: 64 x 41 x 41 x 21 = 2 259 264 points
SWEEP_GRID = "--k 1:64 --alpha 0.8:1.2:0.01 --beta 0.8:1.2:0.01 --q 0.4:0.6:0.01".split()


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


def without_paths(text):
    """An error's text without this environment's and this checkout's folders."""
    return text.replace(sys.prefix + os.sep, "").replace(str(ROOT) + os.sep, "")


# --- One measurement, in its own process ------------------------------------------------------


def _setting(k):
    from jaxknn.predict import Setting

    return Setting(k, 1.0, 1.0, 0.5)


def _repeated(fn, reps):
    """``fn()`` once to warm up, then ``reps`` times: the times and the last value."""
    times, value = [], None
    for _ in range(reps + 1):
        start = time.perf_counter()
        value = fn()
        times.append(time.perf_counter() - start)
    timing = {"first": times[0], "times": times[1:], "median": float(np.median(times[1:]))}
    return timing, value


def _knn(targets, converged, assigned, nbhd, k, dtype="float32"):
    """The k-NN predictor of ``jaxknn evaluate`` over the whole workload, and its labelled data."""
    from jaxknn.experiments.cv import Labelled
    from jaxknn.experiments.knn import knn_predictor
    from jaxknn.search import history_from_arrays, neighbour_arrays

    history = history_from_arrays(targets, converged, assigned, dtype)
    neighbours = neighbour_arrays(nbhd)
    predictor = knn_predictor(history, neighbours, _setting(k))
    return predictor, Labelled(targets, converged, assigned), history, neighbours


def _jax_cv(spec, data):
    """The whole cross-validation (``spec["iterations"]`` x ``spec["test_size"]``)."""
    from jaxknn.experiments.cv import cross_validate, monte_carlo_splits

    targets, converged, assigned, _, nbhd = data
    predictor, labelled, _, _ = _knn(targets, converged, assigned, nbhd, spec["k"])

    def run():
        splits = monte_carlo_splits(0, len(targets), spec["iterations"], spec["test_size"])
        return cross_validate(predictor, labelled, splits)

    timing, cv = _repeated(run, spec["reps"])
    return {**timing, "y_sum": int(cv.prediction.sum())}


def _jax_jobs(spec, data):
    """Search + predict of ``spec["jobs"]`` test configurations (chunks of 8), per config."""
    from jaxknn.experiments.cv import make_splits, split_keys
    from jaxknn.experiments.knn import fit, gamma

    targets, converged, assigned, _, nbhd = data
    _, _, history, neighbours = _knn(targets, converged, assigned, nbhd, spec["k"])
    splits = make_splits(split_keys(0, 1), len(targets), 51)
    jobs = spec["jobs"]
    rows = np.asarray(splits.test_rows)[0][:jobs] if jobs <= 51 else np.arange(jobs)
    setting = _setting(spec["k"])

    def run():
        return gamma(fit(history, neighbours, splits.train_mask[0]), setting, targets[rows])

    timing, _ = _repeated(run, spec["reps"])
    return {**timing, "per_config": timing["median"] / jobs}


def _numpy(spec, data):
    """The vectorised NumPy opponent, one test configuration at a time."""
    from bench.numpy_vectorised import Model

    targets, converged, assigned, _, nbhd = data
    model = Model(targets, converged, assigned, nbhd)
    mask = np.ones(len(targets), bool)
    mask[:51] = False
    times = []
    for j in range(spec["jobs"]):
        start = time.perf_counter()
        model.predict(targets[51 + j], mask, spec["k"])
        times.append(time.perf_counter() - start)
    return {"times": times, "per_config": float(np.median(times))}


def _reference_predict(data, train_mask, tests, k):
    from jaxknn import reference
    from jaxknn.layout import MOONS

    targets, converged, assigned, centers, _ = data
    train = (a[train_mask] for a in (targets, converged, assigned))
    return reference.predict(*train, targets[tests], centers, MOONS.pitch_mm, k, 1.0, 1.0, 0.5)


def _check(spec, data):
    """The vectorised NumPy against the plain reference on the first 5 configurations."""
    from bench.numpy_vectorised import Model

    targets, converged, assigned, _, nbhd = data
    model = Model(targets, converged, assigned, nbhd)
    mask = np.ones(len(targets), bool)
    mask[:5] = False
    ours = [model.predict(targets[t], mask, spec["k"]) for t in range(5)]
    gamma_ref, y_ref = _reference_predict(data, mask, slice(0, 5), spec["k"])
    return {
        "max_gamma_diff": float(np.abs(np.stack([g for g, _ in ours]) - gamma_ref).max()),
        "y_equal": bool((np.stack([y for _, y in ours]) == y_ref.astype(bool)).all()),
    }


def _reference(spec, data):
    """The plain reference on one test configuration."""
    mask = np.ones(len(data[0]), bool)
    mask[:51] = False
    start = time.perf_counter()
    _reference_predict(data, mask, slice(51, 52), spec["k"])
    return {"per_config": time.perf_counter() - start}


def _split_rows(history, neighbours, targets, splits, k):
    """The top-k rows (I, S, n, k) of every test configuration of every split."""
    import jax
    import jax.numpy as jnp

    from jaxknn.search import search

    dtype = history.x.dtype
    fn = jax.jit(jax.vmap(lambda t, m: search(t, m, history, neighbours, k).rows))
    test_rows = np.asarray(splits.test_rows)
    size, n_configs = test_rows.shape[1], len(targets)
    rows = []
    for r, tests in enumerate(test_rows):
        mask = jnp.broadcast_to(splits.train_mask[r], (size, n_configs))
        rows.append(np.asarray(fn(jnp.asarray(targets[tests], dtype), mask)))
    return np.stack(rows)


def _f32_vs_f64(spec, data):
    """The same cross-validation and searches in float32 and in float64 (needs ``x64``)."""
    from jaxknn.experiments.cv import cross_validate, monte_carlo_splits

    targets, converged, assigned, _, nbhd = data
    splits = monte_carlo_splits(0, len(targets), spec["iterations"], spec["test_size"])
    found = {}
    for dtype in ("float32", "float64"):
        predictor, labelled, history, neighbours = _knn(
            targets, converged, assigned, nbhd, spec["k"], dtype
        )
        cv = cross_validate(predictor, labelled, splits)
        found[dtype] = cv.prediction, _split_rows(history, neighbours, targets, splits, spec["k"])
    (y32, r32), (y64, r64) = found["float32"], found["float64"]
    same_set = np.sort(r32, axis=-1) == np.sort(r64, axis=-1)
    return {
        "neighbourhood_searches": int(np.prod(r32.shape[:-1])),
        "topk_sets_differ": int((~same_set.all(axis=-1)).sum()),
        "topk_order_differ": int((~(r32 == r64).all(axis=-1)).sum()),
        "decisions": int(y32.size),
        "decisions_differ": int((y32 != y64).sum()),
    }


KINDS = {
    "jax_cv": _jax_cv,
    "jax_jobs": _jax_jobs,
    "numpy": _numpy,
    "check": _check,
    "reference": _reference,
    "f32_vs_f64": _f32_vs_f64,
}


def one(spec):
    """Run one measurement in this process: the spec, its numbers and the peak RSS (MB)."""
    if spec.get("x64"):
        import jax

        jax.config.update("jax_enable_x64", True)
    out = KINDS[spec["kind"]](spec, workload(spec["n"], spec["N"]))
    maxrss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return {"spec": spec, **out, "maxrss_mb": maxrss_mb}


def run_one(spec, devices, timeout=3600):
    """:func:`one` in a subprocess with ``devices`` JAX host devices (as ``jaxknn`` uses)."""
    flags = f"--xla_force_host_platform_device_count={devices}"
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
        return {"spec": spec, "error": without_paths(proc.stderr[-2000:])}
    return json.loads(proc.stdout.strip().splitlines()[-1])


# --- The full run's groups of measurements ------------------------------------------------------


def paper_workload(quick, devices):
    """Paper scale (487 x 10100): JAX cross-validation at k 64, 13 and the XLA path, the NumPy
    opponent, the plain reference, and the check of the opponent against the reference."""
    iterations, reps = (3, 3) if quick else (15, 5)
    spec = {"kind": "jax_cv", "n": 487, "N": 10100, "iterations": iterations, "test_size": 51}
    cv = {}
    for label, k, xla_path in (("64", 64, False), ("13", 13, False), ("64 xla", 64, True)):
        cv[label] = run_one({**spec, "k": k, "reps": reps, "xla_path": xla_path}, devices)
    ref_n = 1010 if quick else 10100
    numpy_spec = {"kind": "numpy", "n": 487, "N": 10100, "k": 64}
    return {
        "iterations": iterations,
        "cv": cv,
        "check": run_one({"kind": "check", "n": 37, "N": 300, "k": 13}, devices),
        "numpy": run_one({**numpy_spec, "jobs": 3 if quick else 10}, devices),
        "reference_n": ref_n,
        "reference": run_one({"kind": "reference", "n": 487, "N": ref_n, "k": 64}, devices),
    }


def scaling(quick, devices):
    """Time per test configuration of ``jax_jobs`` against N, n and k_max (k = 13 otherwise)."""
    jobs, reps = 16, 3 if quick else 5

    def point(n, n_configs, k):
        spec = {"kind": "jax_jobs", "n": n, "N": n_configs, "k": k, "jobs": jobs, "reps": reps}
        return run_one(spec, devices)

    sizes = (1000, 10100, 30000, 100000) if quick else (1000, 3000, 10100, 30000, 100000)
    robots = (116, 487, 1000) if quick else (116, 487, 1000, 5000)
    ks = (1, 13, 64) if quick else (1, 13, 64, 256)
    return {
        "jobs": jobs,
        "reps": reps,
        "N": [(size, point(487, size, 13)) for size in sizes],
        "n": [(n, point(n, 10100, 13)) for n in robots],
        "k": [(k, point(487, 10100, k)) for k in ks],
    }


def precision(quick, devices):
    """float32 against float64 on the paper-scale workload at k_max = 64."""
    spec = {
        "kind": "f32_vs_f64",
        "n": 487,
        "N": 10100,
        "k": 64,
        "x64": True,
        "iterations": 2 if quick else 15,
        "test_size": 51,
    }
    return run_one(spec, devices)


class Script(NamedTuple):
    """A benchmark script run from the repository root: its command line as typed, its output."""

    command: str
    stdout: str
    stderr: str


def run_script(args, env=None):
    """``python ARGS`` from the repository root, with this interpreter."""
    proc = subprocess.run(
        [sys.executable, *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=False,
        env=dict(os.environ, **(env or {})),
    )
    return Script(" ".join(["python", *args]), proc.stdout, without_paths(proc.stderr))


def simulator(quick):
    return run_script(["bench/bench_simulate.py", "--repeats", "1" if quick else "3"])


def sweep_against_evaluate(devices):
    """``bench/bench_sweep.py`` on the paper-scale dataset; None when the dataset is not here."""
    if not (ROOT / DATASET).exists():
        return None
    flags = f"--xla_force_host_platform_device_count={devices}"
    args = ["bench/bench_sweep.py", str(DATASET), "--repeats", "1", "--grid", "full"]
    return run_script(args, {"XLA_FLAGS": flags})


# --- The machine ---------------------------------------------------------------------------------


class Machine(NamedTuple):
    cpu: str
    cores: int
    memory_gb: float
    python: str
    jax: str
    numpy: str
    native_kernel: bool  # whether the fused search kernel (jaxknn.kernels) is available


def _cpu_model():
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine():
    import jax

    from jaxknn import kernels

    memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    return Machine(
        _cpu_model(),
        os.cpu_count() or 1,
        memory,
        platform.python_version(),
        jax.__version__,
        np.__version__,
        kernels.available(),
    )


class Limits(NamedTuple):
    copy_gb_s: float  # NumPy copy of 64 MiB, read + write, one thread
    matmul_gflop_s: float  # float32 2048^2 matmul


def machine_limits():
    a = np.ones(64 * 1024 * 1024 // 4, np.float32)  # 64 MiB
    b = np.empty_like(a)
    copies = []
    for _ in range(9):
        start = time.perf_counter()
        np.copyto(b, a)
        copies.append(time.perf_counter() - start)
    m = np.random.default_rng(0).random((2048, 2048), dtype=np.float32)
    m @ m
    products = []
    for _ in range(5):
        start = time.perf_counter()
        m @ m
        products.append(time.perf_counter() - start)
    return Limits(2 * a.nbytes / np.median(copies) / 1e9, 2 * 2048**3 / np.median(products) / 1e9)


def load_average():
    return os.getloadavg()


# --- Whole commands -----------------------------------------------------------------------------


def _jaxknn():
    return str(Path(sys.executable).with_name("jaxknn"))  # this environment's command


def _timed_command(args, env=None):
    start = time.perf_counter()
    subprocess.run(args, check=True, capture_output=True, env=dict(os.environ, **(env or {})))
    return time.perf_counter() - start


class Latency(NamedTuple):
    history_mb: float
    first: float  # both caches empty: kernel build + XLA compilation
    cold: float  # XLA compile cache empty
    warm: float  # median of 3
    import_jax: float  # ``import jax`` alone, median of 3


def predict_latency(folder):
    """Whole ``jaxknn predict --history DIR/history.h5 --plan DIR/plan.h5 --quiet`` commands,
    one plan configuration against a synthetic 487 x 10100 history, in caches under ``folder``."""
    from jaxknn.io.dataset import Swarm, write_swarm
    from jaxknn.layout import MOONS

    targets, converged, assigned, centers, _ = workload(487, 10100)
    geometry = dict(centers=centers, pitch_mm=MOONS.pitch_mm, alpha_arm_mm=8.0, beta_arm_mm=17.0)
    history, plan = folder / "history.h5", folder / "plan.h5"
    write_swarm(
        history,
        Swarm(
            targets=targets,
            converged=converged,
            assigned=assigned,
            generator="bench/run.py workload",
            **geometry,
        ),
    )
    write_swarm(plan, Swarm(targets=targets[:1], **geometry))
    command = [_jaxknn(), "predict", "--history", str(history), "--plan", str(plan), "--quiet"]
    cache = {"JAXKNN_COMPILATION_CACHE": str(folder / "xla"), "JAXKNN_NATIVE_DIR": str(folder)}
    first = _timed_command(command, cache)
    shutil.rmtree(folder / "xla")  # the first run filled it: empty again for a cold run
    cold = _timed_command(command, cache)
    warm = [_timed_command(command, cache) for _ in range(3)]
    imports = [_timed_command([sys.executable, "-c", "import jax"]) for _ in range(3)]
    return Latency(
        history.stat().st_size / 1e6, first, cold, float(np.median(warm)), float(np.median(imports))
    )


class Runs(NamedTuple):
    walls: list  # wall time of each whole process, from outside (s)
    reported: list | None = None  # the ``seconds`` of each run's JSON (the cross-validation)


def _command_inputs(swarm, folder):
    """A one-configuration plan of ``swarm`` and a model trained (1 epoch) on 300 of its rows."""
    from jaxknn.io.dataset import Swarm, write_swarm

    geometry = dict(
        centers=swarm.centers,
        pitch_mm=swarm.pitch_mm,
        alpha_arm_mm=swarm.alpha_arm_mm,
        beta_arm_mm=swarm.beta_arm_mm,
    )
    plan, small, model = folder / "plan.h5", folder / "small.h5", folder / "model.h5"
    write_swarm(plan, Swarm(targets=swarm.targets[:1], **geometry))
    write_swarm(small, swarm.rows(np.arange(300)))
    subprocess.run(
        [_jaxknn(), "train", str(small), "-o", str(model), "--epochs", "1", "--quiet"],
        check=True,
        capture_output=True,
    )
    return plan, model


def _evaluate_runs(data, folder, repeats, *extra, env=None):
    walls, reported = [], []
    for r in range(repeats):
        out = folder / f"e{r}.json"
        walls.append(
            _timed_command(
                [_jaxknn(), "evaluate", data, "--k", "64", "--quiet", "--json", str(out), *extra],
                env,
            )
        )
        reported.append(json.loads(out.read_text())["seconds"])
    return Runs(walls, reported)


def _sweep_runs(data, folder, repeats):
    """The sweep of issue 4's grid, without and with ``--out`` (one 0.4 GB file at a time)."""
    sweep = [_jaxknn(), "sweep", data, *SWEEP_GRID, "--quiet"]
    plain = [_timed_command(sweep) for _ in range(repeats)]
    with_out = []
    for _ in range(repeats):
        with_out.append(_timed_command([*sweep, "--out", str(folder / "sweep.h5")]))
        (folder / "sweep.h5").unlink()
    return Runs(plain), Runs(with_out)


def _interleaved_predicts(data, plan, model, repeats):
    """Warm ``predict --history``, ``predict --model`` and ``import jax``, interleaved so that
    load changes hit all three alike."""
    predict = [_jaxknn(), "predict", "--history", data, "--plan", str(plan), "--quiet"]
    by_model = [_jaxknn(), "predict", "--model", str(model), "--plan", str(plan), "--quiet"]
    _timed_command(predict), _timed_command(by_model)  # warm: caches filled once
    timings = {"predict": [], "model": [], "import": []}
    for _ in range(max(5, 2 * repeats)):
        timings["predict"].append(_timed_command(predict))
        timings["model"].append(_timed_command(by_model))
        timings["import"].append(_timed_command([sys.executable, "-c", "import jax"]))
    return timings


def _numpy_opponent(swarm, configs=5):
    """Seconds per test configuration of the NumPy opponent at k 64 on ``swarm``."""
    from bench.numpy_vectorised import Model
    from jaxknn.layout import neighbourhoods

    nbhd = neighbourhoods(swarm.centers, swarm.pitch_mm)
    opponent = Model(swarm.targets, swarm.converged, swarm.assigned, nbhd)
    mask = np.ones(swarm.n_configs, bool)
    mask[:51] = False
    times = []
    for j in range(configs):
        start = time.perf_counter()
        opponent.predict(swarm.targets[51 + j], mask, 64)
        times.append(time.perf_counter() - start)
    return times


def compile_bytecode() -> None:
    """Compile the bytecode of the jaxknn package the ``jaxknn`` command imports, as the
    README's ``pip install .`` does when it installs. An editable install has none, and where
    ``PYTHONDONTWRITEBYTECODE`` is set (as on the project's machines) every process would compile
    jaxknn's sources again (0.04-0.05 s of a warm ``predict``, measured in session 9)."""
    spec = importlib.util.find_spec("jaxknn")
    package = Path(next(iter(spec.submodule_search_locations)))
    compileall.compile_dir(package, quiet=1)


def whole_commands(dataset, folder, repeats):
    """Whole ``jaxknn`` commands as a user runs them on ``dataset`` (wall time of the process,
    from outside) beside the seconds they report, and the NumPy opponent, all in this one run;
    jaxknn's bytecode compiled first, as an installed package has it (:func:`compile_bytecode`)."""
    from jaxknn.io.dataset import read_swarm

    compile_bytecode()
    swarm = read_swarm(dataset, require_labels=True)
    plan, model = _command_inputs(swarm, folder)
    load_before = load_average()
    data = str(dataset)
    runs = {
        "evaluate": _evaluate_runs(data, folder, repeats),
        "evaluate_all": _evaluate_runs(data, folder, repeats, "--baselines", "all"),
        "evaluate_xla": _evaluate_runs(data, folder, 1, env={"JAXKNN_NATIVE": "off"}),
    }
    runs["sweep"], runs["sweep_out"] = _sweep_runs(data, folder, repeats)
    runs["tune"] = Runs([_timed_command([_jaxknn(), "tune", data, "--k", "51", "--quiet"])])
    return {
        "dataset": Path(dataset).name,
        "n_robots": swarm.n_robots,
        "n_configs": swarm.n_configs,
        "runs": runs,
        "predict": _interleaved_predicts(data, plan, model, repeats),
        "numpy": _numpy_opponent(swarm),
        "load": (load_before, load_average()),
    }
