"""Training with optax, calibration, and batched inference for the learned predictor.

Loss: class-balanced binary cross-entropy over assigned robots, with the training rate p,

    L = sum_i w_i BCE(z_i, y_i) / sum_i w_i,  w_i = assigned_i (y_i / 2p + (1 - y_i) / 2(1 - p)),

so both classes weigh the same. AdamW with a warm-up and cosine learning-rate schedule over at
most ``epochs`` passes and ``max_steps`` steps (a large history needs fewer passes); the
minibatches are whole configurations drawn by a permutation per epoch from the seed, so memory
does not grow with N. A validation split of configurations (from the same seed) is scored every
epoch (or every twentieth of the run if that is shorter), and the parameters of the check with
the lowest validation loss are kept (early stopping with patience).

Several layouts of one geometry train one model (:func:`train_sets`): the features are local,
so a minibatch is configurations of one layout, of about ``robots_per_batch`` robots whatever
its size, and an epoch interleaves every layout's minibatches evenly; the validation split,
the rate p and the calibration pool the layouts' robots.

A balanced loss shifts the log-odds by log((1 - p) / p). Calibration undoes that and any
over-confidence on the validation split with Platt scaling, Gamma = sigmoid(a z + b) for the
network's logit z, fitted by Newton's method on the plain (unweighted) log-likelihood. The
decision keeps the balanced rule, y = 1[z > 0], i.e. Gamma > q with q = sigmoid(b).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxknn.io.program_cache import stored_call
from jaxknn.learned.features import EDGE_FEATURES, NODE_FEATURES, Features, SwarmGraph, features
from jaxknn.learned.model import ModelSpec, apply, init, with_scaling
from jaxknn.metrics import confusion_counts, rates
from jaxknn.progress import Tick
from jaxknn.splits import holdout_rows, run_in_chunks

if TYPE_CHECKING:
    import optax

PREDICT_CHUNK = 8  # configurations per inference program (see logits_in_chunks)
VALIDATION_CHUNK = 32  # as when the models were first trained: a seed gives the same model
VALIDATION_STREAM = 2**31 - 2  # fold_in index of the validation split


class TrainConfig(NamedTuple):
    """Training hyperparameters (defaults measured on the embedded and paper-scale sets)."""

    epochs: int = 30
    max_steps: int = 12000
    robots_per_batch: int = 1024
    learning_rate: float = 2e-3
    weight_decay: float = 1e-3
    validation_fraction: float = 0.1
    patience: int = 6  # validation checks without improvement before stopping
    slots: int = 6
    width: int = 64
    rounds: int = 1


class Configurations(NamedTuple):
    """Configurations of one layout, configuration-major: targets (N, n, 2), parity,
    priority, assigned (N, n); converged (N, n) or None for a plan."""

    targets: np.ndarray
    parity: np.ndarray
    priority: np.ndarray
    assigned: np.ndarray
    converged: np.ndarray | None = None

    def rows(self, index) -> Configurations:
        """The same configurations restricted to ``index``."""
        return Configurations(*(None if a is None else a[index] for a in self))


class Calibration(NamedTuple):
    """Gamma = sigmoid(scale * logit + offset); y = 1[Gamma > threshold]."""

    scale: float
    offset: float
    threshold: float


class Trained(NamedTuple):
    """A trained model: its spec, parameters, calibration and training record."""

    spec: ModelSpec
    params: dict
    calibration: Calibration
    record: dict


def balanced_weights(converged: jax.Array, assigned: jax.Array, rate: jax.Array) -> jax.Array:
    """w = assigned (y / 2p + (1 - y) / 2(1 - p)); the two classes weigh the same."""
    y = converged.astype(jnp.float32)
    return assigned * (y / (2 * rate) + (1 - y) / (2 * (1 - rate)))


def balanced_loss(params, graph, batch: Configurations, rate) -> jax.Array:
    """Class-balanced cross-entropy of one minibatch (module docstring)."""
    logits = apply(params, features(graph, *batch[:4]))
    w = balanced_weights(batch.converged, batch.assigned, rate)
    bce = _cross_entropy(logits, batch.converged.astype(logits.dtype))
    return jnp.sum(w * bce) / jnp.maximum(jnp.sum(w), 1e-12)


def _cross_entropy(logits, labels):
    """optax's sigmoid binary cross-entropy (optax is imported by training only: a prediction
    does not pay its import; so in ``_optimiser`` and ``_apply_updates``)."""
    import optax

    return optax.sigmoid_binary_cross_entropy(logits, labels)


def _apply_updates(params, updates):
    import optax

    return optax.apply_updates(params, updates)


def validation_rows(
    seed: int, n_configs: int, fraction: float, stream: int = VALIDATION_STREAM
) -> np.ndarray:
    """The validation configurations (ascending): ``cv.holdout_rows`` on its own stream,
    round(fraction N) rows, at least one and at most N - 1."""
    size = int(min(max(1, round(fraction * n_configs)), n_configs - 1))
    return holdout_rows(seed, n_configs, size, stream)


class TrainingSet(NamedTuple):
    """Labelled configurations of one layout, with the layout's graph."""

    graph: SwarmGraph
    data: Configurations

    def rows(self, index) -> TrainingSet:
        return TrainingSet(self.graph, self.data.rows(index))


