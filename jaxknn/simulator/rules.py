"""The controller's rules common to both update orders, as pure elementwise functions.

Attraction, repulsion, the loser's push, anti-stall, velocity shaping, the speed memories,
arrival and convergence (readings 4-8 of ``jaxknn.simulator.controller``), and the original's
geometric deadlock test (reading 12).  Each works on arrays of any matching shape; the
synchronous step (``jaxknn.simulator.synchronous``) and the sequential order
(``jaxknn.simulator.sequential``) call the same functions.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from jaxknn.kinematics import TipJacobian
from jaxknn.simulator.constants import (
    ARRIVE_IN,
    ARRIVE_OUT,
    ATTR_TOL_A,
    ATTR_TOL_B,
    CONST_ATTRACTIVE,
    GUARD_FLOOR,
    K_ATTR,
    LABEL_TOL,
    MEAN_WINDOW,
    REPULSIVE_TARGET_FACTOR,
    STALL_SPEED,
    VMAX_A,
    VMAX_B,
    VMIN_A,
    VMIN_B,
)
from jaxknn.simulator.context import REPULSION_PAIRS, PairDistances


def attraction(err_a: Array, err_b: Array, pseudo: Array, on: Array) -> tuple[Array, Array]:
    """Joint rates ``-0.2 sign(q - q*) (p + 1.8) / 2`` where ``on`` and the joint is outside its
    tolerance (0.019 rad first joint, 0.025 rad second); ``err = q - q*``, ``p`` the
    (pseudo-)priority."""
    size = K_ATTR * (pseudo + CONST_ATTRACTIVE) / 2
    va = jnp.where(on & (jnp.abs(err_a) > ATTR_TOL_A), -jnp.sign(err_a) * size, 0.0)
    vb = jnp.where(on & (jnp.abs(err_b) > ATTR_TOL_B), -jnp.sign(err_b) * size, 0.0)
    return va, vb


def repulsion(
    d: PairDistances, active: Array, zone2: Array, coef: Array, axis: int
) -> tuple[Array, Array, Array]:
    """The repulsion ``F = sum_j sum_pairs w (x_i - x_j)``, ``w = coef / (delta^2 - 1)^2``, over
    the pairs (tip, tip), (tip, mid), (mid, mid) of the ``active`` slots closer than the zone
    (``zone2``, squared); ``delta^2 - 1`` is floored at ``GUARD_FLOOR``.  Sums over the slot
    ``axis``; returns ``(fx, fy, hits)``, ``hits`` the number of floor clamps."""
    fx = fy = 0.0
    hits = 0
    for p, q in REPULSION_PAIRS:
        dx, dy, dd = d.pair(p, q)
        act = active & (dd < zone2)
        gap = dd - 1.0
        hits = hits + jnp.sum(act & (gap < GUARD_FLOOR), axis=axis, dtype=jnp.int32)
        w = jnp.where(act, coef / jnp.maximum(gap, GUARD_FLOOR) ** 2, 0.0)
        fx, fy = fx + jnp.sum(w * dx, axis=axis), fy + jnp.sum(w * dy, axis=axis)
    return fx, fy, hits


def away_from_winner(ux: Array, uy: Array, jac: TipJacobian) -> tuple[Array, Array]:
    """The loser's push ``-((v_max + v_min) / 2.4) J^T unit(u)``, ``u = (ux, uy)`` from its tip
    to its repulsive target (the winner's target)."""
    norm = jnp.sqrt(ux * ux + uy * uy)
    ra, rb = jac.transpose_times(ux / norm, uy / norm)
    ka = (VMAX_A + VMIN_A) / REPULSIVE_TARGET_FACTOR
    kb = (VMAX_B + VMIN_B) / REPULSIVE_TARGET_FACTOR
    return -ka * ra, -kb * rb


def anti_stall(v: Array, mean: Array, add: Array, far: Array) -> tuple[Array, Array]:
    """Reading 5, one joint: where ``far`` (the second joint more than 0.05 rad from its
    target), a mean speed below 0.08 rad/s adds the remembered offset ``add`` to the rate ``v``,
    and one of at least 0.08 refreshes the offset to ``mean + 0.08 sign(mean)``.  Returns
    ``(v, add)``."""
    slow = jnp.abs(mean) < STALL_SPEED
    return (
        jnp.where(far & slow, v + add, v),
        jnp.where(far & ~slow, mean + jnp.sign(mean) * STALL_SPEED, add),
    )


def shape_rate(
    v: Array, prev: Array, vmin: float, vmax: float, t: Array, symmetric_dead_band: bool = False
) -> Array:
    """Velocity shaping of one joint's rate ``v`` after the rate ``prev`` of the last step.

    In the original's order: a reversal -> 0; growth above x1.2 -> ``1.2 prev``, a drop of
    more than 40 % (from ``|prev| >= vmin``) -> ``0.8 prev``; from rest (and at step 0)
    ``+-vmin``; saturation at ``vmax``; the dead band (readings 6 and 7).
    """
    rev = ((prev < 0) & (v > 0)) | ((prev > 0) & (v < 0))
    v = jnp.where(rev, 0.0, v)
    big = jnp.abs(prev) >= vmin
    sp = jnp.where(big, prev, 1.0)
    up = big & (jnp.abs(v) > jnp.abs(prev)) & ((v - prev) / sp > 0.2)
    down = big & (jnp.abs(v) > vmin / 2) & (jnp.abs(v) < jnp.abs(prev)) & ((prev - v) / sp > 0.4)
    v = jnp.where(up, 1.2 * prev, jnp.where(down, 0.8 * prev, v))
    v = jnp.where(prev == 0, jnp.sign(v) * vmin, v)
    v = jnp.where(t == 0, jnp.sign(v) * vmin, v)
    v = jnp.clip(v, -vmax, vmax)
    pos0 = (v >= 0) & (v < vmin / 2)
    posm = (v > vmin / 2) & (v <= vmin)
    if symmetric_dead_band:
        neg0 = (v <= 0) & (v > -vmin / 2)
        negm = (v < -vmin / 2) & (v >= -vmin)
        return jnp.where(pos0 | neg0, 0.0, jnp.where(posm, vmin, jnp.where(negm, -vmin, v)))
    neg0 = (v > -vmin) & (v <= 0)
    return jnp.where(pos0 | neg0, 0.0, jnp.where(posm, vmin, v))


def shape_rates(
    va: Array,
    vb: Array,
    prev_a: Array,
    prev_b: Array,
    assigned: Array,
    t: Array,
    symmetric_dead_band: bool,
) -> tuple[Array, Array]:
    """``shape_rate`` of both joints; unassigned robots' rates are 0 (reading 13)."""
    va = shape_rate(va, prev_a, VMIN_A, VMAX_A, t, symmetric_dead_band)
    vb = shape_rate(vb, prev_b, VMIN_B, VMAX_B, t, symmetric_dead_band)
    return jnp.where(assigned, va, 0.0), jnp.where(assigned, vb, 0.0)


def speed_memory(buf: Array, mean: Array, v: Array, t: Array) -> tuple[Array, Array]:
    """Reading 4: the "6-step mean" at step ``t`` is the sum of the seven remembered rates
    (``buf``, before ``v`` is appended) over 6, from step 7 on.  Returns ``(buf, mean)``."""
    mean = jnp.where(t >= MEAN_WINDOW + 1, jnp.sum(buf, axis=0) / MEAN_WINDOW, mean)
    return jnp.concatenate([buf[1:], v[None]], axis=0), mean


def arrival(berr: Array, arrived: Array, attracted: Array) -> Array:
    """Reading 8: arrived once ``|b - b*| < 0.025``; no longer once ``|b - b*| > 0.035`` while
    attracted; else unchanged (``berr = |b - b*|``)."""
    return jnp.where(
        berr < ARRIVE_IN, True, jnp.where((berr > ARRIVE_OUT) & attracted, False, arrived)
    )


def converged_since(since: Array, a: Array, b: Array, at: Array, bt: Array, t: Array) -> Array:
    """Steps after which both joints stayed within ``LABEL_TOL`` of their targets, -1 if not."""
    crit = (jnp.abs(a - at) < LABEL_TOL) & (jnp.abs(b - bt) < LABEL_TOL)
    return jnp.where(crit, jnp.where(since < 0, t + 1, since), -1)


# ---- the original's geometric deadlock test (reading 12) ---------------------------------


class Pts(NamedTuple):
    """A robot's elbow, mid-arm, tip and target, for the deadlock test."""

    jx: Array
    jy: Array
    mx: Array
    my: Array
    ex: Array
    ey: Array
    tx: Array
    ty: Array


def lookup_bad(ex, ey, tx, ty, oex, oey, otx, oty) -> Array:
    """Original's 1-D lookup-table test from a robot whose closest part is its tip.

    On the axis tip -> own target (tip at 0, own target at ``d``), the other robot's tip ``s2``
    and target ``s4``: deadlock iff ``(s2 >= 0) != (s4 >= d)``; computed unnormalised as
    ``(v.(e' - e) >= 0) != (v.(t' - e) >= |v|^2)`` with ``v = t - e``.
    """
    vx = tx - ex
    vy = ty - ey
    s2 = (oex - ex) * vx + (oey - ey) * vy
    s4 = (otx - ex) * vx + (oty - ey) * vy
    return (s2 >= 0) != (s4 >= vx * vx + vy * vy)


def opposite(qx, qy, px, py, oex, oey, otx, oty) -> Array:
    """Other's tip and target on opposite sides along ``q -> p`` (seen from ``q``)."""
    vx = px - qx
    vy = py - qy
    p1 = (oex - qx) * vx + (oey - qy) * vy
    p2 = (otx - qx) * vx + (oty - qy) * vy
    return p1 * p2 < 0


def _closest_pair(pa, pn, dist2) -> tuple[Array, Array, Array]:
    """Running arg-min over the 9 point pairs (elbow, mid, tip of each, in that order), the
    first strictly smaller one kept (the original starts from tip-tip; the two orders differ
    only on exact ties).  Returns ``(closest^2, own point, other's point)``."""
    best = ia = jn = None
    for p, (ax, ay) in enumerate(pa):
        for q, (nx, ny) in enumerate(pn):
            if dist2 is None:
                dx, dy = ax - nx, ay - ny
                d2 = dx * dx + dy * dy
            else:
                d2 = dist2(p, q)
            if best is None:
                best, ia, jn = d2, jnp.zeros(d2.shape, jnp.int8), jnp.zeros(d2.shape, jnp.int8)
            else:
                better = d2 < best
                best = jnp.where(better, d2, best)
                ia = jnp.where(better, jnp.int8(p), ia)
                jn = jnp.where(better, jnp.int8(q), jn)
    return best, ia, jn


def deadlock_geometry(A: Pts, N: Pts, dist2=None) -> tuple[Array, Array, Array]:
    """Original ``deadlock_evaluation`` from A's and from N's point of view, and closest distance.

    ``dist2(p, q)``, if given, returns the squared distance between A's point ``p`` and N's
    point ``q`` (0 elbow, 1 mid, 2 tip), so that a caller can share them.
    Returns ``(dead_A, dead_N, closest^2)``.
    """
    pa = ((A.jx, A.jy), (A.mx, A.my), (A.ex, A.ey))
    pn = ((N.jx, N.jy), (N.mx, N.my), (N.ex, N.ey))
    closest, ia, jn = _closest_pair(pa, pn, dist2)

    def sel(i, pts, c):
        return jnp.where(i == 0, pts[0][c], jnp.where(i == 1, pts[1][c], pts[2][c]))

    qax, qay = sel(ia, pa, 0), sel(ia, pa, 1)
    qnx, qny = sel(jn, pn, 0), sel(jn, pn, 1)
    a_end = ia == 2
    n_end = jn == 2
    e_a = lookup_bad(A.ex, A.ey, A.tx, A.ty, N.ex, N.ey, N.tx, N.ty)
    e_n = lookup_bad(N.ex, N.ey, N.tx, N.ty, A.ex, A.ey, A.tx, A.ty)
    s_a = opposite(qax, qay, qnx, qny, N.ex, N.ey, N.tx, N.ty)
    s_n = opposite(qnx, qny, qax, qay, A.ex, A.ey, A.tx, A.ty)
    dead_a = jnp.where(
        a_end, jnp.where(n_end, e_a, e_a | s_n), jnp.where(n_end, s_a | e_n, s_a | s_n)
    )
    dead_n = jnp.where(
        n_end, jnp.where(a_end, e_n, e_n | s_a), jnp.where(a_end, s_n | e_a, s_n | s_a)
    )
    return dead_a, dead_n, closest
