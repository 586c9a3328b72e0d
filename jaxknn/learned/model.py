"""A message-passing network over each robot's lattice slots, as pure JAX.

``init(key, spec) -> params`` (a pytree of arrays) and ``apply(params, x) -> logits`` compose
with ``jit``, ``vmap`` and ``grad``. With standardised node features x_i, edge features e_is of
the neighbour j = nb(i, s) in slot s (direction and ring, absent neighbours masked out), and
``rounds`` rounds r:

    h_i^0     = MLP_in(x_i)
    m_is^r    = MLP_msg^r([h_i^r, h_j^r, e_is]) + p_s^r        (p_s^r: a learned slot embedding)
    h_i^{r+1} = h_i^r + MLP_upd^r([h_i^r, sum_s m_is^r / 6, max_s m_is^r])   (6: a ring's slots)
    logit_i   = w . MLP_out(h_i^R) + b

One message function serves every slot (weights shared), and the slot embedding tells it where
the neighbour sits; each round reaches one more ring of robots, so chains of robots that block
a neighbour count. GELU between every layer.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxknn.learned.features import Features


class ModelSpec(NamedTuple):
    """Static shape of a model: input widths, the slots it reads, its width and rounds."""

    node_features: int
    edge_features: int
    slots: int = 6
    width: int = 64
    rounds: int = 1


def _dense(key: jax.Array, fan_in: int, fan_out: int) -> dict:
    """He-initialised weights and zero biases."""
    scale = jnp.sqrt(2.0 / fan_in)
    return {"w": scale * jax.random.normal(key, (fan_in, fan_out)), "b": jnp.zeros(fan_out)}


def _round(key: jax.Array, spec: ModelSpec) -> dict:
    w = spec.width
    keys = jax.random.split(key, 4)
    return {
        "slot": 0.1 * jax.random.normal(keys[0], (spec.slots, w)),
        "message": [_dense(keys[1], 2 * w + spec.edge_features, w), _dense(keys[2], w, w)],
        "update": [_dense(keys[3], 3 * w, w)],
    }


def init(key: jax.Array, spec: ModelSpec) -> dict:
    """Parameters of a fresh model, with identity standardisation (see ``with_scaling``)."""
    w = spec.width
    keys = jax.random.split(key, 4 + spec.rounds)
    return {
        "scaling": {
            "node_mean": jnp.zeros(spec.node_features),
            "node_std": jnp.ones(spec.node_features),
            "edge_mean": jnp.zeros(spec.edge_features),
            "edge_std": jnp.ones(spec.edge_features),
        },
        "input": [_dense(keys[0], spec.node_features, w), _dense(keys[1], w, w)],
        "rounds": [_round(k, spec) for k in keys[4:]],
        "output": [_dense(keys[2], w, w), _dense(keys[3], w, 1)],
    }


def parameter_shapes(spec: ModelSpec) -> dict:
    """The shape of every parameter :func:`init` makes, in its tree, without tracing it (a
    model file is checked against these; tested equal to ``jax.eval_shape`` of ``init``)."""
    w, nodes, edges = spec.width, spec.node_features, spec.edge_features

    def dense(fan_in: int, fan_out: int) -> dict:
        return {"w": (fan_in, fan_out), "b": (fan_out,)}

    one_round = {
        "slot": (spec.slots, w),
        "message": [dense(2 * w + edges, w), dense(w, w)],
        "update": [dense(3 * w, w)],
    }
    return {
        "scaling": {name: (nodes,) for name in ("node_mean", "node_std")}
        | {name: (edges,) for name in ("edge_mean", "edge_std")},
        "input": [dense(nodes, w), dense(w, w)],
        "rounds": [one_round] * spec.rounds,
        "output": [dense(w, w), dense(w, 1)],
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


def _mlp(layers: list[dict], x: jax.Array) -> jax.Array:
    for layer in layers:
        x = jax.nn.gelu(x @ layer["w"] + layer["b"])
    return x


def _first_message_layer(layer: dict, h: jax.Array, edges: jax.Array, x: Features) -> jax.Array:
    """GELU([h_i, h_j, e_is] W + b) (B, n, K, W), as h_i W_1 + (h W_2)_j + e_is W_3 + b with
    W = [W_1; W_2; W_3]: the node terms are multiplied once per robot, not once per slot."""
    width = h.shape[-1]
    w1, w2, w3 = layer["w"][:width], layer["w"][width : 2 * width], layer["w"][2 * width :]
    own, other = (h @ w1)[:, :, None], (h @ w2)[:, x.neighbour]
    return jax.nn.gelu(own + other + edges @ w3 + layer["b"])


def _message_round(layer: dict, h: jax.Array, edges: jax.Array, x: Features) -> jax.Array:
    """h^{r+1} from h^r (B, n, W): messages from every present slot, mean-summed and maxed."""
    first, *rest = layer["message"]
    message = _mlp(rest, _first_message_layer(first, h, edges, x))
    present = x.mask[None, :, :, None]
    message = jnp.where(present, message + layer["slot"], 0.0)
    largest = jnp.max(jnp.where(present, message, -jnp.inf), axis=2)
    largest = jnp.where(jnp.isfinite(largest), largest, 0.0)  # a robot without neighbours
    pooled = jnp.concatenate([h, jnp.sum(message, axis=2) / 6.0, largest], axis=-1)
    return h + _mlp(layer["update"], pooled)


def apply(params: dict, x: Features) -> jax.Array:
    """Logits (B, n) of convergence for features of B configurations."""
    s = params["scaling"]
    h = _mlp(params["input"], (x.nodes - s["node_mean"]) / s["node_std"])
    edges = (x.edges - s["edge_mean"]) / s["edge_std"]
    for layer in params["rounds"]:
        h = _message_round(layer, h, edges, x)
    hidden, last = params["output"]
    return (_mlp([hidden], h) @ last["w"] + last["b"])[..., 0]
