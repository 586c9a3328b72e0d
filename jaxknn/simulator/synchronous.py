"""The synchronous update order: every robot reads step ``t`` of every flag (reading 9).

``controller_step`` composes named stages, each a pure function of the context, the step's
geometry and the flags of the priority layer (``Layer``):

1. ``step_geometry``: every robot's points and tip Jacobian (``kinematics``), its neighbours'
   points, and the point-pair distances between them (shared by all stages);
2. the priority layer, in the order of reading 9: ``arrival`` (reading 8), ``end_deadlocks``
   and ``new_deadlocks`` (reading 12), ``yielding`` (reading 10) with ``chain_release``
   (reading 11) and ``mutual_pairs``;
3. ``rates``: attraction and repulsion, ``loser_push`` (with the layer), ``stall``: the
   anti-stall rule;
4. ``move``: velocity shaping, integration with joint limits (reading 3), speed memories.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array, lax

from jaxknn import kinematics as kin
from jaxknn.simulator import rules
from jaxknn.simulator.constants import (
    A_LIMITS,
    B_LIMITS,
    CHAIN_DEPTH,
    DEADLOCK_FROM_STEP,
    DT,
    K_REP,
    STALL_FAR,
    STALL_SPEED,
    STATUS_MARGIN,
    STATUS_ZONE,
    STOP_DEADLOCK,
    Z_OFF,
    Z_ON,
    AntiStall,
    check_anti_stall,
)
from jaxknn.simulator.context import (
    ControllerContext,
    ControllerState,
    Inputs,
    PairDistances,
    Points,
    SimulationResult,
    closest_approach,
    context_arrays,
    controller_result,
    initial_state,
    robot_points,
)

__all__ = ["controller_step", "simulate_synchronous", "Layer", "StepGeometry"]


class Layer(NamedTuple):
    """The flags of the synchronous priority layer, ``(n, B)`` each."""

    arrived: Array  # bool
    yield_to: Array  # int32, -1 = attracted
    mem_pr: Array  # float32, pressure remembered while yielding
    partner: Array  # int32, -1 = no deadlock
    winner: Array  # bool


class StepGeometry(NamedTuple):
    """Positions at step t: own points ``(n, B)``, neighbours' ``(n, K, B)``, their distances."""

    own: Points
    nbr: Points
    d: PairDistances  # own point p (as (n, 1, B)) - neighbour point q
    jac: kin.TipJacobian  # tip Jacobians, (n, B) per entry
    slots: Array  # int32 (n, K, B) neighbour indices
    real: Array  # bool (n, K, 1) real slots
    ridx: Array  # int32 (n, 1) robot indices


def take(x: Array, idx: Array) -> Array:
    """``x[idx[r, b], b]`` for robot-major ``(n, B)`` arrays."""
    return jnp.take_along_axis(x, idx, axis=0)


def first_slot(mask: Array, slots: Array) -> tuple[Array, Array]:
    """The lowest slot where ``mask (n, K, B)`` holds: ``(any, its robot index)``, ``(n, B)``."""
    k = mask.shape[1]
    kslot = jnp.arange(k, dtype=jnp.int32)[None, :, None]
    first = jnp.min(jnp.where(mask, kslot, k), axis=1)
    found = first < k
    first = jnp.minimum(first, k - 1)
    return found, jnp.take_along_axis(slots, first[:, None], 1)[:, 0]


def step_geometry(ctx: ControllerContext, s: ControllerState) -> StepGeometry:
    """Stage 1: the points of every robot and of its neighbours, and their distances."""
    own = robot_points(ctx, s.a, s.b)
    nbr = Points(*(x[ctx.nbr] for x in own))
    d = PairDistances(Points(*(x[:, None] for x in own)), nbr)
    n, batch = ctx.tx.shape
    slots = jnp.broadcast_to(ctx.nbr[:, :, None], (*ctx.nbr.shape, batch))
    jac = kin.tip_jacobian_columns(s.a, s.b, ctx.l1, ctx.l2)
    ridx = jnp.arange(n, dtype=jnp.int32)[:, None]
    return StepGeometry(own, nbr, d, jac, slots, ctx.nmask[:, :, None], ridx)


