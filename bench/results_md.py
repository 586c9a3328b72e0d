"""The one writer of bench/RESULTS.md: markdown from the numbers of :mod:`bench.measure`.

Commands are written as a user types them (``python bench/run.py ...``, ``jaxknn evaluate
DATA ...``) and the machine is described by its CPU model, cores and memory: no machine's paths.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

COMMANDS_SECTION = "## Whole commands at paper scale"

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

CONFIGS = 15 * 51  # test configurations of the paper's cross-validation


def fmt(x, unit="s", digits=3):
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.{digits}g} {unit}"


def _median(values):
    return float(np.median(values))


def _load(values):
    return " ".join(f"{x:.2f}" for x in values)


def fit_exponent(xs, ys):
    return float(np.polyfit(np.log(xs), np.log(ys), 1)[0])


# --- The full run ---------------------------------------------------------------------------------


def command_line(quick, devices):
    return "python bench/run.py" + (" --quick" if quick else "") + f" --devices {devices}"


def _header(run):
    m, limits = run["machine"], run["limits"]
    kernel = "the fused kernel (`jaxknn.kernels`)."
    search = kernel if m.native_kernel else "XLA (the kernel did not build)."
    kind = "quick: fewer iterations and repetitions" if run["quick"] else "full run"
    return [
        "# Benchmark results",
        "",
        f"Command: `{command_line(run['quick'], run['devices'])}` ({kind}), "
        f"{time.strftime('%Y-%m-%d %H:%M')}, took {run['seconds']:.0f} s.",
        "",
        "## Machine",
        "",
        f"- CPU: {m.cpu}, {m.cores} cores visible, {m.memory_gb:.0f} GB memory; Python "
        f"{m.python}, JAX {m.jax}, NumPy {m.numpy}.",
        f"- Load average before / after: {_load(run['load'][0])} / {_load(run['load'][1])} "
        "(other jobs may share this machine: medians of repeated runs are given).",
        f"- JAX host devices: {run['devices']} (test configurations split over them, as the "
        f"`jaxknn` command does). Search on the CPU: {search}",
        f"- Measured limits: NumPy copy of 64 MiB {limits.copy_gb_s:.1f} GB/s (read + write, one "
        f"thread); float32 2048^2 matmul {limits.matmul_gflop_s:.0f} GFLOP/s.",
        "- No GPU run was made (no accelerator in this session).",
        "",
    ]


def _cv_row(res, iterations):
    name = "XLA path, `JAXKNN_NATIVE=off`" if res["spec"]["xla_path"] else "fused kernel"
    k = res["spec"]["k"]
    if "error" in res:
        return f"| JAX cross_validate ({name}) | {k} | error | | | |"
    return (
        f"| JAX `cross_validate` (float32, {name}) | {k} | {fmt(res['median'] * 15 / iterations)}"
        f" | {fmt(res['median'] / (iterations * 51) * 1e3, 'ms')} | "
        f"{fmt(res['first'] - res['median'])} | {res['maxrss_mb']:.0f} MB |"
    )


def _paper_section(paper, quick):
    iterations, numpy_res, ref = paper["iterations"], paper["numpy"], paper["reference"]
    nan = float("nan")
    ref_n, check = paper["reference_n"], paper["check"]
    numpy_total = numpy_res.get("per_config", nan) * CONFIGS
    ref_per_config = ref.get("per_config", nan) * 10100 / ref_n
    lines = [
        "## Paper-scale workload (487 robots, 10100 configurations, 51 test configurations per "
        f"iteration, {iterations} iterations{'; scaled to 15 below' if quick else ''})",
        "",
        "| implementation | k_max | time for 15 x 51 | per test config | compile | peak RSS |",
        "| --- | --- | --- | --- | --- | --- |",
        *(_cv_row(res, iterations) for res in paper["cv"].values()),
        f"| vectorised NumPy (bench/numpy_vectorised.py, float32 distances) | 64 | "
        f"{fmt(numpy_total)} (extrapolated from {len(numpy_res.get('times', []))} test configs)"
        f" | {fmt(numpy_res.get('per_config', nan) * 1e3, 'ms')} | - | "
        f"{numpy_res.get('maxrss_mb', nan):.0f} MB |",
        f"| plain reference (jaxknn/reference.py) | 64 | {fmt(ref_per_config * CONFIGS)} "
        f"(extrapolated from 1 test config at N = {ref_n}, linearly in N) | "
        f"{fmt(ref_per_config)} | - | {ref.get('maxrss_mb', nan):.0f} MB |",
        "",
        "Check of the vectorised NumPy against the reference (n = 37, N = 300, k = 13, "
        f"5 test configs): decisions identical = {check.get('y_equal')}, max |Gamma diff| "
        f"= {check.get('max_gamma_diff', nan):.1e}.",
    ]
    jax64 = paper["cv"]["64"].get("median", nan) * 15 / iterations
    xla64 = paper["cv"]["64 xla"].get("median", nan) * 15 / iterations
    return lines + [
        "",
        f"Ratios (k_max = 64, one run): vectorised NumPy / JAX = {numpy_total / jax64:.1f}x, "
        f"reference / JAX = {ref_per_config * CONFIGS / jax64:.0f}x, XLA path / fused kernel "
        f"= {xla64 / jax64:.1f}x.",
        "",
    ]


def _throughput(paper, limits):
    per = paper["cv"]["64"].get("median", float("nan")) / (paper["iterations"] * 51)
    reads = 487 * 10100 * 8  # x, y float32 per test configuration
    ops = 487 * 10100 * 12  # ~5 for a distance, 6 neighbour adds, 1 mask
    return [
        f"At k_max = 64 one test configuration takes {per * 1e3:.1f} ms: "
        f"{reads / per / 1e9:.2f} GB/s of history reads "
        f"({reads / per / 1e9 / limits.copy_gb_s:.0%} of the measured copy bandwidth) and "
        f"{ops / per / 1e9:.2f} G simple ops/s ({ops / per / 1e9 / limits.matmul_gflop_s:.1%} "
        "of the matmul rate).",
        "",
    ]


def _scaling_table(title, name, rows):
    """A table of time per test configuration against one variable, and its log-log slope."""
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


def plot_scaling(curves, path):
    """The three scaling curves as one PNG at ``path``; the markdown line that shows it."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
        labels = ("N (configurations)", "n (robots)", "k_max")
        for ax, (xs, ys), label in zip(axes, curves, labels, strict=True):
            ax.loglog(xs, np.asarray(ys) * 1e3, "o-")
            ax.set_xlabel(label)
            ax.set_ylabel("ms per test configuration")
            ax.grid(True, which="both", alpha=0.3)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        return [f"![scaling]({Path(path).name})", ""]
    except Exception as error:  # noqa: BLE001
        return [f"(plot failed: {error})", ""]


