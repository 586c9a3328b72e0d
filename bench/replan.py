"""The re-planner against baselines on the same plans (issue 24).

    python bench/replan.py --swarm 116 --plans 100 [--seed 2026] [--out bench/replan_116.json]
    python bench/replan.py --curve --swarm 116 --plans 10 --out bench/replan_curve_116.json
    python bench/replan.py --figure PNG RESULT.json [RESULT.json ...]   (and their tables)

Plans: ``--plans`` random configurations of the hexagonal ``--swarm`` layout (targets uniform by
area over each reach annulus, right-armed, priority 1: ``jaxknn simulate``'s), from ``--seed``.
Every result is judged by the default simulator on the exact plan and, for the robust rate, on
4 copies with every target jittered by 10 um per axis (normal, a fixed seed per plan, the same
copies for every method). Methods, per plan:

* ``input``: the plan as given;
* ``replan``: ``jaxknn.replan.replan`` with its defaults (the local ranker, robust search);
* ``greedy``: the same search with ``ranker="none"`` and the same time budget (unranked);
* ``random``: jaeger-like: a random robot that misses, a random legal move around it (swap,
  flip, handoff or cycle), kept when the full simulation of the exact plan says more targets
  are reached; as many full simulations as ``replan`` used for that plan;
* ``model`` (with ``--model MODEL.h5``): the search with the learned model as its ranker;
* ``kaiju``: kaiju-like: swaps between a robot that misses and a first-ring neighbour, kept
  when the number of final-pose collisions (tip and mid-arm points of two robots at their
  targets closer than 4 mm) falls, until no swap lowers it; no simulation in the loop.

``--curve``: the rate against the time budget per configuration, for the local ranker and the
unranked search (fractions of the default budget). Seconds are wall seconds of each method's
own call (``time.perf_counter``), per plan.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from jaxknn.io.dataset import Swarm
from jaxknn.layout import MOONS, hex_lattice
from jaxknn.replan import ReplanOptions, replan
from jaxknn.replan.layout import plan_layout
from jaxknn.replan.moves import Reach, apply, candidates
from jaxknn.replan.options import SECONDS_PER_ROBOT
from jaxknn.replan.state import input_assignment, pool_of, reached, score
from jaxknn.simulator.datasets import random_configurations

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from bench.results_md import write_section  # noqa: E402

JITTER_MM, JUDGE_DRAWS, JUDGE_SEED = 0.01, 4, 987_654
MIN_DISTANCE_MM = 4.0
KINDS = ("swap", "flip", "handoff", "cycle")
CURVE_FRACTIONS = (0.125, 0.25, 0.5, 1.0, 2.0)


def make_plans(n: int, plans: int, seed: int) -> Swarm:
    centers = hex_lattice(n)
    l1, l2 = MOONS.alpha_arm_mm, MOONS.beta_arm_mm
    targets = random_configurations(seed, 0, plans, centers, l1, l2).astype(np.float64)
    return Swarm(targets, centers, MOONS.pitch_mm, l1, l2)


def judge(plan: Swarm, c: int, targets, parity, assigned) -> tuple[int, float]:
    """(targets reached on the exact plan, robust rate) of one configuration's arrays."""
    layout = plan_layout(plan.centers, plan.alpha_arm_mm, plan.beta_arm_mm, plan.pitch_mm, 0.0)
    rows = []
    for copies, jitter in ((1, 0.0), (1 + JUDGE_DRAWS, JITTER_MM)):
        pool = pool_of(targets, plan.priority[c], parity, assigned, copies, jitter,
                       JUDGE_SEED + c)  # fmt: skip
        pool = pool._replace(offsets=pool.offsets[-max(1, copies - 1) :])
        hits = reached(layout, pool, [input_assignment(pool)], np.arange(plan.n_robots))[0]
        rows.append(hits.sum(-1).mean())
    total = int(np.asarray(assigned).sum())
    return int(rows[0]), float(rows[1]) / total