def end_deadlocks(ctx: ControllerContext, g: StepGeometry, f: Layer) -> Layer:
    """Reading 12, end of a pair (from the winner's side): the geometric test no longer says
    deadlock, both arrived, the closest parts more than 12.8 mm apart, or the pair is no longer
    mutual; a loser that yielded to the winner is released."""
    own = rules.Pts(*g.own, ctx.tx, ctx.ty)
    has_p = f.partner >= 0
    pidx = jnp.where(has_p, f.partner, g.ridx)
    other = rules.Pts(*(take(v, pidx) for v in own))
    mutual = has_p & (take(f.partner, pidx) == g.ridx)
    winner = rules.Pts(*(jnp.where(f.winner, u, v) for u, v in zip(own, other, strict=True)))
    loser = rules.Pts(*(jnp.where(f.winner, v, u) for u, v in zip(own, other, strict=True)))
    dead, _, close2 = rules.deadlock_geometry(winner, loser)
    end = ~dead | (f.arrived & take(f.arrived, pidx)) | (close2 > STOP_DEADLOCK**2) | ~mutual
    ended = has_p & end
    yield_to = jnp.where(ended & (f.yield_to == f.partner), -1, f.yield_to)
    partner = jnp.where(ended, -1, f.partner)
    return f._replace(
        yield_to=yield_to,
        mem_pr=jnp.where(yield_to < 0, 0.0, f.mem_pr),
        partner=partner,
        winner=f.winner & (partner >= 0),
    )


def new_deadlocks(
    ctx: ControllerContext, g: StepGeometry, f: Layer, mean_b: Array, t: Array
) -> Layer:
    """Reading 12, new pairs of equal priorities: each free robot picks its lowest-slot
    candidate, a pair forms when the choice is mutual, and the one farther from its target
    (tie: lower index) wins."""
    free = (f.partner < 0) & ctx.assigned & (f.yield_to < 0)
    slow = jnp.abs(mean_b) < STALL_SPEED
    slow_both = slow[:, None] & slow[ctx.nbr]
    own = rules.Pts(*(v[:, None, :] for v in (*g.own, ctx.tx, ctx.ty)))
    dead_i, dead_j, close2 = rules.deadlock_geometry(
        own, rules.Pts(*g.nbr, ctx.txN, ctx.tyN), g.d.dist2
    )
    z2 = jnp.float32(Z_ON * Z_ON)
    touch_ij = (g.d.dist2(2, 0) < z2) & (g.d.dist2(2, 1) < z2)
    touch_ji = (g.d.dist2(0, 2) < z2) & (g.d.dist2(1, 2) < z2)
    base = g.real & free[:, None] & free[ctx.nbr] & (ctx.ops[:, None] == ctx.opsN)
    base = base & (t > DEADLOCK_FROM_STEP) & (close2 <= STOP_DEADLOCK**2)
    cand = base & (
        ((~f.arrived)[:, None] & (slow_both | touch_ij) & dead_i)
        | ((~f.arrived[ctx.nbr]) & (slow_both | touch_ji) & dead_j)
    )
    found, chosen = first_slot(cand, g.slots)
    choice = jnp.where(found, chosen, -1)
    cidx = jnp.where(found, choice, g.ridx)
    form = found & (take(choice, cidx) == g.ridx)
    to_target = jnp.sqrt((g.own.ex - ctx.tx) ** 2 + (g.own.ey - ctx.ty) ** 2)
    other = take(to_target, cidx)
    win = (to_target > other) | ((to_target == other) & (g.ridx < choice))
    return f._replace(
        partner=jnp.where(form, choice, f.partner), winner=jnp.where(form, win, f.winner)
    )


def yielding(ctx: ControllerContext, g: StepGeometry, f: Layer) -> tuple[Layer, Array]:
    """Reading 10: each robot yields to the eligible neighbour of highest pressure above its
    own resistance (ties: lowest slot), or keeps yielding to the same robot, or stops; one that
    yields to a third robot leaves its pair.  Returns the flags and who stopped yielding."""
    was = f.yield_to >= 0
    zone = jnp.where(was, STATUS_ZONE + STATUS_MARGIN, STATUS_ZONE)[:, None]
    d2 = g.d.dist2
    dz = jnp.minimum(
        jnp.minimum(jnp.minimum(d2(0, 2), d2(0, 1)), jnp.minimum(d2(1, 2), d2(1, 1))),
        jnp.minimum(d2(2, 2), d2(2, 1)),
    )
    was_n = was[ctx.nbr]
    eligible = g.real & (dz < zone * zone) & ctx.assignedN & (~f.arrived[ctx.nbr] | was_n)
    eligible = eligible & ctx.assigned[:, None]
    pseudo = ctx.ops + f.winner.astype(jnp.float32)
    is_partner = g.slots == f.partner[:, None, :]
    pressure = jnp.where(was_n, f.mem_pr[ctx.nbr], jnp.where(is_partner, pseudo[ctx.nbr], ctx.opsN))
    stay = was & (eligible & (g.slots == f.yield_to[:, None, :])).any(axis=1)
    resist = jnp.where(
        stay[:, None], f.mem_pr[:, None], jnp.where(is_partner, pseudo[:, None], ctx.ops[:, None])
    )
    press = eligible & (pressure > resist)
    pm = jnp.where(press, pressure, -jnp.inf)
    best = jnp.max(pm, axis=1)
    found, chosen = first_slot(press & (pm == best[:, None]), g.slots)
    new_y = jnp.where(found, chosen, jnp.where(stay, f.yield_to, -1))
    new_mem = jnp.where(found, best, jnp.where(stay, f.mem_pr, 0.0))
    partner = jnp.where((new_y >= 0) & (new_y != f.partner), -1, f.partner)
    return f._replace(yield_to=new_y, mem_pr=new_mem, partner=partner), was & (new_y < 0)


