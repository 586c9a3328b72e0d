"""What ``jaxknn info`` says of a dataset: its sizes, geometry, convergence by neighbour count
and, for a jaxknn-simulated file, the controller's closest approaches."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxknn.io.dataset import read_meta, read_swarm
from jaxknn.layout import neighbourhoods

FIBRE_CLEARANCE_MM = 4.0  # MOONS MINDIST: fibres no closer than this (simulator.md)


def clearance(closest: np.ndarray | None) -> dict | None:
    """How often the closest approach of two robots' collision points fell below the physical
    clearance (a diagnostic of the controller); None without finite values."""
    if closest is None:
        return None
    closest = closest[np.isfinite(closest)]
    if closest.size == 0:
        return None
    return {
        "clearance_mm": FIBRE_CLEARANCE_MM,
        "configurations_below_clearance": float(np.mean(closest < FIBRE_CLEARANCE_MM)),
        "closest_approach_median_mm": float(np.median(closest)),
        "closest_approach_min_mm": float(closest.min()),
    }


def dataset_summary(swarm, neighbour_count: np.ndarray, closest: np.ndarray | None) -> dict:
    """The ``dataset`` block of ``jaxknn info``."""
    counts = np.unique(neighbour_count)
    payload = {
        "robots": swarm.n_robots,
        "configurations": swarm.n_configs,
        "plan": swarm.is_plan,
        "geometry": {
            name: getattr(swarm, name) for name in ("pitch_mm", "alpha_arm_mm", "beta_arm_mm")
        },
        "generator": swarm.generator,
        "seed": swarm.seed,
        "assigned_fraction": float(swarm.assigned.mean()),
        "robots_by_neighbour_count": {
            str(int(c)): int(np.sum(neighbour_count == c)) for c in counts
        },
    }
    if not swarm.is_plan:
        counted = swarm.assigned
        converged = swarm.converged & counted
        payload["convergence_rate"] = float(converged.sum() / max(1, counted.sum()))
        payload["convergence_rate_by_neighbour_count"] = {
            str(int(c)): float(
                converged[:, neighbour_count == c].sum()
                / max(1, counted[:, neighbour_count == c].sum())
            )
            for c in counts
        }
    payload["clearance"] = clearance(closest)
    return payload


def describe_dataset(path: str | Path, radius_factor: float) -> dict:
    """:func:`dataset_summary` of the file ``path``, with neighbourhoods of ``radius_factor``
    pitches and the closest approaches of its ``meta/min_distance`` (where it has them)."""
    swarm = read_swarm(path)
    nb = neighbourhoods(swarm.centers, swarm.pitch_mm, radius_factor)
    closest = read_meta(path, "meta/min_distance", (None,))
    return dataset_summary(swarm, nb.neighbour_count, closest)


def plan_summary(plan, prediction, neighbour_count, min_priority=None, min_rate=None) -> dict:
    """What ``jaxknn predict`` says of a plan's :class:`jaxknn.predict.Prediction`: Gamma and
    y per robot, the predicted and expected rates per configuration (robots of priority >=
    ``min_priority`` only), whether each meets ``min_rate``, and metrics where it is labelled
    (by ``neighbour_count`` (n,), which a plan without labels does not need: None)."""
    from jaxknn.metrics import metric_block, rate_summary

    gamma, decision = np.asarray(prediction.gamma), np.asarray(prediction.decision)
    counted = plan.assigned.copy()
    if min_priority is not None:
        counted &= plan.priority >= min_priority
    predicted_rate, expected_rate = rate_summary(decision, gamma, counted)
    payload = {
        "probability": gamma.astype(float).tolist(),
        "prediction": decision.astype(int).tolist(),
        "predicted_rate": predicted_rate,
        "expected_rate": expected_rate,
    }
    if min_rate is not None:
        payload["meets_min_rate"] = [r is not None and r >= min_rate for r in predicted_rate]
    if not plan.is_plan:
        payload["metrics"] = metric_block(
            decision[None], plan.converged[None], plan.assigned[None], neighbour_count
        )
    return payload
