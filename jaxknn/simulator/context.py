"""The fixed part of a run (``ControllerContext``), the synchronous state, inputs and results.

Every per-robot array is robot-major ``(n, B)``, configurations along the trailing axis, and
every per-neighbour array ``(n, K, B)`` (``K`` slots of ``interaction_slots``), so that a
neighbour gather is a row read.  ``prepare_inputs`` validates the batch-major arguments of
``simulate_batch``; ``context_arrays`` turns them into a context (targets' joint angles by
``kinematics.inverse``); ``robot_points`` and ``PairDistances`` are the geometry both orders
read; ``controller_result`` labels a final pose.
"""

from __future__ import annotations

import dataclasses
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxknn import kinematics as kin
from jaxknn.layout import adjacency_lists, padded_lists
from jaxknn.simulator.constants import CSTE_FORCE, D2_SQ, LABEL_TOL, MEAN_WINDOW, neighbour_radius

__all__ = [
    "SimulationResult",
    "ControllerContext",
    "ControllerState",
    "Inputs",
    "Points",
    "PairDistances",
    "interaction_slots",
    "prepare_inputs",
    "context_arrays",
    "controller_context",
    "initial_state",
    "robot_points",
    "controller_result",
]


class SimulationResult(NamedTuple):
    """Outcome of a batch of configurations (B configurations, n robots)."""

    converged: Array  # bool (B, n): both joints within LABEL_TOL of target after the last step
    final_angles: Array  # float32 (B, n, 2)
    steps_to_converge: Array  # int32 (B, n): updates after which it stayed converged, else -1
    min_distance: Array  # float32 (B,): closest approach of two robots' collision points
    guard_hits: Array  # int32 (B,): how often the pole guard clamped delta^2 - 1


class ControllerState(NamedTuple):
    """State of the synchronous controller between two steps; fields robot-major ``(n, B)``.

    Produced by ``initial_state`` and advanced by ``controller_step``; a pytree (``jit``,
    ``vmap`` and ``lax.scan`` carry it as is).  ``controller_result`` turns the state after the
    last step into a ``SimulationResult``.
    """

    a: Array  # float32, first joint angle (rad)
    b: Array  # float32, second joint angle (rad)
    va: Array  # float32, last commanded rate of the first joint (rad/s, unclamped)
    vb: Array
    buf_a: Array  # float32 (7, n, B) last commanded rates (reading 4)
    buf_b: Array
    mean_a: Array  # float32, "6-step mean" speeds (reading 4)
    mean_b: Array
    add_a: Array  # float32, anti-stall offsets (reading 5)
    add_b: Array
    arrived: Array  # bool (reading 8)
    yield_to: Array  # int32, -1 = attracted
    mem_pr: Array  # float32, pressure remembered while yielding
    partner: Array  # int32, -1 = no deadlock
    winner: Array  # bool, winner of its deadlock pair
    conv_since: Array  # int32, steps after which it stayed converged, -1 = not converged
    min_d2: Array  # per robot, reduced over robots at the end
    hits: Array  # int32, pole-guard clamps so far


_CONTEXT_DATA = (
    "nbr",
    "nmask",
    "cx",
    "cy",
    "tx",
    "ty",
    "at",
    "bt",
    "ops",
    "assigned",
    "opsN",
    "assignedN",
    "coefN",
    "txN",
    "tyN",
)


@partial(jax.tree_util.register_dataclass, data_fields=_CONTEXT_DATA, meta_fields=("l1", "l2"))
@dataclasses.dataclass(frozen=True)
class ControllerContext:
    """Everything a run of the controller holds fixed: geometry, targets, priorities.

    Robot-major, with the configurations along a *trailing* batch axis ``B``: per-robot
    arrays are ``(n, B)``, per-neighbour arrays ``(n, K, B)`` (``K`` neighbour slots of
    ``interaction_slots``).  A pytree whose array fields are leaves and whose arm lengths
    ``l1, l2`` are static (part of the tree structure, so they stay Python floats under
    ``jit``/``vmap``).  Build it with ``controller_context``; the ``*N`` fields are derived
    (neighbour gathers of the others) and kept so that a step does not recompute them.

    Batching: the ``B`` axis is the batch axis of one context (``controller_context`` takes
    ``B`` configurations at once).  Contexts of the same swarm can also be stacked along a new
    *leading* axis (``jax.tree.map(lambda *x: jnp.stack(x), *contexts)``, with the states
    likewise) and mapped with ``jax.vmap`` over that axis.
    """

    nbr: Array  # int32 (n, K) neighbour indices (padding = the robot itself)
    nmask: Array  # bool (n, K) valid neighbour slots
    cx: Array  # float32 (n, 1) centres, mm
    cy: Array
    tx: Array  # float32 (n, B) target tips, mm (unassigned robots: the folded tip)
    ty: Array
    at: Array  # float32 (n, B) target angles, rad (unassigned robots: 0)
    bt: Array
    ops: Array  # float32 (n, B) dataset priorities
    assigned: Array  # bool (n, B)
    opsN: Array  # float32 (n, K, B) = ops[nbr]
    assignedN: Array  # bool (n, K, B) = assigned[nbr]
    coefN: Array  # float32 (n, K, B) = (ops[nbr] + CSTE_FORCE)^2 - D2_SQ, repulsion weights
    txN: Array  # float32 (n, K, B) = tx[nbr]
    tyN: Array
    l1: float  # static, mm
    l2: float


