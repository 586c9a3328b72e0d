"""One configuration's assignment, as the search changes it, and the simulator's verdict on it.

The input's targets are a fixed pool: target ``k`` is the one robot ``k`` held in the input
(``targets[k]``, ``priority[k]``). An :class:`Assignment` says which target each robot holds
(``source``, -1 for none) and at which parity; the targets, priorities and ``assigned`` flags
the simulator reads follow from it. A robot with no target is folded, and keeps the priority of
its own input row (the controller repels with it).

The verdict (:class:`Verdict`) is the simulator's: per copy of the plan (copy 0 the exact
targets, copies 1.. the targets jittered by :class:`Jitter`, each jitter attached to its
target wherever it goes), which robots reach their targets. A plan's score is the count of
targets reached per priority level, highest first, summed over copies, compared
lexicographically: a higher-priority target is never traded for lower ones.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from jaxknn.replan.layout import PlanLayout
from jaxknn.simulator.controller import simulate_batch

PRIORITIES = (4, 3, 2, 1)  # score order: highest first


class Pool(NamedTuple):
    """The input configuration: targets ``(n, 2)``, their priorities, the input parities,
    ``assigned``, and per copy the offsets of every target ``(C, n, 2)`` (copy 0 zero)."""

    targets: np.ndarray
    priority: np.ndarray
    parity: np.ndarray
    assigned: np.ndarray
    offsets: np.ndarray


class Assignment(NamedTuple):
    """Which input target each robot holds (``source (n,)``, -1 none) and its parity."""

    source: np.ndarray
    parity: np.ndarray


def pool_of(targets, priority, parity, assigned, copies: int, jitter_mm: float, seed: int) -> Pool:
    """The pool of one configuration, with ``copies - 1`` jittered copies (normal, ``jitter_mm``
    per axis, from ``seed``)."""
    n = len(targets)
    rng = np.random.default_rng(int(seed) % 2**64)  # any 64-bit seed, negative ones too
    offsets = np.zeros((copies, n, 2))
    if copies > 1:
        offsets[1:] = rng.normal(0.0, jitter_mm, (copies - 1, n, 2))
    return Pool(
        np.asarray(targets, np.float64),
        np.asarray(priority, np.int64),
        np.asarray(parity, np.int64),
        np.asarray(assigned, bool),
        offsets,
    )


def folded_tips(centers: np.ndarray, l1: float, l2: float) -> np.ndarray:
    """Where an idle robot's tip rests: ``kinematics.folded_tip`` in NumPy (the search calls it
    for every simulation, where a JAX dispatch would cost more than the arithmetic)."""
    return np.asarray(centers, np.float64) + np.array([l1 - l2, 0.0])


def input_assignment(pool: Pool) -> Assignment:
    """The input's own assignment: every assigned robot holds its own target."""
    n = len(pool.targets)
    source = np.where(pool.assigned, np.arange(n), -1)
    return Assignment(source, np.where(pool.parity < 0, -1, 1))


def rows(layout: PlanLayout, pool: Pool, plans: list[Assignment], robots: np.ndarray):
    """Simulator arrays ``(B, m, ...)`` of several assignments restricted to ``robots``, every
    copy of each (``B = len(plans) * C``, plan-major)."""
    c = layout.centers[robots]
    folded = folded_tips(c, layout.l1, layout.l2)
    tg, pri, par, asg = [], [], [], []
    for plan in plans:
        src = plan.source[robots]
        held = src >= 0
        safe = np.where(held, src, 0)
        for offset in pool.offsets:
            tip = pool.targets[safe] + offset[safe]
            tg.append(np.where(held[:, None], tip, folded))
            pri.append(np.where(held, pool.priority[safe], pool.priority[robots]))
            par.append(plan.parity[robots])
            asg.append(held)
    return np.stack(tg), np.stack(pri), np.stack(par), np.stack(asg)


def reached(layout: PlanLayout, pool: Pool, plans: list[Assignment], robots: np.ndarray):
    """Which of ``robots`` reach their targets, ``(len(plans), C, m)`` bool, by the default
    simulator run on those robots alone (all of them for a full verdict)."""
    tg, pri, par, asg = rows(layout, pool, plans, robots)
    result = simulate_batch(tg, layout.centers[robots], layout.l1, layout.l2, pri, par, asg)
    converged = np.asarray(result.converged) & asg
    return converged.reshape(len(plans), len(pool.offsets), len(robots))


def score(pool: Pool, plan: Assignment, hits: np.ndarray, robots: np.ndarray) -> np.ndarray:
    """Targets reached per priority level (:data:`PRIORITIES`) among ``robots``, per copy:
    ``hits (C, m)`` -> ``(C, 4)`` int."""
    src = plan.source[robots]
    level = np.where(src >= 0, pool.priority[np.where(src >= 0, src, 0)], 0)
    return np.stack([(hits & (level == p)).sum(-1) for p in PRIORITIES], axis=-1)


def better(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether score vector ``a`` beats ``b`` lexicographically (highest priority first)."""
    for x, y in zip(a.tolist(), b.tolist(), strict=True):
        if x != y:
            return x > y
    return False
