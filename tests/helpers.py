"""Random swarms for tests: layouts of several kinds and histories with awkward labels."""

from __future__ import annotations

import h5py
import numpy as np

from jaxknn.layout import MOONS, hex_lattice

PITCH = MOONS.pitch_mm
N_ROBOTS, N_CONFIGS = 19, 80  # write_foreign's default size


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


def write_foreign(path, n_configs=N_CONFIGS, labelled=True, centers=None, seed=0):
    """A dataset as another tool writes it: float64 targets, int8 labels, extra attributes."""
    rng = np.random.default_rng(seed)
    centers = hex_lattice(N_ROBOTS) if centers is None else centers
    radius = np.sqrt(rng.uniform(81, 625, (n_configs, len(centers))))
    angle = rng.uniform(0, 2 * np.pi, (n_configs, len(centers)))
    targets = centers[None] + np.stack([radius * np.cos(angle), radius * np.sin(angle)], -1)
    assigned = rng.random((n_configs, len(centers))) > 0.05
    priority = rng.integers(1, 5, (n_configs, len(centers)))
    converged = (rng.random((n_configs, len(centers))) < 0.3 + 0.5 * (radius < 17)).astype(np.int8)
    with h5py.File(path, "w") as f:
        f.attrs["schema"] = "jaxknn.swarm/1"
        f.attrs["pitch_mm"] = 25.26
        f.attrs["alpha_arm_mm"] = 8.0
        f.attrs["beta_arm_mm"] = 17.0
        f.attrs["instrument"] = "a field nobody knows"
        f["layout/centers"] = centers
        f["targets"] = targets
        f["assigned"] = assigned
        f["priority"] = priority.astype(np.int16)
        f.create_group("meta/telemetry")["x"] = np.arange(3)
        if labelled:
            f.attrs["generator"] = "another tool 2.1"
            f["converged"] = converged
    return targets, converged.astype(bool), assigned, priority