def _scaling_section(scaling, plot_path):
    lines = [
        "## Scaling (search + predict via `jaxknn.experiments.knn.gamma`, chunks of 8, "
        f"{scaling['jobs']} test configurations, median of {scaling['reps']})",
        "",
    ]
    curves = []
    for title, name, key in (
        ("Time against N (n = 487, k = 13)", "N", "N"),
        ("Time against n (N = 10100, k = 13)", "n", "n"),
        ("Time against k_max (n = 487, N = 10100)", "k_max", "k"),
    ):
        table, curve = _scaling_table(title, name, scaling[key])
        lines += table
        curves.append(curve)
    lines += plot_scaling(curves, plot_path)
    big = dict(scaling["N"]).get(100000, {})
    return lines + [
        "## Memory at N = 100k, n = 487",
        "",
        "Peak RSS of the whole process (data generation included): "
        f"{big.get('maxrss_mb', float('nan')):.0f} MB (limit 8 GB). The fused kernel "
        "streams tiles of the training axis and writes nothing (n, N)-sized; the XLA path "
        "processes the training axis in chunks of 8M / n rows and merges the partial top-k "
        "exactly.",
        "",
    ]


def _latency_section(latency):
    return [
        "## Latency of the planner's question",
        "",
        "`jaxknn predict --history DIR/history.h5 --plan DIR/plan.h5 --quiet` (one plan "
        f"configuration, 487 robots, synthetic 487 x 10100 history written by this script, "
        f"{latency.history_mb:.0f} MB gzip): first on a machine (kernel build + XLA "
        f"compilation) {fmt(latency.first)}, cold (XLA compile cache empty) "
        f"{fmt(latency.cold)}, warm {fmt(latency.warm)} (median of 3). `import jax` "
        f"alone takes {fmt(latency.import_jax)} here, so the issue's aim (warm under 1 s) "
        "cannot be met by any JAX command on this machine.",
        "",
    ]


