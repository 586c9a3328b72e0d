"""Ground truth: the decentralized-navigation-function (DNF) controller of MOONS positioners.

A JAX reading of the EPFL controller (Makarem et al.; priority layer of Tao et al. 2018) as
``shared/spec/simulator.md`` describes it and as its public implementation (``pa_dnf.py`` /
``path_generator.py`` of the MOONS collision-avoidance code) runs.  One time step is a pure
function of the whole swarm's state; ``lax.scan`` runs the 208 steps of 0.25 s; configurations
are processed together along a trailing batch axis, so every per-robot array is robot-major
``(n, B)`` and every per-neighbour array is ``(n, K, B)`` (a neighbour gather is then a row
read).  ``simulate_batch`` is the public entry for arrays, ``simulate_to_file`` the resumable,
chunked HDF5 writer of ``jaxknn.swarm/1`` files.  The step itself is public too, for use inside
a caller's own ``jit`` / ``vmap`` / ``lax.scan``: ``controller_context`` (the fixed part of a
run, a ``ControllerContext``), ``initial_state`` (a ``ControllerState``), ``controller_step``
(one update) and ``controller_result`` (labels of the final state) of the synchronous order;
``simulate_batch(order="synchronous")`` is exactly these four composed.

Two update orders.  ``order="sequential"`` (the default, ``jaxknn.simulator.sequential``) is
the original's: robots one by one in layout order, every flag of the priority layer changed in
place; on the original's own target sets its labels agree with the original's on about 98 % of
robots (``bench/fidelity.py``).  ``order="synchronous"`` is this module's ``controller_step``:
every robot reads step ``t`` of every flag (reading 9); it vectorises best and agrees on about
85 %.  The rules below are common to both; readings 16-19 of the sequential module add the
original's order and its quirks.

Controller, per robot ``i`` and step ``t``
-------------------------------------------
* Attraction, per joint: ``-0.2 sign(q - q*) (p + 1.8) / 2`` while ``|q - q*|`` exceeds 0.019 rad
  (first joint) / 0.025 rad (second); ``p`` the (pseudo-)priority; off while yielding.
* Repulsion from every robot ``j`` whose centre is closer than ``2 (l1 + l2) + 7.5`` mm, on the
  point pairs ``(e_i, e_j), (e_i, m_j), (m_i, m_j)`` (tip ``e``, mid second arm ``m``): a pair at
  distance ``delta < Z`` adds ``((p_j + 6.2)^2 - 9) / (delta^2 - 1)^2 (x_i - x_j)``; ``Z`` is 7.5
  mm, 3.5 mm when ``j`` has arrived and is attracted.  The sum ``F`` becomes joint rates
  ``0.2 J_i^T F`` with ``J_i`` robot i's *tip* Jacobian (for all three pairs, as the original).
  ``delta^2 - 1`` is clamped from below at ``GUARD_FLOOR`` and every clamp is counted.
* Velocity shaping, in order: anti-stall offset; a rate that reverses sign becomes 0; growth
  capped at x1.2, a drop of more than 40 % cut to x0.8; from rest (and at step 0) +-v_min;
  saturation at v_max; dead band.
* Priority layer (on by default): arrived / yielding / chain release / equal-priority deadlocks,
  see the readings below.
* Label: both joints within 0.08 rad of their targets after the last step.

Readings (where the spec or the original leaves a choice)
---------------------------------------------------------
1. Speeds.  v_min / v_max are the original's RPM figures, ``2 pi rpm / 60`` with rpm
   0.73 / 2.78 (first joint) and 0.98 / 3.75 (second): 0.07645 / 0.29112 and 0.10263 / 0.39270
   rad/s (simulator.md rounds them to 4 digits).
2. Steps.  208 updates of 0.25 s; the label compares the angles after the 208th update with
   the targets (the original's ``position[-2]`` vs ``position[-1]``).
3. Joint limits.  After each update ``a`` is clamped to [-pi, pi] and ``b`` to [-pi, 150 deg]
   (the original integrates without clamping; targets are inside the ranges, so this only acts
   when repulsion pushes a joint past its stop).  The commanded rate is remembered unclamped.
4. Mean speed.  The "6-step mean" is the original's: at step ``t`` it is the sum of the last
   seven commanded rates up to ``t - 2`` divided by 6 (its list holds seven entries, is
   summed before the newest rate is appended, and is divided by the window 6); 0 before
   step 8.  It feeds the anti-stall rule and the deadlock stall test.
5. Anti-stall.  As the original runs it: while the *second* joint is more than 0.05 rad from
   its target, each joint ``k`` whose mean speed is below 0.08 rad/s gets the remembered offset
   added; while its mean speed is at least 0.08 the offset is refreshed to
   ``mean + 0.08 sign(mean)`` (so the direction is that of the last fast motion, which is the
   direction of the target in the normal case; simulator.md's "in the direction of the
   target").  Offsets start at 0.  ``anti_stall="second_joint"`` restricts it to the second
   joint (the literal wording of simulator.md), for comparison.
6. Dead band.  Kept asymmetric by default, as the original: a positive rate below v_min/2 -> 0,
   in (v_min/2, v_min] -> v_min, and *every* negative rate above -v_min -> 0.
   ``symmetric_dead_band=True`` mirrors the positive rule instead.
7. Rise/fall rule exactly as the original: only when ``|v_prev| >= v_min``; growth when
   ``|v| > |v_prev|`` and ``(v - v_prev)/v_prev > 0.2`` -> ``1.2 v_prev``; drop when
   ``v_min/2 < |v| < |v_prev|`` and ``(v_prev - v)/v_prev > 0.4`` -> ``0.8 v_prev``.
8. Arrived.  A robot is arrived once ``|b - b*| < 0.025``; it stops being arrived once
   ``|b - b*| > 0.035`` *and* it is attracted (the original's hysteresis).  "Arrived" is
   computed with the layer off too, because the repulsion zone (3.5 vs 7.5 mm) depends on it.
9. Synchronous priority layer (``order="synchronous"`` only; the sequential order follows
   the original).  The original updates robots one by one, flags in place.  Here each step
   first updates the layer's state from the positions at ``t`` and the flags of ``t - 1``
   (all robots at once), then computes every rate from the new flags.  The layer's
   update runs in this fixed order: arrived -> end of deadlocks -> new deadlocks -> yielding
   -> chain release -> deadlock pairs made mutual.  Robot order never matters except where the
   original breaks ties by order; there the lower index wins (see 11, 12).
10. Yielding.  ``i`` is in ``j``'s zone when one of i's elbow, mid-arm or tip points is within
   6.8 mm (7.8 mm while ``i`` yields) of j's tip or mid-arm.  ``j`` exerts a pressure when it
   is assigned and (not arrived or itself yielding): its ``mem_pr`` (the priority of whoever
   it yields to; this is the chain) if it yields, else its priority, where the pseudo-priority
   counts only between the two robots of one deadlock pair.  ``i``'s own resistance is its
   ``mem_pr`` while it keeps yielding to the same robot (still in its zone, still eligible),
   else its own priority.  ``i`` yields to the neighbour with the highest pressure above its
   resistance (ties: lowest index) and remembers that pressure; it stops yielding when it left
   the zone of (or the eligibility of) the robot it yields to and nobody else presses.
11. Chain release.  When a robot stops yielding, the robots that yielded to it stop yielding
   too, recursively (``CHAIN_DEPTH`` levels per step); the original walks one branch by
   depth-first search, this releases the whole tree.
12. Deadlocks of equal priorities.  A pair (i, j) is a candidate, from step 11 on, when both
   are assigned, attracted, of equal dataset priority, in no deadlock, and, seen from at least
   one of them that is not arrived (say i): both mean speeds of the second joint are below
   0.08 rad/s, or j's elbow and mid-arm points are both within 7.5 mm of i's tip; and the
   original's geometric deadlock test (below) says deadlock from i's point of view; and their
   closest parts are at most 12.8 mm apart (farther pairs would end at once by the stopping
   rule).  Each robot picks its lowest-index candidate; a pair forms when the choice is mutual
   (this reproduces the original's first-come order, and at least one pair forms whenever
   there is a candidate).  The one farther from its target (tie: lower index) wins: its
   pseudo-priority becomes priority + 1.  The loser gets no attraction and joint rates
   ``-((v_max + v_min)/2.4) J^T unit(target_winner - tip)``.  The pair ends when the geometric
   test no longer says deadlock (evaluated from the winner's side), both have arrived, their
   closest parts are more than 12.8 mm apart, or either robot left the pair (it yielded to a
   third robot); a loser that yielded to the winner is then released.
   The geometric test is the original's ``deadlock_evaluation``: take the closest pair among
   the elbow/mid/tip points of both robots.  From a robot whose closest point is its tip, the
   test projects the other's tip and target on the line tip -> own target and calls it a
   deadlock when the other's order relative to this robot differs at the start and at the end
   (its 24-entry lookup table reduces to exactly this); from a robot whose closest point is
   not its tip, it is a deadlock when the other's tip and target lie on opposite sides along
   the line between the two closest points.  The two points of view are combined as the
   original does (when both closest points are tips only the first robot's view counts).
13. Unassigned robots stay folded (rates forced to 0), are never arrived, repel with their
   dataset priority, and take no part in the priority layer.
14. Labels of unassigned robots are the same 0.08 rad criterion (they are at their folded
   target, so 1); readers ignore them.
15. ``min_distance``: the smallest distance between tip or mid-arm points of two different
   robots within the neighbour radius, over the 209 poses of the run.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from collections.abc import Callable
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array, lax

from jaxknn import kinematics as kin

__all__ = [
    "SimulationResult",
    "ControllerContext",
    "ControllerState",
    "controller_context",
    "initial_state",
    "controller_step",
    "controller_result",
    "neighbour_arrays",
    "simulate_batch",
    "simulate_to_file",
    "random_configurations",
    "PartialFileMismatchError",
    "N_STEPS",
    "DT",
    "LABEL_TOL",
    "GENERATOR_VERSION",
]

GENERATOR_VERSION = "0.2.0"  # 0.2.0: the original's update order by default

# ---- constants of the controller (simulator.md; the original's names in comments) ----------
DT = 0.25  # s, time step
N_STEPS = 208  # updates
VMIN_A = 2 * math.pi * 0.73 / 60  # rad/s, first joint minimum speed
VMAX_A = 2 * math.pi * 2.78 / 60
VMIN_B = 2 * math.pi * 0.98 / 60  # second joint
VMAX_B = 2 * math.pi * 3.75 / 60
A_LIMITS = (-math.pi, math.pi)
B_LIMITS = (-math.pi, math.radians(150.0))
K_ATTR = 0.2  # k11, k21
CONST_ATTRACTIVE = 1.8  # CONST_ATTRACTIVE_FORCE
ATTR_TOL_A = 0.019  # rad
ATTR_TOL_B = 0.025
K_REP = 0.2  # k13, k23
CSTE_FORCE = 6.2
D2_SQ = 9.0  # (l2w/2 + 1)^2 with the 4 mm beta arm width
Z_ON = 7.5  # STATUS_ON_ZONE_INFLUENCE, mm
Z_OFF = 3.5  # STATUS_OFF_ZONE_INFLUENCE (neighbour arrived and attracted)
GUARD_FLOOR = 0.01  # mm^2, floor of delta^2 - 1
STALL_SPEED = 0.08  # LIMITE_FOR_NOISE, rad/s
STALL_FAR = 0.05  # rad, second joint error above which anti-stall acts
MEAN_WINDOW = 6  # wind_time
ARRIVE_IN = 0.025  # rad
ARRIVE_OUT = 0.035
STATUS_ZONE = 6.8  # mm
STATUS_MARGIN = 1.0  # CSTE_MARGIN_STATUSZONE
STOP_DEADLOCK = 6.0 + STATUS_ZONE  # CSTE_MARGIN_STATUSZONE_STOPPING_DEADLOCK + STATUSZONE
DEADLOCK_FROM_STEP = 10  # deadlocks looked for when t > 10
REPULSIVE_TARGET_FACTOR = 2.4
LABEL_TOL = 0.08  # rad
CHAIN_DEPTH = 4


def neighbour_radius(l1: float, l2: float) -> float:
    """Radius within which two robots can interact: ``2 (l1 + l2) + Z`` (57.5 mm for MOONS)."""
    return 2.0 * (l1 + l2) + Z_ON


def neighbour_arrays(centers: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Padded neighbour lists: every robot whose centre is closer than ``radius``.

    Returns ``idx (n, K)`` int32 (ascending robot index, padding = the robot itself) and
    ``mask (n, K)`` bool, with ``K = max(1, largest count)``; robots without neighbours work.
    """
    c = np.asarray(centers, np.float64)
    n = c.shape[0]
    d = np.sqrt(((c[:, None, :] - c[None, :, :]) ** 2).sum(-1))
    adj = (d < radius) & ~np.eye(n, dtype=bool)
    k = max(1, int(adj.sum(1).max()) if n else 1)
    idx = np.tile(np.arange(n, dtype=np.int32)[:, None], (1, k))
    mask = np.zeros((n, k), bool)
    for i in range(n):
        js = np.flatnonzero(adj[i])
        idx[i, : len(js)] = js
        mask[i, : len(js)] = True
    return idx, mask


