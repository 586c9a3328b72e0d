"""The re-planner's options, as one typed object checked once (``ReplanOptions.__post_init__``):
the API and the command line build the same object and get the same one-line errors."""

from __future__ import annotations

import math
from dataclasses import dataclass

from jaxknn.replan.moves import DEFAULT_KINDS, MOVE_KINDS, MoveKind
from jaxknn.replan.search import RANKERS, Ranker

SECONDS_PER_ROBOT = 0.013  # the default budget per configuration, per robot
ROBOTS_PER_MOVE, MIN_BATCH = 30, 16  # the default batch of moves judged together


@dataclass(frozen=True)
class ReplanOptions:
    """How to re-plan.

    ``budget_s``: search seconds per configuration (None: ``SECONDS_PER_ROBOT`` per robot),
    counted as work (``search.WORK_PER_SECOND``), so that a search is the same from its seed
    on any machine.
    ``moves``: the move kinds (``moves.MOVE_KINDS``); ``allow_park`` adds ``park``.
    ``robust_mm`` > 0 (default 10 um): search on the exact plan and ``draws`` copies jittered
    by that much per axis (normal); 0: on the exact plan alone.
    ``report_jitter_mm``, ``report_draws``: the robust rate reported for input and output.
    ``margin_mm``: how far inside the reach limits a new target must lie.
    ``ranker``: ``local`` (a simulation of the robots near each move), ``model`` or ``none``.
    ``batch``: most moves judged together per round (None: ``ROBOTS_PER_MOVE`` robots a move,
    at least ``MIN_BATCH``; moves lie ``SPREAD_PITCHES`` apart, which allows about that many).
    ``seed``: the jitter's.
    """

    budget_s: float | None = None
    moves: tuple[MoveKind, ...] = DEFAULT_KINDS
    allow_park: bool = False
    robust_mm: float = 0.01
    draws: int = 3
    report_jitter_mm: float = 0.01
    report_draws: int = 4
    margin_mm: float = 0.02
    ranker: Ranker = "local"
    batch: int | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        budget = self.budget_s
        if budget is not None and not (math.isfinite(budget) and budget > 0):
            raise ValueError(f"budget_s must be a finite number of seconds > 0, got {budget}")
        unknown = [m for m in self.moves if m not in MOVE_KINDS]
        if unknown or not self.moves:
            raise ValueError(f"moves must be some of {', '.join(MOVE_KINDS)}, got {self.moves}")
        if self.ranker not in RANKERS:
            raise ValueError(f"ranker must be one of {', '.join(RANKERS)}, got {self.ranker!r}")
        for name in ("robust_mm", "report_jitter_mm", "margin_mm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value}")
        for name in ("draws", "report_draws", "batch"):
            if getattr(self, name) is not None and int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")

    @property
    def kinds(self) -> tuple[MoveKind, ...]:
        """The move kinds searched: ``moves``, with ``park`` only where allowed."""
        kinds = tuple(m for m in self.moves if m != "park")
        return (*kinds, "park") if self.allow_park else kinds

    def batch_for(self, robots: int) -> int:
        """The most moves judged together per round, for ``robots`` robots."""
        return max(MIN_BATCH, robots // ROBOTS_PER_MOVE) if self.batch is None else self.batch

    def budget_for(self, robots: int) -> float:
        """The search seconds of one configuration of ``robots`` robots."""
        return SECONDS_PER_ROBOT * robots if self.budget_s is None else float(self.budget_s)

    @property
    def copies(self) -> int:
        """Plans the search judges per configuration: the exact one, and the jittered draws."""
        return 1 + int(self.draws) if self.robust_mm > 0 else 1
