"""One robot's turn in the original's order: its visits to its neighbours, one by one.

A turn (``turn``) computes the robot's ``slot_geometry`` against its neighbour slots (positions
only), visits the slots in the original's order (``_visit``: new deadlock, end of deadlock,
status change, repulsion zone, arrived, release of the partner), releases the robots that
yielded to it (``_chain``, to ``CHAIN_DEPTH_SEQ`` levels) and sums its repulsion with the zones
its visits chose. :mod:`jaxknn.simulator.sequential` scans the turns over the robots and holds
the readings (16-19) these functions follow.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array, lax

from jaxknn.simulator import constants as const
from jaxknn.simulator import rules
from jaxknn.simulator.context import PairDistances, Points, closest_approach

CHAIN_DEPTH_SEQ = 8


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


def _write_rows(f: Array, block: Array, me: Array, v: Visit) -> Array:
    """Rows ``v.nbr`` of ``f`` from ``block`` and row ``v.i`` from ``me``, one dynamic update
    each (XLA updates a loop-carried buffer in place this way)."""
    for k in range(block.shape[0]):
        f = lax.dynamic_update_index_in_dim(f, block[k], v.nbr[k], 0)
    return lax.dynamic_update_index_in_dim(f, me, v.i, 0)


def turn(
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