class Inputs(NamedTuple):
    """Validated batch-major inputs of a run: ``targets (B, n, 2)``, the others ``(B, n)``."""

    centers: Array  # (n, 2) float32 (float64 for the sequential order's float64 runs)
    targets: Array
    priority: Array  # int32
    parity: Array  # int32, +1 / -1
    assigned: Array  # bool


class Points(NamedTuple):
    """Collision points of robots (mm): elbow ``j``, middle of the second arm ``m``, tip ``e``."""

    jx: Array
    jy: Array
    mx: Array
    my: Array
    ex: Array
    ey: Array

    def point(self, p: int) -> tuple[Array, Array]:
        """Point ``p`` (0 elbow, 1 mid-arm, 2 tip) as ``(x, y)``."""
        return self[2 * p], self[2 * p + 1]


class PairDistances:
    """Differences ``own point p - neighbour point q`` and their squares, computed on demand.

    ``own`` and ``nbr`` broadcast against each other (the synchronous step: ``(n, 1, B)``
    against ``(n, K, B)``; a sequential turn: ``(B,)`` against ``(K, B)``).  ``pair(p, q)``
    is ``(dx, dy, d^2)``, ``dist2(p, q)`` its last entry (``p, q``: 0 elbow, 1 mid, 2 tip).
    """

    def __init__(self, own: Points, nbr: Points):
        self.own, self.nbr = own, nbr
        self._cache: dict[tuple[int, int], tuple[Array, Array, Array]] = {}

    def pair(self, p: int, q: int) -> tuple[Array, Array, Array]:
        if (p, q) not in self._cache:
            (ox, oy), (nx, ny) = self.own.point(p), self.nbr.point(q)
            dx, dy = ox - nx, oy - ny
            self._cache[p, q] = (dx, dy, dx * dx + dy * dy)
        return self._cache[p, q]

    def dist2(self, p: int, q: int) -> Array:
        return self.pair(p, q)[2]


# (own, neighbour) point pairs of the repulsion (tip-tip, tip-mid, mid-mid) and of min_distance
REPULSION_PAIRS = ((2, 2), (2, 1), (1, 1))
APPROACH_PAIRS = ((2, 2), (2, 1), (1, 1), (1, 2))


