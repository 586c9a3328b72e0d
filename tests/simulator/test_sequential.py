"""The original's update order: neighbour order, the status table, agreement with the original."""

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from jaxknn.io import dataset
from jaxknn.layout import hex_lattice
from jaxknn.simulator import controller as sim
from jaxknn.simulator import sequential as seq
from jaxknn.simulator import visit
from jaxknn.simulator.options import SimulationOptions

REFERENCE = Path(__file__).parents[1] / "data" / "reference"


def test_neighbour_order_is_near_ring_then_far_by_row_then_column():
    c = hex_lattice(19)
    idx, mask = seq.original_neighbour_order(c, sim.neighbour_radius(8.0, 17.0))
    centre = int(np.argmin(np.linalg.norm(c, axis=1)))
    js = idx[centre][mask[centre]]
    d = np.linalg.norm(c[js] - c[centre], axis=1)
    pitch = d.min()
    near = d < 1.25 * pitch
    assert near[:6].all() and not near[6:].any() and len(js) == 18
    for part in (js[:6], js[6:]):
        rel = c[part] - c[centre]
        key = list(zip(np.round(rel[:, 1], 3), rel[:, 0], strict=True))
        assert key == sorted(key)  # by row (y), then column (x)


def _literal_status_change(aA, nA, sa, sn, ops_i, ops_j, pr_i, pr_j, ps_i, ps_j):
    """The original's ``agent_status_change`` table written out case by case.

    Returns (changed, sets_off, remembered, leaves_pair); j is taken to count (not arrived).
    """
    table = {
        (0, 0): [(1, 1, pr_i, pr_j, pr_j), (1, 0, ops_i, pr_j, pr_j), (0, 1, pr_i, ops_j, ops_j),
                 (0, 0, pr_i, pr_j, pr_j)],
        (1, 1): [(1, 1, ps_i, ps_j, ps_j), (1, 0, ops_i, ops_j, ps_j), (0, 1, ops_i, ops_j, ops_j),
                 (0, 0, ops_i, ops_j, ps_j)],
        (1, 0): [(1, 1, ps_i, pr_j, pr_j), (1, 0, ops_i, pr_j, pr_j), (0, 1, ops_i, ops_j, ops_j),
                 (0, 0, ops_i, pr_j, pr_j)],
        (0, 1): [(1, 1, pr_i, ps_j, ps_j), (1, 0, ops_i, ops_j, ops_j), (0, 1, pr_i, ops_j, ops_j),
                 (0, 0, pr_i, ops_j, ops_j)],
    }  # fmt: skip
    for case_sa, case_sn, mine, yours, remembered in table[(aA, nA)]:
        if (case_sa, case_sn) == (sa, sn):
            changed = mine < yours
            return changed, changed and aA, remembered, changed and sa and not sn
    raise AssertionError


def _flags(**values):
    base = dict(attracted=True, yield_to=-1, mem_pr=0.0, moving=True, pair=0, pseudo=1.0,
                rt_x=0.0, rt_y=0.0)  # fmt: skip
    base.update(values)
    return visit.Flags(*(jnp.asarray([v]) for v in base.values()))


# one neighbour slot: the deadlock test says deadlock, not apart, not touching, in the zone
GEOMETRY = visit.SlotGeometry(
    dead=jnp.ones((1, 1), bool), apart=jnp.zeros((1, 1), bool),
    touching=jnp.zeros((1, 1), bool), zone2=jnp.ones((1, 1)), d=None,
)  # fmt: skip


def _visit(ops_i, ops_j):
    one = jnp.ones((1, 1))
    return visit.Visit(
        i=jnp.asarray(0), nbr=jnp.asarray([1]), real=jnp.asarray([True]), slots=jnp.asarray([1]),
        coef_n=one,
        inter=one > 0,
        ops=jnp.asarray([ops_i]), ops_n=jnp.asarray([[ops_j]]), berr=jnp.ones(1),
        slow=jnp.ones(1, bool), slow_n=one > 0, to_target=jnp.ones(1), to_target_n=one,
        tx=jnp.zeros(1), ty=jnp.zeros(1), tx_n=one, ty_n=one, assigned=jnp.ones(1, bool),
    )  # fmt: skip


def test_status_change_matches_the_originals_sixteen_cases():
    rng = np.random.default_rng(0)
    for _ in range(400):
        aA, nA, sa, sn = (int(x) for x in rng.integers(0, 2, 4))
        ops_i, ops_j = (float(x) for x in rng.integers(1, 5, 2))
        pr_i, pr_j = (float(x) for x in rng.integers(0, 6, 2))
        ps_i, ps_j = ops_i + rng.integers(0, 2), ops_j + rng.integers(0, 2)
        me = _flags(attracted=bool(aA), mem_pr=pr_i, pair=2 * sa, pseudo=float(ps_i),
                    yield_to=-1 if aA else 5)  # fmt: skip
        you = _flags(attracted=bool(nA), mem_pr=pr_j, pair=3 * sn, pseudo=float(ps_j))
        got, flag, leave, called = visit._status_change(me, you, _visit(ops_i, ops_j), GEOMETRY, 0)
        want = _literal_status_change(aA, nA, sa, sn, ops_i, ops_j, pr_i, pr_j, ps_i, ps_j)
        changed, sets_off, remembered, leaves = want
        assert bool(called[0])
        assert bool(got.yield_to[0] == 1) == changed
        assert bool(got.attracted[0]) == (bool(aA) and not sets_off)
        if changed:
            assert float(got.mem_pr[0]) == remembered
        assert bool(leave[0]) == leaves and bool(got.pair[0] == 0) == (leaves or not sa)
        assert bool(flag[0]) == (not changed)


