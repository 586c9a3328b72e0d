"""Train the learned predictor on part of the embedded dataset and predict the rest, from Python.

python scripts/examples/learned_predictor.py
"""

from __future__ import annotations

import numpy as np

from jaxknn.io.dataset import default_dataset_path, read_swarm
from jaxknn.learned import fit, predict_swarm


def main() -> None:
    swarm = read_swarm(default_dataset_path())
    history, plan = swarm.rows(slice(0, 1600)), swarm.rows(slice(1600, None))
    trained = fit(history, seed=0)
    gamma, decision = predict_swarm(trained, plan)
    truth, counted = plan.converged, plan.assigned
    tpr = np.sum(decision & truth & counted) / np.sum(truth & counted)
    tnr = np.sum(~decision & ~truth & counted) / np.sum(~truth & counted)
    expected = np.sum(gamma * counted, axis=1) / counted.sum(axis=1)
    true_rate = np.sum(truth & counted, axis=1) / counted.sum(axis=1)
    print(f"balanced accuracy {(tpr + tnr) / 2:.4f}")
    print(f"expected-rate mean absolute error {np.abs(expected - true_rate).mean():.4f}")


if __name__ == "__main__":
    main()