def _precision_section(precision):
    lines = ["## float32 against float64 (paper-scale workload, k_max = 64)", ""]
    if "error" in precision:
        return lines + [f"error: {precision['error'][-300:]}"]
    return lines + [
        f"- {precision['neighbourhood_searches']} neighbourhood searches "
        f"({precision['spec']['iterations']} iterations x 51 x 487): the top-64 set differs "
        f"in {precision['topk_sets_differ']}, the order within it in "
        f"{precision['topk_order_differ']}.",
        f"- {precision['decisions']} decisions (k = 64, alpha = beta = 1, q = 0.5): "
        f"{precision['decisions_differ']} differ.",
        "",
    ]


def _script_output(script):
    return (script.stdout or f"error: {script.stderr[-300:]}").splitlines() + [""]


def _scripts_sections(simulator, sweep):
    lines = ["## Simulator", "", f"`{simulator.command}`:", "", *_script_output(simulator)]
    lines += ["## Sweep against evaluate (issue 4's grid on the paper-scale dataset)", ""]
    if sweep is None:
        return lines + [
            "skipped: datasets/moons487_10100.h5 is not here "
            "(`python scripts/make_datasets.py` makes it).",
            "",
        ]
    return lines + _script_output(sweep)


def full_results(run, plot_path):
    """The whole RESULTS.md of a full (or ``--quick``) run, as lines; writes the scaling PNG."""
    return [
        *_header(run),
        *_paper_section(run["paper"], run["quick"]),
        *_throughput(run["paper"], run["limits"]),
        *_scaling_section(run["scaling"], plot_path),
        *_latency_section(run["latency"]),
        *_precision_section(run["precision"]),
        *NOTES.splitlines(),
        "",
        *_scripts_sections(run["simulator"], run["sweep"]),
    ]


def write_results(lines, path):
    Path(path).write_text("\n".join(lines) + "\n")


# --- Whole commands (``--commands``) --------------------------------------------------------------

COMMAND_LABELS = {
    "evaluate": "`jaxknn evaluate DATA --k 64` (default: `--baselines cheap`)",
    "evaluate_all": "`jaxknn evaluate DATA --k 64 --baselines all`",
    "evaluate_xla": "`JAXKNN_NATIVE=off jaxknn evaluate DATA --k 64` (the XLA path, one run)",
    "sweep": "`jaxknn sweep DATA` issue 4's grid (2 259 264 points)",
    "sweep_out": "the same sweep with `--out FILE.h5` (mean / std arrays)",
    "tune": "`jaxknn tune DATA --k 51`",
}


