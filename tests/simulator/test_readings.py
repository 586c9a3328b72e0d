"""One test per reading of ``jaxknn.simulator.controller`` (1-15), each on a case of one to
four robots worked by hand: the expected numbers are derived in the comments, not taken from a
run."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from jaxknn import kinematics as kin
from jaxknn.simulator import rules, synchronous
from jaxknn.simulator.constants import (
    DT,
    N_STEPS,
    STOP_DEADLOCK,
    VMAX_A,
    VMAX_B,
    VMIN_A,
    VMIN_B,
    Z_ON,
    neighbour_radius,
)
from jaxknn.simulator.context import controller_context, initial_state
from jaxknn.simulator.controller import simulate_batch
from jaxknn.simulator.options import SimulationOptions
from jaxknn.simulator.synchronous import Layer, controller_step

L1, L2 = 8.0, 17.0
F32 = np.float32


def tips(centers, angles):
    """Tips ``(1, n, 2)`` of robots at ``centers`` with joint angles ``angles (n, 2)``."""
    c = jnp.asarray(centers, jnp.float32)
    a, b = jnp.asarray(angles, jnp.float32).T
    return np.asarray(kin.forward(c, a, b, L1, L2))[None]


def context(centers, target_tips, **kw):
    return controller_context(np.asarray(target_tips, F32)[None], centers, L1, L2, **kw)


def state_at(ctx, centers, current_tips, **fields):
    """The initial state with the robots moved to ``current_tips`` (right-armed)."""
    a, b = kin.inverse(jnp.asarray(centers, jnp.float32), jnp.asarray(current_tips, F32), L1, L2)
    return initial_state(ctx)._replace(a=a[:, None], b=b[:, None], **fields)


def col(x):
    return np.asarray(x)[:, 0].tolist()


LONE = [[0.0, 0.0]]
FAR = [[1.0, -1.0]]  # a lone robot's target angles, far from the folded start


def test_reading_1_speeds_are_the_originals_rpm():
    # 2 pi rpm / 60 with rpm 0.73 / 2.78 and 0.98 / 3.75
    assert (VMIN_A, VMAX_A) == pytest.approx((0.07645, 0.29112), abs=5e-6)
    assert (VMIN_B, VMAX_B) == pytest.approx((0.10263, 0.39270), abs=5e-6)
    # from rest, the first update moves each joint at exactly v_min towards its target:
    # a* = 1 > 0 -> +v_min; b* = -1 < 0 -> -v_min
    ctx = context(LONE, tips(LONE, FAR)[0])
    s = controller_step(ctx, initial_state(ctx), 0)
    assert col(s.va) == [F32(VMIN_A)] and col(s.vb) == [-F32(VMIN_B)]
    assert col(s.a) == [F32(DT) * F32(VMIN_A)] and col(s.b) == [-F32(DT) * F32(VMIN_B)]


def test_reading_2_the_label_reads_the_angles_after_the_last_update():
    assert (N_STEPS, DT) == (208, 0.25)
    # one update: the angles are those of reading 1's first step, far from the target
    r = simulate_batch(
        tips(LONE, FAR), LONE, L1, L2, options=SimulationOptions(order="synchronous", n_steps=1)
    )
    assert np.asarray(r.final_angles)[0, 0].tolist() == [DT * F32(VMIN_A), -DT * F32(VMIN_B)]
    assert not bool(r.converged[0, 0]) and int(r.steps_to_converge[0, 0]) == -1
    # the folded target: within 0.08 rad after the first update, and still after the 208th
    r = simulate_batch(
        tips(LONE, [[0.0, 0.0]]), LONE, L1, L2, options=SimulationOptions(order="synchronous")
    )
    assert bool(r.converged[0, 0]) and int(r.steps_to_converge[0, 0]) == 1


def test_reading_3_joint_limits_clamp_the_angle_not_the_rate():
    ctx = context(LONE, tips(LONE, FAR)[0])
    s = initial_state(ctx)._replace(
        a=jnp.full((1, 1), math.pi - 0.01, jnp.float32),
        b=jnp.full((1, 1), math.radians(150.0) - 0.01, jnp.float32),
        va=jnp.full((1, 1), VMAX_A, jnp.float32),
        vb=jnp.full((1, 1), VMAX_B, jnp.float32),
    )
    # commanded v_max again (no growth, no reversal): a + 0.25 v_max passes pi, b passes 150 deg
    va, vb = jnp.full((1, 1), VMAX_A, jnp.float32), jnp.full((1, 1), VMAX_B, jnp.float32)
    out = synchronous.move(ctx, s, va, vb, jnp.asarray(5), symmetric_dead_band=False)
    assert col(out.a) == [F32(math.pi)] and col(out.b) == [F32(math.radians(150.0))]
    assert col(out.va) == [F32(VMAX_A)] and col(out.vb) == [F32(VMAX_B)]  # remembered unclamped


def test_reading_4_the_six_step_mean_sums_seven_rates():
    buf = (jnp.arange(1, 8, dtype=jnp.float32) * 0.01)[:, None]  # rates 0.01 .. 0.07
    mean0, v = jnp.asarray([0.5]), jnp.asarray([0.9])
    new, mean = rules.speed_memory(buf, mean0, v, jnp.asarray(7))
    assert float(mean[0]) == pytest.approx(0.28 / 6, rel=1e-6)  # (0.01 + .. + 0.07) / 6
    assert np.asarray(new)[:, 0] == pytest.approx([0.02, 0.03, 0.04, 0.05, 0.06, 0.07, 0.9])
    _, mean = rules.speed_memory(buf, mean0, v, jnp.asarray(6))
    assert float(mean[0]) == 0.5  # not before step 7 (the mean read at step 8)
    # a lone robot: after 7 updates the mean is still 0, after 8 it is the first 7 rates / 6
    ctx = context(LONE, tips(LONE, FAR)[0])
    s, rates = initial_state(ctx), []
    for t in range(8):
        s = controller_step(ctx, s, t)
        rates.append(float(s.vb[0, 0]))
        if t == 6:
            assert float(s.mean_b[0, 0]) == 0.0
    assert float(s.mean_b[0, 0]) == pytest.approx(sum(rates[:7]) / 6, rel=1e-6)


def test_reading_5_anti_stall_adds_the_remembered_offset_while_slow():
    v, add = jnp.asarray([0.1, 0.1, 0.1, 0.1]), jnp.asarray([0.03, 0.03, 0.03, 0.03])
    mean = jnp.asarray([0.05, 0.1, -0.1, 0.05])
    far = jnp.asarray([True, True, True, False])
    v2, add2 = rules.anti_stall(v, mean, add, far)
    # slow: v + add; fast: offset refreshed to mean + 0.08 sign(mean); near: nothing
    assert np.asarray(v2) == pytest.approx([0.13, 0.1, 0.1, 0.1])
    assert np.asarray(add2) == pytest.approx([0.03, 0.18, -0.18, 0.03])
    # "second_joint" leaves the first joint alone
    ctx = context(LONE, tips(LONE, FAR)[0])
    s = initial_state(ctx)._replace(
        mean_a=jnp.full((1, 1), 0.05), add_a=jnp.full((1, 1), 0.03), add_b=jnp.full((1, 1), 0.03)
    )
    one = jnp.full((1, 1), 0.1)
    va, vb, _, _ = synchronous.stall(ctx, s, one, one, "original")
    assert (col(va), col(vb)) == (pytest.approx([0.13]), pytest.approx([0.13]))
    va, vb, _, _ = synchronous.stall(ctx, s, one, one, "second_joint")
    assert (col(va), col(vb)) == (pytest.approx([0.1]), pytest.approx([0.13]))


def test_reading_6_the_dead_band_is_asymmetric():
    # the previous rate equal to the rate: no reversal, no rise or fall rule, not from rest
    v = jnp.asarray([0.3, 0.7, -0.3, -0.7], jnp.float32) * F32(VMIN_A)
    t = jnp.asarray(1)
    out = rules.shape_rate(v, v, VMIN_A, VMAX_A, t)
    assert np.asarray(out).tolist() == [0.0, F32(VMIN_A), 0.0, 0.0]  # every negative -> 0
    out = rules.shape_rate(v, v, VMIN_A, VMAX_A, t, symmetric_dead_band=True)
    assert np.asarray(out).tolist() == [0.0, F32(VMIN_A), 0.0, -F32(VMIN_A)]


def test_reading_7_rise_and_fall_from_at_least_v_min():
    prev = jnp.asarray([0.2, 0.2, 0.2, 0.2, 0.2, 0.05], jnp.float32)
    v = jnp.asarray([0.3, 0.22, 0.1, 0.15, -0.1, 0.2], jnp.float32)
    out = rules.shape_rate(v, prev, VMIN_A, VMAX_A, jnp.asarray(3))
    # +50 % -> 1.2 prev; +10 % kept; -50 % -> 0.8 prev; -25 % kept; reversal -> 0;
    # from |prev| < v_min no rule
    assert np.asarray(out) == pytest.approx([0.24, 0.22, 0.16, 0.15, 0.0, 0.2], rel=1e-6)


def test_reading_8_arrived_with_hysteresis():
    berr = jnp.asarray([0.02, 0.03, 0.03, 0.04, 0.04])
    before = jnp.asarray([False, False, True, True, True])
    attracted = jnp.asarray([True, True, True, True, False])
    out = rules.arrival(berr, before, attracted)
    # in below 0.025; kept between; out above 0.035 only while attracted
    assert np.asarray(out).tolist() == [True, False, True, False, True]
    # computed with the layer off too
    ctx = context(LONE, tips(LONE, [[0.0, 0.0]])[0])
    s = controller_step(ctx, initial_state(ctx), 0, priority_layer=False)
    assert col(s.arrived) == [True]


def test_reading_9_robot_order_does_not_matter_in_the_synchronous_order():
    # three mutually adjacent robots of distinct priorities (no ties to break by index)
    centers = np.array([[0.0, 0.0], [25.26, 0.0], [12.63, 21.876]])
    rng = np.random.default_rng(1)
    angles = np.stack([rng.uniform(-3, 3, (6, 3)), -rng.uniform(0.3, 2.8, (6, 3))], -1)
    targets = np.concatenate([tips(centers, angles[k]) for k in range(6)])
    priority = np.tile([1, 2, 3], (6, 1))
    perm = [2, 0, 1]
    kw = dict(options=SimulationOptions(order="synchronous"))
    r = simulate_batch(targets, centers, L1, L2, priority=priority, **kw)
    p = simulate_batch(targets[:, perm], centers[perm], L1, L2, priority=priority[:, perm], **kw)
    for name in ("converged", "final_angles", "steps_to_converge"):
        assert np.array_equal(np.asarray(getattr(r, name))[:, perm], getattr(p, name)), name
    assert np.array_equal(r.min_distance, p.min_distance)


# two robots one pitch apart: robot 0 stretched along +x (a = 0, b = pi), its tip at (25, 0);
# robot 1 folded, its mid-arm at 25.26 + 8 - 8.5 = 24.76: 0.24 mm from robot 0's tip
PAIR = [[0.0, 0.0], [25.26, 0.0]]
TOUCHING = [[0.0, math.pi], [0.0, 0.0]]
FAR2 = [[1.0, -1.0], [2.0, -1.5]]


def _pair_state(ctx, **fields):
    a, b = jnp.asarray(TOUCHING, jnp.float32).T
    return initial_state(ctx)._replace(a=a[:, None], b=b[:, None], **fields)


def test_reading_10_the_lower_priority_yields_and_remembers_the_pressure():
    ctx = context(PAIR, tips(PAIR, FAR2)[0], priority=np.array([[1, 2]]))
    s = controller_step(ctx, _pair_state(ctx), 0)
    assert col(s.yield_to) == [1, -1] and col(s.mem_pr) == [2.0, 0.0]
    # robot 1 arrived (at its folded target) and not yielding: it exerts no pressure
    targets = np.concatenate([tips(PAIR, FAR2)[0, :1], tips(PAIR, [[0, 0], [0, 0]])[0, 1:]])
    ctx = context(PAIR, targets, priority=np.array([[1, 2]]))
    s = controller_step(ctx, _pair_state(ctx), 0)
    assert col(s.yield_to) == [-1, -1]
    # robot 0 yielding to 1 but folded, out of 1's zone (7.8 mm): it stops yielding
    ctx = context(PAIR, tips(PAIR, FAR2)[0], priority=np.array([[1, 2]]))
    s = initial_state(ctx)._replace(
        yield_to=jnp.asarray([[1], [-1]], jnp.int32), mem_pr=jnp.asarray([[2.0], [0.0]])
    )
    s = controller_step(ctx, s, 0)
    assert col(s.yield_to) == [-1, -1] and col(s.mem_pr) == [0.0, 0.0]


def _layer(yield_to):
    n = len(yield_to)
    yt = jnp.asarray(yield_to, jnp.int32)[:, None]
    return Layer(
        arrived=jnp.zeros((n, 1), bool), yield_to=yt,
        mem_pr=jnp.where(yt >= 0, 2.0, 0.0), partner=jnp.full((n, 1), -1, jnp.int32),
        winner=jnp.zeros((n, 1), bool),
    )  # fmt: skip


def test_reading_11_chain_release_walks_the_whole_tree():
    ridx = jnp.arange(4, dtype=jnp.int32)[:, None]
    # 0 -> 1 -> 2 -> 3; robot 2 stopped yielding to 3: 1, then 0, are released too
    before, after = _layer([1, 2, 3, -1]), _layer([1, 2, -1, -1])
    released = jnp.asarray([[False], [False], [True], [False]])
    out = synchronous.chain_release(before, after, released, ridx)
    assert col(out.yield_to) == [-1, -1, -1, -1] and col(out.mem_pr) == [0.0] * 4
    # a robot that has just started yielding to a released robot keeps yielding
    before, after = _layer([-1, 2, 3, -1]), _layer([1, -1, -1, -1])
    released = jnp.asarray([[False], [True], [False], [False]])
    out = synchronous.chain_release(before, after, released, ridx)
    assert col(out.yield_to) == [1, -1, -1, -1]


def test_reading_12_geometric_deadlock_test_and_pair_formation():
    assert STOP_DEADLOCK == pytest.approx(12.8)

    def pts(elbow, mid, tip, target):
        return rules.Pts(*(jnp.asarray(float(v)) for p in (elbow, mid, tip, target) for v in p))

    # tips 2 mm apart on the x axis, the closest pair; A heads for x = 20 (through N's tip at 12)
    a = pts((0, 0), (5, 0), (10, 0), (20, 0))
    # N heads for x = 2, behind A's tip: on A's axis N starts ahead (2 >= 0) and ends behind
    # (-80 < |v|^2 = 100): a deadlock; heading for x = 30 (200 >= 100): none
    n_swap = pts((22, 0), (17, 0), (12, 0), (2, 0))
    n_same = pts((22, 0), (17, 0), (12, 0), (30, 0))
    dead_a, _, close2 = rules.deadlock_geometry(a, n_swap)
    assert bool(dead_a) and float(close2) == 4.0
    assert not bool(rules.deadlock_geometry(a, n_same)[0])
    # two robots of equal priority, tips at (19, 0) and (21, 0), slow (mean 0), from step 11:
    # a pair; the one farther from its target wins, a tie goes to the lower index
    centers = [[0.0, 0.0], [40.0, 0.0]]
    now = jnp.asarray([[19.0, 0.0], [21.0, 0.0]])
    for targets, winner in (([[24.0, 0], [16.0, 0]], [True, False]),
                            ([[23.0, 0], [16.0, 0]], [False, True])):  # fmt: skip
        ctx = context(centers, targets)
        s = state_at(ctx, centers, now)
        assert col(controller_step(ctx, s, 10).partner) == [-1, -1]  # not before step 11
        s = controller_step(ctx, s, 11)
        assert col(s.partner) == [1, 0] and col(s.winner) == winner


def test_reading_13_and_14_unassigned_robots_stay_folded_and_are_labelled_converged():
    targets = tips(PAIR, FAR2)
    assigned = np.array([[True, False]])
    for order in ("synchronous", "sequential"):
        r = simulate_batch(
            targets, PAIR, L1, L2, assigned=assigned, options=SimulationOptions(order=order)
        )
        assert np.asarray(r.final_angles)[0, 1].tolist() == [0.0, 0.0], order
        assert bool(r.converged[0, 1]), order
    ctx = context(PAIR, targets[0], assigned=assigned)
    s = initial_state(ctx)
    for t in range(3):
        s = controller_step(ctx, s, t)
    assert col(s.va)[1] == 0.0 and col(s.vb)[1] == 0.0
    assert not bool(s.arrived[1, 0]) and int(s.yield_to[1, 0]) == -1


def test_reading_15_min_distance_is_the_closest_tip_or_mid_arm_approach():
    # both robots at their folded targets never move. Robot 0: tip (-9, 0), mid (-0.5, 0);
    # robot 1: tip (16.26, 0), mid (24.76, 0); the closest pair is mid 0 - tip 1: 16.76 mm.
    # A third robot beyond the neighbour radius does not count.
    centers = [[0.0, 0.0], [25.26, 0.0], [25.26 + neighbour_radius(L1, L2) + 1.0, 0.0]]
    targets = tips(centers, [[0.0, 0.0]] * 3)
    assert Z_ON < 16.76  # no repulsion either
    for order in ("synchronous", "sequential"):
        r = simulate_batch(targets, centers, L1, L2, options=SimulationOptions(order=order))
        assert float(r.min_distance[0]) == pytest.approx(16.76, abs=1e-5), order
        assert np.asarray(r.final_angles).tolist() == [[[0.0, 0.0]] * 3], order


# ---- readings 16-19 of the sequential order -------------------------------------------------


def test_reading_16_the_sequential_order_does_not_clamp_the_joints():
    # a lone left-armed robot whose target has b* = 2.9 rad, beyond the 150 deg (2.618 rad)
    # stop: the synchronous order stops at the stop (0.28 rad short: not converged), the
    # sequential order integrates through it, as the original
    # (the engines themselves: simulate_batch refuses such a target, as the original's
    # set_target does, see the last assertion)
    from jaxknn.simulator.batch import _dispatch

    targets = np.asarray(kin.forward(jnp.zeros(2), 0.5, 2.9, L1, L2))[None, None]
    parity = np.array([[-1]])
    arrays = (targets, LONE, L1, L2, None, parity, None)
    sync = _dispatch(arrays, SimulationOptions(order="synchronous"))
    seq = _dispatch(arrays, SimulationOptions(order="sequential"))
    assert float(sync.final_angles[0, 0, 1]) == F32(math.radians(150.0))
    assert not bool(sync.converged[0, 0])
    assert bool(seq.converged[0, 0]) and float(seq.final_angles[0, 0, 1]) > math.radians(150.0)
    refused = simulate_batch(targets, LONE, L1, L2, parity=parity)
    assert not bool(refused.converged[0, 0])
    assert np.asarray(refused.final_angles).tolist() == [[[0.0, 0.0]]]


def test_reading_17_the_sequential_chain_release_follows_one_branch_deep():
    from jaxknn.simulator import sequential as seq
    from jaxknn.simulator import visit

    # four robots, all neighbours of each other; 0 yields to 1, 1 yields to 2, and 2 was
    # just released: the chain from 2 frees 1, then 0
    n = 4
    others = np.array([[j for j in range(n) if j != i] for i in range(n)])
    nbr, real = seq.flag_slots(others, np.ones(others.shape, bool))
    yield_to = jnp.asarray([1, 2, -1, -1, -1], jnp.int32)[:, None]
    flags = visit.Flags(
        attracted=yield_to < 0, yield_to=yield_to, mem_pr=jnp.where(yield_to >= 0, 2.0, 0.0),
        moving=jnp.ones((n + 1, 1), bool), pair=jnp.zeros((n + 1, 1), jnp.int32),
        pseudo=jnp.ones((n + 1, 1)), rt_x=jnp.zeros((n + 1, 1)), rt_y=jnp.zeros((n + 1, 1)),
    )  # fmt: skip
    out = visit._chain(flags, jnp.asarray([2], jnp.int32), jnp.asarray(nbr), jnp.asarray(real))
    assert col(out.attracted) == [True] * 5 and col(out.yield_to) == [-1] * 5
    assert col(out.mem_pr) == [0.0] * 5