def chain_release(before: Layer, f: Layer, released: Array, ridx: Array) -> Layer:
    """Reading 11: a robot still yielding to the robot it yielded to ``before`` this step is
    released when that robot was released, ``CHAIN_DEPTH`` levels deep."""
    yield_to, mem_pr = f.yield_to, f.mem_pr
    for _ in range(CHAIN_DEPTH):
        yields = yield_to >= 0
        rel = yields & take(released, jnp.where(yields, yield_to, ridx))
        rel = rel & (yield_to == before.yield_to)
        yield_to = jnp.where(rel, -1, yield_to)
        mem_pr = jnp.where(rel, 0.0, mem_pr)
        released = released | rel
    return f._replace(yield_to=yield_to, mem_pr=mem_pr)


def mutual_pairs(f: Layer, ridx: Array) -> Layer:
    """A deadlock pair whose partner no longer points back is dropped."""
    has_p = f.partner >= 0
    pidx = jnp.where(has_p, f.partner, ridx)
    partner = jnp.where(has_p & (take(f.partner, pidx) == ridx), f.partner, -1)
    return f._replace(partner=partner, winner=f.winner & (partner >= 0))


def priority_layer_update(
    ctx: ControllerContext, g: StepGeometry, f: Layer, mean_b: Array, t: Array
) -> Layer:
    """Reading 9's order: end of deadlocks, new deadlocks, yielding, chain release, mutual."""
    f = new_deadlocks(ctx, g, end_deadlocks(ctx, g, f), mean_b, t)
    after, released = yielding(ctx, g, f)
    return mutual_pairs(chain_release(f, after, released, g.ridx), g.ridx)


def rates(
    ctx: ControllerContext, g: StepGeometry, f: Layer, attracted: Array, a: Array, b: Array
) -> tuple[Array, Array, Array]:
    """Attraction (off while yielding and for a pair's loser) and repulsion ``0.2 J^T F``.
    Returns ``(va, vb, guard hits)``."""
    loser = (f.partner >= 0) & ~f.winner
    pseudo = ctx.ops + f.winner.astype(jnp.float32)
    va, vb = rules.attraction(a - ctx.at, b - ctx.bt, pseudo, attracted & ~loser & ctx.assigned)
    off = f.arrived[ctx.nbr] & attracted[ctx.nbr]
    zone2 = jnp.where(off, jnp.float32(Z_OFF * Z_OFF), jnp.float32(Z_ON * Z_ON))
    fx, fy, hits = rules.repulsion(g.d, g.real, zone2, ctx.coefN, axis=1)
    ra, rb = g.jac.transpose_times(fx, fy)
    return va + K_REP * ra, vb + K_REP * rb, hits


def loser_push(
    ctx: ControllerContext, g: StepGeometry, f: Layer, va: Array, vb: Array
) -> tuple[Array, Array]:
    """Reading 12: the loser of a pair is pushed from the winner's target."""
    loser = (f.partner >= 0) & ~f.winner
    pidx = jnp.where(f.partner >= 0, f.partner, g.ridx)
    away_a, away_b = rules.away_from_winner(
        take(ctx.tx, pidx) - g.own.ex, take(ctx.ty, pidx) - g.own.ey, g.jac
    )
    return jnp.where(loser, va + away_a, va), jnp.where(loser, vb + away_b, vb)


def stall(
    ctx: ControllerContext, s: ControllerState, va: Array, vb: Array, anti_stall: AntiStall
) -> tuple[Array, Array, Array, Array]:
    """Reading 5 on both joints (``"original"``) or on the second only (``"second_joint"``).
    Returns ``(va, vb, add_a, add_b)``."""
    far = jnp.abs(s.b - ctx.bt) > STALL_FAR
    add_a = s.add_a
    if anti_stall == "original":
        va, add_a = rules.anti_stall(va, s.mean_a, s.add_a, far)
    vb, add_b = rules.anti_stall(vb, s.mean_b, s.add_b, far)
    return va, vb, add_a, add_b


