"""Random swarms for tests: layouts of several kinds and histories with awkward labels."""

from __future__ import annotations

import numpy as np

from jaxknn.layout import MOONS, hex_lattice

PITCH = MOONS.pitch_mm


def layout(kind: str, n: int, rng: np.random.Generator) -> np.ndarray:
    """Centres of a lattice disc, a lattice with holes, a jittered lattice, or one with loners."""
    if kind == "lattice":
        return hex_lattice(n)
    if kind == "holes":
        full = hex_lattice(n + n // 4 + 1)
        keep = np.sort(rng.choice(len(full), size=n, replace=False))
        return full[keep]
    if kind == "jittered":
        return hex_lattice(n) + rng.normal(0.0, 0.15 * PITCH, size=(n, 2))
    if kind == "loners":
        centers = hex_lattice(n)
        centers[-2:] += np.array([[10 * PITCH, 0.0], [0.0, -12 * PITCH]])
        return centers
    raise ValueError(kind)


def history(
    centers: np.ndarray, n_configs: int, rng: np.random.Generator, duplicates: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(targets, converged, assigned): random targets near each centre, exact duplicate rows,
    one robot that always converges, one that never does, ~10 % unassigned entries."""
    n = len(centers)
    targets = centers[None] + rng.uniform(-20.0, 20.0, size=(n_configs, n, 2))
    converged = rng.random((n_configs, n)) < 0.7
    assigned = rng.random((n_configs, n)) > 0.1
    for _ in range(duplicates):
        source, dest = rng.integers(0, n_configs, size=2)
        targets[dest] = targets[source]
    converged[:, 0] = True
    if n > 1:
        converged[:, 1] = False
    return targets, converged, assigned