def split_sets(
    sets: Sequence[TrainingSet], seed: int, fraction: float
) -> tuple[list[TrainingSet], list[TrainingSet]]:
    """(fitted, validation) parts of every layout; layout s draws its validation rows on
    stream ``VALIDATION_STREAM - s``."""
    fitted, validation = [], []
    for index, part in enumerate(sets):
        n_configs = len(part.data.targets)
        if n_configs < 2:
            raise ValueError("training needs at least 2 configurations (one for validation)")
        val = validation_rows(seed, n_configs, fraction, VALIDATION_STREAM - index)
        fitted.append(part.rows(np.setdiff1d(np.arange(n_configs), val)))
        validation.append(part.rows(val))
    return fitted, validation


def training_rate(sets: Sequence[TrainingSet]) -> float:
    """p: the fraction of assigned robots that converge, over every layout; one class only
    is refused."""
    counted = [part.data.assigned.astype(bool) for part in sets]
    if not any(c.any() for c in counted):
        raise ValueError("the training rows have no assigned robot")
    hits = sum(int(np.sum(part.data.converged & c)) for part, c in zip(sets, counted, strict=True))
    rate = hits / sum(int(np.sum(c)) for c in counted)
    if not 0.0 < rate < 1.0:
        raise ValueError(f"the training rows hold one class only (convergence rate {rate:.3f})")
    return rate


@jax.jit
def _forward(params, graph: SwarmGraph, targets, parity, priority, assigned) -> jax.Array:
    return apply(params, features(graph, targets, parity, priority, assigned))


def logits_in_chunks(params, graph, data: Configurations, chunk: int = PREDICT_CHUNK) -> np.ndarray:
    """Network logits (N, n) of many configurations, ``chunk`` at a time (``cv.run_in_chunks``:
    one compiled shape per layout size, its program kept by :mod:`jaxknn.io.program_cache`).
    The chunk stays fixed even for a smaller plan: XLA's rounding depends on the batch shape
    (in the last bits of Gamma), and a configuration's Gamma must not depend on the size
    of the plan it came in. 8 is the fastest per configuration on 487 robots of the sizes
    tried (bench/RESULTS.md), and a one-configuration plan
    pays for 8."""
    if len(data.targets) == 0:
        return np.zeros((0, data.targets.shape[1]))

    def forward(*arrays):
        return stored_call(_forward, "learned.forward", params, graph, *arrays)

    return run_in_chunks(forward, data[:4], chunk)


def pooled(params, sets: Sequence[TrainingSet]) -> tuple[np.ndarray, ...]:
    """(logits, truth, counted), each flat over every robot of every layout's
    configurations."""
    parts = [
        (logits_in_chunks(params, part.graph, part.data, VALIDATION_CHUNK),
         part.data.converged.astype(bool), part.data.assigned.astype(bool))
        for part in sets
    ]  # fmt: skip
    return tuple(np.concatenate([np.ravel(p[i]) for p in parts]) for i in range(3))


