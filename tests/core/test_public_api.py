"""The public API from the outside: only ``import jaxknn``, composed in the user's jit/vmap/grad."""

import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxknn


def test_every_exported_name_resolves():
    for name in jaxknn.__all__:
        assert getattr(jaxknn, name) is not None


def test_search_and_predict_compose_in_user_jit_vmap_grad():
    centers = jaxknn.hex_lattice(19)
    rng = np.random.default_rng(0)
    radius = np.sqrt(rng.uniform(81, 625, (120, 19)))
    angle = rng.uniform(0, 2 * np.pi, (120, 19))
    targets = centers[None] + np.stack([radius * np.cos(angle), radius * np.sin(angle)], -1)
    converged = rng.random((120, 19)) < 0.3 + 0.6 * (radius < 17)
    assigned = np.ones((120, 19), bool)
    history = jaxknn.history_from_arrays(targets[:100], converged[:100], assigned[:100])
    neighbours = jaxknn.neighbour_arrays(jaxknn.neighbourhoods(centers, jaxknn.MOONS.pitch_mm))
    mask = jnp.ones(100, bool)
    weights = jaxknn.training_weights(history, mask)
    plan = jnp.asarray(targets[100:], jnp.float32)

    @jax.jit
    def my_gamma(plan, alpha, beta):
        def one(config):
            found = jaxknn.search.search(config, mask, history, neighbours, 9)
            return jaxknn.probability(found, weights, neighbours, 9, alpha, beta)

        return jax.vmap(one)(plan)

    gamma = my_gamma(plan, 1.0, 1.0)
    expected, _ = jaxknn.predict_plan(history, neighbours, np.asarray(plan), jaxknn.Setting(9))
    np.testing.assert_allclose(gamma, expected, rtol=1e-6)

    truth = jnp.asarray(converged[100:])

    def soft_balanced_accuracy(log_alpha, log_beta):
        g = my_gamma(plan, jnp.exp(log_alpha), jnp.exp(log_beta))
        y = jax.nn.sigmoid((g - 0.5) / 0.05)
        tpr = jnp.sum(y * truth) / jnp.sum(truth)
        tnr = jnp.sum((1 - y) * ~truth) / jnp.sum(~truth)
        return (tpr + tnr) / 2

    grads = jax.grad(soft_balanced_accuracy, argnums=(0, 1))(0.0, 0.0)
    assert all(np.isfinite(g) for g in grads) and any(g != 0 for g in grads)

    sim = jax.jit(lambda t: jaxknn.simulate_batch(t, centers, 8.0, 17.0).converged)
    labels = sim(jnp.asarray(targets[:2], jnp.float32))
    assert labels.shape == (2, 19) and labels.dtype == bool


EXAMPLES = Path(__file__).resolve().parents[2] / "scripts" / "examples"
SLOW_EXAMPLES = {"learned_predictor.py"}  # trains the default model (about a minute)


@pytest.mark.parametrize("script", [
    pytest.param(p.name, marks=[pytest.mark.slow] * (p.name in SLOW_EXAMPLES))
    for p in sorted(EXAMPLES.glob("*.py"))])  # fmt: skip
def test_examples_run(script):
    done = subprocess.run([sys.executable, str(EXAMPLES / script)], cwd=EXAMPLES.parents[1],
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, (script, done.stderr[-2000:])
    assert done.stdout.strip()


def test_the_slow_examples_exist_and_the_others_run_by_default():
    names = {p.name for p in EXAMPLES.glob("*.py")}
    assert SLOW_EXAMPLES <= names and names - SLOW_EXAMPLES
