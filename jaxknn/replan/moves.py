"""The legal moves around a robot that misses its target, and how a move changes a plan.

A :class:`Move` gives some robots new targets (``source``, an input target or -1) and
parities. The kinds, around a robot ``i`` that misses its target:

- ``flip``: ``i`` keeps its target at the other parity;
- ``swap``: ``i`` and a first-ring neighbour ``j`` exchange targets;
- ``handoff``: an idle first-ring neighbour takes ``i``'s target, ``i`` becomes idle;
- ``cycle``: ``i -> j -> k -> i`` around a triangle of first-ring neighbours, each robot
  taking the next one's target;
- ``park``: ``i`` drops its target (lost); only where the caller allows it.

Every new (robot, target, parity) must be legal (:meth:`PlanLayout.legal`). A robot that takes
a new target keeps its parity where that is legal, else takes the other one; a deep search
also tries every legal combination. Targets are never
invented, moved or duplicated: a move permutes the sources of its robots.
"""

from __future__ import annotations

import itertools
from typing import NamedTuple, get_args

import numpy as np

from jaxknn.options import MoveKind
from jaxknn.replan.layout import PlanLayout
from jaxknn.replan.state import Assignment, Pool

MOVE_KINDS: tuple[MoveKind, ...] = get_args(MoveKind)
DEFAULT_KINDS: tuple[MoveKind, ...] = ("swap", "flip", "handoff", "cycle")


class Move(NamedTuple):
    """Robots, the input target each takes (-1 none) and its parity."""

    kind: MoveKind
    robots: tuple[int, ...]
    sources: tuple[int, ...]
    parities: tuple[int, ...]


def apply(plan: Assignment, moves: list[Move]) -> Assignment:
    """The assignment with ``moves`` made (their robots disjoint)."""
    source, parity = plan.source.copy(), plan.parity.copy()
    for move in moves:
        source[list(move.robots)] = move.sources
        parity[list(move.robots)] = move.parities
    return Assignment(source, parity)


class Reach:
    """Which parities let a robot take a target (:meth:`PlanLayout.legal`), remembered per
    (robot, target) for one configuration's pool."""

    def __init__(self, layout: PlanLayout, pool: Pool):
        self.layout, self.pool = layout, pool
        self.known: dict[tuple[int, int], tuple[bool, bool]] = {}

    def parities(self, robot: int, src: int, prefer: int) -> list[int]:
        """The legal parities (``prefer`` first); for no target (-1) just ``prefer``."""
        if src < 0:
            return [prefer]
        key = (robot, src)
        if key not in self.known:
            tips = self.pool.targets[[src, src]]
            ok = self.layout.legal(np.array([robot, robot]), tips, np.array([1, -1]))
            self.known[key] = (bool(ok[0]), bool(ok[1]))
        right, left = self.known[key]
        return [p for p in (prefer, -prefer) if (right if p > 0 else left)]


def _exchanges(reach: Reach, plan: Assignment, kind: MoveKind, ring: list[int], every: bool):
    """Robot ``ring[a]`` takes the target of ``ring[a + 1]`` (cyclically): the move at each
    robot's preferred legal parity, and with ``every`` at every legal combination."""
    sources = [int(plan.source[r]) for r in ring[1:] + ring[:1]]
    options = [
        reach.parities(r, src, int(plan.parity[r])) for r, src in zip(ring, sources, strict=True)
    ]
    if not all(options):
        return []
    combos = itertools.product(*options) if every else [tuple(o[0] for o in options)]
    return [Move(kind, tuple(ring), tuple(sources), tuple(c)) for c in combos]


def _flip(reach: Reach, plan: Assignment, i: int) -> list[Move]:
    src, p = int(plan.source[i]), int(plan.parity[i])
    if -p in reach.parities(i, src, p):
        return [Move("flip", (i,), (src,), (-p,))]
    return []


def _pairs(reach: Reach, plan: Assignment, i: int, kinds, every: bool) -> list[Move]:
    moves = []
    for j in reach.layout.near[i].tolist():
        kind = "swap" if plan.source[j] >= 0 else "handoff"
        if kind in kinds:
            moves += _exchanges(reach, plan, kind, [i, j], every)
    return moves


def _cycles(reach: Reach, plan: Assignment, i: int) -> list[Move]:
    near = reach.layout.near[i].tolist()
    moves = []
    for j in near:
        ring_j = set(reach.layout.near[j].tolist())
        for k in near:
            if k != j and k in ring_j and plan.source[j] >= 0 and plan.source[k] >= 0:
                moves += _exchanges(reach, plan, "cycle", [i, j, k], every=False)
    return moves


def candidates(reach: Reach, plan: Assignment, i: int, kinds, deep: bool) -> list[Move]:
    """The legal moves of ``kinds`` around robot ``i`` (which holds a target); cycles, and swaps
    at every legal parity, only when ``deep``."""
    moves = _flip(reach, plan, i) if "flip" in kinds else []
    moves += _pairs(reach, plan, i, kinds, deep)
    if deep and "cycle" in kinds:
        moves += _cycles(reach, plan, i)
    if "park" in kinds:
        moves.append(Move("park", (i,), (-1,), (int(plan.parity[i]),)))
    return moves