class SimulationResult(NamedTuple):
    """Outcome of a batch of configurations (B configurations, n robots)."""

    converged: Array  # bool (B, n): both joints within LABEL_TOL of target after the last step
    final_angles: Array  # float32 (B, n, 2)
    steps_to_converge: Array  # int32 (B, n): updates after which it stayed converged, else -1
    min_distance: Array  # float32 (B,): closest approach of two robots' collision points
    guard_hits: Array  # int32 (B,): how often the pole guard clamped delta^2 - 1


class ControllerState(NamedTuple):
    """State of the controller between two time steps; every field is robot-major ``(n, B)``.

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


_State = ControllerState  # former private name


_CONTEXT_DATA = (
    "nbr", "nmask", "cx", "cy", "tx", "ty", "at", "bt", "ops", "assigned",
    "opsN", "assignedN", "coefN", "txN", "tyN",
)  # fmt: skip


@partial(jax.tree_util.register_dataclass, data_fields=_CONTEXT_DATA, meta_fields=("l1", "l2"))
@dataclasses.dataclass(frozen=True)
class ControllerContext:
    """Everything a run of the controller holds fixed: geometry, targets, priorities.

    Robot-major, with the configurations along a *trailing* batch axis ``B``: per-robot
    arrays are ``(n, B)``, per-neighbour arrays ``(n, K, B)`` (``K`` neighbour slots of
    ``neighbour_arrays``).  A pytree whose array fields are leaves and whose arm lengths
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


