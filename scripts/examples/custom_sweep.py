"""A custom sweep written against the API: balanced accuracy over k and a per-group corrector.

    python scripts/examples/custom_sweep.py

One search per test configuration at k_max, then every (k, corrector) is arithmetic on the
cumulative counts, vmapped, inside the user's own jit. Here the corrector of edge robots (fewer
than 6 neighbours) is swept while robots in total neighbourhoods keep 1.
"""

import jax
import jax.numpy as jnp
import numpy as np

import jaxknn
from jaxknn.io.dataset import default_dataset_path

K_MAX = 40
swarm = jaxknn.read_swarm(default_dataset_path(), require_labels=True)
history = jaxknn.history_from_arrays(swarm.targets, swarm.converged, swarm.assigned)
nb = jaxknn.neighbourhoods(swarm.centers, swarm.pitch_mm)
neighbours = jaxknn.neighbour_arrays(nb)
splits = jaxknn.make_splits(jaxknn.split_keys(0, 5), swarm.n_configs, 51)
ks = jnp.arange(1, K_MAX + 1)
edge_correctors = jnp.linspace(0.6, 1.4, 17)


@jax.jit
def confusion(test_targets, truth, mask):
    weights = jaxknn.training_weights(history, mask)
    found = jax.vmap(lambda t: jaxknn.search.search(t, mask, history, neighbours, K_MAX))(
        test_targets
    )

    def at(k, beta):
        gamma = jax.vmap(lambda r: jaxknn.probability(r, weights, neighbours, k, 1.0, beta))(found)
        y = gamma > 0.5
        return jnp.stack([jnp.sum(y & truth), jnp.sum(y & ~truth), jnp.sum(~y & ~truth),
                          jnp.sum(~y & truth)])  # fmt: skip

    return jax.vmap(lambda k: jax.vmap(lambda b: at(k, b))(edge_correctors))(ks)


total = 0
for rows, mask in zip(np.asarray(splits.test_rows), splits.train_mask, strict=True):
    total = total + confusion(
        jnp.asarray(swarm.targets[rows]), jnp.asarray(swarm.converged[rows]), mask
    )
tp, fp, tn, fn = np.moveaxis(np.asarray(total, float), -1, 0)
balanced = (tp / (tp + fn) + tn / (tn + fp)) / 2
k_best, b_best = np.unravel_index(np.argmax(balanced), balanced.shape)
print(f"best balanced accuracy {balanced.max():.4f} at k = {int(ks[k_best])}, "
      f"edge corrector = {float(edge_correctors[b_best]):.2f}")  # fmt: skip
