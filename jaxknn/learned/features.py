"""Neighbourhood features of one configuration, computed in JAX from the layout and geometry.

Every length is divided by the reach ``L = l1 + l2``, so MOONS and SDSS-like swarms share one
scale, and every vector is in the focal-plane axes translated to the robot's own centre (the
controller is not rotation-invariant: all robots start folded towards -x, so the axes carry
information and no canonical rotation is applied). Rotating a whole configuration (centres and
targets) by a multiple t of 60 degrees about the origin rotates every vector feature by ``t``,
moves each neighbour ``t / 60`` slots on within its ring, and leaves
every scalar feature unchanged, apart from the start pose terms, which stay fixed to the axes.

Robots interact with every robot whose centre is closer than ``2 (l1 + l2) + Z`` (the
simulator's own radius, ``jaxknn.simulator.controller.neighbour_radius``): up to 18 on a lattice
(three
rings), so chains of robots two rings away enter directly, and a second message-passing round
reaches further.

Node features of robot i (``NODE_FEATURES`` names them, in order):

- ``target_x, target_y, target_r``: the target relative to the centre, and its distance; where
  in the annulus the fibre must go.
- ``sin_a, cos_a, sin_b, cos_b``: joint angles at the target by inverse kinematics for the
  robot's parity; the pose it must reach.
- ``travel_a, travel_b``: |a| / pi and |b| / pi, the joint travel from the folded start; long
  moves take longer and meet more neighbours.
- ``elbow_x, elbow_y, mid_x, mid_y``: elbow and middle of the second arm at the target pose; the
  arm's footprint, not only the fibre's.
- ``parity, priority, assigned``: the elbow side (+1 / -1), (priority - 1) / 3, and whether the
  robot moves at all (an unassigned robot stays folded, an obstacle).
- ``ring_count, reach_count``: neighbours at the first ring (centres within 1.5 pitch) / 6 and
  within the interaction radius / 18; edge robots converge more often.

Edge features of robot i and its neighbour j (``EDGE_FEATURES``):

- ``offset_x, offset_y, offset_r``: c_j - c_i and its length; which ring and direction.
- ``other_target_x, other_target_y``: j's target relative to c_i.
- ``target_gap_x, target_gap_y, target_gap_r``: t_j - t_i and its length.
- ``tip_tip, tip_mid, mid_tip, mid_mid, elbow_tip, tip_elbow``: distances between the collision
  points (tip, mid-arm) and elbows of i and j at their target poses; the controller repels on
  exactly these pairs.
- ``arm_arm, arm_tip, tip_arm``: closest distance between the second arms (segments elbow-tip)
  of i and j, and of each second arm to the other's tip; 0 where the arms cross at the goal.
- ``start_gap, other_start_gap``: distance of j's target to i's folded tip, and of i's target to
  j's folded tip; a target in the way of a neighbour's start.
- ``priority_gap, other_assigned, other_parity, other_travel_a, other_travel_b``: who yields to
  whom, whether j moves, and how far it moves.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxknn import kinematics
from jaxknn.layout import TOTAL_NEIGHBOUR_COUNT, close_pairs, neighbour_counts

NODE_FEATURES = (
    "target_x",
    "target_y",
    "target_r",
    "sin_a",
    "cos_a",
    "sin_b",
    "cos_b",
    "travel_a",
    "travel_b",
    "elbow_x",
    "elbow_y",
    "mid_x",
    "mid_y",
    "parity",
    "priority",
    "assigned",
    "ring_count",
    "reach_count",
)
EDGE_FEATURES = (
    "offset_x",
    "offset_y",
    "offset_r",
    "other_target_x",
    "other_target_y",
    "target_gap_x",
    "target_gap_y",
    "target_gap_r",
    "tip_tip",
    "tip_mid",
    "mid_tip",
    "mid_mid",
    "elbow_tip",
    "tip_elbow",
    "arm_arm",
    "arm_tip",
    "tip_arm",
    "start_gap",
    "other_start_gap",
    "priority_gap",
    "other_assigned",
    "other_parity",
    "other_travel_a",
    "other_travel_b",
)
FEATURE_VERSION = 1
REACH_RING_SLOTS = 18  # robots within the interaction radius on a lattice (three rings)


class SwarmGraph(NamedTuple):
    """The static part of the features: a layout and its geometry, as arrays.

    centers (n, 2) mm; neighbour (n, K) int32 indices of the neighbours in the first K lattice
    slots (``slot_neighbours``; padding repeats i); mask (n, K) bool; ring_count (n,)
    first-ring neighbours; reach_count (n,) robots within the interaction radius; l1, l2 arm
    lengths (mm, scalars).
    """

    centers: jax.Array
    neighbour: jax.Array
    mask: jax.Array
    ring_count: jax.Array
    reach_count: jax.Array
    l1: jax.Array
    l2: jax.Array


class Pose(NamedTuple):
    """Each robot at its target pose: joint angles and arm points, all (..., n[, 2])."""

    a: jax.Array
    b: jax.Array
    elbow: jax.Array
    mid: jax.Array
    tip: jax.Array


RING_BANDS = (1.5, 0.5 * (3**0.5 + 2.0))  # pitches: first ring below 1.5, second below 1.87
RING_ANGLES = (0.0, 30.0, 0.0)  # degrees of each ring's first direction on a lattice


def slot_neighbours(
    centers: np.ndarray, pitch_mm: float, radius_mm: float
) -> tuple[np.ndarray, np.ndarray]:
    """Neighbours within ``radius_mm`` in lattice slots: 6 directions per ring, three rings.

    A neighbour at distance d and angle t (from +x) goes to ring r = 0, 1, 2 by d / pitch
    against ``RING_BANDS`` and to direction s = round((t - RING_ANGLES[r]) / 60 deg) mod 6;
    slot 6 r + s. Two neighbours in one slot (an irregular layout) keep the one nearest the
    slot's ideal lattice point (the lower index among equally near ones; the others are not in
    any slot). "Within" is the simulator's interaction pairs (``layout.close_pairs`` with no
    margin). Returns ``index (n, 18)`` int32 (padding repeats the robot) and ``mask (n, 18)``.
    """
    c = np.asarray(centers, np.float64)
    return _slots(c, pitch_mm, *close_pairs(c, radius_mm, margin=0.0))


def _slots(
    c: np.ndarray, pitch_mm: float, robot: np.ndarray, other: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``slot_neighbours`` of the pairs (robot, other) of centres ``c``."""
    n = len(c)
    offset = c[other] - c[robot]
    distance = np.hypot(offset[:, 0], offset[:, 1])
    ring = np.searchsorted(np.array(RING_BANDS) * pitch_mm, distance, "right")
    first_angle = np.array(RING_ANGLES)[ring]
    angle = np.degrees(np.arctan2(offset[:, 1], offset[:, 0])) - first_angle
    direction = np.round(angle / 60.0).astype(np.int64) % 6
    slot = 6 * ring + direction
    ideal_angle = np.radians(first_angle + 60.0 * direction)
    ideal_radius = np.array([1.0, 3**0.5, 2.0])[ring] * pitch_mm
    misfit = np.hypot(offset[:, 0] - ideal_radius * np.cos(ideal_angle),
                      offset[:, 1] - ideal_radius * np.sin(ideal_angle))  # fmt: skip
    order = np.lexsort((other, misfit, slot, robot))  # by robot, slot, misfit, then index
    robot, slot, other = robot[order], slot[order], other[order]
    first = np.ones(len(order), bool)
    first[1:] = (robot[1:] != robot[:-1]) | (slot[1:] != slot[:-1])
    index = np.tile(np.arange(n, dtype=np.int32)[:, None], (1, REACH_RING_SLOTS))
    mask = np.zeros((n, REACH_RING_SLOTS), bool)
    index[robot[first], slot[first]] = other[first]
    mask[robot[first], slot[first]] = True
    return index, mask


