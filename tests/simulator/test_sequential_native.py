"""The native sequential controller against the JAX one in float64 and against the original."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxknn import kernels
from jaxknn.compat import enable_x64
from jaxknn.io import dataset
from jaxknn.layout import hex_lattice
from jaxknn.simulator import controller as sim
from jaxknn.simulator import sequential as seq
from jaxknn.simulator.context import Inputs, context_arrays
from jaxknn.simulator.native import simulate_native

REFERENCE = Path(__file__).parents[1] / "data" / "reference"
L1, L2 = 8.0, 17.0


@pytest.fixture(scope="module", autouse=True)
def _library() -> None:
    try:
        kernels.load(kernels.SEQUENTIAL_SOURCE)
    except kernels.NativeBuildError as error:
        pytest.skip(f"no native library: {error}")


def _jax64(targets, centers, **kw) -> sim.SimulationResult:
    return seq.simulate_sequential(targets, centers, L1, L2, precision="float64", **kw)


def _interactions(targets, centers, priority) -> tuple[np.ndarray, np.ndarray]:
    """Per configuration, whether a deadlock pair ever formed and whether a robot ever yielded,
    read from the JAX float64 run's flags (to show each hand-built case has its interaction)."""
    with enable_x64():
        B, n, _ = targets.shape
        nbr, mask = seq.original_neighbour_order(centers, sim.neighbour_radius(L1, L2))
        flag_nbr, flag_real = seq.flag_slots(nbr, mask)
        inputs = Inputs(
            jnp.asarray(centers, jnp.float64), jnp.asarray(targets, jnp.float64),
            jnp.asarray(priority, jnp.int32), jnp.ones((B, n), jnp.int32), jnp.ones((B, n), bool),
        )  # fmt: skip
        base = context_arrays(jnp.asarray(nbr), jnp.asarray(mask), inputs, l1=L1, l2=L2)
        sctx = seq.SequentialContext(base, jnp.asarray(flag_nbr), jnp.asarray(flag_real))
        state, step = seq.initial_state(sctx), jax.jit(seq.step)
        paired = yielded = np.zeros(B, bool)
        for t in range(sim.N_STEPS):
            state = step(sctx, state, jnp.int32(t))
            paired = paired | np.asarray(state.flags.pair[:n] > 0).any(0)
            yielded = yielded | np.asarray(state.flags.yield_to[:n] >= 0).any(0)
    return paired, yielded