def move(
    ctx: ControllerContext,
    s: ControllerState,
    va: Array,
    vb: Array,
    t: Array,
    symmetric_dead_band: bool,
) -> ControllerState:
    """Velocity shaping, the move to step t + 1 (joint limits, reading 3), the speed memories
    (reading 4) and the convergence record; the layer's fields are left to the caller."""
    va, vb = rules.shape_rates(va, vb, s.va, s.vb, ctx.assigned, t, symmetric_dead_band)
    a = jnp.clip(s.a + DT * va, *A_LIMITS)
    b = jnp.clip(s.b + DT * vb, *B_LIMITS)
    buf_a, mean_a = rules.speed_memory(s.buf_a, s.mean_a, va, t)
    buf_b, mean_b = rules.speed_memory(s.buf_b, s.mean_b, vb, t)
    since = rules.converged_since(s.conv_since, a, b, ctx.at, ctx.bt, t)
    return s._replace(
        a=a,
        b=b,
        va=va,
        vb=vb,
        buf_a=buf_a,
        buf_b=buf_b,
        mean_a=mean_a,
        mean_b=mean_b,
        conv_since=since,
    )


def controller_step(
    context: ControllerContext,
    state: ControllerState,
    t: Array | int,
    *,
    priority_layer: bool = True,
    symmetric_dead_band: bool = False,
    anti_stall: AntiStall = "original",
) -> ControllerState:
    """One synchronous update of 0.25 s of the whole swarm: ``state`` at step ``t`` -> ``t + 1``.

    A pure function (no side effects, no Python state), traceable under the user's ``jit``,
    ``vmap`` and ``lax.scan``; ``t`` is the 0-based step index (an int32 scalar, may be traced).
    ``simulate_batch(order="synchronous")`` is exactly ``lax.scan`` of this function over
    ``t = 0..n_steps-1`` from ``initial_state(context)``, followed by ``controller_result``::

        step = lambda s, t: (controller_step(ctx, s, t), None)
        s, _ = lax.scan(step, initial_state(ctx), jnp.arange(N_STEPS, dtype=jnp.int32))
        result = controller_result(ctx, s)

    ``priority_layer``, ``symmetric_dead_band`` and ``anti_stall`` (``"original"`` or
    ``"second_joint"``) are static Python options, as in ``simulate_batch``.  Shapes follow
    ``ControllerContext``: robot-major ``(n, B)``, configurations along the trailing axis.
    """
    check_anti_stall(anti_stall)
    ctx, s, t = context, state, jnp.asarray(t, jnp.int32)
    g = step_geometry(ctx, s)
    arrived = rules.arrival(jnp.abs(s.b - ctx.bt), s.arrived, s.yield_to < 0) & ctx.assigned
    f = Layer(arrived, s.yield_to, s.mem_pr, s.partner, s.winner)
    if priority_layer:
        f = priority_layer_update(ctx, g, f, s.mean_b, t)
        attracted = f.yield_to < 0
    else:
        attracted = jnp.ones_like(arrived)
    va, vb, hits = rates(ctx, g, f, attracted, s.a, s.b)
    if priority_layer:
        va, vb = loser_push(ctx, g, f, va, vb)
    va, vb, add_a, add_b = stall(ctx, s, va, vb, anti_stall)
    s = move(ctx, s, va, vb, t, symmetric_dead_band)
    return s._replace(
        add_a=add_a,
        add_b=add_b,
        arrived=f.arrived,
        yield_to=f.yield_to,
        mem_pr=f.mem_pr,
        partner=f.partner,
        winner=f.winner,
        min_d2=closest_approach(s.min_d2, g.d, g.real, 1),
        hits=s.hits + hits,
    )


_STATIC = ("l1", "l2", "priority_layer", "n_steps", "symmetric_dead_band", "anti_stall")


@partial(jax.jit, static_argnames=_STATIC)
def simulate_synchronous(
    nbr: Array, nmask: Array, inputs: Inputs, *, l1: float, l2: float, n_steps: int, **options
) -> SimulationResult:
    """Scan ``controller_step`` over ``n_steps`` steps and label the final pose; ``options``
    are ``controller_step``'s."""
    ctx = context_arrays(nbr, nmask, inputs, l1=l1, l2=l2)

    def step(s: ControllerState, t: Array) -> tuple[ControllerState, None]:
        return controller_step(ctx, s, t, **options), None

    s, _ = lax.scan(step, initial_state(ctx), jnp.arange(n_steps, dtype=jnp.int32))
    return controller_result(ctx, s)
