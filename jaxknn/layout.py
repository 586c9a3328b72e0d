"""Where the robots are: hexagonal layouts, geometry presets and neighbourhoods.

A layout is a set of robot centres (mm, focal-plane frame) with a geometry (pitch and arm
lengths). Neighbourhoods follow algorithm.md §1: nu(p) = p plus every robot whose centre is
closer than ``radius_factor * pitch`` to p's centre. They are stored as padded index arrays of
shape ``(n, 1 + max neighbours)`` (7 on a lattice) with slot 0 the robot itself, a mask for the
padding, and the reverse slots that make localisation a gather (no scatter).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

DEFAULT_RADIUS_FACTOR = 1.5
TOTAL_NEIGHBOUR_COUNT = 6


@dataclass(frozen=True)
class Geometry:
    """Positioner geometry: lattice pitch and the two arm lengths, all in mm."""

    name: str
    pitch_mm: float
    alpha_arm_mm: float
    beta_arm_mm: float


MOONS = Geometry("moons", pitch_mm=25.26, alpha_arm_mm=8.0, beta_arm_mm=17.0)
SDSS = Geometry("sdss", pitch_mm=22.4, alpha_arm_mm=7.4, beta_arm_mm=15.0)
GEOMETRIES = {g.name: g for g in (MOONS, SDSS)}


def hex_lattice(n: int, pitch_mm: float = MOONS.pitch_mm) -> np.ndarray:
    """The ``n`` points of a hexagonal lattice of pitch ``pitch_mm`` nearest its centre.

    Points are ordered by exact squared lattice distance from the centre (integer arithmetic in
    axial coordinates, ``q^2 + q r + r^2`` pitches squared), ties broken by polar angle measured
    counter-clockwise from +x in [0, 2 pi). Robot 0 is the centre, so ``hex_lattice(116)`` and
    ``hex_lattice(487)`` are fixed swarms. Returns ``(n, 2)`` float64 centres in mm.
    """
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"a layout needs a positive integer number of robots, got {n!r}")
    radius = int(np.ceil(np.sqrt(n))) + 2
    q, r = np.meshgrid(np.arange(-radius, radius + 1), np.arange(-radius, radius + 1))
    q, r = q.ravel(), r.ravel()
    norm = q * q + q * r + r * r
    x = (q + 0.5 * r) * pitch_mm
    y = (np.sqrt(3.0) / 2.0) * r * pitch_mm
    angle = np.mod(np.arctan2(y, x), 2.0 * np.pi)
    angle[norm == 0] = 0.0
    order = np.lexsort((angle, norm))[:n]
    return np.stack([x[order], y[order]], axis=1)


def read_centers_csv(path: str | Path) -> np.ndarray:
    """Robot centres from a CSV with header ``x_mm,y_mm`` and one centre per line."""
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8-sig") as handle:
            rows = list(csv.reader(handle))
    except OSError as error:
        raise ValueError(f"{path}: cannot read layout file ({error.strerror})") from None
    if not rows or [cell.strip() for cell in rows[0]] != ["x_mm", "y_mm"]:
        raise ValueError(f"{path}: a layout CSV must start with the header line 'x_mm,y_mm'")
    centers = []
    for line_number, row in enumerate(rows[1:], start=2):
        if not row or all(not cell.strip() for cell in row):
            continue
        if len(row) != 2:
            raise ValueError(f"{path}: line {line_number}: expected 2 values, got {len(row)}")
        try:
            point = (float(row[0]), float(row[1]))
        except ValueError:
            raise ValueError(f"{path}: line {line_number}: not a number: {row!r}") from None
        if not np.all(np.isfinite(point)):
            raise ValueError(f"{path}: line {line_number}: non-finite centre {row!r}")
        centers.append(point)
    if not centers:
        raise ValueError(f"{path}: the layout has no robots")
    centers = np.asarray(centers, dtype=np.float64)
    duplicate = duplicate_center(centers)
    if duplicate is not None:
        raise ValueError(f"{path}: two robots share the centre {duplicate}")
    return centers


def duplicate_center(centers: np.ndarray) -> tuple[float, float] | None:
    """A centre shared by two robots, or None (such a layout is refused everywhere)."""
    _, first, counts = np.unique(centers, axis=0, return_index=True, return_counts=True)
    if np.any(counts > 1):
        return tuple(centers[first[np.argmax(counts > 1)]].tolist())
    return None


class Neighbourhoods(NamedTuple):
    """Padded neighbourhood index arrays of a layout (algorithm.md §1).

    index[p, m]: the m-th member of nu(p); slot 0 is p itself, padding repeats p.
    mask[p, m]: whether slot m is a real member.
    reverse_slot[j, m]: the slot of j inside nu(index[j, m]) (adjacency is symmetric, so the
        neighbourhoods containing j are exactly those of j's own members).
    eta[j]: number of neighbourhoods containing j, = |nu(j)|.
    neighbour_count[j]: |nu(j)| - 1.
    total[j]: j has 6 or more neighbours (a *total* neighbourhood), else partial.
    """

    index: np.ndarray
    mask: np.ndarray
    reverse_slot: np.ndarray
    eta: np.ndarray
    neighbour_count: np.ndarray
    total: np.ndarray


def close_pairs(
    centers: np.ndarray, radius_mm: float, *, margin: float = 1e-9, block: int = 1 << 20
) -> tuple[np.ndarray, np.ndarray]:
    """Every (i, j), i != j, whose centres are strictly closer than ``radius_mm``, sorted by i
    then j.

    "Closer" compares squared distances with ``radius_mm^2 (1 - margin)``. The default relative
    margin of 1e-9 makes a lattice distance equal to the radius (a factor of 1, sqrt(3) or 2)
    not adjacent despite rounding (the neighbourhoods of algorithm.md); the simulator's
    interaction lists use ``margin=0`` (its radius, ``2 (l1 + l2) + 7.5`` mm, is no lattice
    distance). Computed in blocks of rows of about ``block`` distances (at least one row), so
    memory stays ``O(max(block, n))`` for large swarms.
    """
    centers = np.asarray(centers, dtype=np.float64)
    n = len(centers)
    rows = max(1, block // max(n, 1))
    limit = (radius_mm * radius_mm) * (1.0 - margin)
    x, y = centers[:, 0], centers[:, 1]
    robots, others = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]
    for start in range(0, n, rows):
        dx, dy = x[start : start + rows, None] - x, y[start : start + rows, None] - y
        i, j = np.nonzero(dx * dx + dy * dy < limit)
        apart = i + start != j
        robots.append(i[apart] + start)
        others.append(j[apart])
    return np.concatenate(robots), np.concatenate(others)


def adjacency_lists(
    centers: np.ndarray, radius_mm: float, *, margin: float = 1e-9
) -> list[np.ndarray]:
    """For each robot, the other robots whose centres are strictly closer than ``radius_mm``
    (ascending; :func:`close_pairs`, whose ``margin`` this takes)."""
    if len(centers) == 0:
        return []
    robot, other = close_pairs(centers, radius_mm, margin=margin)
    return np.split(other, np.searchsorted(robot, np.arange(1, len(centers))))


def padded_lists(lists: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Lists of robot indices as padded arrays: ``index (n, K)`` int32, row p holding list p
    in its order then p itself as padding, and ``mask (n, K)`` bool, true on the list's slots;
    ``K = max(1, longest list)``."""
    n = len(lists)
    lengths = np.fromiter(map(len, lists), np.int64, n)
    mask = np.arange(max(1, lengths.max(initial=0))) < lengths[:, None]
    index = np.repeat(np.arange(n, dtype=np.int32)[:, None], mask.shape[1], axis=1)
    index[mask] = np.concatenate([np.zeros(0, np.int64), *lists])  # row by row, in order
    return index, mask


def _radius(pitch_mm: float, radius_factor: float) -> float:
    """The neighbourhood radius ``radius_factor * pitch_mm``; a bad factor is a ValueError."""
    if not (np.isfinite(radius_factor) and radius_factor > 0):
        raise ValueError(f"radius factor must be a finite number > 0, got {radius_factor!r}")
    return radius_factor * pitch_mm


def neighbour_counts(centers: np.ndarray, pitch_mm: float,
                     radius_factor: float = DEFAULT_RADIUS_FACTOR) -> np.ndarray:  # fmt: skip
    """|nu(p)| - 1 for every robot: ``neighbourhoods(...).neighbour_count`` without the
    padded arrays."""
    robot, _ = close_pairs(centers, _radius(pitch_mm, radius_factor))
    return np.bincount(robot, minlength=len(centers)).astype(np.int32)


def neighbourhoods(
    centers: np.ndarray, pitch_mm: float, radius_factor: float = DEFAULT_RADIUS_FACTOR
) -> Neighbourhoods:
    """Neighbourhoods nu(p) with radius ``radius_factor * pitch_mm`` as padded arrays."""
    adjacency = adjacency_lists(centers, _radius(pitch_mm, radius_factor))
    n = len(adjacency)
    width = 1 + max((len(a) for a in adjacency), default=0)
    others, present = padded_lists(adjacency)
    itself = np.arange(n, dtype=np.int32)[:, None]
    index = np.concatenate([itself, others], axis=1)[:, :width]
    mask = np.concatenate([np.ones((n, 1), bool), present], axis=1)[:, :width]
    # reverse_slot[j, m]: the first slot of nu(p), p = index[j, m], that holds j
    holds_j = (index[index] == np.arange(n)[:, None, None]) & mask[index]  # (n, width, width)
    reverse_slot = np.where(mask, np.argmax(holds_j, axis=-1), 0).astype(np.int32)
    count = mask.sum(axis=1).astype(np.int32) - 1
    return Neighbourhoods(
        index=index,
        mask=mask,
        reverse_slot=reverse_slot,
        eta=count + 1,
        neighbour_count=count,
        total=count >= TOTAL_NEIGHBOUR_COUNT,
    )
