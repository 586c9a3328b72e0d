"""The greedy search of one configuration: moves ranked, every kept move judged by the full
simulation.

Each round:

1. the full simulation (every copy of the plan) has said which robots miss their targets;
2. the legal moves around those robots (``moves.candidates``: first the simple ones; a robot's
   deep ones, swaps at every legal parity and 3-cycles, once its simple ones were all refused)
   are ranked. The ``local`` ranker simulates each move on the patch of the robot it helps
   (the robots within ``PATCH_PITCHES`` pitches, in layout order) beside the unchanged patch,
   scores it on the robots within ``REGION_PITCHES`` pitches, and caches the verdict by the
   patch's assignment. The ``model`` ranker orders them by the learned model's expected count
   near the robot (``ranking``); ``none`` keeps the order of the robots (priority, then index);
3. the best-ranked moves whose robots lie farther than ``SPREAD_PITCHES`` pitches apart (at
   most ``batch``) are made together and judged by one full simulation; each is credited with
   the score change of its region; the moves that gained are kept and judged together again,
   up to ``RETRIES`` times;
4. the plan changes only when the full score rises (summed over copies, lexicographic by
   priority; the exact copy's must not fall): so the output is never worse than the input by
   the simulator's verdict. Every move tried and not kept is refused while its patch is
   unchanged.

Rounds go on until no move is left to try or the time budget is spent. Parking is tried last:
only when no other move is left, lowest priority first.
"""

from __future__ import annotations

import time
from typing import Literal, NamedTuple, get_args

import numpy as np

from jaxknn.replan.layout import SPREAD_PITCHES, PlanLayout
from jaxknn.replan.moves import Move, Reach, apply, candidates
from jaxknn.replan.state import Assignment, Pool, better, reached, score

Ranker = Literal["local", "model", "none"]
RANKERS: tuple[Ranker, ...] = get_args(Ranker)
RETRIES = 3
# The budget is counted in work, not read off a clock, so that a search is the same from its
# seed on any machine under any load: robot-configurations simulated (a patch of m robots for
# B plans is B m), at WORK_PER_SECOND per second of budget (about what 2 cores simulate; the
# measured seconds are in bench/RESULTS.md). A forward pass of the learned model counts
# MODEL_COST of a simulation per robot. A machine much slower than that stops at WALL_FACTOR
# times the budget, by the clock (``stopped`` says so).
WORK_PER_SECOND = 17_500
MODEL_COST = 0.05
WALL_FACTOR = 3.0
LOCAL_COPIES = 1  # the local ranker simulates the exact copy only
ZERO = np.zeros(4, np.int64)


class Searched(NamedTuple):
    """The outcome of one configuration's search."""

    plan: Assignment
    moves: list[Move]
    before: np.ndarray  # (C, 4) score of the input, per copy
    after: np.ndarray
    hits_before: np.ndarray  # (C, n) bool
    hits_after: np.ndarray
    simulations: int  # simulations of the whole plan (one per copy)
    local_simulations: int  # simulations of a patch (one per copy)
    rounds: int
    stopped: str  # "exhausted" (no move left), "budget" (work), "clock" (WALL_FACTOR) or "rounds"


class _Ranked(NamedTuple):
    key: tuple  # sort key, smallest first
    move: Move


