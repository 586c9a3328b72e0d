"""``replan``: every configuration of a plan searched, and the new plan with its verdicts."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from jaxknn.io.dataset import Swarm
from jaxknn.learned import Trained
from jaxknn.replan.layout import PlanLayout, plan_layout
from jaxknn.replan.moves import Move
from jaxknn.replan.options import ReplanOptions
from jaxknn.replan.search import search
from jaxknn.replan.state import (
    PRIORITIES,
    Assignment,
    Pool,
    folded_tips,
    input_assignment,
    pool_of,
    reached,
)
from jaxknn.replan.state import score as score_of

REPORT_SEED_OFFSET = 1 << 20  # the reported jitter's seeds lie apart from the search's


class ConfigOutcome(NamedTuple):
    """One configuration: targets, and targets reached before and after, per priority level
    (:data:`state.PRIORITIES`, highest first), by the default simulator on the exact plan; the
    robust rates (reached over targets, mean over jittered copies); the moves; the work."""

    targets: np.ndarray  # (4,) per priority level
    before: np.ndarray  # (4,)
    after: np.ndarray
    robust_before: float
    robust_after: float
    moves: list[Move]
    simulations: int
    local_simulations: int
    rounds: int
    seconds: float
    hits_before: np.ndarray  # (n,) bool: the robots that reach their targets, exact plan
    hits_after: np.ndarray
    stopped: str  # why the search stopped (``search.Searched.stopped``)


@dataclass(frozen=True)
class ReplanResult:
    """The new plan and the outcome of each configuration."""

    plan: Swarm
    outcomes: list[ConfigOutcome]
    options: ReplanOptions


def _pool(plan: Swarm, c: int, copies: int, jitter_mm: float, seed: int) -> Pool:
    return pool_of(plan.targets[c], plan.priority[c], plan.parity[c], plan.assigned[c],
                   copies, jitter_mm, seed)  # fmt: skip


def robust_rate(layout: PlanLayout, pool: Pool, plans: list[Assignment], targets: int) -> list:
    """Per plan, targets reached over ``targets``, the mean over the pool's jittered copies."""
    hits = reached(layout, pool, plans, np.arange(layout.n))
    everyone = np.arange(layout.n)
    return [float(score_of(pool, p, h, everyone).sum(-1).mean()) / max(targets, 1)
            for p, h in zip(plans, hits, strict=True)]  # fmt: skip


def _outcome(plan: Swarm, c: int, layout: PlanLayout, options: ReplanOptions, model) -> tuple:
    """The searched assignment of configuration ``c`` and its :class:`ConfigOutcome`."""
    started = time.perf_counter()
    pool = _pool(plan, c, options.copies, options.robust_mm, options.seed + c)
    start = input_assignment(pool)
    n = layout.n
    found = search(layout, pool, start, options.kinds, options.budget_for(n),
                   ranker=options.ranker, batch=options.batch_for(n), model=model)  # fmt: skip
    levels = np.where(pool.assigned, pool.priority, 0)
    targets = np.array([(levels == p).sum() for p in PRIORITIES])
    seed = options.seed + REPORT_SEED_OFFSET + c
    report = _pool(plan, c, 1 + options.report_draws, options.report_jitter_mm, seed)
    report = report._replace(offsets=report.offsets[1:])
    robust = robust_rate(layout, report, [start, found.plan], int(targets.sum()))
    outcome = ConfigOutcome(targets, found.before[0], found.after[0], robust[0], robust[1],
                            found.moves, found.simulations, found.local_simulations,
                            found.rounds, time.perf_counter() - started,
                            found.hits_before[0], found.hits_after[0], found.stopped)  # fmt: skip
    return found.plan, outcome


def _rows(plan: Swarm, c: int, new: Assignment) -> tuple:
    """Targets, parity, priority, assigned of configuration ``c`` under ``new``: a robot keeps
    its own row where it holds its own target or is idle as in the input."""
    own = np.arange(plan.n_robots)
    held = new.source >= 0
    src = np.where(held, new.source, own)
    folded = folded_tips(plan.centers, plan.alpha_arm_mm, plan.beta_arm_mm)
    idle_now = ~held & plan.assigned[c]  # gave its target away
    targets = np.where(idle_now[:, None], folded, plan.targets[c][src]).astype(plan.targets.dtype)
    return targets, new.parity, plan.priority[c][src], held


def replan(
    plan: Swarm,
    options: ReplanOptions | None = None,
    model: Trained | None = None,
    on_config: Callable[[int, ConfigOutcome], None] | None = None,
) -> ReplanResult:
    """Re-plan every configuration of ``plan``; ``on_config(c, outcome)`` after each.
    ``model`` (a trained learned model of the plan's geometry) ranks the moves where given,
    in place of ``options.ranker``."""
    options = ReplanOptions() if options is None else options
    if not plan.assigned.any():
        raise ValueError("the plan has no targets (every robot is unassigned)")
    layout = plan_layout(plan.centers, plan.alpha_arm_mm, plan.beta_arm_mm, plan.pitch_mm,
                         options.margin_mm)  # fmt: skip
    ranker = None
    if model is not None:
        from jaxknn.replan.ranking import model_ranker

        options, ranker = replace(options, ranker="model"), model_ranker(model, layout)
    arrays = [np.array(x) for x in (plan.targets, plan.parity, plan.priority, plan.assigned)]
    outcomes = []
    for c in range(plan.n_configs):
        new, outcome = _outcome(plan, c, layout, options, ranker)
        for array, row in zip(arrays, _rows(plan, c, new), strict=True):
            array[c] = row
        outcomes.append(outcome)
        if on_config is not None:
            on_config(c, outcome)
    new_plan = replace(plan, targets=arrays[0], parity=arrays[1].astype(np.int8),
                       priority=arrays[2].astype(np.int8), assigned=arrays[3].astype(bool),
                       converged=None)  # fmt: skip
    return ReplanResult(new_plan, outcomes, options)