def test_hand_built_pairs_equal_the_jax_float64_run():
    """Two robots one pitch apart: a head-on pair of equal priorities that deadlocks, the same
    robots with priorities 1 and 2 (the first yields), and two robots reaching away from each
    other that arrive freely; angles to 1e-9, labels and steps equal."""
    centers = np.array([[0.0, 0.0], [25.26, 0.0]])
    targets = np.array([
        [[22.34, -1.99], [13.13, 10.1]],  # head-on: each reaches into the other's patrol disc
        [[12.36, -10.01], [14.9, 8.54]],
        [[-20.0, 3.0], [45.0, -2.0]],  # away from each other
    ])  # fmt: skip
    priority = np.array([[1, 1], [1, 2], [1, 1]])
    paired, yielded = _interactions(targets, centers, priority)
    assert paired.tolist() == [True, False, False]
    assert yielded.tolist() == [False, True, False]
    got = simulate_native(targets, centers, L1, L2, priority)
    want = _jax64(targets, centers, priority=priority)
    np.testing.assert_allclose(got.final_angles, want.final_angles, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(got.converged, want.converged)
    np.testing.assert_array_equal(got.steps_to_converge, want.steps_to_converge)
    assert got.converged[2].all() and (got.steps_to_converge[2] > 0).all()


def test_a_robot_without_neighbours_arrives_as_in_jax():
    centers = np.array([[0.0, 0.0], [200.0, 0.0]])  # farther than the neighbour radius
    targets = np.array([  # three configurations: the JAX run's shape of the test above
        [[10.0, 15.0], [190.0, -5.0]], [[-12.0, -3.0], [210.0, 12.0]], [[0.0, 20.0], [185.0, 0.0]],
    ])  # fmt: skip
    got, want = simulate_native(targets, centers, L1, L2), _jax64(targets, centers)
    np.testing.assert_allclose(got.final_angles, want.final_angles, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(got.steps_to_converge, want.steps_to_converge)
    assert got.converged.all() and np.isinf(got.min_distance).all() and got.guard_hits[0] == 0


def test_agreement_with_the_original_and_the_jax_float64_run():
    """8 configurations of the original's 114-robot set.  Measured: 98.7 % of robots agree
    with the original (as the JAX run), 100.0 % with the JAX float64 labels; the bars are the
    JAX test's 95 % and, against JAX, a little below what was measured."""
    s = dataset.read_swarm(REFERENCE / "moons114_original_50.h5", require_labels=True)
    rows = slice(0, 8)
    got = simulate_native(s.targets[rows], s.centers, s.alpha_arm_mm, s.beta_arm_mm)
    want = seq.simulate_sequential(
        s.targets[rows], s.centers, s.alpha_arm_mm, s.beta_arm_mm, precision="float64"
    )
    assert float((got.converged == s.converged[rows]).mean()) >= 0.95
    assert float((got.converged == want.converged).mean()) >= 0.99


def test_random_lattice_configurations_are_consistent_with_jax():
    """37 robots, random targets, priorities 1..4, both parities, a tenth unassigned: labels,
    steps, closest approach and guard clamps as the JAX float64 run (measured: all equal, the
    closest approach to 2e-10 mm)."""
    c = hex_lattice(37)
    B = 16
    rng = np.random.default_rng(1)
    tg = sim.random_configurations(3, 0, B, c, L1, L2)
    kw = dict(
        priority=rng.integers(1, 5, (B, len(c))), parity=rng.choice([-1, 1], (B, len(c))),
        assigned=rng.random((B, len(c))) < 0.9,
    )  # fmt: skip
    got, want = simulate_native(tg, c, L1, L2, **kw), _jax64(tg, c, **kw)
    np.testing.assert_array_equal(got.converged, want.converged)
    np.testing.assert_array_equal(got.steps_to_converge, want.steps_to_converge)
    np.testing.assert_array_equal(got.guard_hits, want.guard_hits)
    np.testing.assert_allclose(got.min_distance, want.min_distance, rtol=1e-7)
    assert (got.steps_to_converge[~got.converged] == -1).all()


def test_threads_do_not_change_the_result():
    c = hex_lattice(19)
    tg = sim.random_configurations(5, 0, 6, c, L1, L2)
    one = simulate_native(tg, c, L1, L2, threads=1)
    many = simulate_native(tg, c, L1, L2, threads=3)
    for a, b in zip(one, many, strict=True):
        np.testing.assert_array_equal(a, b)


def test_symmetric_dead_band_and_n_steps_as_in_jax():
    c = hex_lattice(7)
    tg = sim.random_configurations(2, 0, 4, c, L1, L2)
    kw = dict(n_steps=60, symmetric_dead_band=True)
    got, want = simulate_native(tg, c, L1, L2, **kw), _jax64(tg, c, **kw)
    np.testing.assert_allclose(got.final_angles, want.final_angles, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(got.steps_to_converge, want.steps_to_converge)


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(targets=np.zeros((2, 7))), "targets must have shape"),
        (dict(centers=np.zeros((6, 2))), "centers must have shape"),
        (dict(priority=np.ones((2, 6))), "priority must have shape"),
        (dict(assigned=np.ones(7, bool)), "assigned must have shape"),
        (dict(targets=np.full((2, 7, 2), np.nan)), "targets of assigned robots must be finite"),
        (dict(centers=np.full((7, 2), np.inf)), "centers must be finite"),
        (dict(parity=np.full((2, 7), np.nan)), "parity must be finite"),
        (dict(l2=-1.0), "arm lengths"),
        (dict(threads=0), "threads must be"),
        (dict(n_steps=-3), "n_steps"),
    ],
)
def test_bad_input_is_a_value_error(change, message):
    c = hex_lattice(7)
    args = dict(targets=np.asarray(sim.random_configurations(0, 0, 2, c, L1, L2)), centers=c,
                l1=L1, l2=L2)  # fmt: skip
    args.update(change)
    with pytest.raises(ValueError, match=message):
        simulate_native(**args)


def test_nan_targets_of_unassigned_robots_are_ignored():
    c = hex_lattice(7)
    tg = np.asarray(sim.random_configurations(0, 0, 2, c, L1, L2), np.float64)
    assigned = np.ones((2, 7), bool)
    assigned[:, 3] = False
    clean = simulate_native(tg, c, L1, L2, assigned=assigned)
    tg[:, 3] = np.nan
    dirty = simulate_native(tg, c, L1, L2, assigned=assigned)
    np.testing.assert_array_equal(clean.final_angles, dirty.final_angles)


def test_switched_off_it_says_so(monkeypatch):
    monkeypatch.setenv("JAXKNN_NATIVE", "off")
    with pytest.raises(kernels.NativeBuildError, match="JAXKNN_NATIVE"):
        kernels.load(kernels.SEQUENTIAL_SOURCE)