class _Pts(NamedTuple):
    jx: Array
    jy: Array
    mx: Array
    my: Array
    ex: Array
    ey: Array
    tx: Array
    ty: Array


def _take(x: Array, idx: Array) -> Array:
    """``x[idx[r, b], b]`` for robot-major ``(n, B)`` arrays."""
    return jnp.take_along_axis(x, idx, axis=0)


def _lookup_bad(ex, ey, tx, ty, oex, oey, otx, oty):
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


def _opposite(qx, qy, px, py, oex, oey, otx, oty):
    """Other's tip and target on opposite sides along ``q -> p`` (seen from ``q``)."""
    vx = px - qx
    vy = py - qy
    p1 = (oex - qx) * vx + (oey - qy) * vy
    p2 = (otx - qx) * vx + (oty - qy) * vy
    return p1 * p2 < 0


def _deadlock_geometry(A: _Pts, N: _Pts, dist2=None) -> tuple[Array, Array, Array]:
    """Original ``deadlock_evaluation`` from A's and from N's point of view, and closest distance.

    ``dist2(p, q)``, if given, returns the squared distance between A's point ``p`` and N's
    point ``q`` (0 elbow, 1 mid, 2 tip), so that a caller can share them.
    Returns ``(dead_A, dead_N, closest^2)``.
    """
    pa = ((A.jx, A.jy), (A.mx, A.my), (A.ex, A.ey))
    pn = ((N.jx, N.jy), (N.mx, N.my), (N.ex, N.ey))
    # running arg-min over the 9 point pairs (the original starts from tip-tip, keeps the
    # first strictly smaller one; ties are of measure zero)
    best = None
    ia = jn = None
    for p, (ax, ay) in enumerate(pa):
        for q, (nx, ny) in enumerate(pn):
            if dist2 is None:
                dx = ax - nx
                dy = ay - ny
                d2 = dx * dx + dy * dy
            else:
                d2 = dist2(p, q)
            if best is None:
                best = d2
                ia = jnp.zeros(d2.shape, jnp.int8)
                jn = jnp.zeros(d2.shape, jnp.int8)
            else:
                better = d2 < best
                best = jnp.where(better, d2, best)
                ia = jnp.where(better, jnp.int8(p), ia)
                jn = jnp.where(better, jnp.int8(q), jn)
    closest = best

    def sel(i, pts, c):
        return jnp.where(i == 0, pts[0][c], jnp.where(i == 1, pts[1][c], pts[2][c]))

    qax, qay = sel(ia, pa, 0), sel(ia, pa, 1)
    qnx, qny = sel(jn, pn, 0), sel(jn, pn, 1)
    a_end = ia == 2
    n_end = jn == 2
    e_a = _lookup_bad(A.ex, A.ey, A.tx, A.ty, N.ex, N.ey, N.tx, N.ty)
    e_n = _lookup_bad(N.ex, N.ey, N.tx, N.ty, A.ex, A.ey, A.tx, A.ty)
    s_a = _opposite(qax, qay, qnx, qny, N.ex, N.ey, N.tx, N.ty)
    s_n = _opposite(qnx, qny, qax, qay, A.ex, A.ey, A.tx, A.ty)
    dead_a = jnp.where(
        a_end, jnp.where(n_end, e_a, e_a | s_n), jnp.where(n_end, s_a | e_n, s_a | s_n)
    )
    dead_n = jnp.where(
        n_end, jnp.where(a_end, e_n, e_n | s_a), jnp.where(a_end, s_n | e_a, s_n | s_a)
    )
    return dead_a, dead_n, closest


def _context_from_robot_major(nbr, nmask, cx, cy, tx, ty, at, bt, ops, assigned, *, l1, l2):
    """The context of robot-major inputs ``cx, cy (n, 1)``; targets etc. ``(n, B)``."""

    def G(x):
        return x[nbr]  # (n, K, B)

    opsN = G(ops)
    assignedN = G(assigned)
    coefN = (opsN + CSTE_FORCE) ** 2 - D2_SQ
    txN = G(tx)
    tyN = G(ty)
    return ControllerContext(
        nbr, nmask, cx, cy, tx, ty, at, bt, ops, assigned, opsN, assignedN, coefN, txN, tyN,
        l1=float(l1), l2=float(l2),
    )  # fmt: skip


ORDERS = ("sequential", "synchronous")
BATCH = {"sequential": 256, "synchronous": 32}  # simulate_to_file's default batch width


def _check_order(order: str) -> None:
    if order not in ORDERS:
        raise ValueError(f"order must be one of {', '.join(ORDERS)}, got {order!r}")


def _check_anti_stall(anti_stall: str) -> None:
    if anti_stall not in ("original", "second_joint"):
        raise ValueError(f"anti_stall must be 'original' or 'second_joint', got {anti_stall!r}")


def initial_state(context: ControllerContext) -> ControllerState:
    """The state before the first step: all robots folded (angles 0), at rest, attracted."""
    n, B = context.tx.shape
    f32 = jnp.float32
    z = jnp.zeros((n, B), f32)
    buf0 = jnp.zeros((MEAN_WINDOW + 1, n, B), f32)
    return ControllerState(
        z, z, z, z, buf0, buf0, z, z, z, z, jnp.zeros((n, B), bool),
        jnp.full((n, B), -1, jnp.int32), z, jnp.full((n, B), -1, jnp.int32),
        jnp.zeros((n, B), bool), jnp.full((n, B), -1, jnp.int32),
        jnp.full((n, B), jnp.inf, f32), jnp.zeros((n, B), jnp.int32),
    )  # fmt: skip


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