def interaction_slots(centers: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Padded interaction lists: every robot whose centre is closer than ``radius``.

    Returns ``idx (n, K)`` int32 (ascending robot index, padding = the robot itself) and
    ``mask (n, K)`` bool, with ``K = max(1, largest count)``; robots without neighbours work.
    Adjacency is ``layout.adjacency_lists`` with no margin (``margin=0``).
    """
    return padded_lists(adjacency_lists(centers, radius, margin=0.0))


def prepare_inputs(
    targets, centers, priority=None, parity=None, assigned=None
) -> tuple[Inputs, np.ndarray]:
    """Validated inputs of ``simulate_batch`` / ``controller_context`` (defaults: priority 1,
    parity +1, every robot assigned), and the centres as float64 NumPy."""
    targets = jnp.asarray(targets, jnp.float32)
    if targets.ndim != 3 or targets.shape[-1] != 2:
        raise ValueError(f"targets must have shape (B, n, 2), got {targets.shape}")
    B, n, _ = targets.shape
    centers_np = np.asarray(centers, np.float64)
    if centers_np.shape != (n, 2):
        raise ValueError(f"centers must have shape ({n}, 2), got {centers_np.shape}")

    def opt(x, default, dtype):
        if x is None:
            return jnp.full((B, n), default, dtype)
        x = jnp.asarray(x, dtype)
        if x.shape != (B, n):
            raise ValueError(f"expected shape ({B}, {n}), got {x.shape}")
        return x

    inputs = Inputs(
        centers=jnp.asarray(centers_np, jnp.float32),
        targets=targets,
        priority=opt(priority, 1, jnp.int32),
        parity=opt(parity, 1, jnp.int32),
        assigned=opt(assigned, True, bool),
    )
    return inputs, centers_np


def context_arrays(nbr: Array, nmask: Array, x: Inputs, *, l1: float, l2: float):
    """``ControllerContext`` of batch-major ``Inputs`` and the neighbour slots ``nbr, nmask``."""
    c = x.centers
    folded = kin.folded_tip(c, l1, l2)
    tgt = jnp.where(x.assigned[..., None], x.targets.astype(c.dtype), folded[None])
    at, bt = kin.inverse(c[None], tgt, l1, l2, x.parity)
    at = jnp.where(x.assigned, at, 0.0).T
    bt = jnp.where(x.assigned, bt, 0.0).T
    tx, ty, ops, assigned = tgt[..., 0].T, tgt[..., 1].T, x.priority.astype(c.dtype).T, x.assigned.T
    opsN = ops[nbr]  # (n, K, B)
    return ControllerContext(
        nbr=nbr,
        nmask=nmask,
        cx=c[:, 0:1],
        cy=c[:, 1:2],
        tx=tx,
        ty=ty,
        at=at,
        bt=bt,
        ops=ops,
        assigned=assigned,
        opsN=opsN,
        assignedN=assigned[nbr],
        coefN=(opsN + CSTE_FORCE) ** 2 - D2_SQ,
        txN=tx[nbr],
        tyN=ty[nbr],
        l1=float(l1),
        l2=float(l2),
    )


_context_jit = jax.jit(context_arrays, static_argnames=("l1", "l2"))


def controller_context(
    targets: np.ndarray | Array,
    centers: np.ndarray | Array,
    l1: float,
    l2: float,
    priority: np.ndarray | Array | None = None,
    parity: np.ndarray | Array | None = None,
    assigned: np.ndarray | Array | None = None,
) -> ControllerContext:
    """The fixed part of a run of ``B`` configurations, for ``controller_step``.

    Arguments as ``simulate_batch``: ``targets (B, n, 2)`` mm; ``centers (n, 2)``;
    ``priority (B, n)`` 1..4 (default 1); ``parity (B, n)`` +1 / -1 (default +1);
    ``assigned (B, n)`` bool (default True).  ``centers``, ``l1`` and ``l2`` must be concrete
    (the neighbour lists are built with NumPy); ``targets``, ``priority``, ``parity`` and
    ``assigned`` may be traced.  The result is robot-major: configurations along the trailing
    axis (see ``ControllerContext``).
    """
    inputs, centers_np = prepare_inputs(targets, centers, priority, parity, assigned)
    nbr, nmask = interaction_slots(centers_np, neighbour_radius(l1, l2))
    return _context_jit(jnp.asarray(nbr), jnp.asarray(nmask), inputs, l1=float(l1), l2=float(l2))


def initial_state(context: ControllerContext) -> ControllerState:
    """The state before the first step: all robots folded (angles 0), at rest, attracted."""
    shape = context.tx.shape
    zero = jnp.zeros(shape, jnp.float32)
    rates = jnp.zeros((MEAN_WINDOW + 1, *shape), jnp.float32)
    none = jnp.full(shape, -1, jnp.int32)
    no = jnp.zeros(shape, bool)
    return ControllerState(
        a=zero,
        b=zero,
        va=zero,
        vb=zero,
        buf_a=rates,
        buf_b=rates,
        mean_a=zero,
        mean_b=zero,
        add_a=zero,
        add_b=zero,
        arrived=no,
        yield_to=none,
        mem_pr=zero,
        partner=none,
        winner=no,
        conv_since=none,
        min_d2=jnp.full(shape, jnp.inf, jnp.float32),
        hits=jnp.zeros(shape, jnp.int32),
    )


def robot_points(ctx: ControllerContext, a: Array, b: Array) -> Points:
    """Elbow, mid-arm and tip of every robot at joint angles ``a, b (n, B)`` (``kinematics``)."""
    c = jnp.stack([jnp.broadcast_to(ctx.cx, a.shape), jnp.broadcast_to(ctx.cy, a.shape)], -1)
    l1, l2 = ctx.l1, ctx.l2
    pts = (kin.elbow(c, a, l1), kin.mid_arm(c, a, b, l1, l2), kin.forward(c, a, b, l1, l2))
    return Points(*(p[..., axis] for p in pts for axis in (0, 1)))


def closest_approach(min_d2: Array, d: PairDistances, real: Array, axis: int) -> Array:
    """``min_d2`` lowered to the closest tip / mid-arm approach to a real neighbour slot."""
    for p, q in APPROACH_PAIRS:
        min_d2 = jnp.minimum(min_d2, jnp.min(jnp.where(real, d.dist2(p, q), jnp.inf), axis=axis))
    return min_d2


def controller_result(context: ControllerContext, state: ControllerState) -> SimulationResult:
    """Labels and statistics of ``state`` after the last step, batch-major like ``simulate_batch``.

    Adds the final pose to the closest approach and applies the ``LABEL_TOL`` criterion.
    """
    ctx, s = context, state
    own = robot_points(ctx, s.a, s.b)
    d = PairDistances(Points(*(x[:, None] for x in own)), Points(*(x[ctx.nbr] for x in own)))
    dmin2 = closest_approach(s.min_d2, d, ctx.nmask[:, :, None], axis=1)
    conv = (jnp.abs(s.a - ctx.at) < LABEL_TOL) & (jnp.abs(s.b - ctx.bt) < LABEL_TOL)
    steps = jnp.where(conv, s.conv_since, -1)
    return SimulationResult(
        converged=conv.T,
        final_angles=jnp.stack([s.a.T, s.b.T], axis=-1),
        steps_to_converge=steps.T.astype(jnp.int32),
        min_distance=jnp.sqrt(jnp.min(dmin2, axis=0)),
        guard_hits=jnp.sum(s.hits, axis=0, dtype=jnp.int32),
    )
