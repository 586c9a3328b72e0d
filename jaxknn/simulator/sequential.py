"""The controller in the original's update order: robot by robot, every flag in place.

The original (``path_generator.py`` / ``pa_dnf.py`` of the MOONS code) loops over the robots in
layout order within each time step.  Robot ``i`` reads every neighbour's *position* at step
``t`` (positions are written to ``t + 1``), but the flags of the priority layer (attracted,
yielding to, remembered pressure, arrived, deadlock pair, pseudo-priority, repulsive target)
and the neighbours' mean speeds as they stand when its turn comes: already updated for robots
``< i``, not yet for robots ``> i``; and robot ``i``'s own update changes its neighbours'
flags in place.  Within one robot, the neighbours are visited one by one in the original's
order (the near ring, then the far ones, each by row then column), and each visit runs, in
order: new deadlock, end of deadlock, status change, repulsion zone, arrived, release.

A step (``step``) is ``layer_pass`` then ``advance``:

1. ``layer_pass``: the points of every robot at step t (``context.robot_points``), then
   ``lax.scan`` over the robots in layout order; each turn (``_turn``) computes its
   ``slot_geometry`` (distances and the deadlock test against its neighbour slots, which
   depend on positions only), visits the slots in order (``_visit`` in a ``fori_loop``),
   releases its yielders and sums its repulsion (``rules.repulsion``) with the zones its
   visits chose.  Everything is vectorised over the configurations (the trailing axis ``B``).
2. ``advance``: rates from the flags each robot had at the end of its own turn, velocity
   shaping, integration (all robots at once; rates never feed back into the layer within a
   step, so this is exact).  The rules it applies are ``jaxknn.simulator.rules``', the same
   functions as the synchronous order's.

Readings of this mode (numbers continue ``jaxknn.simulator.controller``'s):

16. Joint angles are integrated without clamping, as the original.
17. The release of robots that yielded to a robot that stops yielding (the original's depth-
    first ``firstDepth_StatusChange_ChainPositioner``, one branch) runs once at the end of that
    robot's turn rather than at the neighbour visit where it stopped, to ``CHAIN_DEPTH_SEQ``
    levels; the first level is the first neighbour (in visit order) yielding to it.
18. The original calls its status change up to six times per neighbour (one per pair of
    points in the zone); the calls after the first change nothing, so it runs once when any
    pair is in the zone (6.8 mm, 7.8 mm while yielding).
19. Unassigned robots take no part in the layer (reading 13) and repel with zone 7.5 mm.

Re-checked against the original, rule by rule (what it does that is odd, done the same here):
joint limits are never clamped; the dead band zeroes every negative rate above -v_min
(``saturate_min``'s second branch is unreachable); the rise/fall rule acts only from
``|v_prev| >= v_min``; "arrived" is re-evaluated at every neighbour visit, after the status
change, with its 0.025 / 0.035 rad hysteresis; a deadlock forms from the agent's side only
(the agent not arrived; no distance limit, so two slow robots far apart can pair for one
visit), the agent wins ties; a pair ends from its winner's side, and a neighbour that yielded
to the winner is attracted again with its memory kept; a robot leaving a pair for a third
robot releases the first neighbour in *any* pair (``reset_status_FromDeadlockSituationToNone``
breaks at the first); the status flag ``flagStatus`` carries over from one neighbour visit to
the next; the repulsion weighs a neighbour by its dataset priority, not its pseudo-priority.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array, lax

from jaxknn import kinematics as kin
from jaxknn.compat import enable_x64
from jaxknn.layout import adjacency_lists, padded_lists
from jaxknn.simulator import constants as const
from jaxknn.simulator import rules
from jaxknn.simulator.constants import Precision, check_precision
from jaxknn.simulator.context import (
    ControllerContext,
    Inputs,
    PairDistances,
    Points,
    SimulationResult,
    closest_approach,
    context_arrays,
    controller_result,
    prepare_inputs,
    robot_points,
)

CHAIN_DEPTH_SEQ = 8
NEAR_FACTOR = 1.25  # a neighbour closer than this many lattice pitches is "near"


def original_neighbour_order(centers: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Neighbour slots in the original's visiting order, padded with the robot itself.

    ``PositionerGrid._define_neighbours`` lists the near ring first and the far neighbours
    after it, each in its offset table's order, which on the hexagonal grid is by row
    (increasing y), then by column (increasing x).  Near: centre distance below
    ``NEAR_FACTOR`` times the smallest one in the layout.  Returns ``idx (n, K)`` int32 and
    ``mask (n, K)`` bool as ``context.interaction_slots`` (the same robots, in another order).
    """
    c = np.asarray(centers, np.float64)
    d = np.sqrt(((c[:, None, :] - c[None, :, :]) ** 2).sum(-1))
    lists = adjacency_lists(c, radius, margin=0.0)
    pitch = min((float(d[i, js].min()) for i, js in enumerate(lists) if len(js)), default=1.0)
    orders = []
    for i, js in enumerate(lists):
        row = np.round((c[js, 1] - c[i, 1]) / (0.25 * pitch))
        far = d[i, js] >= NEAR_FACTOR * pitch
        orders.append(js[np.lexsort((c[js, 0] - c[i, 0], row, far))])
    return padded_lists(orders)