def swarm_graph(
    centers: np.ndarray,
    pitch_mm: float,
    l1: float,
    l2: float,
    slots: int = 6,
    dtype=jnp.float32,
) -> SwarmGraph:
    """The graph of a layout: the neighbours in the first ``slots`` lattice slots (6: the
    first ring) of those within the simulator's interaction radius."""
    from jaxknn.simulator.constants import neighbour_radius

    c = np.asarray(centers, np.float64)
    robot, other = close_pairs(c, neighbour_radius(l1, l2), margin=0.0)
    neighbour, mask = _slots(c, pitch_mm, robot, other)
    return SwarmGraph(
        centers=jax.device_put(np.asarray(centers, dtype)),
        neighbour=jax.device_put(np.asarray(neighbour[:, :slots], np.int32)),
        mask=jax.device_put(np.asarray(mask[:, :slots])),
        ring_count=jax.device_put(neighbour_counts(c, pitch_mm)),
        reach_count=jax.device_put(np.bincount(robot, minlength=len(c)).astype(np.int32)),
        l1=jax.device_put(np.asarray(l1, dtype)),
        l2=jax.device_put(np.asarray(l2, dtype)),
    )


def target_pose(graph: SwarmGraph, targets, parity, assigned) -> Pose:
    """Joint angles by inverse kinematics for each robot's parity and its arm points; an
    unassigned robot stays folded (a = b = 0)."""
    a, b = kinematics.inverse(graph.centers, targets, graph.l1, graph.l2, parity)
    a, b = jnp.where(assigned, a, 0.0), jnp.where(assigned, b, 0.0)
    tip, mid = kinematics.arm_points(graph.centers, a, b, graph.l1, graph.l2)
    return Pose(a, b, kinematics.elbow(graph.centers, a, graph.l1), mid, tip)


