"""Datasets: deterministic random targets and the resumable, chunked writing of a swarm file."""

from __future__ import annotations

import hashlib
import json
import os
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxknn import kinematics as kin
from jaxknn.io.dataset import SCHEMA
from jaxknn.io.swarm_writer import PartialFileMismatchError, SwarmHeader, SwarmRows, SwarmWriter
from jaxknn.progress import Tick
from jaxknn.simulator.constants import (
    BATCH,
    GENERATOR_VERSION,
)
from jaxknn.simulator.context import SimulationResult
from jaxknn.simulator.engines import resolve_engine
from jaxknn.simulator.options import DEFAULT_OPTIONS, SimulationOptions

__all__ = [
    "random_configurations",
    "simulate_to_file",
    "SwarmInput",
    "PartialFileMismatchError",
    "Plan",
]


def random_configurations(
    seed: int, start: int, stop: int, centers: np.ndarray, l1: float, l2: float
) -> np.ndarray:
    """Targets of configurations ``start..stop-1`` of a seeded dataset, ``(stop-start, n, 2)``.

    Configuration ``i`` uses ``jax.random.fold_in(PRNGKey(seed), i)``, so any chunking (and a
    resume) yields the same targets.
    """
    key = jax.random.PRNGKey(seed)
    c = jnp.asarray(centers, jnp.float32)
    idx = jnp.arange(start, stop, dtype=jnp.uint32)
    out = jax.vmap(lambda i: kin.random_targets(jax.random.fold_in(key, i), c, l1, l2))(idx)
    return np.asarray(out, np.float32)


def _digest(*arrays) -> str:
    h = hashlib.sha256()
    for x in arrays:
        x = np.ascontiguousarray(x)
        h.update(str(x.dtype).encode() + str(x.shape).encode())
        h.update(x.tobytes())
    return h.hexdigest()[:32]


class Plan(NamedTuple):
    """What ``simulate_to_file`` simulates: ``n_configs`` random configurations of ``seed``, or
    the ``targets (N, n, 2)`` of a plan (``parity``, ``priority``, ``assigned`` ``(N, n)`` or
    None for the format's defaults)."""

    n_configs: int
    seed: int | None
    targets: np.ndarray | None
    parity: np.ndarray | None
    priority: np.ndarray | None
    assigned: np.ndarray | None

    def chunk(self, start: int, stop: int, centers: np.ndarray, l1: float, l2: float):
        """Targets, priority, parity and assigned (``simulate_batch``'s order) of
        configurations ``start..stop-1``; the targets of unassigned robots are their folded
        tips."""
        if self.targets is None:
            tg = random_configurations(int(self.seed), start, stop, centers, l1, l2)
        else:
            tg = self.targets[start:stop]
        shape = (stop - start, len(centers))
        par = np.ones(shape, np.int8) if self.parity is None else self.parity[start:stop]
        pri = np.ones(shape, np.int8) if self.priority is None else self.priority[start:stop]
        asg = np.ones(shape, bool) if self.assigned is None else self.assigned[start:stop]
        if self.assigned is not None:
            folded = np.asarray(kin.folded_tip(centers.astype(np.float32), l1, l2))
            tg = np.where(asg[..., None], tg, folded[None]).astype(np.float32)
        return tg, pri, par, asg

    def digest(self) -> str | None:
        """A digest of a plan's arrays (None for random configurations)."""
        if self.targets is None:
            return None
        none = np.zeros(0)
        return _digest(
            self.targets,
            *(none if x is None else x for x in (self.parity, self.priority, self.assigned)),
        )


def _plan(n: int, n_configs, seed, targets, parity, priority, assigned) -> Plan:
    """The validated ``Plan`` of ``simulate_to_file``'s arguments for ``n`` robots."""
    if targets is None:
        if n_configs is None or seed is None:
            raise ValueError("give either targets, or n_configs and seed")
        N = int(n_configs)
    else:
        targets = np.asarray(targets, np.float32)
        if targets.ndim != 3 or targets.shape[1:] != (n, 2):
            raise ValueError(f"targets must have shape (N, {n}, 2), got {targets.shape}")
        N = targets.shape[0]

    def opt(x, dtype):
        if x is None:
            return None
        x = np.asarray(x, dtype)
        if x.shape != (N, n):
            raise ValueError(f"expected shape ({N}, {n}), got {x.shape}")
        return x

    plan = Plan(N, seed, targets, opt(parity, np.int8), opt(priority, np.int8), opt(assigned, bool))
    if N <= 0 or n <= 0:
        raise ValueError(f"need at least one configuration and one robot, got N={N}, n={n}")
    return plan


def _header(
    plan: Plan, centers, l1, l2, pitch, batch, command, options: SimulationOptions
) -> SwarmHeader:
    """The file's header; its ``arguments`` are everything that determines the content
    (``options`` with its precision and engine resolved)."""
    priority_layer, order = options.priority_layer, options.order
    precision, engine = options.precision, options.engine
    arguments = {
        "schema": SCHEMA,
        "generator": GENERATOR_VERSION,
        "n_configs": plan.n_configs,
        "n_robots": len(centers),
        "seed": None if plan.seed is None else int(plan.seed),
        "l1": float(l1),
        "l2": float(l2),
        "pitch": float(pitch),
        "priority_layer": bool(priority_layer),
        "order": order,
        "precision": precision,
        "engine": engine,
        "batch": int(batch),
        "centers": _digest(centers),
        "plan": plan.digest(),
    }
    layer = "on" if priority_layer else "off"
    wide = ", float64" if precision == "float64" else ""
    generator = (
        f"jaxknn.simulate {GENERATOR_VERSION} "
        f"(DNF, priority layer {layer}, {order} order{wide}, {engine} engine)"
    )
    if command is None:
        command = json.dumps(arguments, sort_keys=True)
    return SwarmHeader(
        centers,
        float(pitch),
        float(l1),
        float(l2),
        plan.n_configs,
        generator,
        None if plan.seed is None else int(plan.seed),
        command,
        arguments,
    )