class SequentialContext(NamedTuple):
    """The fixed part of a run: ``base`` (neighbour slots in visiting order, self-padded) and
    the slots of the flag arrays, ``flag_nbr (n + 1, K)`` padded with the spare row ``n``."""

    base: ControllerContext
    flag_nbr: Array
    flag_real: Array


class Flags(NamedTuple):
    """The priority layer's flags, ``(n + 1, B)`` (row ``n`` is a spare for padded slots)."""

    attracted: Array  # bool, statusForceAttr == ON
    yield_to: Array  # int32, statusMemID: the robot it yields to, -1 none
    mem_pr: Array  # float32, statusMemPr
    moving: Array  # bool, statusArr == ON (not arrived)
    pair: Array  # int32, statusDeadlock_sp: 0 none, else 1 + the robot that formed the pair
    pseudo: Array  # float32, pseudo_priority
    rt_x: Array  # float32, repulsiveTarget (mm)
    rt_y: Array


class Motion(NamedTuple):
    """Joint state and speed memories, ``(n, B)`` (buffers ``(7, n, B)``)."""

    a: Array
    b: Array
    va: Array
    vb: Array
    buf_a: Array
    buf_b: Array
    mean_a: Array
    mean_b: Array
    add_a: Array
    add_b: Array
    conv_since: Array
    min_d2: Array
    hits: Array


class SequentialState(NamedTuple):
    motion: Motion
    flags: Flags


class SlotGeometry(NamedTuple):
    """Robot i against each neighbour slot, ``(K, B)``, from the positions at step t."""

    dead: Array  # bool: the original's deadlock test with i as the agent
    apart: Array  # bool: closest parts more than STOP_DEADLOCK apart
    touching: Array  # bool: j's elbow and mid-arm both within Z_ON of i's tip
    zone2: Array  # squared closest distance of i's points to j's tip or mid-arm
    d: PairDistances  # i's points - j's points


class Visit(NamedTuple):
    """What robot ``i``'s turn reads, one row of the scan (per-neighbour arrays ``(K, B)``)."""

    i: Array
    nbr: Array  # (K,) flag rows of the neighbours
    real: Array  # (K,) bool
    slots: Array  # (K,) geometry rows of the neighbours (padding: i itself)
    inter: Array  # (K, B) bool: both assigned, a real slot
    coef_n: Array  # (K, B) repulsion weights (p_j + 6.2)^2 - 9
    ops: Array  # (B,) own dataset priority
    ops_n: Array
    berr: Array  # (B,) |b - b*|
    slow: Array  # (B,) own second-joint mean speed below STALL_SPEED (old mean)
    slow_n: Array  # neighbours', as they stand at i's turn
    to_target: Array
    to_target_n: Array
    tx: Array
    ty: Array
    tx_n: Array
    ty_n: Array
    assigned: Array


class TurnResult(NamedTuple):
    """Robot ``i``'s flags at the end of its own turn, and the zones its visits chose."""

    attracted: Array
    pair: Array
    pseudo: Array
    rt_x: Array
    rt_y: Array
    fx: Array  # the repulsion F on i (mm^-3, before J^T)
    fy: Array
    hits: Array
    min_d2: Array


