"""The learned model as a ranker of moves: a batched forward pass over candidate plans.

``model_ranker(trained, layout)`` returns ``predict(pool, plans) -> Gamma (len(plans), n)``,
the model's calibrated probability that each robot reaches its target in each plan (the exact
targets). The search ranks a move by the rise of the expected count, ``sum Gamma``, over the
robots near it; the simulator still judges every move it keeps.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from jaxknn.learned import Configurations, Trained, predict, swarm_graph
from jaxknn.replan.layout import PlanLayout
from jaxknn.replan.state import Assignment, Pool, rows

ModelRanker = Callable[[Pool, list[Assignment]], np.ndarray]


def model_ranker(trained: Trained, layout: PlanLayout) -> ModelRanker:
    """The ranker of a trained model on ``layout`` (the model's own geometry: the caller
    checks)."""
    graph = swarm_graph(layout.centers, layout.pitch, layout.l1, layout.l2, trained.spec.slots)
    everyone = np.arange(layout.n)

    def gamma(pool: Pool, plans: list[Assignment]) -> np.ndarray:
        exact = pool._replace(offsets=pool.offsets[:1])
        tg, pri, par, asg = rows(layout, exact, plans, everyone)
        data = Configurations(tg.astype(np.float32), par, pri, asg, None)
        probability, _ = predict(trained, graph, data)
        return np.where(asg, probability, 0.0)

    return gamma