def _command_rows(runs):
    rows = [
        "| command | whole (s) | runs (s) | reported (s) | whole / reported |",
        "| --- | --- | --- | --- | --- |",
    ]
    for key, label in COMMAND_LABELS.items():
        walls, inside = runs[key]
        reported = "" if inside is None else f"{_median(inside):.2f}"
        ratio = "" if inside is None else f"{_median(walls) / _median(inside):.2f}"
        runs_text = ", ".join(f"{w:.2f}" for w in walls)
        rows.append(f"| {label} | {_median(walls):.2f} | {runs_text} | {reported} | {ratio} |")
    return rows


def _command_findings(measured):
    runs, timings = measured["runs"], measured["predict"]
    evaluate_wall = _median(runs["evaluate"].walls)
    diffs = {
        name: _median(np.subtract(timings[name], timings["import"]))
        for name in ("predict", "model")
    }
    numpy_per = _median(measured["numpy"])
    numpy_cv = numpy_per * CONFIGS
    return [
        f"- sweep / evaluate (whole commands): {_median(runs['sweep'].walls) / evaluate_wall:.2f};"
        f" with `--out`: {_median(runs['sweep_out'].walls) / evaluate_wall:.2f}.",
        "- the XLA path (what an accelerator runs), whole evaluate: "
        f"{_median(runs['evaluate_xla'].walls):.1f} s, its cross-validation "
        f"{_median(runs['evaluate_xla'].reported):.1f} s (the issue's starting point: 40.6 s "
        "for the same cross-validation, in the paper-scale table above, 2026-12-14).",
        "- `jaxknn predict --history DATA --plan PLAN --quiet` (one plan configuration, warm): "
        f"{_median(timings['predict']):.2f} s; `predict --model MODEL --plan PLAN --quiet`: "
        f'{_median(timings["model"]):.2f} s; `python -c "import jax"`: '
        f"{_median(timings['import']):.2f} s (medians of {len(timings['import'])} interleaved "
        f"runs). Median excess over `import jax`: {diffs['predict']:.2f} s (k-NN), "
        f"{diffs['model']:.2f} s (model).",
        "- NumPy opponent (bench/numpy_vectorised.py: float32, argpartition, blocks of 512 "
        f"rows), same run: {numpy_per:.3f} s per test configuration, {numpy_cv:.0f} s for "
        f"15 x 51 (extrapolated from {len(measured['numpy'])}); the whole default evaluate is "
        f"{numpy_cv / evaluate_wall:.1f}x faster, its cross-validation "
        f"{numpy_cv / _median(runs['evaluate'].reported):.1f}x.",
        "",
    ]


def commands_section(measured):
    """The lines of the whole-commands section from :func:`bench.measure.whole_commands`."""
    before, after = measured["load"]
    return [
        COMMANDS_SECTION,
        "",
        f"`python bench/run.py --commands` on `{measured['dataset']}` ({measured['n_robots']} "
        f"robots, {measured['n_configs']} configurations, 15 x 51, seed 0), "
        f"{time.strftime('%Y-%m-%d %H:%M')}; load average before / after {_load(before)} / "
        f"{_load(after)}. Whole = wall time of the process measured from outside "
        "(`time.perf_counter` around `subprocess.run`), medians of the runs listed; reported = "
        "the `seconds` of the command's JSON (the cross-validation alone). jaxknn's bytecode "
        "is compiled first, as the README's `pip install .` leaves it.",
        "",
        *_command_rows(measured["runs"]),
        "",
        *_command_findings(measured),
    ]


def write_section(lines, path, title: str = COMMANDS_SECTION):
    """Replace (or append) the section ``title`` of RESULTS.md (by default the whole-commands
    one; ``lines`` begin with that heading), leaving the others."""
    path = Path(path)
    text = path.read_text() if path.exists() else "# Benchmark results\n"
    if title in text:
        head, rest = text.split(title, 1)
        tail = rest[rest.find("\n## ") :] if "\n## " in rest else ""
        text = head + "\n".join(lines) + tail
    else:
        text = text.rstrip("\n") + "\n\n" + "\n".join(lines)
    path.write_text(text if text.endswith("\n") else text + "\n")
