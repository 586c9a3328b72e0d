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
   ``lax.scan`` over the robots in layout order; each turn (``visit.turn``) computes its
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
    SimulationResult,
    context_arrays,
    controller_result,
    prepare_inputs,
    robot_points,
)
from jaxknn.simulator.visit import Flags, TurnResult, Visit, turn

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

    def one_turn(flags: Flags, v: Visit) -> tuple[Flags, TurnResult]:
        return turn(flags, v, t, pts, sctx.flag_nbr, sctx.flag_real)

    return lax.scan(one_turn, flags, visits)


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
        a=z,
        b=z,
        va=z,
        vb=z,
        buf_a=buf,
        buf_b=buf,
        mean_a=z,
        mean_b=z,
        add_a=z,
        add_b=z,
        conv_since=jnp.full((n, batch), -1, jnp.int32),
        min_d2=jnp.full((n, batch), jnp.inf, dtype),
        hits=jnp.zeros((n, batch), jnp.int32),
    )
    f = jnp.zeros((n + 1, batch), dtype)
    flags = Flags(
        attracted=jnp.ones((n + 1, batch), bool),
        yield_to=jnp.full((n + 1, batch), -1, jnp.int32),
        mem_pr=f,
        moving=jnp.ones((n + 1, batch), bool),
        pair=jnp.zeros((n + 1, batch), jnp.int32),
        pseudo=jnp.concatenate([ctx.ops, jnp.ones((1, batch), dtype)]),
        rt_x=f,
        rt_y=f,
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
