"""The fixed part of a re-planning problem: where the robots are, what each may reach.

A robot ``k`` may take a target ``t`` with parity ``p`` when the original's ``can_move_to``
accepts it: ``|l2 - l1| <= r <= l1 + l2`` with ``r = |t - c_k|``, and a left-armed target
(``p = -1``) only for ``r <= lengthcrit`` (``kinematics.critical_reach``, 24.26 mm for
MOONS).  A planner's new assignment must hold that with a ``margin`` to spare, so that a
target jittered by a few micrometres is still accepted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jaxknn import kinematics as kin
from jaxknn.layout import adjacency_lists

NEAR_PITCHES = 1.25  # first ring: centres closer than this many pitches
PATCH_PITCHES = 2.7  # a local simulation holds the robots this close to the moved robot
REGION_PITCHES = 2.05  # ... and counts the targets reached this close to it
SPREAD_PITCHES = 3.05  # moves judged together lie this far apart
B_MAX = float(np.radians(150.0))  # the second joint's upper limit (simulator.constants)


@dataclass(frozen=True)
class PlanLayout:
    """Centres ``(n, 2)`` mm, arm lengths, pitch, and the neighbour lists the search reads."""

    centers: np.ndarray
    l1: float
    l2: float
    pitch: float
    margin: float
    near: tuple[np.ndarray, ...]  # first-ring neighbours of each robot
    patch: tuple[np.ndarray, ...]  # robots of each robot's local simulation, in layout order
    region: tuple[np.ndarray, ...]  # robots whose targets that simulation counts

    @property
    def n(self) -> int:
        return len(self.centers)

    def legal(self, robot: np.ndarray, tip: np.ndarray, parity: np.ndarray) -> np.ndarray:
        """Whether each ``robot`` may take the target ``tip (.., 2)`` at ``parity`` (with the
        margin)."""
        d = tip - self.centers[robot]
        r = np.sqrt(np.sum(d * d, axis=-1))
        inner, outer = kin.reach_annulus(self.l1, self.l2)
        crit = kin.critical_reach(self.l1, self.l2, B_MAX)
        m = self.margin
        in_annulus = (r >= inner + m) & (r <= outer - m)
        return in_annulus & ((np.asarray(parity) > 0) | (r <= crit - m))


def _within(centers: np.ndarray, radius: float) -> tuple[np.ndarray, ...]:
    """For each robot, itself and the robots whose centres are closer than ``radius``, sorted
    (layout order, which the sequential controller visits)."""
    lists = adjacency_lists(centers, radius)
    return tuple(np.sort(np.append(others, k)) for k, others in enumerate(lists))


def plan_layout(
    centers: np.ndarray, l1: float, l2: float, pitch: float, margin: float
) -> PlanLayout:
    """The :class:`PlanLayout` of one swarm."""
    c = np.asarray(centers, np.float64)
    near = tuple(x[x != k] for k, x in enumerate(_within(c, NEAR_PITCHES * pitch)))
    return PlanLayout(
        centers=c,
        l1=float(l1),
        l2=float(l2),
        pitch=float(pitch),
        margin=float(margin),
        near=near,
        patch=_within(c, PATCH_PITCHES * pitch),
        region=_within(c, REGION_PITCHES * pitch),
    )