def _platt_nll(a: float, b: float, z: np.ndarray, y: np.ndarray) -> float:
    """Mean negative log-likelihood of sigmoid(a z + b) (computed stably)."""
    u = a * z + b
    return float(np.mean(np.logaddexp(0.0, u) - y * u))


def fit_platt(
    logits: np.ndarray, truth: np.ndarray, counted: np.ndarray, prior: float
) -> tuple[float, float]:
    """(a, b) maximising the log-likelihood of sigmoid(a z + b), by Newton steps with
    backtracking (a step is halved until the likelihood does not fall), from (1, logit(prior));
    the start itself where nothing better is found."""
    z, y = logits[counted].astype(np.float64), truth[counted].astype(np.float64)
    a, b = 1.0, float(np.log(prior / (1.0 - prior)))
    current = _platt_nll(a, b, z, y)
    for _ in range(50):
        p = 1.0 / (1.0 + np.exp(-np.clip(a * z + b, -500, 500)))
        g = np.array([np.mean((p - y) * z), np.mean(p - y)])
        s = p * (1 - p) + 1e-12
        h = np.array([[np.mean(s * z * z), np.mean(s * z)], [np.mean(s * z), np.mean(s)]])
        step = np.linalg.solve(h + 1e-9 * np.eye(2), g)
        for _ in range(30):
            trial = _platt_nll(a - step[0], b - step[1], z, y)
            if trial <= current:
                break
            step = step / 2
        else:
            break
        a, b, current = a - step[0], b - step[1], trial
        if np.max(np.abs(step)) < 1e-10:
            break
    return float(a), float(b)


def _epoch_order(per_set: Sequence[int]) -> list[tuple[int, int]]:
    """(layout, batch) pairs of one epoch, the layouts' batches interleaved evenly: batch j of
    a layout with m batches sits at (j + 1/2) / m of the epoch."""
    pairs = [(s, j) for s, m in enumerate(per_set) for j in range(m)]
    return sorted(pairs, key=lambda p: ((p[1] + 0.5) / per_set[p[0]], p[0]))


def _epoch_rows(epoch_key: jax.Array, n_rows: int, batches: int, batch_size: int, s: int):
    """Layout s's rows of one epoch, (batches, batch_size): a permutation by ``epoch_key``
    (folded with s for s > 0), its tail wrapped around to a full batch."""
    key = epoch_key if s == 0 else jax.random.fold_in(epoch_key, s)
    order = np.asarray(jax.random.permutation(key, n_rows))
    return np.resize(order, batches * batch_size).reshape(batches, batch_size)