def slot_geometry(own: Points, nbr: Points, v: Visit) -> SlotGeometry:
    """Stage 1 of a turn: distances and the deadlock test of robot i (``own``, rows ``(B,)``)
    against its neighbour slots (``nbr``, ``(K, B)``)."""
    d = PairDistances(own, nbr)
    me = rules.Pts(*own, v.tx, v.ty)
    them = rules.Pts(*nbr, v.tx_n, v.ty_n)
    dead, _, close2 = rules.deadlock_geometry(me, them, d.dist2)
    real = v.real[:, None]
    z_on2 = const.Z_ON * const.Z_ON
    touching = (d.dist2(2, 0) < z_on2) & (d.dist2(2, 1) < z_on2)
    zone2 = jnp.min(jnp.stack([d.dist2(p, q) for p in (0, 1, 2) for q in (2, 1)]), axis=0)
    return SlotGeometry(
        dead & real, (close2 > const.STOP_DEADLOCK**2) & real, touching & real, zone2, d
    )


def _repulsion(g: SlotGeometry, v: Visit, zone_off: Array) -> tuple[Array, Array, Array, Array]:
    """The repulsion on robot i (``rules.repulsion``) with the zone each visit chose (3.5 mm
    from an arrived, attracted neighbour, else 7.5 mm), and the closest approach of tips and
    mid-arms.  Returns ``(fx, fy, hits, min_d2)``, ``(B,)`` each."""
    real = v.real[:, None]
    zone2 = jnp.where(zone_off, const.Z_OFF * const.Z_OFF, const.Z_ON * const.Z_ON)
    fx, fy, hits = rules.repulsion(g.d, real, zone2, v.coef_n, axis=0)
    return fx, fy, hits, closest_approach(jnp.inf, g.d, real, axis=0)


def _new_deadlock(
    me: Flags, you: Flags, v: Visit, g: SlotGeometry, k: int, t: Array
) -> tuple[Flags, Flags]:
    """``localize_deadlock``: equal priorities, both attracted, in no pair, i not arrived, from
    step 11; slow (both second-joint means below 0.08 rad/s) or touching; and the geometric
    test says deadlock.  The one farther from its target (ties: i) wins: pseudo-priority + 1,
    and the loser's repulsive target is the winner's target."""
    slow = v.slow & v.slow_n[k]
    form = (
        v.inter[k]
        & (t > const.DEADLOCK_FROM_STEP)
        & me.moving
        & me.attracted
        & you.attracted
        & (v.ops == v.ops_n[k])
        & (me.pair == 0)
        & (you.pair == 0)
        & (slow | g.touching[k])
        & g.dead[k]
    )
    i_wins = ~(v.to_target < v.to_target_n[k])
    pid = (v.i + 1).astype(jnp.int32)
    me = me._replace(
        pair=jnp.where(form, pid, me.pair),
        pseudo=jnp.where(form & i_wins, v.ops + 1.0, me.pseudo),
        rt_x=jnp.where(form & ~i_wins, v.tx_n[k], me.rt_x),
        rt_y=jnp.where(form & ~i_wins, v.ty_n[k], me.rt_y),
    )
    you = you._replace(
        pair=jnp.where(form, pid, you.pair),
        pseudo=jnp.where(form & ~i_wins, v.ops_n[k] + 1.0, you.pseudo),
        rt_x=jnp.where(form & i_wins, v.tx, you.rt_x),
        rt_y=jnp.where(form & i_wins, v.ty, you.rt_y),
    )
    return me, you


def _end_deadlock(me: Flags, you: Flags, v: Visit, g: SlotGeometry, k: int) -> tuple[Flags, Flags]:
    """Stopping criteria, seen from i when it is the winner of the pair it shares with j: the
    pair ends when the test no longer says deadlock, both arrived, or they are apart; a j that
    yielded to i is attracted again (its memory is kept, as the original)."""
    check = v.inter[k] & (me.pair == you.pair) & (me.pseudo > v.ops)
    end = check & (~g.dead[k] | (~me.moving & ~you.moving) | g.apart[k])
    zero = jnp.zeros_like(me.rt_x)
    me = me._replace(
        pair=jnp.where(end, 0, me.pair),
        pseudo=jnp.where(end, v.ops, me.pseudo),
        rt_x=jnp.where(end, zero, me.rt_x),
        rt_y=jnp.where(end, zero, me.rt_y),
    )
    back = end & (you.yield_to == v.i) & ~you.attracted
    you = you._replace(
        pair=jnp.where(end, 0, you.pair),
        attracted=you.attracted | back,
        rt_x=jnp.where(end, zero, you.rt_x),
        rt_y=jnp.where(end, zero, you.rt_y),
    )
    return me, you


