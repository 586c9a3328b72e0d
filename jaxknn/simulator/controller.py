"""Ground truth: the decentralized-navigation-function (DNF) controller of MOONS positioners.

A JAX reading of the EPFL controller (Makarem et al.; priority layer of Tao et al. 2018) as
``shared/spec/simulator.md`` describes it and as its public implementation (``pa_dnf.py`` /
``path_generator.py`` of the MOONS collision-avoidance code) runs.  This module is the
simulator's front: ``simulate_batch`` (arrays in, ``SimulationResult`` out) and, re-exported,
everything a caller needs.  The package, by layer:

* ``constants``: the controller's constants, the typed options (``Order``, ``Precision``,
  ``AntiStall``) and ``neighbour_radius``;
* ``context``: ``ControllerContext`` (the fixed part of a run), ``ControllerState``,
  ``SimulationResult``, the interaction slots, the robots' points (``kinematics``),
  ``controller_result``;
* ``rules``: the rules common to both orders (attraction, repulsion, the loser's push,
  anti-stall, velocity shaping, speed memories, arrival, the geometric deadlock test);
* ``synchronous``: ``controller_step``, the synchronous order's stages composed;
* ``sequential``: the original's order (robot by robot, flags in place), the default;
* ``datasets``: ``random_configurations`` and ``simulate_to_file`` (through
  ``jaxknn.io.swarm_writer.SwarmWriter``).

One time step is a pure function of the whole swarm's state; ``lax.scan`` runs the 208 steps
of 0.25 s; configurations are processed together along a trailing batch axis, so every
per-robot array is robot-major ``(n, B)`` and every per-neighbour array is ``(n, K, B)``.  The
synchronous step is public, for use inside a caller's own ``jit`` / ``vmap`` / ``lax.scan``:
``controller_context``, ``initial_state``, ``controller_step`` and ``controller_result``;
``simulate_batch`` with ``SimulationOptions(order="synchronous")`` is exactly these four composed.

Two update orders.  ``order="sequential"`` (the default, ``jaxknn.simulator.sequential``) is
the original's: robots one by one in layout order, every flag of the priority layer changed in
place; on the original's own target sets its labels agree with the original's on about 98 % of
robots (``bench/fidelity.py``).  ``order="synchronous"`` (``jaxknn.simulator.synchronous``):
every robot reads step ``t`` of every flag (reading 9); it vectorises best and agrees on about
85 %.  The rules below are common to both; readings 16-19 of the sequential module add the
original's order and its quirks.  ``tests/simulator/test_readings.py`` checks each reading on a
small case worked by hand.

Controller, per robot ``i`` and step ``t``
-------------------------------------------
* Attraction, per joint: ``-0.2 sign(q - q*) (p + 1.8) / 2`` while ``|q - q*|`` exceeds 0.019 rad
  (first joint) / 0.025 rad (second); ``p`` the (pseudo-)priority; off while yielding.
* Repulsion from every robot ``j`` whose centre is closer than ``2 (l1 + l2) + 7.5`` mm, on the
  point pairs ``(e_i, e_j), (e_i, m_j), (m_i, m_j)`` (tip ``e``, mid second arm ``m``): a pair at
  distance ``delta < Z`` adds ``((p_j + 6.2)^2 - 9) / (delta^2 - 1)^2 (x_i - x_j)``; ``Z`` is 7.5
  mm, 3.5 mm when ``j`` has arrived and is attracted.  The sum ``F`` becomes joint rates
  ``0.2 J_i^T F`` with ``J_i`` robot i's *tip* Jacobian (for all three pairs, as the original).
  ``delta^2 - 1`` is clamped from below at ``GUARD_FLOOR`` and every clamp is counted.
* Velocity shaping, in order: anti-stall offset; a rate that reverses sign becomes 0; growth
  capped at x1.2, a drop of more than 40 % cut to x0.8; from rest (and at step 0) +-v_min;
  saturation at v_max; dead band.
* Priority layer (on by default): arrived / yielding / chain release / equal-priority deadlocks,
  see the readings below.
* Label: both joints within 0.08 rad of their targets after the last step.

Readings (where the spec or the original leaves a choice)
---------------------------------------------------------
1. Speeds.  v_min / v_max are the original's RPM figures, ``2 pi rpm / 60`` with rpm
   0.73 / 2.78 (first joint) and 0.98 / 3.75 (second): 0.07645 / 0.29112 and 0.10263 / 0.39270
   rad/s (simulator.md rounds them to 4 digits).
2. Steps.  208 updates of 0.25 s; the label compares the angles after the 208th update with
   the targets (the original's ``position[-2]`` vs ``position[-1]``).
3. Joint limits.  After each update ``a`` is clamped to [-pi, pi] and ``b`` to [-pi, 150 deg]
   (the original integrates without clamping; targets are inside the ranges, so this only acts
   when repulsion pushes a joint past its stop).  The commanded rate is remembered unclamped.
4. Mean speed.  The "6-step mean" is the original's: at step ``t`` it is the sum of the last
   seven commanded rates up to ``t - 2`` divided by 6 (its list holds seven entries, is
   summed before the newest rate is appended, and is divided by the window 6); 0 before
   step 8.  It feeds the anti-stall rule and the deadlock stall test.
5. Anti-stall.  As the original runs it: while the *second* joint is more than 0.05 rad from
   its target, each joint ``k`` whose mean speed is below 0.08 rad/s gets the remembered offset
   added; while its mean speed is at least 0.08 the offset is refreshed to
   ``mean + 0.08 sign(mean)`` (so the direction is that of the last fast motion, which is the
   direction of the target in the normal case; simulator.md's "in the direction of the
   target").  Offsets start at 0.  ``anti_stall="second_joint"`` restricts it to the second
   joint (the literal wording of simulator.md), for comparison.
6. Dead band.  Kept asymmetric by default, as the original: a positive rate below v_min/2 -> 0,
   in (v_min/2, v_min] -> v_min, and *every* negative rate above -v_min -> 0.
   ``symmetric_dead_band=True`` mirrors the positive rule instead.
7. Rise/fall rule exactly as the original: only when ``|v_prev| >= v_min``; growth when
   ``|v| > |v_prev|`` and ``(v - v_prev)/v_prev > 0.2`` -> ``1.2 v_prev``; drop when
   ``v_min/2 < |v| < |v_prev|`` and ``(v_prev - v)/v_prev > 0.4`` -> ``0.8 v_prev``.
8. Arrived.  A robot is arrived once ``|b - b*| < 0.025``; it stops being arrived once
   ``|b - b*| > 0.035`` *and* it is attracted (the original's hysteresis).  "Arrived" is
   computed with the layer off too, because the repulsion zone (3.5 vs 7.5 mm) depends on it.
9. Synchronous priority layer (``order="synchronous"`` only; the sequential order follows
   the original).  The original updates robots one by one, flags in place.  Here each step
   first updates the layer's state from the positions at ``t`` and the flags of ``t - 1``
   (all robots at once), then computes every rate from the new flags.  The layer's
   update runs in this fixed order: arrived -> end of deadlocks -> new deadlocks -> yielding
   -> chain release -> deadlock pairs made mutual.  Robot order never matters except where the
   original breaks ties by order; there the lower index wins (see 11, 12).
10. Yielding.  ``i`` is in ``j``'s zone when one of i's elbow, mid-arm or tip points is within
   6.8 mm (7.8 mm while ``i`` yields) of j's tip or mid-arm.  ``j`` exerts a pressure when it
   is assigned and (not arrived or itself yielding): its ``mem_pr`` (the priority of whoever
   it yields to; this is the chain) if it yields, else its priority, where the pseudo-priority
   counts only between the two robots of one deadlock pair.  ``i``'s own resistance is its
   ``mem_pr`` while it keeps yielding to the same robot (still in its zone, still eligible),
   else its own priority.  ``i`` yields to the neighbour with the highest pressure above its
   resistance (ties: lowest index) and remembers that pressure; it stops yielding when it left
   the zone of (or the eligibility of) the robot it yields to and nobody else presses.
11. Chain release.  When a robot stops yielding, the robots that yielded to it stop yielding
   too, recursively (``CHAIN_DEPTH`` levels per step); the original walks one branch by
   depth-first search, this releases the whole tree.
12. Deadlocks of equal priorities.  A pair (i, j) is a candidate, from step 11 on, when both
   are assigned, attracted, of equal dataset priority, in no deadlock, and, seen from at least
   one of them that is not arrived (say i): both mean speeds of the second joint are below
   0.08 rad/s, or j's elbow and mid-arm points are both within 7.5 mm of i's tip; and the
   original's geometric deadlock test (below) says deadlock from i's point of view; and their
   closest parts are at most 12.8 mm apart (farther pairs would end at once by the stopping
   rule).  Each robot picks its lowest-index candidate; a pair forms when the choice is mutual
   (this reproduces the original's first-come order, and at least one pair forms whenever
   there is a candidate).  The one farther from its target (tie: lower index) wins: its
   pseudo-priority becomes priority + 1.  The loser gets no attraction and joint rates
   ``-((v_max + v_min)/2.4) J^T unit(target_winner - tip)``.  The pair ends when the geometric
   test no longer says deadlock (evaluated from the winner's side), both have arrived, their
   closest parts are more than 12.8 mm apart, or either robot left the pair (it yielded to a
   third robot); a loser that yielded to the winner is then released.
   The geometric test is the original's ``deadlock_evaluation``: take the closest pair among
   the elbow/mid/tip points of both robots.  From a robot whose closest point is its tip, the
   test projects the other's tip and target on the line tip -> own target and calls it a
   deadlock when the other's order relative to this robot differs at the start and at the end
   (its 24-entry lookup table reduces to exactly this); from a robot whose closest point is
   not its tip, it is a deadlock when the other's tip and target lie on opposite sides along
   the line between the two closest points.  The two points of view are combined as the
   original does (when both closest points are tips only the first robot's view counts).
13. Unassigned robots stay folded (rates forced to 0), are never arrived, repel with their
   dataset priority, and take no part in the priority layer.
14. Labels of unassigned robots are the same 0.08 rad criterion (they are at their folded
   target, so 1); readers ignore them.
15. ``min_distance``: the smallest distance between tip or mid-arm points of two different
   robots within the neighbour radius, over the 209 poses of the run.
"""