def controller_step(
    context: ControllerContext,
    state: ControllerState,
    t: Array | int,
    *,
    priority_layer: bool = True,
    symmetric_dead_band: bool = False,
    anti_stall: str = "original",
) -> ControllerState:
    """One synchronous update of 0.25 s of the whole swarm: ``state`` at step ``t`` -> ``t + 1``.

    A pure function (no side effects, no Python state), traceable under the user's ``jit``,
    ``vmap`` and ``lax.scan``; ``t`` is the 0-based step index (an int32 scalar, may be traced).
    ``simulate_batch`` is exactly ``lax.scan`` of this function over ``t = 0..n_steps-1`` from
    ``initial_state(context)``, followed by ``controller_result``::

        step = lambda s, t: (controller_step(ctx, s, t), None)
        s, _ = lax.scan(step, initial_state(ctx), jnp.arange(N_STEPS, dtype=jnp.int32))
        result = controller_result(ctx, s)

    ``priority_layer``, ``symmetric_dead_band`` and ``anti_stall`` (``"original"`` or
    ``"second_joint"``) are static Python options, as in ``simulate_batch``.  Shapes follow
    ``ControllerContext``: robot-major ``(n, B)``, configurations along the trailing axis.
    """
    _check_anti_stall(anti_stall)
    t = jnp.asarray(t, jnp.int32)
    ctx = context
    s = state
    l1, l2 = ctx.l1, ctx.l2
    nbr, nmask = ctx.nbr, ctx.nmask
    cx, cy, tx, ty, at, bt = ctx.cx, ctx.cy, ctx.tx, ctx.ty, ctx.at, ctx.bt
    ops, assigned = ctx.ops, ctx.assigned
    opsN, assignedN, coefN, txN, tyN = ctx.opsN, ctx.assignedN, ctx.coefN, ctx.txN, ctx.tyN
    n, B = tx.shape
    f32 = jnp.float32
    ridx = jnp.arange(n, dtype=jnp.int32)[:, None]  # (n, 1)
    nbr3 = jnp.broadcast_to(nbr[:, :, None], (*nbr.shape, B))  # (n, K, B)
    m3 = nmask[:, :, None]  # (n, K, 1)
    K = nbr.shape[1]
    kslot = jnp.arange(K, dtype=jnp.int32)[None, :, None]
    z_on2 = f32(Z_ON * Z_ON)
    z_off2 = f32(Z_OFF * Z_OFF)

    def G(x):
        return x[nbr]  # (n, K, B)

    a, b = s.a, s.b
    ca, sa = jnp.cos(a), jnp.sin(a)
    ang = a + b + jnp.pi
    cs, ss = jnp.cos(ang), jnp.sin(ang)
    jx = cx + l1 * ca
    jy = cy + l1 * sa
    mx = jx + 0.5 * l2 * cs
    my = jy + 0.5 * l2 * ss
    ex = jx + l2 * cs
    ey = jy + l2 * ss
    jax_ = -l1 * sa - l2 * ss  # J_a
    jay = l1 * ca + l2 * cs
    jbx = -l2 * ss  # J_b
    jby = l2 * cs
    ea = a - at
    eb = b - bt
    abs_eb = jnp.abs(eb)
    mxN, myN, exN, eyN = G(mx), G(my), G(ex), G(ey)
    own = ((jx, jy), (mx, my), (ex, ey))
    cache = {}

    def pair(p, q):
        """(dx, dy, d^2) between own point p and every neighbour's point q (0 j, 1 m, 2 e)."""
        if (p, q) not in cache:
            nx, ny = ((jxN, jyN), (mxN, myN), (exN, eyN))[q]
            dx = own[p][0][:, None] - nx
            dy = own[p][1][:, None] - ny
            cache[p, q] = (dx, dy, dx * dx + dy * dy)
        return cache[p, q]

    def dist2(p, q):
        return pair(p, q)[2]

    jxN, jyN = (G(jx), G(jy)) if priority_layer else (None, None)

    yield_to, mem_pr, partner, winner = s.yield_to, s.mem_pr, s.partner, s.winner
    attracted_prev = yield_to < 0
    arrived = (
        jnp.where(
            abs_eb < ARRIVE_IN,
            True,
            jnp.where((abs_eb > ARRIVE_OUT) & attracted_prev, False, s.arrived),
        )
        & assigned
    )

    if priority_layer:
        self_pts = _Pts(jx, jy, mx, my, ex, ey, tx, ty)
        # -- end of existing deadlocks (evaluated from the winner's side) --
        has_p = partner >= 0
        pidx = jnp.where(has_p, partner, ridx)
        P = _Pts(*(_take(v, pidx) for v in self_pts))
        mutual = has_p & (_take(partner, pidx) == ridx)
        Aw = _Pts(*(jnp.where(winner, u, v) for u, v in zip(self_pts, P, strict=True)))
        Nl = _Pts(*(jnp.where(winner, v, u) for u, v in zip(self_pts, P, strict=True)))
        dead_w, _, close_p = _deadlock_geometry(Aw, Nl)
        end = (~dead_w) | (arrived & _take(arrived, pidx)) | (close_p > STOP_DEADLOCK**2)
        end = end | ~mutual
        ended = has_p & end
        yield_to = jnp.where(ended & (yield_to == partner), -1, yield_to)
        mem_pr = jnp.where(yield_to < 0, 0.0, mem_pr)
        partner = jnp.where(ended, -1, partner)
        winner = winner & (partner >= 0)
        attracted1 = yield_to < 0

        # -- new deadlocks between equal priorities --
        free = (partner < 0) & assigned & attracted1
        freeN = G(free)
        amb = jnp.abs(s.mean_b)
        slow_both = (amb < STALL_SPEED)[:, None] & (G(amb) < STALL_SPEED)
        N = _Pts(jxN, jyN, mxN, myN, exN, eyN, txN, tyN)
        S3 = _Pts(*(v[:, None, :] for v in self_pts))
        dead_i, dead_j, close = _deadlock_geometry(S3, N, dist2)
        z2 = z_on2
        close_ij = (dist2(2, 0) < z2) & (dist2(2, 1) < z2)
        close_ji = (dist2(0, 2) < z2) & (dist2(1, 2) < z2)
        arrivedN = G(arrived)
        base = m3 & free[:, None] & freeN & (ops[:, None] == opsN) & (t > DEADLOCK_FROM_STEP)
        base = base & (close <= STOP_DEADLOCK**2)
        cand = base & (
            ((~arrived)[:, None] & (slow_both | close_ij) & dead_i)
            | ((~arrivedN) & (slow_both | close_ji) & dead_j)
        )
        kc = jnp.min(jnp.where(cand, kslot, K), axis=1)
        any_c = kc < K
        kc = jnp.minimum(kc, K - 1)
        choice = jnp.where(any_c, jnp.take_along_axis(nbr3, kc[:, None], 1)[:, 0], -1)
        cidx = jnp.where(any_c, choice, ridx)
        form = any_c & (_take(choice, cidx) == ridx)
        dist_t = jnp.sqrt((ex - tx) ** 2 + (ey - ty) ** 2)
        dist_c = _take(dist_t, cidx)
        win = (dist_t > dist_c) | ((dist_t == dist_c) & (ridx < choice))
        partner = jnp.where(form, choice, partner)
        winner = jnp.where(form, win, winner)

        # -- yielding to higher priorities (with chains) --
        yielding1 = yield_to >= 0
        rz = jnp.where(yielding1, STATUS_ZONE + STATUS_MARGIN, STATUS_ZONE)[:, None]
        dz = jnp.minimum(
            jnp.minimum(
                jnp.minimum(dist2(0, 2), dist2(0, 1)), jnp.minimum(dist2(1, 2), dist2(1, 1))
            ),
            jnp.minimum(dist2(2, 2), dist2(2, 1)),
        )
        yieldingN = G(yielding1)
        eligible = m3 & (dz < rz * rz) & assignedN & ((~arrivedN) | yieldingN) & assigned[:, None]
        pseudo = ops + winner.astype(f32)
        is_partner = nbr3 == partner[:, None, :]
        pres = jnp.where(yieldingN, G(mem_pr), jnp.where(is_partner, G(pseudo), opsN))
        y_slot = nbr3 == yield_to[:, None, :]
        stay = yielding1 & (eligible & y_slot).any(axis=1)
        resist = jnp.where(
            stay[:, None],
            mem_pr[:, None],
            jnp.where(is_partner, pseudo[:, None], ops[:, None]),
        )
        press = eligible & (pres > resist)
        pm = jnp.where(press, pres, -jnp.inf)
        best = jnp.max(pm, axis=1)
        kp = jnp.min(jnp.where(press & (pm == best[:, None]), kslot, K), axis=1)
        any_p = kp < K
        kp = jnp.minimum(kp, K - 1)
        new_y = jnp.where(
            any_p,
            jnp.take_along_axis(nbr3, kp[:, None], 1)[:, 0],
            jnp.where(stay, yield_to, -1),
        )
        new_mem = jnp.where(any_p, best, jnp.where(stay, mem_pr, 0.0))
        # a robot of a deadlock pair that yields to a third robot leaves the pair
        partner = jnp.where((new_y >= 0) & (new_y != partner), -1, partner)
        released = yielding1 & (new_y < 0)
        for _ in range(CHAIN_DEPTH):
            yv = new_y >= 0
            yi = jnp.where(yv, new_y, ridx)
            rel = yv & _take(released, yi) & (new_y == yield_to)
            new_y = jnp.where(rel, -1, new_y)
            new_mem = jnp.where(rel, 0.0, new_mem)
            released = released | rel
        yield_to, mem_pr = new_y, new_mem
        # deadlock pairs are mutual
        has_p = partner >= 0
        pidx = jnp.where(has_p, partner, ridx)
        partner = jnp.where(has_p & (_take(partner, pidx) == ridx), partner, -1)
        winner = winner & (partner >= 0)
        attracted = yield_to < 0
    else:
        attracted = jnp.ones_like(arrived)

    # ---------------- rates ----------------
    loser = (partner >= 0) & ~winner
    pseudo = ops + winner.astype(f32)
    fac = K_ATTR * (pseudo + CONST_ATTRACTIVE) / 2
    on = attracted & ~loser & assigned
    va = jnp.where(on & (jnp.abs(ea) > ATTR_TOL_A), -jnp.sign(ea) * fac, 0.0)
    vb = jnp.where(on & (abs_eb > ATTR_TOL_B), -jnp.sign(eb) * fac, 0.0)

    zone2 = jnp.where(G(arrived) & G(attracted), z_off2, z_on2)
    fx = jnp.zeros_like(a)
    fy = jnp.zeros_like(a)
    hits = jnp.zeros((n, B), jnp.int32)
    dmin2 = s.min_d2
    for p_own, q_nbr, rep in ((2, 2, True), (2, 1, True), (1, 1, True), (1, 2, False)):
        dx, dy, dd = pair(p_own, q_nbr)
        dmin2 = jnp.minimum(dmin2, jnp.min(jnp.where(m3, dd, jnp.inf), axis=1))
        if rep:
            act = m3 & (dd < zone2)
            q = dd - 1.0
            hit = act & (q < GUARD_FLOOR)
            q = jnp.maximum(q, GUARD_FLOOR)
            w = jnp.where(act, coefN / (q * q), 0.0)
            fx = fx + jnp.sum(w * dx, axis=1)
            fy = fy + jnp.sum(w * dy, axis=1)
            hits = hits + jnp.sum(hit, axis=1, dtype=jnp.int32)
    va = va + K_REP * (fx * jax_ + fy * jay)
    vb = vb + K_REP * (fx * jbx + fy * jby)

    if priority_layer:
        pidx = jnp.where(partner >= 0, partner, ridx)
        ux = _take(tx, pidx) - ex
        uy = _take(ty, pidx) - ey
        un = jnp.sqrt(ux * ux + uy * uy)
        ux = ux / un
        uy = uy / un
        ka = (VMAX_A + VMIN_A) / REPULSIVE_TARGET_FACTOR
        kb = (VMAX_B + VMIN_B) / REPULSIVE_TARGET_FACTOR
        va = jnp.where(loser, va - ka * (ux * jax_ + uy * jay), va)
        vb = jnp.where(loser, vb - kb * (ux * jbx + uy * jby), vb)

    # anti-stall
    far = abs_eb > STALL_FAR
    add_a, add_b = s.add_a, s.add_b
    if anti_stall == "original":
        slow_a = jnp.abs(s.mean_a) < STALL_SPEED
        va = jnp.where(far & slow_a, va + add_a, va)
        add_a = jnp.where(far & ~slow_a, s.mean_a + jnp.sign(s.mean_a) * STALL_SPEED, add_a)
    slow_b = jnp.abs(s.mean_b) < STALL_SPEED
    vb = jnp.where(far & slow_b, vb + add_b, vb)
    add_b = jnp.where(far & ~slow_b, s.mean_b + jnp.sign(s.mean_b) * STALL_SPEED, add_b)

    va = shape_rate(va, s.va, VMIN_A, VMAX_A, t, symmetric_dead_band)
    vb = shape_rate(vb, s.vb, VMIN_B, VMAX_B, t, symmetric_dead_band)
    va = jnp.where(assigned, va, 0.0)
    vb = jnp.where(assigned, vb, 0.0)

    a_new = jnp.clip(a + DT * va, *A_LIMITS)
    b_new = jnp.clip(b + DT * vb, *B_LIMITS)
    late = t >= MEAN_WINDOW + 1
    mean_a = jnp.where(late, jnp.sum(s.buf_a, axis=0) / MEAN_WINDOW, s.mean_a)
    mean_b = jnp.where(late, jnp.sum(s.buf_b, axis=0) / MEAN_WINDOW, s.mean_b)
    buf_a = jnp.concatenate([s.buf_a[1:], va[None]], axis=0)
    buf_b = jnp.concatenate([s.buf_b[1:], vb[None]], axis=0)
    crit = (jnp.abs(a_new - at) < LABEL_TOL) & (jnp.abs(b_new - bt) < LABEL_TOL)
    conv_since = jnp.where(crit, jnp.where(s.conv_since < 0, t + 1, s.conv_since), -1)
    return ControllerState(
        a_new, b_new, va, vb, buf_a, buf_b, mean_a, mean_b, add_a, add_b, arrived,
        yield_to, mem_pr, partner, winner, conv_since,
        dmin2, s.hits + hits,
    )  # fmt: skip


