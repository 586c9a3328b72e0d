"""One model for every layout of a geometry (issue 26): training on several layouts, predicting
any layout, the refusals and the warning, and the shipped model."""

from __future__ import annotations

import dataclasses
import json

import jax
import numpy as np
import pytest

from jaxknn.cli import main
from jaxknn.io.dataset import Swarm, default_dataset_path, read_swarm, write_swarm
from jaxknn.layout import MOONS
from jaxknn.learned import TrainConfig, fit, predict_swarm
from jaxknn.learned.model_file import read_model, shipped_model_path, write_model
from jaxknn.learned.train import _batches, _epoch_order, schedule_for

L1, L2, PITCH = MOONS.alpha_arm_mm, MOONS.beta_arm_mm, MOONS.pitch_mm
TINY = TrainConfig(epochs=1, max_steps=6, patience=2)


def test_an_epoch_interleaves_the_layouts_evenly():
    # batch j of a layout with m batches sits at (j + 1/2) / m: 1/6, 1/2, 5/6 and 1/2
    assert _epoch_order([3, 1]) == [(0, 0), (0, 1), (1, 0), (0, 2)]
    assert _epoch_order([2]) == [(0, 0), (0, 1)]


def test_a_schedule_gives_each_layout_batches_of_about_the_same_robots():
    plan = schedule_for(TrainConfig(epochs=2, robots_per_batch=1024), [(100, 116), (10, 487)])
    # 1024 / 116 = 8.8 -> 9 configurations; 1024 / 487 = 2.1 -> 2; 12 + 5 batches per epoch
    assert plan.batch_sizes == (9, 2)
    assert plan.total_steps == 2 * (12 + 5) and plan.check_every == 2  # a twentieth of 34 steps


def test_every_row_of_every_layout_is_drawn_once_an_epoch():
    plan = schedule_for(TrainConfig(epochs=1, robots_per_batch=20), [(7, 10), (5, 4)])
    drawn = {0: [], 1: []}
    for layout, rows in _batches(jax.random.key(3), plan, [7, 5]):
        drawn[layout].extend(rows.tolist())
    # batches of 2 and 5 configurations; the tail wraps around to a full batch
    assert sorted(set(drawn[0])) == list(range(7)) and len(drawn[0]) == 8
    assert sorted(drawn[1]) == list(range(5))


@pytest.fixture(scope="module")
def two_layouts(tmp_path_factory):
    """Files of 37 and 61 robots, MOONS geometry, from ``jaxknn simulate``."""
    where = tmp_path_factory.mktemp("layouts")
    paths = []
    for robots, configs, seed in ((37, 30, 1), (61, 20, 2)):
        path = where / f"s{robots}.h5"
        argv = ["simulate", "--swarm", str(robots), "--configs", str(configs), "--seed",
                str(seed), "-o", str(path), "--quiet"]  # fmt: skip
        assert main(argv) == 0
        paths.append(path)
    return paths


def test_training_on_two_layouts_is_recorded_and_bit_identical(two_layouts):
    swarms = [read_swarm(p) for p in two_layouts]
    first, again = fit(swarms, 0, TINY), fit(swarms, 0, TINY)
    assert first.record["layouts"] == [{"robots": 37, "configurations": 27},
                                       {"robots": 61, "configurations": 18}]  # fmt: skip
    assert first.record["validation_configurations"] == 3 + 2
    for a, b in zip(jax.tree_util.tree_leaves(first.params),
                    jax.tree_util.tree_leaves(again.params), strict=True):  # fmt: skip
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert first.record["history"] == again.record["history"]
    gamma, decision = predict_swarm(first, read_swarm(default_dataset_path()).rows(slice(0, 2)))
    assert gamma.shape == decision.shape == (2, 116) and np.all((gamma > 0) & (gamma < 1))