from __future__ import annotations

from jaxknn.simulator.batch import refused_targets, simulate_batch
from jaxknn.simulator.constants import (
    ANTI_STALL,
    BATCH,
    DT,
    GENERATOR_VERSION,
    LABEL_TOL,
    N_STEPS,
    ORDERS,
    PRECISIONS,
    AntiStall,
    Order,
    Precision,
    neighbour_radius,
)
from jaxknn.simulator.context import (
    ControllerContext,
    ControllerState,
    SimulationResult,
    controller_context,
    controller_result,
    initial_state,
    interaction_slots,
)
from jaxknn.simulator.datasets import (
    PartialFileMismatchError,
    SwarmInput,
    random_configurations,
    simulate_to_file,
)
from jaxknn.simulator.engines import ENGINES, Engine
from jaxknn.simulator.options import DEFAULT_OPTIONS, OptionError, SimulationOptions
from jaxknn.simulator.rules import shape_rate
from jaxknn.simulator.synchronous import controller_step

__all__ = [
    "SimulationResult",
    "ControllerContext",
    "ControllerState",
    "controller_context",
    "initial_state",
    "controller_step",
    "controller_result",
    "interaction_slots",
    "neighbour_radius",
    "shape_rate",
    "simulate_batch",
    "SimulationOptions",
    "DEFAULT_OPTIONS",
    "OptionError",
    "refused_targets",
    "simulate_to_file",
    "SwarmInput",
    "random_configurations",
    "PartialFileMismatchError",
    "Order",
    "Precision",
    "AntiStall",
    "ORDERS",
    "PRECISIONS",
    "ANTI_STALL",
    "Engine",
    "ENGINES",
    "BATCH",
    "N_STEPS",
    "DT",
    "LABEL_TOL",
    "GENERATOR_VERSION",
]
