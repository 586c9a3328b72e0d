"""Re-plan a plan from Python, and check the result with the simulator yourself.

    python scripts/examples/replan_plan.py

The plan is three random target sets of the embedded dataset's 116-robot layout. ``replan``
changes which robot takes which target (and at which parity); every target stays with some
robot. The new plan is then simulated independently of the re-planner.
"""

import numpy as np

import jaxknn
from jaxknn.io.dataset import Swarm, default_dataset_path
from jaxknn.replan import ReplanOptions, replan
from jaxknn.simulator.datasets import random_configurations

layout = jaxknn.read_swarm(default_dataset_path())
l1, l2 = layout.alpha_arm_mm, layout.beta_arm_mm
targets = random_configurations(11, 0, 3, layout.centers, l1, l2)
plan = Swarm(targets, layout.centers, layout.pitch_mm, l1, l2)  # parity +1, priority 1

result = replan(plan, ReplanOptions(budget_s=1.0, seed=0))
new = result.plan
check = jaxknn.simulate_batch(new.targets, new.centers, l1, l2, new.priority, new.parity,
                              new.assigned)  # fmt: skip
for c, outcome in enumerate(result.outcomes):
    kinds = sorted({m.kind for m in outcome.moves})
    reached = int((np.asarray(check.converged[c]) & new.assigned[c]).sum())
    print(f"plan {c}: {outcome.before.sum()} -> {outcome.after.sum()} of "
          f"{outcome.targets.sum()} targets reached ({len(outcome.moves)} moves: "
          f"{', '.join(kinds)}); simulated again: {reached}")  # fmt: skip
    assert reached == outcome.after.sum()
