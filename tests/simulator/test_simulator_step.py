"""The public simulator step composed in the user's own ``jit`` / ``lax.scan`` / ``vmap``."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

from jaxknn.layout import hex_lattice
from jaxknn.simulator import controller as sim
from jaxknn.simulator.options import SimulationOptions

L1, L2, PITCH = 8.0, 17.0, 25.26


@pytest.fixture(scope="module")
def case():
    """7 robots, 4 configurations, mixed priorities, one unassigned robot, and the reference."""
    c = hex_lattice(7)
    tg = sim.random_configurations(3, 0, 4, c, L1, L2)
    rng = np.random.default_rng(0)
    pr = rng.integers(1, 5, (4, 7))
    asg = np.ones((4, 7), bool)
    asg[1, 3] = False
    ref = sim.simulate_batch(
        tg, c, L1, L2, priority=pr, assigned=asg, options=SimulationOptions(order="synchronous")
    )
    return c, tg, pr, asg, ref


@jax.jit
def user_run(ctx):
    """What a user writes: their own jit around their own scan of ``controller_step``."""

    def body(s, t):
        return sim.controller_step(ctx, s, t), None

    s0 = sim.initial_state(ctx)
    s, _ = lax.scan(body, s0, jnp.arange(sim.N_STEPS, dtype=jnp.int32))
    return s


def test_user_scan_reproduces_simulate_batch(case):
    c, tg, pr, asg, ref = case
    ctx = sim.controller_context(tg, c, L1, L2, priority=pr, assigned=asg)
    assert ctx.tx.shape == (7, 4) and ctx.l1 == L1 and ctx.l2 == L2  # robot-major (n, B)
    s = user_run(ctx)
    assert isinstance(s, sim.ControllerState)
    final = np.stack([np.asarray(s.a).T, np.asarray(s.b).T], -1)
    assert np.array_equal(final, np.asarray(ref.final_angles))
    got = sim.controller_result(ctx, s)
    for name in sim.SimulationResult._fields:
        assert np.array_equal(np.asarray(getattr(got, name)), np.asarray(getattr(ref, name)))


def test_step_composes_with_vmap_over_stacked_contexts(case):
    """vmap over a new leading axis of stacked contexts (here: one configuration each)."""
    c, tg, pr, asg, ref = case
    ctxs = [
        sim.controller_context(tg[k : k + 1], c, L1, L2, priority=pr[k : k + 1],
                               assigned=asg[k : k + 1])
        for k in range(4)
    ]  # fmt: skip
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *ctxs)
    assert stacked.tx.shape == (4, 7, 1) and stacked.l1 == L1  # l1, l2 stay static

    @jax.jit
    def run_all(ctx):
        def body(s, t):
            return jax.vmap(sim.controller_step, in_axes=(0, 0, None))(ctx, s, t), None

        s0 = jax.vmap(sim.initial_state)(ctx)
        s, _ = lax.scan(body, s0, jnp.arange(sim.N_STEPS, dtype=jnp.int32))
        return jax.vmap(sim.controller_result)(ctx, s)

    got = run_all(stacked)
    # bit-identical on CPU here as well; only closeness is promised across vmap's batching
    assert got.final_angles.shape == (4, 1, 7, 2)
    np.testing.assert_allclose(
        np.asarray(got.final_angles)[:, 0], np.asarray(ref.final_angles), rtol=0, atol=1e-5
    )
    assert np.array_equal(np.asarray(got.converged)[:, 0], np.asarray(ref.converged))


def test_step_options_are_static_and_checked(case):
    c, tg, pr, asg, ref = case
    ctx = sim.controller_context(tg, c, L1, L2, priority=pr, assigned=asg)
    s0 = sim.initial_state(ctx)
    with pytest.raises(ValueError, match="anti_stall"):
        sim.controller_step(ctx, s0, 0, anti_stall="bogus")
    s1 = jax.jit(sim.controller_step, static_argnames=("priority_layer",))(
        ctx, s0, 0, priority_layer=False
    )
    assert s1.a.shape == (7, 4) and s1.a.dtype == jnp.float32