def _status_change(
    me: Flags, you: Flags, v: Visit, g: SlotGeometry, k: int
) -> tuple[Flags, Array, Array, Array]:
    """``agent_status_change`` of i against j, the original's 16 cases in closed form.

    It is called when a point of i is in j's zone (6.8 mm, 7.8 mm while i yields); j counts
    when it is not arrived or yields itself.  By (i attracted, j attracted) and (i, j in a
    pair) the original compares one number of i's with one of j's and, when j's is larger,
    i yields to j (stops being attracted) and remembers j's number (``remember``):

    * both in a pair: i's pseudo-priority (its memory while yielding) against j's;
    * only i in a pair: i's dataset priority against j's (its memory while yielding); i also
      leaves its pair (``leave``: the caller releases its partner);
    * otherwise: i's dataset priority (its memory while yielding) against j's dataset
      priority (j's memory while it yields and is in no pair).

    Returns ``(me, flag, leave, called)``: ``flag`` is the original's ``flagC`` (False: j holds
    i), meaningful where ``called``.
    """
    zone = jnp.where(me.attracted, const.STATUS_ZONE, const.STATUS_ZONE + const.STATUS_MARGIN)
    called = v.inter[k] & (g.zone2[k] < zone * zone)
    gate = called & (you.moving | ~you.attracted)
    both, mine_only = (me.pair > 0) & (you.pair > 0), (me.pair > 0) & (you.pair == 0)
    ops, ops_n = v.ops, v.ops_n[k]
    yours_live = jnp.where(you.attracted, you.pseudo, you.mem_pr)
    mine = jnp.where(
        both,
        jnp.where(me.attracted, me.pseudo, me.mem_pr),
        jnp.where(mine_only | me.attracted, ops, me.mem_pr),
    )
    yours = jnp.where(
        both, yours_live, jnp.where((you.pair > 0) | you.attracted, ops_n, you.mem_pr)
    )
    attracted_number = jnp.where(me.attracted, you.pseudo, ops_n)
    remember = jnp.where(
        both,
        yours_live,
        jnp.where(you.pair > 0, ops_n, jnp.where(you.attracted, attracted_number, you.mem_pr)),
    )
    press = gate & (mine < yours)
    leave = press & mine_only
    me = me._replace(
        attracted=me.attracted & ~press,
        yield_to=jnp.where(press, v.nbr[k], me.yield_to),
        mem_pr=jnp.where(press, remember, me.mem_pr),
        pair=jnp.where(leave, 0, me.pair),
        pseudo=jnp.where(leave, ops, me.pseudo),
    )
    flag = ~(gate & (press | (me.yield_to == v.nbr[k])))
    return me, flag, leave, called


def _first(mask: Array) -> Array:
    """One-hot over the slot axis 0: the first True of each column."""
    return mask & (jnp.cumsum(mask, axis=0) == 1)


def _row(block: Flags, k: Array) -> Flags:
    return Flags(*(f[k] for f in block))


def _set_row(block: Flags, k: Array, row: Flags) -> Flags:
    return Flags(*(f.at[k].set(r) for f, r in zip(block, row, strict=True)))


def _release_partner(block: Flags, v: Visit, leave: Array, winner: Array) -> Flags:
    """``reset_status_FromDeadlockSituationToNone``: the *first* neighbour (visit order) in a
    pair leaves it, whoever it is paired with; a loser leaving also resets that neighbour's
    pseudo-priority."""
    hit = _first(leave[None] & v.real[:, None] & (block.pair > 0))
    return block._replace(
        pair=jnp.where(hit, 0, block.pair),
        pseudo=jnp.where(hit & ~winner[None], v.ops_n, block.pseudo),
    )


def _visit(k: Array, carry: tuple, v: Visit, g: SlotGeometry, t: Array) -> tuple:
    """Robot i's visit of its k-th neighbour, in the order of the original loop's body."""
    me, block, status, released, zones = carry
    me, you = _new_deadlock(me, _row(block, k), v, g, k, t)
    me, you = _end_deadlock(me, you, v, g, k)
    winner = me.pseudo > v.ops
    me, flag, leave, called = _status_change(me, you, v, g, k)
    block = lax.cond(
        jnp.any(leave),
        lambda b: _release_partner(b, v, leave, winner),
        lambda b: b,
        _set_row(block, k, you),
    )
    you = _row(block, k)
    zones = zones.at[k].set(~you.moving & you.attracted)
    status = jnp.where(called, flag, status)
    arrived = rules.arrival(v.berr, ~me.moving, me.attracted)
    me = me._replace(moving=jnp.where(v.assigned & v.real[k], ~arrived, me.moving))
    free = v.real[k] & status & (me.yield_to == v.nbr[k])
    return _freed(me, free), block, status, released | free, zones