def _dot(u: jax.Array, v: jax.Array) -> jax.Array:
    """u . v of plane vectors (..., 2), written out: elementwise work XLA fuses with its
    neighbours (a reduction over the axis of 2 becomes a kernel of its own)."""
    return u[..., 0] * v[..., 0] + u[..., 1] * v[..., 1]


def _length(v: jax.Array) -> jax.Array:
    """|v| of plane vectors (..., 2)."""
    return jnp.sqrt(_dot(v, v))


def point_segment_distance(p: jax.Array, start: jax.Array, end: jax.Array) -> jax.Array:
    """|p - (start + s (end - start))| with s = clip(((p - start) . d) / |d|^2, 0, 1)."""
    d = end - start
    s = jnp.clip(_dot(p - start, d) / jnp.maximum(_dot(d, d), 1e-12), 0, 1)
    return _length(p - start - s[..., None] * d)


def _cross(u: jax.Array, v: jax.Array) -> jax.Array:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def segment_distance(p0, p1, q0, q1) -> jax.Array:
    """Closest distance between segments p0-p1 and q0-q1 in the plane: 0 where they cross
    (each segment's ends lie on opposite sides of the other's line), else the smallest of the
    four end-to-segment distances."""
    dp, dq = p1 - p0, q1 - q0
    crosses = (_cross(dp, q0 - p0) * _cross(dp, q1 - p0) < 0) & (
        _cross(dq, p0 - q0) * _cross(dq, p1 - q0) < 0
    )
    ends = jnp.stack(
        [
            point_segment_distance(p0, q0, q1),
            point_segment_distance(p1, q0, q1),
            point_segment_distance(q0, p0, p1),
            point_segment_distance(q1, p0, p1),
        ],
        axis=-1,
    )
    return jnp.where(crosses, 0.0, jnp.min(ends, axis=-1))


def _norm(v: jax.Array) -> jax.Array:
    return _length(v)[..., None]


