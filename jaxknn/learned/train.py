"""Training with optax, calibration, and batched inference for the learned predictor.

Loss: class-balanced binary cross-entropy over assigned robots, with the training rate p,

    L = sum_i w_i BCE(z_i, y_i) / sum_i w_i,  w_i = assigned_i (y_i / 2p + (1 - y_i) / 2(1 - p)),

so both classes weigh the same. AdamW with a warm-up and cosine learning-rate schedule over at
most ``epochs`` passes and ``max_steps`` steps (a large history needs fewer passes); the
minibatches are whole configurations drawn by a permutation per epoch from the seed, so memory
does not grow with N. A validation split of configurations (from the same seed) is scored every
epoch (or every twentieth of the run if that is shorter), and the parameters of the check with
the lowest validation loss are kept (early stopping with patience).

A balanced loss shifts the log-odds by log((1 - p) / p). Calibration undoes that and any
over-confidence on the validation split with Platt scaling, Gamma = sigmoid(a z + b) for the
network's logit z, fitted by Newton's method on the plain (unweighted) log-likelihood. The
decision keeps the balanced rule, y = 1[z > 0], i.e. Gamma > q with q = sigmoid(b).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxknn.io.program_cache import stored_call
from jaxknn.learned.features import EDGE_FEATURES, NODE_FEATURES, SwarmGraph, features
from jaxknn.learned.model import ModelSpec, apply, init, with_scaling
from jaxknn.metrics import confusion_counts, rates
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


def validation_rows(seed: int, n_configs: int, fraction: float) -> np.ndarray:
    """The validation configurations (ascending): ``cv.holdout_rows`` on its own stream,
    round(fraction N) rows, at least one and at most N - 1."""
    size = int(min(max(1, round(fraction * n_configs)), n_configs - 1))
    return holdout_rows(seed, n_configs, size, VALIDATION_STREAM)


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


def _batches(key: jax.Array, n_rows: int, batch_size: int, total_steps: int):
    """Minibatch row indices, ``total_steps`` of them: a permutation of the rows per epoch
    (``fold_in(key, epoch)``), each epoch's tail wrapped around to a full batch."""
    steps_per_epoch = max(1, -(-n_rows // batch_size))
    for step in range(total_steps):
        epoch, offset = divmod(step, steps_per_epoch)
        if offset == 0:
            order = np.asarray(jax.random.permutation(jax.random.fold_in(key, epoch + 1), n_rows))
            rows = np.resize(order, steps_per_epoch * batch_size).reshape(steps_per_epoch, -1)
        yield rows[offset]


class Schedule(NamedTuple):
    """How long training runs: minibatch size (configurations), total steps, and the number
    of steps between two validation checks (an epoch, or a twentieth of the run if shorter)."""

    batch_size: int
    total_steps: int
    check_every: int

    @property
    def checks(self) -> int:
        return -(-self.total_steps // self.check_every)


def schedule_for(config: TrainConfig, n_rows: int, n_robots: int) -> Schedule:
    """At most ``epochs`` passes and ``max_steps`` steps of ``robots_per_batch`` robots."""
    batch_size = max(1, round(config.robots_per_batch / n_robots))
    steps_per_epoch = max(1, -(-n_rows // batch_size))
    total = max(1, min(config.epochs * steps_per_epoch, config.max_steps))
    return Schedule(batch_size, total, max(1, min(steps_per_epoch, -(-total // 20))))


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
    on_check: Callable[[int, int, dict], None] | None = None,
) -> Trained:
    """Train, keep the parameters of the best validation check, calibrate on the validation
    split. ``on_check(done, total, record)`` after each check (a progress bar)."""
    config = TrainConfig() if config is None else config
    if len(data.targets) < 2:
        raise ValueError("training needs at least 2 configurations (one for validation)")
    val = validation_rows(seed, len(data.targets), config.validation_fraction)
    fit_rows = np.setdiff1d(np.arange(len(data.targets)), val)
    train_data, val_data = data.rows(fit_rows), data.rows(val)
    counted = train_data.assigned.astype(bool)
    if not counted.any():
        raise ValueError("the training rows have no assigned robot")
    rate = float(np.sum(train_data.converged & counted) / max(np.sum(counted), 1))
    if not 0.0 < rate < 1.0:
        raise ValueError(f"the training rows hold one class only (convergence rate {rate:.3f})")
    spec = ModelSpec(
        len(NODE_FEATURES), len(EDGE_FEATURES), config.slots, config.width, config.rounds
    )
    key = jax.random.key(seed)
    sample = features(graph, *train_data.rows(slice(0, 256))[:4])
    params = with_scaling(init(jax.random.fold_in(key, 0), spec), sample)
    plan = schedule_for(config, len(fit_rows), data.targets.shape[1])
    best, history = _fit(params, graph, train_data, val_data, rate, key, config, plan, on_check)
    final = {**best, "scaling": params["scaling"]}
    summary = {
        "training_rate": rate,
        "best_check": int(np.argmin([r["validation_loss"] for r in history])) + 1,
        "checks_run": len(history),
        "steps_per_check": plan.check_every,
        "batch_configurations": plan.batch_size,
        "training_configurations": int(len(fit_rows)),
        "validation_configurations": int(len(val)),
        "history": history,
    }
    return Trained(spec, final, calibrate(final, graph, val_data, rate), summary)


@partial(jax.jit, static_argnames=("config", "total_steps"))
def _step(trainable, opt_state, scaling, graph, batch, rate, config, total_steps):
    """One AdamW step on the balanced loss of a minibatch (compiled once per shape and
    config, so repeated fits reuse it)."""

    def loss_of(t):
        return balanced_loss({**t, "scaling": scaling}, graph, batch, rate)

    loss, grads = jax.value_and_grad(loss_of)(trainable)
    updates, opt_state = _optimiser(config, total_steps).update(grads, opt_state, trainable)
    return _apply_updates(trainable, updates), opt_state, loss


def _fit(params, graph, train_data, val_data, rate, key, config, plan: Schedule, on_check):
    """The optimisation loop with early stopping: the best trainable parameters and the
    record of every check."""
    scaling = params["scaling"]
    trainable = {k: v for k, v in params.items() if k != "scaling"}
    opt_state = _optimiser(config, plan.total_steps).init(trainable)
    device = Configurations(*(jnp.asarray(a) for a in train_data))
    best, best_loss, since_best, history = trainable, np.inf, 0, []
    batches = _batches(key, len(train_data.targets), plan.batch_size, plan.total_steps)
    for index, rows in enumerate(batches):
        trainable, opt_state, loss = _step(
            trainable, opt_state, scaling, graph, device.rows(rows), rate, config, plan.total_steps
        )
        if (index + 1) % plan.check_every and index + 1 < plan.total_steps:
            continue
        if not np.isfinite(float(loss)):
            raise FloatingPointError(f"training diverged at step {index + 1} (loss {loss})")
        scores = _validate({**trainable, "scaling": scaling}, graph, val_data, rate)
        record = {"step": index + 1, "train_loss": float(loss), **scores}
        history.append(record)
        if on_check is not None:
            on_check(len(history), plan.checks, record)
        if record["validation_loss"] < best_loss:
            best, best_loss, since_best = trainable, record["validation_loss"], 0
        else:
            since_best += 1
            if since_best >= config.patience:
                break
    return best, history


def _validate(params, graph, val_data: Configurations, rate: float) -> dict:
    """Balanced loss and balanced accuracy (at logit > 0) on the validation split."""
    logits = logits_in_chunks(params, graph, val_data, VALIDATION_CHUNK)
    truth, counted = val_data.converged.astype(bool), val_data.assigned.astype(bool)
    w = np.asarray(balanced_weights(truth, counted, rate))
    bce = np.asarray(_cross_entropy(logits, truth.astype(np.float32)))
    return {
        "validation_loss": float(np.sum(w * bce) / max(np.sum(w), 1e-12)),
        "validation_balanced_accuracy": rates(**confusion_counts(logits > 0, truth, counted))[
            "balanced_accuracy"
        ],
    }


def calibrate(params, graph, val_data: Configurations, prior: float) -> Calibration:
    """Platt scaling on the validation split; the threshold keeps the decision z > 0. Without
    a usable fit (a <= 0), only the balanced loss's shift of the log-odds is undone:
    (1, logit(prior))."""
    logits = logits_in_chunks(params, graph, val_data, VALIDATION_CHUNK)
    truth, counted = val_data.converged.astype(bool), val_data.assigned.astype(bool)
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
