"""The ceiling of convergence prediction: how predictable are labels when the plan is known to ε?

    python bench/ceiling.py [--swarm 116|487] [--plans M] [--runs R] [--eps 1,10,100]
                            [--seed S] [--noise gaussian|disc] [--batch B] [--out FILE]

Each of ``M`` random plans (the simulator's own ``random_configurations(seed, 0, M)``: targets
uniform by area over each robot's reach annulus, parity +1, priority 1, every robot assigned)
is simulated ``R`` times, every run with every target moved by an independent displacement
``d`` of scale ε and put back into the reach annulus if it left it:

* ``gaussian`` (default): ``d ~ N(0, ε² I₂)``, i.e. ε is the standard deviation per axis
  (``|d|`` is Rayleigh, mean ``1.25 ε``, RMS ``√2 ε``);
* ``disc``: ``d`` uniform in the disc of radius ε (``|d| <= ε``, RMS ``ε / √2``).

Re-projection is radial about the robot's centre ``c``: with ``u = t + d - c``,
``t' = c + u · clip(|u|, r₀, r₁) / |u|``, ``(r₀, r₁) = (|l₂ - l₁|, l₁ + l₂)``.

Precision.  The runs use the simulator's default, the sequential order in float64 (the
native engine on a CPU, generator 0.3.0); the plans' targets are float32 (as a dataset stores
them), the displacements are added in float64 and the perturbed targets stay float64.  The
simulator is called on fixed-shape batches of ``--batch`` configurations (the last one
padded), as ``simulate_to_file`` does, so the labels do not depend on how runs are grouped.

For one ε, with labels ``L[m, r, i]`` (1 = converged, the positive class), the assignment mask
``A[m, i]`` (only assigned robots count) and ``k[m, i] = Σ_r L[m, r, i]``:

* flip share (mean over the ``C(R, 2)`` pairs of runs, pooled over plans and robots)
  ``φ = Σ_{m,i} A k (R - k) / (C(R, 2) Σ_{m,i} A)``;
* majority-vote oracle, leave one run out: run ``r`` is the truth, the others vote,
  ``v = k - L_r``, prediction ``[2 v >= R - 1]`` (ties -> converged; use an even ``R`` for an
  odd number of voters and no ties).  TP, FN, TN, FP are pooled over plans, truth runs and
  assigned robots; ``BA = (TP / (TP + FN) + TN / (TN + FP)) / 2``;
* expected-rate error: ``mean_{m,r} |Σ_i A v / (R - 1) - Σ_i A L_r| / Σ_i A``, the oracle's
  mean vote fraction against the true rate of the truth run.

95 % intervals come from a bootstrap over plans (1000 resamples, seeded).  The random draws
are deterministic from ``--seed``; perturbation ``(m, r)`` uses
``fold_in(fold_in(k, m), r)`` with ``k`` a key split off ``PRNGKey(seed)``, and the same draws
are scaled for every ε (common random numbers).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import sys
import time
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxknn.kinematics import reach_annulus
from jaxknn.layout import MOONS, Geometry, hex_lattice
from jaxknn.simulator import controller as sim

BOOTSTRAP = 1000


def displacements(key: Array, n: int, noise: str = "gaussian") -> Array:
    """Unit-scale displacements ``(n, 2)``: ``N(0, I₂)`` or uniform in the unit disc.

    Disc: radius ``√u`` with ``u ~ U(0, 1)`` (uniform by area), angle ``~ U(-π, π)``.
    """
    if noise == "gaussian":
        return jax.random.normal(key, (n, 2))
    if noise == "disc":
        ku, kt = jax.random.split(key)
        rad = jnp.sqrt(jax.random.uniform(ku, (n,)))
        ang = jax.random.uniform(kt, (n,), minval=-jnp.pi, maxval=jnp.pi)
        return rad[:, None] * jnp.stack([jnp.cos(ang), jnp.sin(ang)], axis=-1)
    raise ValueError(f"noise must be 'gaussian' or 'disc', got {noise!r}")


def project_to_annulus(centers: np.ndarray, tips: np.ndarray, r0: float, r1: float) -> np.ndarray:
    """Radial projection of ``tips (..., n, 2)`` into ``r0 <= |tip - c| <= r1`` (float64)."""
    u = tips - centers
    r = np.linalg.norm(u, axis=-1, keepdims=True)
    return centers + u * (np.clip(r, r0, r1) / np.maximum(r, 1e-300))


def perturbed_targets(
    centers: np.ndarray,
    geometry: Geometry,
    plans_targets: np.ndarray,
    eps_mm: float,
    runs: int,
    key: Array,
    noise: str = "gaussian",
) -> np.ndarray:
    """Targets ``(M, R, n, 2)`` float64: plan ``m``, run ``r`` moved by ``eps_mm · d[m, r]``.

    ``d[m, r]`` is drawn from ``fold_in(fold_in(key, m), r)``, so a plan's draws do not depend
    on ``M`` or on ``eps_mm``; the result is projected back into each reach annulus.
    """
    c = np.asarray(centers, np.float64)
    t = np.asarray(plans_targets, np.float64)
    n = c.shape[0]

    def draw(m: Array, r: Array) -> Array:
        return displacements(jax.random.fold_in(jax.random.fold_in(key, m), r), n, noise)

    ms, rs = jnp.arange(t.shape[0], dtype=jnp.uint32), jnp.arange(runs, dtype=jnp.uint32)
    d = np.asarray(jax.vmap(lambda m: jax.vmap(lambda r: draw(m, r))(rs))(ms), np.float64)
    r0, r1 = reach_annulus(geometry.alpha_arm_mm, geometry.beta_arm_mm)
    return project_to_annulus(c, t[:, None] + eps_mm * d, r0, r1)


def simulate_labels(
    centers: np.ndarray,
    geometry: Geometry,
    targets: np.ndarray,
    assigned: np.ndarray | None = None,
    batch: int = 32,
) -> np.ndarray:
    """Converged labels ``(N, n)`` of ``targets (N, n, 2)``, in fixed-shape batches of ``batch``.

    The simulator's default (sequential order, float64); the last batch is padded with its
    first row.
    """
    tg = np.asarray(targets, np.float64)
    N, n, _ = tg.shape
    asg = np.ones((N, n), bool) if assigned is None else np.asarray(assigned, bool)
    out = []
    for s0 in range(0, N, batch):
        s1 = min(N, s0 + batch)
        idx = np.r_[s0:s1, np.full(batch - (s1 - s0), s0)]
        res = sim.simulate_batch(
            tg[idx], centers, geometry.alpha_arm_mm, geometry.beta_arm_mm, assigned=asg[idx]
        )
        out.append(np.asarray(res.converged)[: s1 - s0])
    return np.concatenate(out)


def plan_counts(labels: np.ndarray, assigned: np.ndarray) -> dict[str, np.ndarray]:
    """Per-plan sums of the ceiling statistics, from ``labels (M, R, n)`` and ``assigned (M, n)``.

    Returns arrays of length ``M``: ``flips`` (Σ_i A k (R - k), disagreeing pairs), ``labels``
    (Σ_i A, assigned robots), the oracle's ``tp, fn, tn, fp`` summed over truth runs, and
    ``rate_err`` (mean over truth runs of |mean vote fraction - true rate|).
    """
    L = labels.astype(np.int64)
    A = assigned.astype(np.int64)[:, None, :]  # (M, 1, n)
    R = L.shape[1]
    k = L.sum(axis=1, keepdims=True)  # (M, 1, n)
    votes = k - L  # (M, R, n): converged votes among the other R - 1 runs
    pred = (2 * votes >= R - 1).astype(np.int64)  # ties -> converged
    n_asg = A.sum(axis=(1, 2))
    expected = (A * votes).sum(axis=2) / (R - 1) / n_asg[:, None]  # (M, R)
    true_rate = (A * L).sum(axis=2) / n_asg[:, None]
    return {
        "flips": (A * k * (R - k)).sum(axis=(1, 2)),
        "labels": n_asg,
        "tp": (A * L * pred).sum(axis=(1, 2)),
        "fn": (A * L * (1 - pred)).sum(axis=(1, 2)),
        "tn": (A * (1 - L) * (1 - pred)).sum(axis=(1, 2)),
        "fp": (A * (1 - L) * pred).sum(axis=(1, 2)),
        "rate_err": np.abs(expected - true_rate).mean(axis=1),
        "rate": true_rate.mean(axis=1),
    }


def summarise(c: dict[str, np.ndarray], runs: int) -> dict[str, float]:
    """Pooled ceiling statistics of (a subset of) the per-plan sums of ``plan_counts``."""
    tp, fn, tn, fp = (float(c[k].sum()) for k in ("tp", "fn", "tn", "fp"))
    tpr = tp / (tp + fn) if tp + fn else math.nan
    tnr = tn / (tn + fp) if tn + fp else math.nan
    pairs = runs * (runs - 1) / 2
    return {
        "flip_share": float(c["flips"].sum() / (pairs * c["labels"].sum())),
        "oracle_ba": (tpr + tnr) / 2,
        "oracle_tpr": tpr,
        "oracle_tnr": tnr,
        "oracle_rate_error": float(c["rate_err"].mean()),
        "converged_rate": float(c["rate"].mean()),
    }


def bootstrap_ci(
    c: dict[str, np.ndarray], runs: int, seed: int, n_boot: int = BOOTSTRAP
) -> dict[str, list[float]]:
    """95 % percentile intervals of ``summarise`` under resampling plans with replacement."""
    rng = np.random.default_rng(seed)
    M = len(c["labels"])
    draws = [
        summarise({k: v[rng.integers(0, M, M)] for k, v in c.items()}, runs) for _ in range(n_boot)
    ]
    return {
        k: [float(np.nanpercentile([d[k] for d in draws], q)) for q in (2.5, 97.5)]
        for k in ("flip_share", "oracle_ba", "oracle_rate_error")
    }


def ceiling(
    centers: np.ndarray,
    geometry: Geometry,
    plans_targets: np.ndarray,
    eps_mm: float,
    runs: int,
    key: Array,
    *,
    assigned: np.ndarray | None = None,
    noise: str = "gaussian",
    batch: int = 32,
) -> dict:
    """Flip share and majority-vote oracle of ``plans_targets (M, n, 2)`` at noise ``eps_mm``.

    Every plan is simulated ``runs`` times with perturbed targets (``perturbed_targets``);
    ``assigned (M, n)`` defaults to all robots.  Returns ``summarise``'s numbers, their
    bootstrap intervals (``ci95``), ``eps_mm``, ``runs``, ``plans`` and ``seconds``.
    """
    if runs < 2:
        raise ValueError(f"need at least 2 runs per plan, got {runs}")
    start = time.perf_counter()
    M, n, _ = np.shape(plans_targets)
    asg = np.ones((M, n), bool) if assigned is None else np.asarray(assigned, bool)
    tg = perturbed_targets(centers, geometry, plans_targets, eps_mm, runs, key, noise)
    flat = simulate_labels(
        centers, geometry, tg.reshape(M * runs, n, 2), np.repeat(asg, runs, axis=0), batch
    )
    counts = plan_counts(flat.reshape(M, runs, n), asg)
    seed = int(jax.random.randint(jax.random.split(key)[1], (), 0, 2**31 - 1))
    return {
        "eps_mm": float(eps_mm),
        "runs": int(runs),
        "plans": int(M),
        **summarise(counts, runs),
        "ci95": bootstrap_ci(counts, runs, seed),
        "seconds": time.perf_counter() - start,
    }


def markdown(rows: Sequence[dict], n: int) -> str:
    """A small markdown table of ``ceiling`` results."""
    lines = [
        f"| ε (µm), {n} robots | flip share | oracle BA (95 % CI) | TPR | TNR | rate error | "
        "converged | time |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        lo, hi = r["ci95"]["oracle_ba"]
        lines.append(
            f"| {1e3 * r['eps_mm']:g} | {100 * r['flip_share']:.2f} % | "
            f"{r['oracle_ba']:.3f} ({lo:.3f}–{hi:.3f}) | {r['oracle_tpr']:.3f} | "
            f"{r['oracle_tnr']:.3f} | {100 * r['oracle_rate_error']:.2f} pt | "
            f"{100 * r['converged_rate']:.1f} % | {r['seconds']:.0f} s |"
        )
    return "\n".join(lines)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--swarm", type=int, default=116, help="robots of the MOONS lattice disc")
    p.add_argument("--plans", type=int, default=100, help="random plans M")
    p.add_argument("--runs", type=int, default=9, help="perturbed runs R per plan")
    p.add_argument("--eps", default="1,10,100", help="noise scales, µm, comma-separated")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--noise", choices=("gaussian", "disc"), default="gaussian")
    p.add_argument("--batch", type=int, default=32, help="configurations per simulator call")
    p.add_argument("--out", default="bench/ceiling.json")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> None:
    args = parse_args(argv)
    start = time.perf_counter()
    geometry = MOONS
    centers = hex_lattice(args.swarm, geometry.pitch_mm)
    plans = sim.random_configurations(
        args.seed, 0, args.plans, centers, geometry.alpha_arm_mm, geometry.beta_arm_mm
    )
    key = jax.random.split(jax.random.PRNGKey(args.seed))[1]
    rows = []
    for eps_um in (float(e) for e in args.eps.split(",")):
        rows.append(
            ceiling(
                centers,
                geometry,
                plans,
                1e-3 * eps_um,
                args.runs,
                key,
                noise=args.noise,
                batch=args.batch,
            )
        )
        print(f"ε = {eps_um:g} µm done ({rows[-1]['seconds']:.0f} s)", file=sys.stderr)
    table = markdown(rows, args.swarm)
    print(table)
    result = {
        "command": " ".join(["python", *sys.argv]) if argv is None else " ".join(argv),
        "swarm": args.swarm,
        "geometry": dataclasses.asdict(geometry),
        "plans": args.plans,
        "runs": args.runs,
        "seed": args.seed,
        "noise": args.noise,
        "ties": "converged" if (args.runs - 1) % 2 == 0 else "none (odd number of voters)",
        "precision": "float64 simulation (the default engine), float64 perturbation",
        "batch": args.batch,
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpu_count": os.cpu_count(),
        },
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "results": rows,
        "table": table,
        "seconds": time.perf_counter() - start,
    }
    with open(args.out, "w") as f:
        json.dump(result, f, indent=2)
        f.write("\n")


if __name__ == "__main__":
    main()