def _release_yielders(block: Flags, v: Visit, released: Array) -> tuple[Flags, Array]:
    """First level of the chain release: the first neighbour yielding to i is attracted again.
    Returns the rows and that neighbour's flag row (-1 where none)."""
    hit = _first(released[None] & v.real[:, None] & (block.yield_to == v.i) & ~block.attracted)
    nxt = jnp.max(jnp.where(hit, v.nbr[:, None], -1), axis=0)
    return _freed(block, hit), nxt


def _freed(row: Flags, hit: Array) -> Flags:
    return row._replace(
        attracted=row.attracted | hit,
        yield_to=jnp.where(hit, -1, row.yield_to),
        mem_pr=jnp.where(hit, 0.0, row.mem_pr),
    )


def _chain(flags: Flags, start: Array, nbr: Array, real: Array) -> Flags:
    """Deeper levels of the chain release from ``start (B,)`` (flag rows, -1 none), following
    at each level the first neighbour yielding to the last released robot."""
    spare = flags.attracted.shape[0] - 1
    cols = jnp.arange(start.shape[0])

    def level(_, carry):
        flags, cur = carry
        row = jnp.where(cur >= 0, cur, spare)
        slots, ok = nbr[row], real[row]  # (B, K)
        cand = ok & (flags.yield_to[slots, cols[:, None]] == cur[:, None])
        cand = cand & ~flags.attracted[slots, cols[:, None]]
        found = cand.any(axis=1)
        nxt = jnp.where(found, slots[cols, jnp.argmax(cand, axis=1)], -1)
        at = jnp.where(found, nxt, spare)
        freed = _freed(Flags(*(f[at, cols] for f in flags)), found)
        return Flags(*(f.at[at, cols].set(g) for f, g in zip(flags, freed, strict=True))), nxt

    return lax.fori_loop(0, CHAIN_DEPTH_SEQ - 1, level, (flags, start))[0]


def _turn(
    flags: Flags, v: Visit, t: Array, pts: Points, nbr: Array, real: Array
) -> tuple[Flags, TurnResult]:
    """Robot i's turn: its geometry, the visit of every neighbour slot in order, the release
    of its yielders, and the repulsion with the zones its visits chose."""
    g = slot_geometry(Points(*(p[v.i] for p in pts)), Points(*(p[v.slots] for p in pts)), v)
    me = _row(flags, v.i)
    block = Flags(*(f[v.nbr] for f in flags))
    off = jnp.zeros(me.attracted.shape, bool)
    carry = (me, block, ~off, off, jnp.zeros(block.attracted.shape, bool))
    me, block, _, released, zones = lax.fori_loop(
        0, v.nbr.shape[0], lambda k, c: _visit(k, c, v, g, t), carry
    )
    block, nxt = _release_yielders(block, v, released)
    flags = Flags(*(_write_rows(f, b, m, v) for f, b, m in zip(flags, block, me, strict=True)))
    flags = lax.cond(jnp.any(nxt >= 0), lambda f: _chain(f, nxt, nbr, real), lambda f: f, flags)
    push = _repulsion(g, v, zones)
    return flags, TurnResult(me.attracted, me.pair, me.pseudo, me.rt_x, me.rt_y, *push)


def _write_rows(f: Array, block: Array, me: Array, v: Visit) -> Array:
    """Rows ``v.nbr`` of ``f`` from ``block`` and row ``v.i`` from ``me``, one dynamic update
    each (XLA updates a loop-carried buffer in place this way)."""
    for k in range(block.shape[0]):
        f = lax.dynamic_update_index_in_dim(f, block[k], v.nbr[k], 0)
    return lax.dynamic_update_index_in_dim(f, me, v.i, 0)