def random_search(plan: Swarm, c: int, sims: int, rng: np.random.Generator):
    """jaeger-like: random moves around random missing robots, kept when the exact count rises."""
    layout = plan_layout(plan.centers, plan.alpha_arm_mm, plan.beta_arm_mm, plan.pitch_mm, 0.02)
    pool = pool_of(plan.targets[c], plan.priority[c], plan.parity[c], plan.assigned[c], 1, 0, 0)
    reach, everyone = Reach(layout, pool), np.arange(layout.n)
    current = input_assignment(pool)
    hits = reached(layout, pool, [current], everyone)[0]
    best = score(pool, current, hits, everyone).sum()
    for _ in range(sims):
        missing = np.flatnonzero((current.source >= 0) & ~hits[0])
        if not len(missing):
            break
        moves = candidates(reach, current, int(rng.choice(missing)), KINDS, deep=True)
        if not moves:
            continue
        trial = apply(current, [moves[int(rng.integers(len(moves)))]])
        trial_hits = reached(layout, pool, [trial], everyone)[0]
        total = score(pool, trial, trial_hits, everyone).sum()
        if total > best:
            current, hits, best = trial, trial_hits, total
    return current, pool


def _pose_points(layout, tips: np.ndarray, parity: np.ndarray, robots: np.ndarray) -> list:
    """Tip and mid-arm points of ``robots`` at the targets ``tips`` (``kinematics.inverse`` and
    ``arm_points`` in NumPy: the bench calls it many times on a few robots)."""
    l1, l2 = layout.l1, layout.l2
    d = tips - layout.centers[robots]
    cb = np.clip((l1 * l1 + l2 * l2 - (d * d).sum(-1)) / (2 * l1 * l2), -1.0, 1.0)
    b = np.where(parity >= 0, -1.0, 1.0) * np.arccos(cb)
    a = np.arctan2(d[:, 1], d[:, 0]) - np.arctan2(-l2 * np.sin(b), l1 - l2 * np.cos(b))
    second = np.stack([np.cos(a + b), np.sin(a + b)], -1)
    tip = layout.centers[robots] + l1 * np.stack([np.cos(a), np.sin(a)], -1) - l2 * second
    return [tip, tip + 0.5 * l2 * second]


def _collisions(layout, pool, assignment, robots: np.ndarray) -> int:
    """Pairs of ``robots`` and a first-ring neighbour, both holding targets, whose poses at
    their targets bring a tip or mid-arm point closer than 4 mm."""
    i = np.repeat(robots, [len(layout.near[r]) for r in robots])
    j = np.concatenate([layout.near[r] for r in robots])
    src = assignment.source
    both = (src[i] >= 0) & (src[j] >= 0)
    i, j = i[both], j[both]
    points = [_pose_points(layout, pool.targets[src[k]], assignment.parity[k], k) for k in (i, j)]
    d = np.stack([np.linalg.norm(p - q, axis=-1) for p in points[0] for q in points[1]])
    return int((d.min(0) < MIN_DISTANCE_MM).sum()) if d.size else 0


def kaiju_search(plan: Swarm, c: int):
    """kaiju-like: swaps kept when final-pose collisions fall (no path simulation)."""
    layout = plan_layout(plan.centers, plan.alpha_arm_mm, plan.beta_arm_mm, plan.pitch_mm, 0.02)
    pool = pool_of(plan.targets[c], plan.priority[c], plan.parity[c], plan.assigned[c], 1, 0, 0)
    reach, current = Reach(layout, pool), input_assignment(pool)
    improved = True
    while improved:
        improved = False
        for i in range(layout.n):
            if current.source[i] < 0:
                continue
            for move in candidates(reach, current, i, ("swap",), deep=False):
                robots = np.array(move.robots)
                trial = apply(current, [move])
                if _collisions(layout, pool, trial, robots) < _collisions(
                    layout, pool, current, robots
                ):
                    current, improved = trial, True
                    break
    return current, pool


def _arrays(pool, assignment):
    held = assignment.source >= 0
    targets = pool.targets[np.where(held, assignment.source, 0)]
    return targets, assignment.parity, held