def controller_result(context: ControllerContext, state: ControllerState) -> SimulationResult:
    """Labels and statistics of ``state`` after the last step, batch-major like ``simulate_batch``.

    Adds the final pose to the closest approach and applies the ``LABEL_TOL`` criterion.
    """
    ctx, s = context, state
    l1, l2 = ctx.l1, ctx.l2
    cx, cy, at, bt, nbr = ctx.cx, ctx.cy, ctx.at, ctx.bt, ctx.nbr
    m3 = ctx.nmask[:, :, None]

    def G(x):
        return x[nbr]

    ang = s.a + s.b + jnp.pi
    jx = cx + l1 * jnp.cos(s.a)
    jy = cy + l1 * jnp.sin(s.a)
    ex = jx + l2 * jnp.cos(ang)
    ey = jy + l2 * jnp.sin(ang)
    mx = jx + 0.5 * l2 * jnp.cos(ang)
    my = jy + 0.5 * l2 * jnp.sin(ang)
    dmin2 = s.min_d2
    for pxi, pyi, pxN, pyN in ((ex, ey, G(ex), G(ey)), (ex, ey, G(mx), G(my)),
                               (mx, my, G(mx), G(my)), (mx, my, G(ex), G(ey))):  # fmt: skip
        dd = (pxi[:, None] - pxN) ** 2 + (pyi[:, None] - pyN) ** 2
        dmin2 = jnp.minimum(dmin2, jnp.min(jnp.where(m3, dd, jnp.inf), axis=1))
    conv = (jnp.abs(s.a - at) < LABEL_TOL) & (jnp.abs(s.b - bt) < LABEL_TOL)
    steps = jnp.where(conv, s.conv_since, -1)
    return SimulationResult(
        converged=conv.T,
        final_angles=jnp.stack([s.a.T, s.b.T], axis=-1),
        steps_to_converge=steps.T.astype(jnp.int32),
        min_distance=jnp.sqrt(jnp.min(dmin2, axis=0)),
        guard_hits=jnp.sum(s.hits, axis=0, dtype=jnp.int32),
    )


