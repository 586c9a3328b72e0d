"""Re-planning: change which robot takes which target, and at which parity, so that more targets
are reached, as the simulator judges.

``replan(plan, options)`` searches every configuration of a plan (``jaxknn.swarm/1``, no labels
needed) with the greedy search of :mod:`jaxknn.replan.search` and returns a
:class:`ReplanResult`: the new plan (same layout and rows, every input target kept by some
robot or, only when parking is allowed, dropped), and per configuration the targets reached
before and after, by priority level, by the default simulator, with the robust rate (the mean
over copies of the plan with every target jittered) beside them. The legal moves are in
:mod:`jaxknn.replan.moves`; what a plan may change and how it is judged in
``shared/spec/replan.md``.
"""

from __future__ import annotations

from jaxknn.replan.moves import DEFAULT_KINDS, MOVE_KINDS, Move, MoveKind
from jaxknn.replan.options import ReplanOptions
from jaxknn.replan.plan import ConfigOutcome, ReplanResult, replan
from jaxknn.replan.search import RANKERS, Ranker

__all__ = [
    "replan",
    "ReplanOptions",
    "ReplanResult",
    "ConfigOutcome",
    "Move",
    "MoveKind",
    "MOVE_KINDS",
    "DEFAULT_KINDS",
    "Ranker",
    "RANKERS",
]