def run(n: int, plans: int, seed: int, model_path: Path | None = None) -> dict:
    plan = make_plans(n, plans, seed)
    rows = {m: [] for m in ("input", "replan", "greedy", "random", "kaiju")}
    searches = [("replan", ReplanOptions(), None), ("greedy", ReplanOptions(ranker="none"), None)]
    if model_path is not None:
        from jaxknn.learned.model_file import read_model

        rows["model"] = []
        searches.append(("model", ReplanOptions(), read_model(model_path).trained))
    rng = np.random.default_rng(seed)
    for c in range(plans):
        one = plan.rows(slice(c, c + 1))
        rows["input"].append((*judge(plan, c, plan.targets[c], plan.parity[c],
                                     plan.assigned[c]), 0.0, 0))  # fmt: skip
        for name, options, model in searches:
            started = time.perf_counter()
            result = replan(one, options, model=model)
            seconds = time.perf_counter() - started
            new = result.plan
            sims = result.outcomes[0].simulations
            rows[name].append((*judge(plan, c, new.targets[0], new.parity[0], new.assigned[0]),
                               seconds, sims))  # fmt: skip
        sims = rows["replan"][-1][3]
        for name in ("random", "kaiju"):
            started = time.perf_counter()
            found, pool = (
                random_search(plan, c, sims, rng) if name == "random" else kaiju_search(plan, c)
            )
            seconds = time.perf_counter() - started
            used = sims if name == "random" else 0
            rows[name].append((*judge(plan, c, *_arrays(pool, found)), seconds, used))
        print(c, {k: v[-1][:2] for k, v in rows.items()}, flush=True)
    return _summary(rows, n, plans, seed)


def _summary(rows: dict, n: int, plans: int, seed: int) -> dict:
    methods = {}
    inputs = np.array([r[0] for r in rows["input"]])
    for name, values in rows.items():
        reached_, robust, seconds, sims = (np.array(x, float) for x in zip(*values, strict=True))
        methods[name] = {"rate": float(reached_.sum() / (n * plans)),
                         "robust_rate": float(robust.mean()),
                         "seconds_per_plan": float(np.median(seconds)),
                         "simulations_per_plan": float(sims.mean()),
                         "worse_plans": int((reached_ < inputs).sum())}  # fmt: skip
    return {"swarm": n, "plans": plans, "seed": seed, "methods": methods, "machine": _machine(),
            "command": "python bench/replan.py " + " ".join(sys.argv[1:])}  # fmt: skip


def curve(n: int, plans: int, seed: int) -> dict:
    plan = make_plans(n, plans, seed)
    default = SECONDS_PER_ROBOT * n
    out = {"swarm": n, "plans": plans, "seed": seed, "default_budget_s": default, "points": []}
    for ranker in ("local", "none"):
        for fraction in CURVE_FRACTIONS:
            options = ReplanOptions(budget_s=fraction * default, ranker=ranker)
            reached_, robust = [], []
            for c in range(plans):
                new = replan(plan.rows(slice(c, c + 1)), options).plan
                got = judge(plan, c, new.targets[0], new.parity[0], new.assigned[0])
                reached_.append(got[0])
                robust.append(got[1])
            point = {"ranker": ranker, "budget_s": fraction * default,
                     "rate": float(np.sum(reached_) / (n * plans)),
                     "robust_rate": float(np.mean(robust))}  # fmt: skip
            print(point, flush=True)
            out["points"].append(point)
    out["machine"], out["command"] = _machine(), "python bench/replan.py " + " ".join(sys.argv[1:])
    return out


def _machine() -> dict:
    model = platform.machine()
    with open("/proc/cpuinfo") as info:  # Linux: the CPU's model name
        model = next((line.split(":", 1)[1].strip() for line in info
                      if line.startswith("model name")), model)  # fmt: skip
    return {"cpu": model, "cores": os.cpu_count(), "python": platform.python_version()}


