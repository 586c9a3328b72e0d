"""Predict a plan from your own arrays, with the public API only.

    python scripts/examples/predict_from_arrays.py

A history (targets, outcomes) and a plan as plain NumPy arrays, robot order fixed by the layout;
no HDF5 file involved. Here the history is the embedded dataset's arrays and the plan 5 fresh
random target sets.
"""

import jax
import numpy as np

import jaxknn
from jaxknn.io.dataset import default_dataset_path

swarm = jaxknn.read_swarm(default_dataset_path(), require_labels=True)
targets, converged, assigned = swarm.targets, swarm.converged, swarm.assigned  # your arrays
centers, pitch = swarm.centers, swarm.pitch_mm

plan = np.asarray(jaxknn.random_targets(jax.random.key(7), centers, 8.0, 17.0, (5,)))

history = jaxknn.history_from_arrays(targets, converged, assigned)
neighbours = jaxknn.neighbour_arrays(jaxknn.neighbourhoods(centers, pitch))
gamma, y = jaxknn.predict_plan(history, neighbours, plan, jaxknn.Setting(k=13, q=0.5))
for i, (g, decision) in enumerate(zip(gamma, y, strict=True)):
    print(f"plan configuration {i}: predicted rate {decision.mean():.3f}, expected {g.mean():.3f}")
