"""``simulate_batch``: a batch of configurations of one swarm through the engine that runs it.

The front of the simulator (:mod:`jaxknn.simulator.controller`) re-exports it with the
controller's readings; :mod:`jaxknn.simulator.datasets` calls it to label a dataset.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxknn import kinematics as kin
from jaxknn.simulator.constants import B_LIMITS, AntiStall, Precision, neighbour_radius
from jaxknn.simulator.context import SimulationResult, interaction_slots, prepare_inputs
from jaxknn.simulator.engines import resolve_engine, traced
from jaxknn.simulator.native import simulate_native
from jaxknn.simulator.options import DEFAULT_OPTIONS, SimulationOptions
from jaxknn.simulator.synchronous import simulate_synchronous

__all__ = ["simulate_batch", "refused_targets"]


def simulate_batch(
    targets: np.ndarray | Array,
    centers: np.ndarray | Array,
    l1: float,
    l2: float,
    priority: np.ndarray | Array | None = None,
    parity: np.ndarray | Array | None = None,
    assigned: np.ndarray | Array | None = None,
    options: SimulationOptions = DEFAULT_OPTIONS,
) -> SimulationResult:
    """Run the DNF controller on ``B`` configurations of one swarm.

    ``targets (B, n, 2)`` mm; ``centers (n, 2)``; ``priority (B, n)`` 1..4 (default 1);
    ``parity (B, n)`` +1 right-armed / -1 left-armed (default +1); ``assigned (B, n)`` bool
    (default True; unassigned robots stay folded).  One compilation per ``(B, n)`` shape.
    ``options`` (:class:`~jaxknn.simulator.options.SimulationOptions`, checked here):
    ``order="sequential"`` updates the robots one by one in layout order with every flag of
    the priority layer in place, as the original (``jaxknn.simulator.sequential``); the
    synchronous order reads step ``t`` of every flag.  Without the priority layer the two
    orders are the same controller, and the synchronous step runs.  ``precision="float64"``
    (sequential order only; its default, float32 elsewhere and under a user's ``jit``)
    computes in float64 as the original does: it agrees with the original on more robots
    (than in float32; bench/fidelity.py).
    ``engine`` (``jaxknn.simulator.engines``): ``auto`` runs the sequential float64 order in
    C++ on a CPU and in JAX elsewhere (an accelerator, traced arrays); ``native`` or ``jax``
    insist.  The native engine's arrays are NumPy float64.
    A target that the original's ``set_target`` refuses (:func:`refused_targets`: left-armed
    beyond the critical reach) is no target: the robot stays folded and is not converged.
    The synchronous run, step by step: ``controller_context``, ``initial_state``,
    ``controller_step`` (``n_steps`` times) and ``controller_result``.
    """
    options = options.checked()
    refused = refused_targets(targets, centers, l1, l2, parity)
    if refused is not None:
        kept = ~refused if assigned is None else (assigned != 0) & ~refused
        assigned = kept if traced((kept,)) else np.asarray(kept)
    result = _dispatch((targets, centers, l1, l2, priority, parity, assigned), options)
    if refused is None:
        return result
    return result._replace(converged=result.converged & ~refused)


def refused_targets(targets, centers, l1: float, l2: float, parity) -> Array | np.ndarray | None:
    """Where the original's ``set_target`` refuses a target, ``(B, n)`` bool, or None when no
    parity is given: a left-armed target beyond the critical reach (``kinematics.critical_reach``,
    the second joint's limit of 150 degrees).  A refused robot gets no target (it stays folded)
    and its target is not reached."""
    shapes = (np.shape(targets), np.shape(centers), np.shape(parity))
    if parity is None or len(shapes[0]) != 3 or shapes[0][1:] != (shapes[1][0], 2):
        return None  # no parity, or shapes that simulate_batch's checks refuse
    if shapes[2] != shapes[0][:2]:
        return None
    arrays = (targets, centers, parity)
    if traced(arrays):
        return ~kin.parity_allowed(jnp.asarray(centers)[None], targets, l1, l2, parity, B_LIMITS[1])
    d = np.asarray(targets, np.float64) - np.asarray(centers, np.float64)[None]
    reach = np.sqrt(np.sum(d * d, axis=-1))
    return (np.asarray(parity) < 0) & (reach > kin.critical_reach(l1, l2, B_LIMITS[1]))


def _dispatch(arrays: tuple, options: SimulationOptions) -> SimulationResult:
    """The engine's run of ``simulate_batch``'s arguments (targets already checked)."""
    precision = options.precision
    if precision is None:  # inside a user's jit only float32 traces (float64 runs on NumPy)
        precision = "float32" if traced(arrays) else options.resolved_precision
    steps = dict(
        n_steps=int(options.n_steps), symmetric_dead_band=bool(options.symmetric_dead_band)
    )
    chosen = resolve_engine(options.engine, order=options.order, precision=precision,
                            priority_layer=options.priority_layer, arrays=arrays)  # fmt: skip
    if chosen == "native":
        return simulate_native(*arrays, **steps)
    if options.layered_sequential:
        return _sequential(*arrays, anti_stall=options.anti_stall, precision=precision, **steps)
    return _synchronous(*arrays, options.priority_layer, anti_stall=options.anti_stall,
                        precision=precision, **steps)  # fmt: skip


def _sequential(
    targets, centers, l1, l2, priority, parity, assigned, *, anti_stall: AntiStall, **options
) -> SimulationResult:
    """The original's order (``jaxknn.simulator.sequential``)."""
    if anti_stall != "original":
        raise ValueError("order='sequential' runs the original's anti-stall rule only")
    from jaxknn.simulator.sequential import simulate_sequential

    return simulate_sequential(targets, centers, l1, l2, priority, parity, assigned, **options)


def _synchronous(
    targets,
    centers,
    l1,
    l2,
    priority,
    parity,
    assigned,
    priority_layer: bool,
    *,
    precision: Precision,
    **options,
) -> SimulationResult:
    """The synchronous order (``jaxknn.simulator.synchronous``), also the run without the layer."""
    if precision != "float32":
        raise ValueError("precision='float64' needs order='sequential' with the priority layer")
    inputs, centers_np = prepare_inputs(targets, centers, priority, parity, assigned)
    nbr, nmask = interaction_slots(centers_np, neighbour_radius(l1, l2))
    return simulate_synchronous(
        nbr,
        nmask,
        inputs,
        l1=float(l1),
        l2=float(l2),
        priority_layer=bool(priority_layer),
        **options,
    )