def _run(
    ctx: ControllerContext,
    *,
    priority_layer: bool,
    n_steps: int,
    symmetric_dead_band: bool,
    anti_stall: str,
) -> SimulationResult:
    """Scan ``controller_step`` over ``n_steps`` steps and label the final pose."""
    kw = dict(
        priority_layer=priority_layer, symmetric_dead_band=symmetric_dead_band,
        anti_stall=anti_stall,
    )  # fmt: skip

    def step(s: ControllerState, t: Array):
        return controller_step(ctx, s, t, **kw), None

    s, _ = lax.scan(step, initial_state(ctx), jnp.arange(n_steps, dtype=jnp.int32))
    return controller_result(ctx, s)


_STATIC = ("l1", "l2", "priority_layer", "n_steps", "symmetric_dead_band", "anti_stall")


def _context_arrays(nbr, nmask, centers, targets, priority, parity, assigned, *, l1, l2):
    """``ControllerContext`` of batch-major inputs: targets ``(B, n, 2)``, the others ``(B, n)``."""
    c = centers  # float32 (float64 for the sequential order's float64 runs)
    folded = kin.folded_tip(c, l1, l2)
    tgt = jnp.where(assigned[..., None], targets.astype(c.dtype), folded[None])
    at, bt = kin.inverse(c[None], tgt, l1, l2, parity)
    at = jnp.where(assigned, at, 0.0)
    bt = jnp.where(assigned, bt, 0.0)
    return _context_from_robot_major(
        nbr, nmask, c[:, 0:1], c[:, 1:2], tgt[..., 0].T, tgt[..., 1].T, at.T, bt.T,
        priority.astype(c.dtype).T, assigned.T, l1=l1, l2=l2,
    )  # fmt: skip


_context_jit = jax.jit(_context_arrays, static_argnames=("l1", "l2"))


@partial(jax.jit, static_argnames=_STATIC)
def _simulate_jit(nbr, nmask, centers, targets, priority, parity, assigned, **kw):
    l1, l2 = kw.pop("l1"), kw.pop("l2")
    ctx = _context_arrays(nbr, nmask, centers, targets, priority, parity, assigned, l1=l1, l2=l2)
    return _run(ctx, **kw)


def _prepare(targets, centers, l1, l2, priority, parity, assigned, anti_stall=None):
    """Validated inputs and neighbour lists of ``simulate_batch`` / ``controller_context``."""
    targets = jnp.asarray(targets, jnp.float32)
    if targets.ndim != 3 or targets.shape[-1] != 2:
        raise ValueError(f"targets must have shape (B, n, 2), got {targets.shape}")
    B, n, _ = targets.shape
    centers_np = np.asarray(centers, np.float64)
    if centers_np.shape != (n, 2):
        raise ValueError(f"centers must have shape ({n}, 2), got {centers_np.shape}")
    if anti_stall is not None:
        _check_anti_stall(anti_stall)

    def opt(x, default, dtype):
        if x is None:
            return jnp.full((B, n), default, dtype)
        x = jnp.asarray(x, dtype)
        if x.shape != (B, n):
            raise ValueError(f"expected shape ({B}, {n}), got {x.shape}")
        return x

    priority = opt(priority, 1, jnp.int32)
    parity = opt(parity, 1, jnp.int32)
    assigned = opt(assigned, True, bool)
    nbr, nmask = neighbour_arrays(centers_np, neighbour_radius(l1, l2))
    return (
        jnp.asarray(nbr), jnp.asarray(nmask), jnp.asarray(centers_np, jnp.float32),
        targets, priority, parity, assigned,
    )  # fmt: skip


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
    args = _prepare(targets, centers, l1, l2, priority, parity, assigned)
    return _context_jit(*args, l1=float(l1), l2=float(l2))