def test_arrived_neighbour_that_is_attracted_does_not_count():
    me, you = _flags(), _flags(moving=False)
    got, flag, _, called = visit._status_change(me, you, _visit(1.0, 4.0), GEOMETRY, 0)
    assert bool(called[0]) and bool(flag[0]) and bool(got.attracted[0])


def test_release_partner_takes_the_first_neighbour_in_a_pair():
    """The original resets the first neighbour with a pair set, not necessarily the partner."""
    block = visit.Flags(*(jnp.asarray(x) for x in (
        [[True]] * 3, [[-1]] * 3, [[0.0]] * 3, [[True]] * 3, [[0], [7], [9]], [[1.0], [1.0], [2.0]],
        [[0.0]] * 3, [[0.0]] * 3)))  # fmt: skip
    v = _visit(1.0, 1.0)._replace(real=jnp.asarray([True, True, True]),
                                  ops_n=jnp.asarray([[1.0], [1.0], [1.0]]))  # fmt: skip
    out = visit._release_partner(block, v, jnp.asarray([True]), jnp.asarray([False]))
    assert np.asarray(out.pair)[:, 0].tolist() == [0, 0, 9]
    assert np.asarray(out.pseudo)[:, 0].tolist() == [1.0, 1.0, 2.0]


@pytest.mark.parametrize("name", ["moons114_original_50.h5"])
def test_agreement_with_the_original(name):
    """Robot-by-robot agreement on configurations labelled by the original pa_dnf.py."""
    s = dataset.read_swarm(REFERENCE / name, require_labels=True)
    rows = slice(0, 8)
    got = sim.simulate_batch(
        s.targets[rows],
        s.centers,
        s.alpha_arm_mm,
        s.beta_arm_mm,
        options=SimulationOptions(order="sequential"),
    )
    agreement = float((np.asarray(got.converged) == s.converged[rows]).mean())
    assert agreement >= 0.95, agreement


def test_new_deadlock_the_robot_farther_from_its_target_wins():
    """localize_deadlock: i (closer to its target) and j both slow, equal priority, the test
    says deadlock: the pair gets i's id, j's pseudo-priority rises by one, and i (the loser)
    is pushed from j's target."""
    v = _visit(1.0, 1.0)._replace(to_target_n=jnp.asarray([[5.0]]), tx_n=jnp.asarray([[3.0]]),
                                  ty_n=jnp.asarray([[4.0]]))  # fmt: skip
    me, you = visit._new_deadlock(_flags(), _flags(), v, GEOMETRY, 0, jnp.asarray(11))
    assert int(me.pair[0]) == int(you.pair[0]) == 1
    assert float(me.pseudo[0]) == 1.0 and float(you.pseudo[0]) == 2.0
    assert (float(me.rt_x[0]), float(me.rt_y[0])) == (3.0, 4.0)
    # not before step 11, not when i has arrived, not with another priority
    for t, mine, ops_j in ((10, _flags(), 1.0), (11, _flags(moving=False), 1.0),
                           (11, _flags(), 2.0)):  # fmt: skip
        me, you = visit._new_deadlock(mine, _flags(), v._replace(ops_n=jnp.asarray([[ops_j]])),
                                    GEOMETRY, 0, jnp.asarray(t))  # fmt: skip
        assert int(me.pair[0]) == int(you.pair[0]) == 0
    # nor when the original's test does not say deadlock
    no = GEOMETRY._replace(dead=jnp.zeros((1, 1), bool))
    me, you = visit._new_deadlock(_flags(), _flags(), v, no, 0, jnp.asarray(11))
    assert int(me.pair[0]) == int(you.pair[0]) == 0


def test_deadlock_ends_from_the_winners_side_and_frees_its_yielder():
    """Stopping criteria: the winner sees the test no longer say deadlock; both leave the pair,
    its pseudo-priority returns, and a partner that yielded to it is attracted again with its
    memory kept (the original resets only statusForceAttr)."""
    me = _flags(pair=1, pseudo=2.0, rt_x=7.0)
    you = _flags(pair=1, attracted=False, yield_to=0, mem_pr=2.0, rt_x=3.0)
    v, g = _visit(1.0, 1.0), GEOMETRY._replace(dead=jnp.zeros((1, 1), bool))
    me, you = visit._end_deadlock(me, you, v, g, 0)
    assert int(me.pair[0]) == int(you.pair[0]) == 0 and float(me.pseudo[0]) == 1.0
    assert bool(you.attracted[0]) and int(you.yield_to[0]) == 0 and float(you.mem_pr[0]) == 2.0
    assert float(me.rt_x[0]) == float(you.rt_x[0]) == 0.0
    # the loser's side does not end it
    me, you = visit._end_deadlock(_flags(pair=1), _flags(pair=1, pseudo=2.0), v, g, 0)
    assert int(me.pair[0]) == int(you.pair[0]) == 1