def layer_pass(
    sctx: SequentialContext, flags: Flags, motion: Motion, t: Array
) -> tuple[Flags, TurnResult]:
    """Stage 2: every robot's turn in layout order (``lax.scan`` over robots).

    Neighbours' second-joint mean speeds are read as they stand at i's turn: the mean of
    step t for robots before i (each robot refreshes its mean during its own turn), that of
    step t - 1 for the others and for i itself.
    """
    ctx = sctx.base
    n = ctx.tx.shape[0]
    pts = robot_points(ctx, motion.a, motion.b)
    to_target = jnp.sqrt((pts.ex - ctx.tx) ** 2 + (pts.ey - ctx.ty) ** 2)
    _, fresh = rules.speed_memory(motion.buf_b, motion.mean_b, motion.vb, t)
    slow_old = jnp.abs(motion.mean_b) < const.STALL_SPEED
    slow_new = jnp.abs(fresh) < const.STALL_SPEED
    before = (ctx.nbr < jnp.arange(n, dtype=jnp.int32)[:, None])[:, :, None]
    visits = Visit(
        i=jnp.arange(n, dtype=jnp.int32),
        nbr=sctx.flag_nbr[:n],
        real=sctx.flag_real[:n],
        slots=ctx.nbr,
        inter=ctx.nmask[:, :, None] & ctx.assigned[:, None] & ctx.assignedN,
        coef_n=ctx.coefN,
        ops=ctx.ops,
        ops_n=ctx.opsN,
        berr=jnp.abs(motion.b - ctx.bt),
        slow=slow_old,
        slow_n=jnp.where(before, slow_new[ctx.nbr], slow_old[ctx.nbr]),
        to_target=to_target,
        to_target_n=to_target[ctx.nbr],
        tx=ctx.tx,
        ty=ctx.ty,
        tx_n=ctx.txN,
        ty_n=ctx.tyN,
        assigned=ctx.assigned,
    )

    def turn(flags: Flags, v: Visit) -> tuple[Flags, TurnResult]:
        return _turn(flags, v, t, pts, sctx.flag_nbr, sctx.flag_real)

    return lax.scan(turn, flags, visits)


def advance(
    ctx: ControllerContext,
    motion: Motion,
    turns: TurnResult,
    t: Array,
    symmetric_dead_band: bool = False,
) -> Motion:
    """Stage 2: rates from the turns' flags (attraction, off while yielding and for the loser
    of a pair, whose pseudo-priority is its dataset priority; repulsion ``0.2 J^T F``; the
    loser's push from its repulsive target), anti-stall, shaping, and the move to step t + 1
    (no joint limits, reading 16)."""
    loser = (turns.pair > 0) & (turns.pseudo == ctx.ops)
    on = turns.attracted & ~loser & ctx.assigned
    va, vb = rules.attraction(motion.a - ctx.at, motion.b - ctx.bt, turns.pseudo, on)
    jac = kin.tip_jacobian_columns(motion.a, motion.b, ctx.l1, ctx.l2)
    ra, rb = jac.transpose_times(turns.fx, turns.fy)
    va, vb = va + const.K_REP * ra, vb + const.K_REP * rb
    tip = robot_points(ctx, motion.a, motion.b)
    away_a, away_b = rules.away_from_winner(turns.rt_x - tip.ex, turns.rt_y - tip.ey, jac)
    va, vb = jnp.where(loser, va + away_a, va), jnp.where(loser, vb + away_b, vb)
    far = jnp.abs(motion.b - ctx.bt) > const.STALL_FAR
    va, add_a = rules.anti_stall(va, motion.mean_a, motion.add_a, far)
    vb, add_b = rules.anti_stall(vb, motion.mean_b, motion.add_b, far)
    va, vb = rules.shape_rates(va, vb, motion.va, motion.vb, ctx.assigned, t, symmetric_dead_band)
    a, b = motion.a + const.DT * va, motion.b + const.DT * vb
    buf_a, mean_a = rules.speed_memory(motion.buf_a, motion.mean_a, va, t)
    buf_b, mean_b = rules.speed_memory(motion.buf_b, motion.mean_b, vb, t)
    return Motion(
        a=a,
        b=b,
        va=va,
        vb=vb,
        buf_a=buf_a,
        buf_b=buf_b,
        mean_a=mean_a,
        mean_b=mean_b,
        add_a=add_a,
        add_b=add_b,
        conv_since=rules.converged_since(motion.conv_since, a, b, ctx.at, ctx.bt, t),
        min_d2=jnp.minimum(motion.min_d2, turns.min_d2),
        hits=motion.hits + turns.hits,
    )


