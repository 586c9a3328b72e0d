"""The experiments through their API (not argv): sweep, tuning, evaluation and the predictor
seam give what the commands print, and refuse bad arguments on entry."""

from __future__ import annotations

import json

import numpy as np
import pytest

from jaxknn.cli import main
from jaxknn.experiments.checks import ExperimentError
from jaxknn.experiments.cv import Labelled, cross_validate, monte_carlo_splits
from jaxknn.experiments.evaluate import evaluate
from jaxknn.experiments.knn import SearchOptions, knn_predictor, prepare
from jaxknn.experiments.sweep import Grid, SweepDetail, run_sweep
from jaxknn.experiments.tuning import TuningProtocol, heldout_tuning
from jaxknn.io.dataset import read_swarm
from jaxknn.metrics import roc_auc
from jaxknn.predict import Prediction, Predictor, Setting
from jaxknn.tune import TuneConfig
from tests.helpers import write_foreign


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    path = tmp_path_factory.mktemp("experiments") / "d.h5"
    write_foreign(path)
    return path


def test_run_sweep_equals_the_command(data, tmp_path):
    out = tmp_path / "s.json"
    argv = ["sweep", str(data), "--k", "3:9:3", "--alpha", "0.9:1.1:0.1", "--q", "0.4:0.6:0.1",
            "--iterations", "2", "--test-size", "9", "--seed", "1", "--baselines", "all",
            "--quiet", "--json", str(out)]  # fmt: skip
    assert main(argv) == 0
    expected = json.loads(out.read_text())
    swarm = read_swarm(data, require_labels=True)
    grid = Grid(np.array([3, 6, 9]), np.array([0.9, 1.0, 1.1]), np.array([1.0]),
                np.array([0.4, 0.5, 0.6]))  # fmt: skip
    splits = monte_carlo_splits(1, swarm.n_configs, 2, 9)
    result = run_sweep(prepare(swarm), grid, splits, detail=SweepDetail(records=True, spread=True),
                       options=SearchOptions(chunk=4), baselines="all")  # fmt: skip
    for key in ("balanced_accuracy", "f1"):
        assert (
            result.summary.best[key]["metrics"]["pooled"]
            == (expected["best"][key]["metrics"]["pooled"])
        )
    assert result.baselines.as_json()["training_rate"] == expected["baselines"]["training_rate"]
    assert expected["auc"] == pytest.approx(result.auc)  # AUC comes without --plots too
    fpr, tpr, _ = result.roc["varying q"]
    assert result.auc["varying q"] == roc_auc(fpr, tpr)
    assert len(result.summary.records) == 27


def test_heldout_tuning_equals_the_command(data, tmp_path):
    out = tmp_path / "t.json"
    argv = [
        "tune",
        str(data),
        "--k",
        "5",
        "--iterations",
        "2",
        "--test-size",
        "9",
        "--steps",
        "15",
        "--params",
        "per-neighbour-count",
        "--quiet",
        "--json",
        str(out),
    ]
    assert main(argv) == 0
    expected = json.loads(out.read_text())
    swarm = read_swarm(data, require_labels=True)
    result = heldout_tuning(swarm, 5, TuneConfig("per-neighbour-count", steps=15),
                            TuningProtocol(iterations=2, test_size=9), prepare=prepare)  # fmt: skip
    found = json.loads(json.dumps(result.as_json()))
    assert found["tuned"] == expected["tuned"]
    assert found["abq"] == expected["abq"]
    assert found["grid_best"] == expected["grid_best"]
    assert result.heldout_configurations == 16


def test_experiments_check_their_arguments(data):
    swarm = read_swarm(data, require_labels=True)
    with pytest.raises(ExperimentError, match="test_size"):
        monte_carlo_splits(0, swarm.n_configs, 2, swarm.n_configs)
    with pytest.raises(ExperimentError, match="kind"):
        heldout_tuning(swarm, 5, TuneConfig("per-robots"), prepare=prepare)
    with pytest.raises(ExperimentError, match="holdout"):
        heldout_tuning(swarm, 5, protocol=TuningProtocol(holdout=1.0), prepare=prepare)
    splits = monte_carlo_splits(0, swarm.n_configs, 2, 9)
    with pytest.raises(ExperimentError, match="grid.q"):
        run_sweep(prepare(swarm), Grid(np.array([3]), np.ones(1), np.ones(1), np.array([2.0])),
                  splits)  # fmt: skip
    with pytest.raises(ExperimentError, match="baselines"):
        evaluate(prepare(swarm), Setting(5), splits, baselines="some")


def test_any_predictor_plugs_into_cross_validation(data):
    """A predictor written outside the package (each robot's training rate, thresholded) goes
    through cross_validate as the k-NN does; the k-NN's own equals the evaluation's."""
    swarm = read_swarm(data, require_labels=True)
    splits = monte_carlo_splits(3, swarm.n_configs, 3, 7)

    def fit(train_mask):
        mask = np.asarray(train_mask)
        counted = swarm.assigned[mask]
        return (swarm.converged[mask] & counted).sum(0) / np.maximum(counted.sum(0), 1)

    def predict(rate, tests):
        gamma = np.broadcast_to(rate, tests.assigned.shape)
        return Prediction(gamma, gamma > 0.5)

    rates = cross_validate(Predictor(fit, predict), swarm, splits)
    assert rates.gamma.shape == (3, 7, swarm.n_robots)
    prepared = prepare(swarm)
    knn = cross_validate(
        knn_predictor(prepared.history, prepared.neighbours, Setting(5)),
        Labelled(swarm.targets, swarm.converged, swarm.assigned),
        splits,
    )
    found = evaluate(prepared, Setting(5), splits, baselines="none")
    np.testing.assert_array_equal(knn.gamma, found.knn.cv.gamma)
    assert found.as_json()["baselines"] == {}


def test_experiment_errors_keep_parameter_value_and_problem_apart(data, capsys):
    """The API names the parameter (``test_size=80``), the command line its flag with the value
    as typed (``--test-size 80``), from the one check in the experiments."""
    from jaxknn import limits
    from jaxknn.experiments.sweep import grid_from_ranges

    swarm = read_swarm(data, require_labels=True)
    with pytest.raises(ExperimentError) as caught:
        monte_carlo_splits(0, swarm.n_configs, 2, swarm.n_configs)
    assert caught.value.parameters == {"test_size": 80}
    assert str(caught.value).startswith("test_size=80: leaves no training set (80 ")
    assert main(["evaluate", str(data), "--test-size", "80", "--quiet"]) == 2
    assert "error: --test-size 80: leaves no training set (80 " in capsys.readouterr().err
    with pytest.raises(ExperimentError) as caught:
        grid_from_ranges("1:3", "1", None, "0:1:0")
    assert set(caught.value.parameters) == {"grid.q"} and "step" in caught.value.problem
    limits.set_limit(1e-5)  # the splits fit (2 x 80 rows), the cross-validation does not
    try:
        with pytest.raises(ExperimentError) as caught:
            evaluate(prepare(swarm), Setting(5), monte_carlo_splits(0, swarm.n_configs, 2, 9))
    finally:
        limits.set_limit(None)
    assert caught.value.parameters == {"iterations": 2, "test_size": 9}
    assert "the cross-validation needs about" in caught.value.problem
    assert main(["tune", str(data), "--params", "abq", "--k", "60", "--quiet"]) == 2
    assert "error: --k 60: larger than the training set" in capsys.readouterr().err
