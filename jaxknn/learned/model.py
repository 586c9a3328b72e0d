"""A multilayer perceptron on each robot's features and its neighbours' slot features, pure JAX.

``init(key, spec) -> params`` (a pytree of arrays) and ``apply(params, x) -> logits`` compose
with ``jit``, ``vmap`` and ``grad``. For robot i with node features x_i and, for each of its
``6 rings`` lattice slots s, the edge features e_is of the neighbour there and a presence flag
m_is (absent neighbours contribute zeros):

    u_i     = [standardise(x_i), (m_is standardise(e_is), m_is) for s in the slots]
    logit_i = w . MLP(u_i) + b          (GELU hidden layers of ``widths``)

The slots fix each neighbour's place (direction and ring), so the network can learn which
neighbour blocks which motion; one set of weights serves every robot of the swarm.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxknn.learned.features import Features


class ModelSpec(NamedTuple):
    """Static shape of a model: input widths, the slots it reads and its hidden widths."""

    node_features: int
    edge_features: int
    slots: int = 6
    widths: tuple[int, ...] = (128, 64)

    @property
    def inputs(self) -> int:
        return self.node_features + self.slots * (self.edge_features + 1)


def _dense(key: jax.Array, fan_in: int, fan_out: int) -> dict:
    """He-initialised weights and zero biases."""
    scale = jnp.sqrt(2.0 / fan_in)
    return {"w": scale * jax.random.normal(key, (fan_in, fan_out)), "b": jnp.zeros(fan_out)}


def init(key: jax.Array, spec: ModelSpec) -> dict:
    """Parameters of a fresh model, with identity standardisation (see ``with_scaling``)."""
    sizes = (spec.inputs, *spec.widths, 1)
    keys = jax.random.split(key, len(sizes) - 1)
    return {
        "scaling": {
            "node_mean": jnp.zeros(spec.node_features),
            "node_std": jnp.ones(spec.node_features),
            "edge_mean": jnp.zeros(spec.edge_features),
            "edge_std": jnp.ones(spec.edge_features),
        },
        "layers": [_dense(k, a, b) for k, a, b in zip(keys, sizes[:-1], sizes[1:], strict=True)],
    }


def with_scaling(params: dict, x: Features) -> dict:
    """The same parameters with standardisation statistics from features ``x`` (absent
    neighbours excluded); a feature without spread keeps scale 1."""
    mask = jnp.broadcast_to(x.mask[None, :, :, None], x.edges.shape).astype(x.edges.dtype)
    count = jnp.maximum(jnp.sum(mask, axis=(0, 1, 2)), 1.0)
    edge_mean = jnp.sum(x.edges * mask, axis=(0, 1, 2)) / count
    edge_var = jnp.sum(((x.edges - edge_mean) * mask) ** 2, axis=(0, 1, 2)) / count
    node_std = jnp.std(x.nodes, axis=(0, 1))
    scaling = {
        "node_mean": jnp.mean(x.nodes, axis=(0, 1)),
        "node_std": jnp.where(node_std > 1e-6, node_std, 1.0),
        "edge_mean": edge_mean,
        "edge_std": jnp.where(edge_var > 1e-12, jnp.sqrt(edge_var), 1.0),
    }
    return {**params, "scaling": scaling}


def inputs(params: dict, x: Features, slots: int) -> jax.Array:
    """u (B, n, spec.inputs): standardised node features, then each slot's edge features and
    presence flag."""
    s = params["scaling"]
    nodes = (x.nodes - s["node_mean"]) / s["node_std"]
    present = jnp.broadcast_to(x.mask[None, :, :slots, None], (*x.edges.shape[:2], slots, 1))
    edges = jnp.where(present, (x.edges[:, :, :slots] - s["edge_mean"]) / s["edge_std"], 0.0)
    per_slot = jnp.concatenate([edges, present.astype(edges.dtype)], axis=-1)
    return jnp.concatenate([nodes, per_slot.reshape(*nodes.shape[:2], -1)], axis=-1)


def apply(params: dict, x: Features) -> jax.Array:
    """Logits (B, n) of convergence for features of B configurations."""
    layers = params["layers"]
    slots = (layers[0]["w"].shape[0] - x.nodes.shape[-1]) // (x.edges.shape[-1] + 1)
    h = inputs(params, x, slots)
    for layer in layers[:-1]:
        h = jax.nn.gelu(h @ layer["w"] + layer["b"])
    return (h @ layers[-1]["w"] + layers[-1]["b"])[..., 0]