def simulate_batch(
    targets: np.ndarray | Array,
    centers: np.ndarray | Array,
    l1: float,
    l2: float,
    priority: np.ndarray | Array | None = None,
    parity: np.ndarray | Array | None = None,
    assigned: np.ndarray | Array | None = None,
    priority_layer: bool = True,
    *,
    n_steps: int = N_STEPS,
    symmetric_dead_band: bool = False,
    anti_stall: str = "original",
    order: str = "sequential",
    precision: str = "float32",
) -> SimulationResult:
    """Run the DNF controller on ``B`` configurations of one swarm.

    ``targets (B, n, 2)`` mm; ``centers (n, 2)``; ``priority (B, n)`` 1..4 (default 1);
    ``parity (B, n)`` +1 right-armed / -1 left-armed (default +1); ``assigned (B, n)`` bool
    (default True; unassigned robots stay folded).  One compilation per ``(B, n)`` shape.
    ``order="sequential"`` updates the robots one by one in layout order with every flag of
    the priority layer in place, as the original (``jaxknn.simulator.sequential``); the
    synchronous order reads step ``t`` of every flag.  Without the priority layer the two
    orders are the same controller, and the synchronous step runs.  ``precision="float64"``
    (sequential order only) computes in float64 as the original does: it agrees with the
    original on more robots (99.0 % against 98.2 % on its 114-robot set) at a higher cost.
    The synchronous run, step by step: ``controller_context``, ``initial_state``,
    ``controller_step`` (``n_steps`` times) and ``controller_result``.
    """
    _check_order(order)
    if precision not in ("float32", "float64"):
        raise ValueError(f"precision must be float32 or float64, got {precision!r}")
    if order == "sequential" and priority_layer:
        if anti_stall != "original":
            raise ValueError("order='sequential' runs the original's anti-stall rule only")
        from jaxknn.simulator.sequential import simulate_sequential

        return simulate_sequential(
            targets, centers, l1, l2, priority, parity, assigned,
            n_steps=n_steps, symmetric_dead_band=symmetric_dead_band, precision=precision,
        )  # fmt: skip
    if precision != "float32":
        raise ValueError("precision='float64' needs order='sequential' with the priority layer")
    args = _prepare(targets, centers, l1, l2, priority, parity, assigned, anti_stall)
    return _simulate_jit(
        *args,
        l1=float(l1), l2=float(l2), priority_layer=bool(priority_layer), n_steps=int(n_steps),
        symmetric_dead_band=bool(symmetric_dead_band), anti_stall=anti_stall,
    )  # fmt: skip


# ------------------------------------------------------------------------------------------
# Datasets: deterministic random targets and resumable chunked HDF5 writing
# ------------------------------------------------------------------------------------------


def random_configurations(
    seed: int, start: int, stop: int, centers: np.ndarray, l1: float, l2: float
) -> np.ndarray:
    """Targets of configurations ``start..stop-1`` of a seeded dataset, ``(stop-start, n, 2)``.

    Configuration ``i`` uses ``jax.random.fold_in(PRNGKey(seed), i)``, so any chunking (and a
    resume) yields the same targets.
    """
    key = jax.random.PRNGKey(seed)
    c = jnp.asarray(centers, jnp.float32)
    idx = jnp.arange(start, stop, dtype=jnp.uint32)
    out = jax.vmap(lambda i: kin.random_targets(jax.random.fold_in(key, i), c, l1, l2))(idx)
    return np.asarray(out, np.float32)


class PartialFileMismatchError(ValueError):
    """An existing ``OUT.partial`` was written with different arguments."""


def _digest(*arrays) -> str:
    h = hashlib.sha256()
    for x in arrays:
        x = np.ascontiguousarray(x)
        h.update(str(x.dtype).encode() + str(x.shape).encode())
        h.update(x.tobytes())
    return h.hexdigest()[:32]


def _has_progress(path: str) -> bool:
    """Whether a ``.partial`` holds a complete header (its ``completed_configs`` record, written
    last); a file that cannot be opened as HDF5 counts as having one (it is not ours to drop)."""
    import h5py

    try:
        with h5py.File(path, "r") as handle:
            return "completed_configs" in handle.attrs
    except OSError:
        return True