def node_features(graph: SwarmGraph, pose: Pose, targets, parity, priority, assigned):
    """(n, len(NODE_FEATURES)) for one configuration; see the module docstring."""
    reach = graph.l1 + graph.l2
    rel = (targets - graph.centers) / reach
    columns = [
        rel,
        _norm(rel),
        jnp.stack([jnp.sin(pose.a), jnp.cos(pose.a), jnp.sin(pose.b), jnp.cos(pose.b)], -1),
        jnp.stack([jnp.abs(pose.a), jnp.abs(pose.b)], -1) / jnp.pi,
        (pose.elbow - graph.centers) / reach,
        (pose.mid - graph.centers) / reach,
        jnp.stack([parity, (priority - 1) / 3.0, assigned], -1).astype(rel.dtype),
        jnp.stack(
            [graph.ring_count / TOTAL_NEIGHBOUR_COUNT, graph.reach_count / REACH_RING_SLOTS], -1
        ).astype(rel.dtype),
    ]
    return jnp.concatenate(columns, axis=-1)


def edge_features(graph: SwarmGraph, pose: Pose, targets, parity, priority, assigned):
    """(n, K, len(EDGE_FEATURES)) for one configuration, zero on padding slots."""
    reach = graph.l1 + graph.l2
    j = graph.neighbour

    def other(x):
        return x[j]

    def mine(x):
        return jnp.broadcast_to(x[:, None], other(x).shape)

    def dist(u, v):
        return _length(u - v)

    offset = (other(graph.centers) - mine(graph.centers)) / reach
    gap = (other(targets) - mine(targets)) / reach
    folded = kinematics.folded_tip(graph.centers, graph.l1, graph.l2)
    arm_i, arm_j = (mine(pose.elbow), mine(pose.tip)), (other(pose.elbow), other(pose.tip))
    pairs = [
        (mine(pose.tip), other(pose.tip)),
        (mine(pose.tip), other(pose.mid)),
        (mine(pose.mid), other(pose.tip)),
        (mine(pose.mid), other(pose.mid)),
        (mine(pose.elbow), other(pose.tip)),
        (mine(pose.tip), other(pose.elbow)),
        (other(targets), mine(folded)),
        (mine(targets), other(folded)),
    ]
    distances = [dist(u, v) for u, v in pairs]
    arms = [
        segment_distance(*arm_i, *arm_j),
        point_segment_distance(other(pose.tip), *arm_i),
        point_segment_distance(mine(pose.tip), *arm_j),
    ]
    scalars = jnp.stack(distances[:6] + arms + distances[6:], -1) / reach
    flags = jnp.stack(
        [
            (other(priority) - mine(priority)) / 3.0,
            other(assigned),
            other(parity),
            jnp.abs(other(pose.a)) / jnp.pi,
            jnp.abs(other(pose.b)) / jnp.pi,
        ],
        -1,
    ).astype(offset.dtype)
    columns = [
        offset,
        _norm(offset),
        (other(targets) - mine(graph.centers)) / reach,
        gap,
        _norm(gap),
        scalars,
        flags,
    ]
    return jnp.where(graph.mask[..., None], jnp.concatenate(columns, -1), 0.0)


class Features(NamedTuple):
    """Model inputs of B configurations: nodes (B, n, F), edges (B, n, K, E), and the graph's
    neighbour indices (n, K) and mask (n, K) that the edges belong to."""

    nodes: jax.Array
    edges: jax.Array
    neighbour: jax.Array
    mask: jax.Array


def features(graph: SwarmGraph, targets, parity, priority, assigned) -> Features:
    """Node and edge features of a batch of configurations (targets (B, n, 2), the rest
    (B, n)); jit- and vmap-composable."""

    def one(t, par, pri, asg):
        t = t.astype(graph.centers.dtype)
        par = par.astype(t.dtype)
        pri = pri.astype(t.dtype)
        asg = asg.astype(t.dtype)
        folded = kinematics.folded_tip(graph.centers, graph.l1, graph.l2).astype(t.dtype)
        t = jnp.where(asg[:, None] > 0, t, folded)  # an unassigned robot stays folded
        pose = target_pose(graph, t, par, asg > 0)
        return (
            node_features(graph, pose, t, par, pri, asg),
            edge_features(graph, pose, t, par, pri, asg),
        )

    nodes, edges = jax.vmap(one)(targets, parity, priority, assigned)
    return Features(nodes, edges, graph.neighbour, graph.mask)