class _Search:
    """The bookkeeping of one configuration's search: caches, refusals and counters."""

    def __init__(self, layout: PlanLayout, pool: Pool, kinds, ranker: Ranker, budget_s, model):
        self.layout, self.pool, self.kinds, self.ranker = layout, pool, tuple(kinds), ranker
        self.model, self.reach = model, Reach(layout, pool)
        self.work, self.budget = 0.0, budget_s * WORK_PER_SECOND
        self.deadline = time.perf_counter() + WALL_FACTOR * budget_s
        self.everyone = np.arange(layout.n)
        self.local_cache: dict[tuple, list[_Ranked]] = {}
        self.refused: set[tuple] = set()
        self.full, self.local = 0, 0

    def judge(self, plans: list[Assignment]) -> np.ndarray:
        """Hits ``(len(plans), C, n)`` of whole plans."""
        self.full += len(plans) * len(self.pool.offsets)
        self.work += len(plans) * len(self.pool.offsets) * self.layout.n
        return reached(self.layout, self.pool, plans, self.everyone)

    def total(self, plan: Assignment, hits: np.ndarray) -> np.ndarray:
        """The score ``(C, 4)`` of a whole plan."""
        return score(self.pool, plan, hits, self.everyone)

    def signature(self, plan: Assignment, move: Move) -> tuple:
        robots = self.layout.patch[move.robots[0]]
        return (move, plan.source[robots].tobytes(), plan.parity[robots].tobytes())

    def refuse(self, plan: Assignment, moves: list[Move]) -> None:
        self.refused.update(self.signature(plan, m) for m in moves)

    def expired(self) -> str | None:
        """Why the search must stop now ("budget", "clock"), or None."""
        if self.work >= self.budget:
            return "budget"
        return "clock" if time.perf_counter() > self.deadline else None

    def ranked(self, plan: Assignment, hits: np.ndarray, parks: bool) -> list[Move]:
        """The moves around the robots that miss, not refused, in the ranker's order: a robot's
        simple moves, or its deep ones once every simple one was refused."""
        out: list[_Ranked] = []
        for order, i in enumerate(_missing(self.pool, plan, hits, lowest_first=parks)):
            if self.expired():
                break
            found = self._fresh(plan, self._around(plan, i, order, parks, deep=False))
            out += found or self._fresh(plan, self._around(plan, i, order, parks, deep=True))
        unique: dict[frozenset, Move] = {}  # a swap found from both of its robots, once
        for r in sorted(out, key=lambda r: r.key):
            changes = zip(r.move.robots, r.move.sources, r.move.parities, strict=True)
            unique.setdefault(frozenset(changes), r.move)
        return list(unique.values())

    def _fresh(self, plan: Assignment, ranked: list[_Ranked]) -> list[_Ranked]:
        return [r for r in ranked if self.signature(plan, r.move) not in self.refused]

    def _around(
        self, plan: Assignment, i: int, order: int, parks: bool, deep: bool
    ) -> list[_Ranked]:
        """The moves around ``i`` (the deep set: swaps at every parity, and cycles), ranked."""
        kinds = ("park",) if parks else tuple(k for k in self.kinds if k != "park")
        moves = candidates(self.reach, plan, i, kinds, deep=deep)
        if self.ranker == "none" or not moves:
            return [_Ranked((order, k), m) for k, m in enumerate(moves)]
        robots = self.layout.patch[i]
        key = (i, kinds, deep, plan.source[robots].tobytes(), plan.parity[robots].tobytes())
        if key not in self.local_cache:
            gains = (self._model_gains if self.ranker == "model" else self._local_gains)(
                plan, i, moves
            )
            self.local_cache[key] = [
                _Ranked((*(-gains[k]).tolist(), order, k), m) for k, m in enumerate(moves)
            ]
        return self.local_cache[key]

    def _local_gains(self, plan: Assignment, i: int, moves: list[Move]) -> np.ndarray:
        """Score gains ``(len(moves), 4)`` by the local simulation of ``i``'s patch."""
        robots = self.layout.patch[i]
        counted = np.isin(robots, self.layout.region[i])
        plans = [plan] + [apply(plan, [m]) for m in moves]
        exact = self.pool._replace(offsets=self.pool.offsets[:LOCAL_COPIES])
        hits = reached(self.layout, exact, plans, robots) & counted
        self.local += len(plans) * len(exact.offsets)
        self.work += len(plans) * len(exact.offsets) * len(robots)
        scores = np.stack(
            [score(exact, p, h, robots).sum(0) for p, h in zip(plans, hits, strict=True)]
        )
        return scores[1:] - scores[0]

    def _model_gains(self, plan: Assignment, i: int, moves: list[Move]) -> np.ndarray:
        """Expected-count gains ``(len(moves), 1)`` near ``i`` by the learned model."""
        region = self.layout.region[i]
        gamma = self.model(self.pool, [plan] + [apply(plan, [m]) for m in moves])[:, region]
        self.work += MODEL_COST * (1 + len(moves)) * self.layout.n
        expected = gamma.sum(-1)
        return (expected[1:] - expected[0])[:, None]


def _missing(pool: Pool, plan: Assignment, hits: np.ndarray, lowest_first: bool) -> list[int]:
    """Robots holding a target that some copy misses: by priority (highest first, or lowest
    first for parking), then index."""
    held = plan.source >= 0
    miss = np.flatnonzero(held & ~hits.all(0))
    level = pool.priority[np.where(held, plan.source, 0)]
    sign = 1 if lowest_first else -1
    return sorted(miss.tolist(), key=lambda k: (sign * level[k], k))