def _labelled_rows(
    tg, pri, par, asg, centers, l1, l2, batch: int, options: SimulationOptions
) -> SwarmRows:
    """The rows of a file for targets ``tg`` and their ``pri``, ``par``, ``asg``: simulated by
    ``simulate_batch`` in calls of the fixed width ``batch`` (the last one padded), so that
    labels do not depend on how the rows are chunked."""
    from jaxknn.simulator.batch import simulate_batch

    outs = []
    for s0 in range(0, len(tg), batch):
        s1 = min(len(tg), s0 + batch)

        def padded(x, s0=s0, s1=s1):
            x = x[s0:s1]
            pad = batch - (s1 - s0)
            return np.concatenate([x, np.repeat(x[:1], pad, 0)]) if pad else x

        r = simulate_batch(
            padded(tg), centers, l1, l2, padded(pri), padded(par), padded(asg), options
        )
        outs.append(jax.tree_util.tree_map(lambda x, k=s1 - s0: np.asarray(x)[:k], r))
    res = SimulationResult(*(np.concatenate(parts) for parts in zip(*outs, strict=True)))
    return SwarmRows(
        targets=tg,
        converged=res.converged,
        parity=par,
        priority=pri,
        assigned=asg,
        steps_to_converge=res.steps_to_converge,
        final_angles=res.final_angles,
        min_distance=res.min_distance,
        guard_hits=res.guard_hits,
    )


class SwarmInput(NamedTuple):
    """What ``simulate_to_file`` simulates (one pytree of arrays and numbers): a layout and its
    geometry (mm), and either ``n_configs`` random configurations of ``seed`` or a plan's
    ``targets (N, n, 2)`` with its ``parity``, ``priority`` and ``assigned`` ``(N, n)`` (None:
    the format's defaults)."""

    centers: np.ndarray
    l1: float
    l2: float
    pitch: float
    n_configs: int | None = None
    seed: int | None = None
    targets: np.ndarray | None = None
    parity: np.ndarray | None = None
    priority: np.ndarray | None = None
    assigned: np.ndarray | None = None

    @property
    def count(self) -> int:
        """The configurations to simulate."""
        return len(self.targets) if self.targets is not None else int(self.n_configs)


def simulate_to_file(
    path: str | os.PathLike,
    swarm: SwarmInput,
    options: SimulationOptions = DEFAULT_OPTIONS,
    *,
    chunk: int = 256,
    batch: int | None = None,
    command: str | None = None,
    on_chunk: Tick | None = None,
) -> str:
    """Simulate a dataset into ``path`` (``jaxknn.swarm/1``), chunk by chunk, resumably.

    ``swarm`` (:class:`SwarmInput`): either ``n_configs`` and ``seed`` (random targets, uniform
    by area, configuration ``i`` from ``fold_in(PRNGKey(seed), i)``) or ``targets (N, n, 2)`` (a
    plan; ``parity``, ``priority``, ``assigned`` optional ``(N, n)``). Writes ``path +
    '.partial'`` through ``jaxknn.io.swarm_writer.SwarmWriter``, records the completed count
    after each chunk of ``chunk`` configurations, resumes a partial file written with the same
    arguments (else raises :class:`PartialFileMismatchError`), and renames it to ``path`` when
    complete. Every simulation call has the fixed shape ``(batch, n)`` (the last one padded), so
    labels do not depend on ``chunk``. ``on_chunk(done, total)`` is called after every chunk
    (and once at the start). ``options`` as in ``simulate_batch``; the precision and the engine
    that run (``auto`` resolved first) are part of the file's arguments and generator, so a file
    never mixes engines. ``batch`` defaults to ``BATCH[order]`` (the JAX sequential order runs
    fastest on wide batches; labels do not depend on it). Returns the final path.
    """
    path = os.fspath(path)
    centers, l1, l2, pitch = np.asarray(swarm.centers, np.float64), *swarm[1:4]
    plan = _plan(len(centers), swarm.n_configs, swarm.seed, swarm.targets, swarm.parity,
                 swarm.priority, swarm.assigned)  # fmt: skip
    options = options.checked()
    batch = min(plan.n_configs, BATCH[options.order] if batch is None else int(batch))
    if chunk < 1 or batch < 1:
        raise ValueError(f"chunk and batch must be positive, got chunk={chunk}, batch={batch}")
    precision = options.resolved_precision
    engine = resolve_engine(options.engine, order=options.order, precision=precision,
                            priority_layer=options.priority_layer)  # fmt: skip
    options = options._replace(precision=precision, engine=engine)
    header = _header(plan, centers, l1, l2, pitch, batch, command, options)
    report = on_chunk if on_chunk is not None else (lambda done, total: None)
    with SwarmWriter.open(path, header) as writer:
        report(writer.completed, plan.n_configs)
        while writer.completed < plan.n_configs:
            stop = min(plan.n_configs, writer.completed + chunk)
            rows = plan.chunk(writer.completed, stop, centers, l1, l2)
            writer.append(_labelled_rows(*rows, centers, l1, l2, batch, options))
            report(stop, plan.n_configs)
        return os.fspath(writer.finish())