def _batches(key: jax.Array, plan: Schedule, n_rows: Sequence[int]):
    """``(layout, rows)`` of every step: each epoch (``fold_in(key, epoch)``) cuts every
    layout's permuted rows into the plan's batches (``_epoch_rows``) and interleaves the
    layouts (``_epoch_order``)."""
    per_set = [max(1, -(-n // b)) for n, b in zip(n_rows, plan.batch_sizes, strict=True)]
    order = _epoch_order(per_set)
    sizes = list(zip(n_rows, per_set, plan.batch_sizes, strict=True))
    for step in range(plan.total_steps):
        epoch, offset = divmod(step, len(order))
        if offset == 0:
            epoch_key = jax.random.fold_in(key, epoch + 1)
            rows = [_epoch_rows(epoch_key, *size, s) for s, size in enumerate(sizes)]
        s, j = order[offset]
        yield s, rows[s][j]


class Schedule(NamedTuple):
    """How long training runs: minibatch size (configurations) of each layout, total steps,
    and the steps between two validation checks (an epoch, or a twentieth of the run if
    shorter)."""

    batch_sizes: tuple[int, ...]
    total_steps: int
    check_every: int

    @property
    def checks(self) -> int:
        return -(-self.total_steps // self.check_every)


def schedule_for(config: TrainConfig, sizes: Sequence[tuple[int, int]]) -> Schedule:
    """At most ``epochs`` passes and ``max_steps`` steps of about ``robots_per_batch`` robots,
    for layouts of ``sizes`` (configurations, robots)."""
    batch_sizes = tuple(max(1, round(config.robots_per_batch / n)) for _, n in sizes)
    pairs = zip(sizes, batch_sizes, strict=True)
    steps_per_epoch = sum(max(1, -(-rows // b)) for (rows, _), b in pairs)
    total = max(1, min(config.epochs * steps_per_epoch, config.max_steps))
    return Schedule(batch_sizes, total, max(1, min(steps_per_epoch, -(-total // 20))))


def _optimiser(config: TrainConfig, total_steps: int) -> optax.GradientTransformation:
    """AdamW with a linear warm-up (at most 200 steps) and a cosine decay to zero."""
    import optax

    warmup = min(200, total_steps // 2)
    schedule = optax.warmup_cosine_decay_schedule(0.0, config.learning_rate, warmup, total_steps)
    return optax.adamw(schedule, weight_decay=config.weight_decay)


def train(
    graph: SwarmGraph,
    data: Configurations,
    seed: int = 0,
    config: TrainConfig | None = None,
    on_check: Tick | None = None,
) -> Trained:
    """Train on the configurations of one layout (:func:`train_sets`)."""
    return train_sets([TrainingSet(graph, data)], seed, config, on_check)


def train_sets(
    sets: Sequence[TrainingSet],
    seed: int = 0,
    config: TrainConfig | None = None,
    on_check: Tick | None = None,
) -> Trained:
    """Train on layouts of one geometry, keep the parameters of the best validation check,
    calibrate on the validation split. ``on_check(done, total)`` after each validation check
    (:mod:`jaxknn.progress`)."""
    config = TrainConfig() if config is None else config
    if not sets:
        raise ValueError("training needs at least one layout")
    fitted, validation = split_sets(sets, seed, config.validation_fraction)
    rate = training_rate(fitted)
    spec = ModelSpec(
        len(NODE_FEATURES), len(EDGE_FEATURES), config.slots, config.width, config.rounds
    )
    key = jax.random.key(seed)
    params = with_scaling(init(jax.random.fold_in(key, 0), spec), _scaling_sample(fitted))
    sizes = [part.data.targets.shape[:2] for part in fitted]
    plan = schedule_for(config, sizes)
    best, history = _fit(params, fitted, validation, rate, key, config, plan, on_check)
    final = {**best, "scaling": params["scaling"]}
    summary = {
        "training_rate": rate,
        "best_check": int(np.argmin([r["validation_loss"] for r in history])) + 1,
        "checks_run": len(history),
        "steps_per_check": plan.check_every,
        "batch_configurations": list(plan.batch_sizes),
        "training_configurations": sum(int(n) for n, _ in sizes),
        "validation_configurations": sum(len(part.data.targets) for part in validation),
        "layouts": [{"robots": int(n), "configurations": int(rows)} for rows, n in sizes],
        "history": history,
    }
    return Trained(spec, final, calibrate(final, validation, rate), summary)


SCALING_ROBOTS = 30_000  # robots per layout whose features set the standardisation


def _scaling_sample(sets: Sequence[TrainingSet]) -> Features:
    """The features of the first configurations of every layout, about ``SCALING_ROBOTS``
    robots each, flattened to one batch of robots (for ``with_scaling``)."""
    nodes, edges, masks = [], [], []
    for part in sets:
        n = part.data.targets.shape[1]
        x = features(part.graph, *part.data.rows(slice(0, max(1, SCALING_ROBOTS // n)))[:4])
        nodes.append(x.nodes.reshape(-1, x.nodes.shape[-1]))
        edges.append(x.edges.reshape(-1, *x.edges.shape[-2:]))
        masks.append(jnp.broadcast_to(x.mask, x.edges.shape[:-1]).reshape(-1, x.mask.shape[-1]))
    nodes, edges, mask = (jnp.concatenate(a)[None] for a in (nodes, edges, masks))
    return Features(nodes, edges, None, mask[0])


@partial(jax.jit, static_argnames=("config", "total_steps"))
def _step(trainable, opt_state, scaling, graph, batch, rate, config, total_steps):
    """One AdamW step on the balanced loss of a minibatch (compiled once per shape and
    config, so repeated fits reuse it)."""

    def loss_of(t):
        return balanced_loss({**t, "scaling": scaling}, graph, batch, rate)

    loss, grads = jax.value_and_grad(loss_of)(trainable)
    updates, opt_state = _optimiser(config, total_steps).update(grads, opt_state, trainable)
    return _apply_updates(trainable, updates), opt_state, loss


def _fit(params, fitted, validation, rate, key, config, plan: Schedule, on_check):
    """The optimisation loop with early stopping: the best trainable parameters and the
    record of every check."""
    scaling = params["scaling"]
    trainable = {k: v for k, v in params.items() if k != "scaling"}
    opt_state = _optimiser(config, plan.total_steps).init(trainable)
    device = [Configurations(*(jnp.asarray(a) for a in part.data)) for part in fitted]
    best, best_loss, since_best, history = trainable, np.inf, 0, []
    batches = _batches(key, plan, [len(part.data.targets) for part in fitted])
    for index, (s, rows) in enumerate(batches):
        trainable, opt_state, loss = _step(trainable, opt_state, scaling, fitted[s].graph,
                                           device[s].rows(rows), rate, config,
                                           plan.total_steps)  # fmt: skip
        if (index + 1) % plan.check_every and index + 1 < plan.total_steps:
            continue
        if not np.isfinite(float(loss)):
            raise FloatingPointError(f"training diverged at step {index + 1} (loss {loss})")
        scores = _validate({**trainable, "scaling": scaling}, validation, rate)
        record = {"step": index + 1, "train_loss": float(loss), **scores}
        history.append(record)
        if on_check is not None:
            on_check(len(history), plan.checks)
        if record["validation_loss"] < best_loss:
            best, best_loss, since_best = trainable, record["validation_loss"], 0
        else:
            since_best += 1
            if since_best >= config.patience:
                break
    return best, history


def _validate(params, validation: Sequence[TrainingSet], rate: float) -> dict:
    """Balanced loss and balanced accuracy (at logit > 0) on the validation split."""
    logits, truth, counted = pooled(params, validation)
    w = np.asarray(balanced_weights(truth, counted, rate))
    bce = np.asarray(_cross_entropy(logits, truth.astype(np.float32)))
    return {
        "validation_loss": float(np.sum(w * bce) / max(np.sum(w), 1e-12)),
        "validation_balanced_accuracy": rates(**confusion_counts(logits > 0, truth, counted))[
            "balanced_accuracy"
        ],
    }


def calibrate(params, validation: Sequence[TrainingSet], prior: float) -> Calibration:
    """Platt scaling on the validation split; the threshold keeps the decision z > 0. Without
    a usable fit (a <= 0), only the balanced loss's shift of the log-odds is undone:
    (1, logit(prior))."""
    logits, truth, counted = pooled(params, validation)
    a, b = fit_platt(logits, truth, counted, prior) if counted.any() else (0.0, 0.0)
    if not (np.isfinite(a) and np.isfinite(b) and a > 0):
        a, b = 1.0, float(np.log(prior / (1.0 - prior)))
    return Calibration(a, b, float(1.0 / (1.0 + np.exp(-b))))


def gamma(trained: Trained, graph: SwarmGraph, data: Configurations, chunk: int = PREDICT_CHUNK):
    """Calibrated probabilities Gamma (N, n) and decisions y (N, n) for configurations."""
    logits = logits_in_chunks(trained.params, graph, data, chunk)
    c = trained.calibration
    probability = 1.0 / (1.0 + np.exp(-(c.scale * logits + c.offset)))
    return probability, logits > 0