def _accepts(new: np.ndarray, old: np.ndarray) -> bool:
    """Whether score ``new (C, 4)`` replaces ``old``: the sum over copies rises, and the exact
    copy's does not fall."""
    return better(new.sum(0), old.sum(0)) and not better(old[0], new[0])


def _spread(layout: PlanLayout, moves: list[Move]) -> list[Move]:
    """The moves, in order, whose robots lie farther than ``SPREAD_PITCHES`` pitches from those
    of every move taken before them (so at most one move per robot)."""
    taken: list[Move] = []
    used = np.zeros((0, 2))
    limit = (SPREAD_PITCHES * layout.pitch) ** 2
    for move in moves:
        xy = layout.centers[list(move.robots)]
        if len(used) and (((xy[:, None] - used[None]) ** 2).sum(-1) < limit).any():
            continue
        taken.append(move)
        used = np.concatenate([used, xy])
    return taken


def _region_gain(s: _Search, plan: Assignment, new: Assignment, hits, new_hits, move: Move):
    robots = s.layout.region[move.robots[0]]
    before = score(s.pool, plan, hits[:, robots], robots).sum(0)
    return score(s.pool, new, new_hits[:, robots], robots).sum(0) - before


def _combine(s: _Search, plan: Assignment, hits, moves: list[Move]):
    """The best plan the full simulation accepts among ``moves`` made together and pruned to
    those whose region gained: ``(plan, hits, moves)``, or None."""
    current = s.total(plan, hits)
    best = None
    for _ in range(RETRIES):
        new = apply(plan, moves)
        new_hits = s.judge([new])[0]
        total = s.total(new, new_hits)
        if _accepts(total, current) and (best is None or better(total.sum(0), best[3].sum(0))):
            best = (new, new_hits, list(moves), total)
        gains = [_region_gain(s, plan, new, hits, new_hits, m) for m in moves]
        keep = [m for m, g in zip(moves, gains, strict=True) if better(g, ZERO)]
        if not keep or len(keep) == len(moves):
            break
        moves = keep
    return None if best is None else best[:3]


def _round(s: _Search, plan: Assignment, hits, batch: int):
    """One round: ``(plan, hits, moves made)``, or None when no move is left to try.

    The best-ranked moves that lie farther apart than a patch (one per robot) are made
    together and judged by one full simulation; each is credited with the score change of
    its region, the moves that gained are kept and judged together again (``_combine``)."""
    ranked = s.ranked(plan, hits, parks=False)
    if not ranked and "park" in s.kinds:
        ranked = s.ranked(plan, hits, parks=True)
    if not ranked:
        return None
    tried = _spread(s.layout, ranked)[:batch]
    found = _combine(s, plan, hits, tried)
    made = [] if found is None else found[2]
    s.refuse(plan, [m for m in tried if m not in made])
    return (plan, hits, []) if found is None else found


def search(
    layout: PlanLayout,
    pool: Pool,
    start: Assignment,
    kinds,
    budget_s: float,
    *,
    ranker: Ranker = "local",
    batch: int = 16,
    model=None,
    max_rounds: int = 10_000,
) -> Searched:
    """Search one configuration from ``start`` with a budget of ``budget_s`` seconds of work
    (:data:`WORK_PER_SECOND`) or ``max_rounds`` rounds; ``model``: the
    ``ranking.model_ranker`` of ``ranker="model"``."""
    if ranker == "model" and model is None:
        raise ValueError("ranker='model' needs a model")
    s = _Search(layout, pool, kinds, ranker, budget_s, model)
    hits = first_hits = s.judge([start])[0]
    plan, moves, rounds, stopped = start, [], 0, "rounds"
    while rounds < max_rounds:
        if why := s.expired():
            stopped = why
            break
        found = _round(s, plan, hits, batch)
        rounds += 1
        if found is None:
            stopped = "exhausted"
            break
        plan, hits, made = found
        moves += made
    return Searched(
        plan,
        moves,
        s.total(start, first_hits),
        s.total(plan, hits),
        first_hits,
        hits,
        s.full,
        s.local,
        rounds,
        stopped,
    )