def figure(png: Path, results: list[dict]) -> None:
    """The methods' rates (one panel per swarm) and the rate against the budget (one panel per
    curve), side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tables, curves = [r for r in results if "methods" in r], [r for r in results if "points" in r]
    columns = max(len(tables), len(curves), 1)
    rows = int(bool(tables)) + int(bool(curves))
    fig, axes = plt.subplots(rows, columns, figsize=(5 * columns, 4.2 * rows), squeeze=False)
    for ax in axes.flat:
        ax.set_visible(False)
    for ax, result in zip(axes[0], tables, strict=False):
        ax.set_visible(True)
        names = list(result["methods"])
        x = np.arange(len(names))
        for shift, key, label in ((-0.2, "rate", "exact targets"),
                                  (0.2, "robust_rate", "10 um jitter, 4 copies")):  # fmt: skip
            ax.bar(x + shift, [100 * result["methods"][m][key] for m in names], 0.4, label=label)
        ax.set_xticks(x, names)
        ax.set_ylim(60, 100)
        ax.set_ylabel("targets reached (%)")
        ax.set_title(f"{result['swarm']} robots, {result['plans']} plans")
        ax.legend(fontsize=8, loc="lower right")
    for ax, result in zip(axes[-1], curves, strict=False):
        ax.set_visible(True)
        for ranker, style in (("local", "-o"), ("none", "--s")):
            pts = [p for p in result["points"] if p["ranker"] == ranker]
            x = [p["budget_s"] for p in pts]
            ax.plot(x, [100 * p["rate"] for p in pts], style, label=f"{ranker} ranker, exact")
            ax.plot(x, [100 * p["robust_rate"] for p in pts], style, alpha=0.5,
                    label=f"{ranker} ranker, 10 um jitter")  # fmt: skip
        ax.axvline(result["default_budget_s"], color="grey", lw=0.8, ls=":")
        ax.set_xscale("log")
        ax.set_xlabel("budget per plan (s)")
        ax.set_ylabel("targets reached (%)")
        ax.set_title(f"{result['swarm']} robots, {result['plans']} plans: rate against budget")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=110)


def curve_table(results: list[dict]) -> str:
    lines = []
    for r in (r for r in results if "points" in r):
        lines += [f"**Rate against budget, {r['swarm']} robots, {r['plans']} plans** "
                  f"(`{r['command']}`)", "",
                  "| ranker | budget per plan (s) | targets reached | robust rate |",
                  "| --- | --- | --- | --- |"]  # fmt: skip
        lines += [f"| {p['ranker']} | {p['budget_s']:.2f} | {100 * p['rate']:.2f} % | "
                  f"{100 * p['robust_rate']:.2f} % |" for p in r["points"]]  # fmt: skip
        lines.append("")
    return "\n".join(lines)


def table(results: list[dict]) -> str:
    lines = []
    for r in (r for r in results if "methods" in r):
        lines += [f"**{r['swarm']} robots, {r['plans']} plans** (`{r['command']}`)", "",
                  "| method | targets reached | robust rate (10 µm, 4 copies) | s per plan "
                  "(median) | full simulations per plan | plans worse than input |",
                  "| --- | --- | --- | --- | --- | --- |"]  # fmt: skip
        for name, m in r["methods"].items():
            lines.append(f"| {name} | {100 * m['rate']:.2f} % | {100 * m['robust_rate']:.2f} % | "
                         f"{m['seconds_per_plan']:.2f} | {m['simulations_per_plan']:.0f} | "
                         f"{m['worse_plans']} |")  # fmt: skip
        lines.append("")
    return "\n".join(lines)


SECTION = "## Re-planning"


def _section(results: list[dict], text: str, png: Path) -> list[str]:
    machine = results[0]["machine"]
    return [SECTION, "",
            f"`python bench/replan.py` (its docstring says what each method is). Machine: "
            f"{machine['cpu']}, {machine['cores']} cores, Python {machine['python']}; no GPU. "
            "Every rate is the default simulator's verdict on the method's output; the robust "
            "rate is the mean over 4 copies with every target jittered by 10 µm per axis; "
            "seconds are each method's own wall time per plan (median), without the process's "
            "start.", "", text, f"![re-planning]({png})", ""]  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--swarm", type=int, default=116)
    parser.add_argument("--plans", type=int, default=100)
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--curve", action="store_true")
    parser.add_argument("--model", type=Path, help="also rank by this model file (`model`)")
    parser.add_argument("--out", type=Path)
    parser.add_argument("--figure", type=Path)
    parser.add_argument("--results-md", type=Path, help="write the section into this file")
    parser.add_argument("results", nargs="*", type=Path)
    args = parser.parse_args()
    if args.figure is not None:
        results = [json.loads(p.read_text()) for p in args.results]
        figure(args.figure, results)
        text = table(results) + "\n" + curve_table(results)
        if args.results_md is not None:
            link = Path(os.path.relpath(args.figure, args.results_md.parent))
            write_section(_section(results, text, link), args.results_md, SECTION)
        print(text)
        return
    if args.curve:
        found = curve(args.swarm, args.plans, args.seed)
    else:
        found = run(args.swarm, args.plans, args.seed, args.model)
    text = json.dumps(found, indent=1)
    if args.out is not None:
        args.out.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
