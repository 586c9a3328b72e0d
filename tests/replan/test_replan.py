"""The re-planner: legality as the original's ``can_move_to``, moves that only permute targets,
plans judged by the simulator, and the command's refusals."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from jaxknn import kinematics as kin
from jaxknn.cli import main
from jaxknn.io.dataset import Swarm, read_swarm, write_swarm
from jaxknn.layout import MOONS, hex_lattice
from jaxknn.replan import ReplanOptions, replan
from jaxknn.replan.layout import B_MAX, plan_layout
from jaxknn.replan.moves import Reach, apply, candidates
from jaxknn.replan.state import better, input_assignment, pool_of
from jaxknn.simulator.controller import simulate_batch
from jaxknn.simulator.datasets import random_configurations

L1, L2, PITCH = MOONS.alpha_arm_mm, MOONS.beta_arm_mm, MOONS.pitch_mm


def test_critical_reach_by_hand():
    # 8^2 + 17^2 - 2 * 8 * 17 * cos(150 deg) = 353 + 272 * 0.8660254 = 588.5589
    assert kin.critical_reach(8.0, 17.0, math.radians(150.0)) == pytest.approx(24.26023, abs=1e-5)
    center = np.zeros(2)
    tips = np.array([[24.0, 0.0], [0.0, 24.5], [24.5, 0.0]])
    allowed = kin.parity_allowed(center, tips, 8.0, 17.0, np.array([-1, -1, 1]), B_MAX)
    assert np.asarray(allowed).tolist() == [True, False, True]


def _one_robot(reach: float, parity: int):
    target = np.array([[[reach, 0.0]]])
    return simulate_batch(target, np.zeros((1, 2)), L1, L2, parity=np.array([[parity]]))


def test_the_simulator_refuses_a_left_armed_target_beyond_the_critical_reach():
    assert _one_robot(20.0, -1).converged.tolist() == [[True]]
    assert _one_robot(24.5, +1).converged.tolist() == [[True]]
    refused = _one_robot(24.5, -1)
    assert refused.converged.tolist() == [[False]]
    np.testing.assert_allclose(refused.final_angles, 0.0)  # no target: it stayed folded


def _plan(n: int, configs: int, seed: int) -> Swarm:
    centers = hex_lattice(n)
    targets = random_configurations(seed, 0, configs, centers, L1, L2).astype(np.float64)
    return Swarm(targets, centers, PITCH, L1, L2)


def test_better_is_lexicographic_by_priority():
    assert better(np.array([1, 0, 0, 0]), np.array([0, 9, 9, 9]))  # one priority-4 target wins
    assert not better(np.array([0, 9, 9, 9]), np.array([1, 0, 0, 0]))
    assert not better(np.array([2, 1, 0, 0]), np.array([2, 1, 0, 0]))
    assert better(np.array([2, 1, 0, 1]), np.array([2, 1, 0, 0]))


def test_every_candidate_permutes_targets_and_is_legal():
    plan = _plan(19, 8, seed=3)
    assigned = (np.arange(19)[None] % 5 != 4).repeat(8, 0)
    plan = Swarm(plan.targets, plan.centers, PITCH, L1, L2, assigned=assigned)
    layout = plan_layout(plan.centers, L1, L2, PITCH, margin=0.02)
    kinds = ("swap", "flip", "handoff", "cycle")
    seen = set()
    for c in range(plan.n_configs):
        pool = pool_of(plan.targets[c], plan.priority[c], plan.parity[c], assigned[c], 1, 0, 0)
        start = input_assignment(pool)
        held_before = sorted(start.source[start.source >= 0])
        for i in np.flatnonzero(start.source >= 0):
            for move in candidates(Reach(layout, pool), start, int(i), kinds, deep=True):
                seen.add(move.kind)
                new = apply(start, [move])
                assert sorted(new.source[new.source >= 0]) == held_before
                robots = np.array(move.robots)
                src, parity = new.source[robots], new.parity[robots]
                held = src >= 0
                assert layout.legal(robots[held], pool.targets[src[held]], parity[held]).all()
    assert seen == set(kinds)


def _judged(path, plan: Swarm) -> np.ndarray:
    """Targets reached per configuration of a written plan, by the default simulator."""
    written = read_swarm(path)
    result = simulate_batch(written.targets, written.centers, L1, L2, written.priority,
                            written.parity, written.assigned)  # fmt: skip
    return (np.asarray(result.converged) & written.assigned).sum(1)


def test_replan_keeps_every_target_and_its_verdict_is_the_simulators(tmp_path):
    plan = _plan(37, 3, seed=11)
    result = replan(plan, ReplanOptions(budget_s=20.0, report_draws=2))
    new = result.plan
    for c in range(plan.n_configs):
        before = {tuple(t) for t in plan.targets[c][plan.assigned[c]].round(9)}
        after = {tuple(t) for t in new.targets[c][new.assigned[c]].round(9)}
        assert before == after and new.assigned[c].sum() == plan.assigned[c].sum()
        layout = plan_layout(plan.centers, L1, L2, PITCH, margin=0.0)
        held = np.flatnonzero(new.assigned[c])
        assert layout.legal(held, new.targets[c][held], new.parity[c][held]).all()
    path = tmp_path / "new.h5"
    write_swarm(path, new)
    reached = _judged(path, plan)
    assert reached.tolist() == [int(o.after.sum()) for o in result.outcomes]
    assert all(o.after.sum() >= o.before.sum() for o in result.outcomes)
    gained = sum(o.after.sum() - o.before.sum() for o in result.outcomes)
    assert gained > 0


def test_replan_is_identical_from_a_seed():
    plan = _plan(19, 2, seed=5)
    options = ReplanOptions(budget_s=20.0, robust_mm=0.01, draws=2, report_draws=2, seed=-4)
    first, second = replan(plan, options), replan(plan, options)
    for name in ("targets", "parity", "priority", "assigned"):
        np.testing.assert_array_equal(getattr(first.plan, name), getattr(second.plan, name))
    assert [o.moves for o in first.outcomes] == [o.moves for o in second.outcomes]


def test_a_higher_priority_target_is_never_lost():
    plan = _plan(37, 2, seed=2)
    priority = np.where(np.arange(37)[None] % 3 == 0, 4, 1).astype(np.int8).repeat(2, 0)
    plan = Swarm(plan.targets, plan.centers, PITCH, L1, L2, priority=priority)
    result = replan(plan, ReplanOptions(budget_s=20.0, report_draws=1))
    for o in result.outcomes:
        assert o.after[0] >= o.before[0]  # priority 4 first
        assert not better(o.before, o.after)


def test_parking_only_when_allowed():
    plan = _plan(37, 2, seed=8)
    kept = replan(plan, ReplanOptions(budget_s=20.0, moves=("swap", "park"), report_draws=1))
    assert kept.plan.assigned.sum() == plan.assigned.sum()
    assert all(m.kind != "park" for o in kept.outcomes for m in o.moves)


@pytest.fixture
def plan_file(tmp_path):
    path = tmp_path / "plan.h5"
    write_swarm(path, _plan(19, 2, seed=1))
    return path


def test_the_command_writes_the_plan_json_and_figures(tmp_path, plan_file, capsys):
    out, report = tmp_path / "new.h5", tmp_path / "r.json"
    argv = ["replan", str(plan_file), "-o", str(out), "--json", str(report), "--budget", "5",
            "--plot", str(tmp_path / "figs")]  # fmt: skip
    assert main(argv) == 0
    payload = json.loads(report.read_text())
    assert payload["after"]["count"] >= payload["before"]["count"]
    assert payload["configurations"] == 2 and len(payload["per_config"]) == 2
    assert 0 <= payload["after"]["robust_rate"] <= 1
    assert payload["provenance"]["datasets"]["plan"]["sha256"]
    assert len(list((tmp_path / "figs").glob("*.png"))) == 2
    written = read_swarm(out)
    assert written.attrs["replan_seed"] == 0
    assert len(json.loads(written.attrs["replan_moves"])) == len(payload["moves"])
    assert "moves:" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--budget", "0"], "--budget"),
        (["--budget", "-1"], "--budget"),
        (["--moves", "swap,jump"], "--moves"),
    ],
)
def test_bad_flags_are_refused(tmp_path, plan_file, capsys, extra, needle):
    assert main(["replan", str(plan_file), "-o", str(tmp_path / "n.h5"), *extra]) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1


def test_refusals(tmp_path, plan_file, capsys):
    assert main(["replan", str(plan_file), "-o", str(plan_file)]) == 2
    assert "overwrite the input" in capsys.readouterr().err
    existing = tmp_path / "exists.h5"
    existing.write_bytes(b"keep")
    assert main(["replan", str(plan_file), "-o", str(existing), "--quiet"]) == 2
    assert "--overwrite" in capsys.readouterr().err and existing.read_bytes() == b"keep"
    empty = tmp_path / "empty.h5"
    plan = read_swarm(plan_file)
    write_swarm(empty, Swarm(plan.targets, plan.centers, PITCH, L1, L2,
                             assigned=np.zeros_like(plan.assigned)))  # fmt: skip
    assert main(["replan", str(empty), "-o", str(tmp_path / "n.h5"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "no targets" in err and len(err.strip().splitlines()) == 1


def _untrained_model(path, plan: Swarm) -> None:
    """A model file of the plan's geometry with fresh parameters (what a refusal reads is the
    geometry; training is tested elsewhere)."""
    import jax

    from jaxknn.learned import EDGE_FEATURES, NODE_FEATURES, Calibration, ModelSpec, Trained, init
    from jaxknn.learned.model_file import write_model

    spec = ModelSpec(len(NODE_FEATURES), len(EDGE_FEATURES))
    trained = Trained(spec, init(jax.random.key(0), spec), Calibration(1.0, 0.0, 0.5),
                      {"training_rate": 0.7})  # fmt: skip
    geometry = {"pitch_mm": PITCH, "alpha_arm_mm": L1, "beta_arm_mm": L2}
    write_model(path, trained, plan.centers, geometry, {"seed": 0})


def test_a_model_of_another_geometry_is_refused(tmp_path, plan_file, capsys):
    model = tmp_path / "model.h5"
    plan = read_swarm(plan_file)
    _untrained_model(model, plan)
    other = tmp_path / "other.h5"
    write_swarm(other, Swarm(plan.targets, plan.centers, PITCH, L1, 15.0))
    argv = ["replan", str(other), "-o", str(tmp_path / "n.h5"), "--model", str(model), "--quiet"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "beta_arm_mm differs" in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_a_model_ranks_the_moves(tmp_path, plan_file):
    plan = read_swarm(plan_file)
    labels = simulate_batch(plan.targets, plan.centers, L1, L2).converged
    history, model = tmp_path / "history.h5", tmp_path / "model.h5"
    write_swarm(history, Swarm(plan.targets, plan.centers, PITCH, L1, L2,
                               converged=np.asarray(labels), generator="test"))  # fmt: skip
    assert main(["train", str(history), "--epochs", "1", "-o", str(model), "--quiet"]) == 0
    out, report = tmp_path / "m.h5", tmp_path / "m.json"
    argv = ["replan", str(plan_file), "-o", str(out), "--model", str(model), "--budget", "3",
            "--json", str(report), "--quiet"]  # fmt: skip
    assert main(argv) == 0
    payload = json.loads(report.read_text())
    assert payload["after"]["count"] >= payload["before"]["count"]
