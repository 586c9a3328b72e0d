"""One progress protocol for long work: ``tick(done, total)`` after each unit of it (a chunk of
test configurations, a training check, a chunk of simulated configurations).

An experiment of two passes (evaluate: the cross-validation, then the global-distance
baseline; sweep: the sweep, then its baselines; tune: the gradient search, then the grid it is
compared with) takes one :class:`Progress`, a tick per pass. A tick of None shows nothing.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

Tick = Callable[[int, int], None]


class Progress(NamedTuple):
    """The ticks of an experiment's two passes: its ``main`` work and the ``baseline`` it is
    compared with."""

    main: Tick | None = None
    baseline: Tick | None = None


NO_PROGRESS = Progress()