def initial_state(sctx: SequentialContext) -> SequentialState:
    """All robots folded and at rest; every flag at the original's start (attracted, not
    arrived, no memory, no pair, pseudo-priority = priority, repulsive target (0, 0))."""
    ctx = sctx.base
    n, batch = ctx.tx.shape
    dtype = ctx.tx.dtype
    z = jnp.zeros((n, batch), dtype)
    buf = jnp.zeros((const.MEAN_WINDOW + 1, n, batch), dtype)
    motion = Motion(
        z,
        z,
        z,
        z,
        buf,
        buf,
        z,
        z,
        z,
        z,
        jnp.full((n, batch), -1, jnp.int32),
        jnp.full((n, batch), jnp.inf, dtype),
        jnp.zeros((n, batch), jnp.int32),
    )
    f = jnp.zeros((n + 1, batch), dtype)
    pseudo = jnp.concatenate([ctx.ops, jnp.ones((1, batch), dtype)])
    flags = Flags(
        jnp.ones((n + 1, batch), bool),
        jnp.full((n + 1, batch), -1, jnp.int32),
        f,
        jnp.ones((n + 1, batch), bool),
        jnp.zeros((n + 1, batch), jnp.int32),
        pseudo,
        f,
        f,
    )
    return SequentialState(motion, flags)


def step(
    sctx: SequentialContext, state: SequentialState, t: Array, symmetric_dead_band: bool = False
) -> SequentialState:
    """One update of 0.25 s in the original's order: geometry, the robots' turns, the move."""
    flags, turns = layer_pass(sctx, state.flags, state.motion, t)
    motion = advance(sctx.base, state.motion, turns, t, symmetric_dead_band)
    return SequentialState(motion, flags)


def flag_slots(nbr: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The neighbour slots of the flag arrays: padding and the spare row ``n`` point to ``n``."""
    n, k = nbr.shape
    idx = np.concatenate([np.where(mask, nbr, n), np.full((1, k), n)]).astype(np.int32)
    return idx, np.concatenate([mask, np.zeros((1, k), bool)])


def _run(sctx: SequentialContext, n_steps: int, symmetric_dead_band: bool) -> SimulationResult:
    def body(state: SequentialState, t: Array):
        return step(sctx, state, t, symmetric_dead_band), None

    state, _ = lax.scan(body, initial_state(sctx), jnp.arange(n_steps, dtype=jnp.int32))
    return controller_result(sctx.base, state.motion)


@partial(jax.jit, static_argnames=("l1", "l2", "n_steps", "symmetric_dead_band"))
def _simulate_jit(
    nbr, nmask, flag_nbr, flag_real, inputs: Inputs, *, l1, l2, n_steps, symmetric_dead_band
) -> SimulationResult:
    base = context_arrays(nbr, nmask, inputs, l1=l1, l2=l2)
    return _run(SequentialContext(base, flag_nbr, flag_real), n_steps, symmetric_dead_band)


def simulate_sequential(
    targets,
    centers,
    l1: float,
    l2: float,
    priority=None,
    parity=None,
    assigned=None,
    *,
    n_steps: int = const.N_STEPS,
    symmetric_dead_band: bool = False,
    precision: Precision = "float32",
) -> SimulationResult:
    """Run ``B`` configurations in the original's order; arguments as ``simulate_batch``.

    ``precision="float64"`` runs the whole controller in float64 (as the original's Python
    floats), with JAX's x64 mode on for the call; the result's arrays are then NumPy.
    """
    check_precision(precision)
    nbr, mask = original_neighbour_order(np.asarray(centers), const.neighbour_radius(l1, l2))
    flag_nbr, flag_real = flag_slots(nbr, mask)
    static = dict(
        l1=float(l1),
        l2=float(l2),
        n_steps=int(n_steps),
        symmetric_dead_band=bool(symmetric_dead_band),
    )
    slots = (jnp.asarray(nbr), jnp.asarray(mask), jnp.asarray(flag_nbr), jnp.asarray(flag_real))
    if precision == "float32":
        inputs, _ = prepare_inputs(targets, centers, priority, parity, assigned)
        return _simulate_jit(*slots, inputs, **static)
    with enable_x64():
        inputs, _ = prepare_inputs(targets, centers, priority, parity, assigned)
        inputs = inputs._replace(
            centers=jnp.asarray(np.asarray(centers), jnp.float64),
            targets=jnp.asarray(np.asarray(targets), jnp.float64),
        )
        result = _simulate_jit(*slots, inputs, **static)
        return SimulationResult(*(np.asarray(x) for x in result))