def simulate_to_file(
    path: str | os.PathLike,
    centers: np.ndarray,
    l1: float,
    l2: float,
    pitch: float,
    *,
    n_configs: int | None = None,
    seed: int | None = None,
    targets: np.ndarray | None = None,
    parity: np.ndarray | None = None,
    priority: np.ndarray | None = None,
    assigned: np.ndarray | None = None,
    priority_layer: bool = True,
    chunk: int = 256,
    batch: int | None = None,
    command: str | None = None,
    on_chunk: Callable[[int, int], None] | None = None,
    compression: str = "gzip",
    order: str = "sequential",
    precision: str = "float32",
) -> str:
    """Simulate a dataset into ``path`` (``jaxknn.swarm/1``), chunk by chunk, resumably.

    Either ``n_configs`` and ``seed`` (random targets, uniform by area, configuration ``i``
    from ``fold_in(PRNGKey(seed), i)``) or ``targets (N, n, 2)`` (a plan; ``parity``,
    ``priority``, ``assigned`` optional ``(N, n)``).  Writes ``path + '.partial'``, records the
    completed count after each chunk of ``chunk`` configurations, resumes a partial file
    written with the same arguments (else raises :class:`PartialFileMismatchError`), and
    renames it to ``path`` when complete.  Every simulation call has the fixed shape
    ``(batch, n)`` (the last one padded), so labels do not depend on ``chunk``.
    ``on_chunk(done, total)`` is called after every chunk (and once at the start).
    ``order`` as in ``simulate_batch``; ``batch`` defaults to ``BATCH[order]`` (the sequential
    order runs fastest on wide batches; labels do not depend on it).  Returns the final path.
    """
    import h5py

    path = os.fspath(path)
    partial_path = path + ".partial"
    centers = np.asarray(centers, np.float64)
    n = centers.shape[0]
    if targets is None:
        if n_configs is None or seed is None:
            raise ValueError("give either targets, or n_configs and seed")
        N = int(n_configs)
    else:
        targets = np.asarray(targets, np.float32)
        if targets.ndim != 3 or targets.shape[1:] != (n, 2):
            raise ValueError(f"targets must have shape (N, {n}, 2), got {targets.shape}")
        N = targets.shape[0]

    def opt(x, dtype):
        if x is None:
            return None
        x = np.asarray(x, dtype)
        if x.shape != (N, n):
            raise ValueError(f"expected shape ({N}, {n}), got {x.shape}")
        return x

    parity = opt(parity, np.int8)  # None: the format's default, filled in per chunk
    priority = opt(priority, np.int8)
    assigned = opt(assigned, bool)
    if N <= 0 or n <= 0:
        raise ValueError(f"need at least one configuration and one robot, got N={N}, n={n}")
    _check_order(order)
    batch = min(N, BATCH[order] if batch is None else int(batch))
    if chunk < 1 or batch < 1:
        raise ValueError(f"chunk and batch must be positive, got chunk={chunk}, batch={batch}")

    fingerprint = {
        "schema": "jaxknn.swarm/1",
        "generator": GENERATOR_VERSION,
        "n_configs": N,
        "n_robots": n,
        "seed": None if seed is None else int(seed),
        "l1": float(l1),
        "l2": float(l2),
        "pitch": float(pitch),
        "priority_layer": bool(priority_layer),
        "order": order,
        "precision": precision,
        "batch": int(batch),
        "centers": _digest(centers),
        "plan": None
        if targets is None
        else _digest(
            targets,
            np.zeros(0) if parity is None else parity,
            np.zeros(0) if priority is None else priority,
            np.zeros(0) if assigned is None else assigned,
        ),
    }
    fp_json = json.dumps(fingerprint, sort_keys=True)
    layer = "on" if priority_layer else "off"
    wide = ", float64" if precision == "float64" else ""
    generator = (
        f"jaxknn.simulate {GENERATOR_VERSION} (DNF, priority layer {layer}, {order} order{wide})"
    )
    rows = max(1, min(N, 64))

    if os.path.exists(partial_path) and not _has_progress(partial_path):
        os.unlink(partial_path)  # a header interrupted before it was complete: nothing to keep
    if os.path.exists(partial_path):
        f = h5py.File(partial_path, "a")
        old = f.attrs.get("simulate_arguments", None)
        if isinstance(old, bytes):
            old = old.decode()
        if old != fp_json:
            f.close()
            try:
                old_args = json.loads(old)
                diff = [k for k in sorted(old_args) if fingerprint.get(k) != old_args[k]]
                diff = diff or ["(format)"]
            except (TypeError, ValueError):
                diff = ["(no recorded arguments)"]
            raise PartialFileMismatchError(
                f"{partial_path}: an unfinished simulation with different arguments is in the "
                f"way (differs in: {', '.join(diff)}); delete it or rerun with the arguments "
                f"it was started with"
            )
        done = int(f.attrs["completed_configs"])
    else:
        f = h5py.File(partial_path, "w")
        try:
            f.attrs["schema"] = "jaxknn.swarm/1"
            f.attrs["pitch_mm"] = float(pitch)
            f.attrs["alpha_arm_mm"] = float(l1)
            f.attrs["beta_arm_mm"] = float(l2)
            f.attrs["generator"] = generator
            if seed is not None:
                f.attrs["seed"] = int(seed)
            f.attrs["command"] = command if command is not None else fp_json
            f.attrs["simulate_arguments"] = fp_json
            kw = dict(compression=compression)
            f.create_dataset("layout/centers", data=centers, **kw)
            f.create_dataset("targets", (N, n, 2), np.float32, chunks=(rows, n, 2), **kw)
            f.create_dataset("converged", (N, n), bool, chunks=(rows, n), **kw)
            f.create_dataset("parity", (N, n), np.int8, chunks=(rows, n), **kw)
            f.create_dataset("priority", (N, n), np.int8, chunks=(rows, n), **kw)
            f.create_dataset("assigned", (N, n), bool, chunks=(rows, n), **kw)
            f.create_dataset("meta/steps_to_converge", (N, n), np.int32, chunks=(rows, n), **kw)
            f.create_dataset("meta/final_angles", (N, n, 2), np.float32, chunks=(rows, n, 2), **kw)
            f.create_dataset("meta/min_distance", (N,), np.float32, chunks=(rows,), **kw)
            f.create_dataset("meta/guard_hits", (N,), np.int32, chunks=(rows,), **kw)
            f.flush()
            f.attrs["completed_configs"] = 0  # last: a header that failed is removed, not resumed
        except BaseException:
            f.close()
            os.unlink(partial_path)  # a failed start never blocks (or is resumed by) a later run
            raise
        done = 0

    try:
        if on_chunk is not None:
            on_chunk(done, N)
        while done < N:
            stop = min(N, done + chunk)
            if targets is None:
                tg = random_configurations(int(seed), done, stop, centers, l1, l2)
            else:
                tg = targets[done:stop]
            m = stop - done
            par = np.ones((m, n), np.int8) if parity is None else parity[done:stop]
            pri = np.ones((m, n), np.int8) if priority is None else priority[done:stop]
            asg = np.ones((m, n), bool) if assigned is None else assigned[done:stop]
            if assigned is not None:
                folded = np.asarray(kin.folded_tip(centers.astype(np.float32), l1, l2))
                tg = np.where(asg[..., None], tg, folded[None]).astype(np.float32)
            outs = []
            for s0 in range(0, m, batch):
                s1 = min(m, s0 + batch)
                pad = batch - (s1 - s0)

                def padded(x, s0=s0, s1=s1, pad=pad):
                    x = x[s0:s1]
                    return np.concatenate([x, np.repeat(x[:1], pad, 0)]) if pad else x

                r = simulate_batch(
                    padded(tg), centers, l1, l2, padded(pri), padded(par), padded(asg),
                    priority_layer=priority_layer, order=order, precision=precision,
                )  # fmt: skip
                outs.append(jax.tree_util.tree_map(lambda x, k=s1 - s0: np.asarray(x)[:k], r))
            res = SimulationResult(*(np.concatenate(parts) for parts in zip(*outs, strict=True)))
            f["targets"][done:stop] = tg
            f["converged"][done:stop] = res.converged
            f["parity"][done:stop] = par
            f["priority"][done:stop] = pri
            f["assigned"][done:stop] = asg
            f["meta/steps_to_converge"][done:stop] = res.steps_to_converge
            f["meta/final_angles"][done:stop] = res.final_angles
            f["meta/min_distance"][done:stop] = res.min_distance
            f["meta/guard_hits"][done:stop] = res.guard_hits
            f.attrs["completed_configs"] = stop
            f.flush()
            done = stop
            if on_chunk is not None:
                on_chunk(done, N)
    finally:
        f.close()
    os.replace(partial_path, path)
    return path