def test_the_cli_trains_on_several_layouts_and_predicts_another(tmp_path, two_layouts, capsys):
    model, info, out = tmp_path / "m.h5", tmp_path / "i.json", tmp_path / "p.json"
    argv = ["train", *map(str, two_layouts), "-o", str(model), "--epochs", "1", "--rounds", "2",
            "--max-steps", "2", "--quiet"]  # fmt: skip
    assert main(argv) == 0
    assert main(["info", "--model", str(model), "--json", str(info), "--quiet"]) == 0
    described = json.loads(info.read_text())["model"]
    assert [x["robots"] for x in described["layouts"]] == [37, 61]
    assert described["spec"] == {"slots": 6, "width": 64, "rounds": 2}
    assert read_model(model).trained.record["history"][-1]["step"] == 2  # an epoch is 3
    assert described["provenance"]["data_name"] == "s37.h5,s61.h5"
    plan = tmp_path / "plan.h5"
    write_swarm(plan, read_swarm(default_dataset_path()).rows(slice(0, 3)))
    assert main(["predict", "--model", str(model), "--plan", str(plan), "--json", str(out),
                 "--quiet"]) == 0  # fmt: skip
    assert np.array(json.loads(out.read_text())["probability"]).shape == (3, 116)
    assert capsys.readouterr().err == ""


def test_other_arms_are_refused_and_another_pitch_is_warned_of(tmp_path, two_layouts, capsys):
    model = tmp_path / "m.h5"
    swarm = read_swarm(two_layouts[0])
    trained = fit(swarm, 0, TINY)
    write_model(model, trained, swarm.centers, {"pitch_mm": PITCH, "alpha_arm_mm": L1,
                                                "beta_arm_mm": L2}, {"seed": 0})  # fmt: skip
    other_arms = tmp_path / "arms.h5"
    write_swarm(other_arms, Swarm(swarm.targets[:2], swarm.centers, PITCH, L1, 15.0))
    denser = tmp_path / "denser.h5"
    moved = swarm.targets[:2] - 0.1 * swarm.centers  # each target kept about its centre
    write_swarm(denser, Swarm(moved, swarm.centers * 0.9, PITCH * 0.9, L1, L2))
    capsys.readouterr()
    assert main(["predict", "--model", str(model), "--plan", str(other_arms), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "beta_arm_mm differs" in err and len(err.strip().splitlines()) == 1
    with pytest.warns(UserWarning, match=r"pitch_mm \(22.734\) is -10.0% from the model's"):
        assert main(["predict", "--model", str(model), "--plan", str(denser), "--quiet"]) == 0
    for bad in (two_layouts[0], tmp_path / "missing.h5"):  # a dataset is not a model
        assert main(["predict", "--model", str(bad), "--plan", str(denser), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    labelled = tmp_path / "arms_labelled.h5"
    write_swarm(labelled, dataclasses.replace(swarm.rows(slice(0, 4)), beta_arm_mm=15.0))
    refused = ["train", str(two_layouts[0]), str(labelled), "-o", str(tmp_path / "x.h5")]
    assert main([*refused, "--quiet"]) == 2
    assert "beta_arm_mm differs" in capsys.readouterr().err
    assert not (tmp_path / "x.h5").exists()


def test_predict_with_neither_history_nor_model_uses_the_shipped_model(tmp_path):
    plan, out, info = tmp_path / "plan.h5", tmp_path / "p.json", tmp_path / "i.json"
    source = read_swarm(default_dataset_path())
    write_swarm(plan, Swarm(source.targets[:2, :61], source.centers[:61], PITCH, L1, L2))
    assert main(["predict", "--plan", str(plan), "--json", str(out), "--quiet"]) == 0
    payload = json.loads(out.read_text())
    assert np.array(payload["probability"]).shape == (2, 61)
    assert payload["provenance"]["datasets"]["model"]["path"].endswith("moons_model.h5")
    assert main(["info", "--model", "--json", str(info), "--quiet"]) == 0
    described = json.loads(info.read_text())["model"]
    assert described["model"] == str(shipped_model_path())
    assert len(described["layouts"]) >= 2 and described["provenance"]["data_sha256"]


def test_the_shipped_model_is_small_and_of_the_moons_geometry():
    path = shipped_model_path()
    assert path.stat().st_size < 400_000
    found = read_model(path)
    assert found.geometry == pytest.approx({"pitch_mm": PITCH, "alpha_arm_mm": L1,
                                            "beta_arm_mm": L2}, rel=1e-6)  # fmt: skip
    assert "make_shipped_model.py" in found.provenance.get("made_by", "")
