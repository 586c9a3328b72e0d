"""The jaxknn command end to end, on datasets written by plain h5py (as another tool would)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import h5py
import numpy as np
import pytest

from jaxknn import reference
from jaxknn.cli import main
from jaxknn.experiments.cv import make_splits, split_keys
from jaxknn.layout import hex_lattice
from jaxknn.metrics import METRIC_NAMES, confusion_counts
from tests.helpers import N_CONFIGS, N_ROBOTS, write_foreign


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_info(tmp_path, capsys):
    data = tmp_path / "d.h5"
    _, converged, assigned, _ = write_foreign(data)
    code, out, _ = run(capsys, "info", data, "--json", tmp_path / "i.json")
    rows = [[cell.strip() for cell in line.split("│")[1:3]] for line in out.splitlines()]
    assert code == 0 and ["robots", "19"] in rows
    info = json.loads((tmp_path / "i.json").read_text())
    assert info["dataset"]["robots"] == N_ROBOTS
    assert info["dataset"]["configurations"] == N_CONFIGS
    assert info["dataset"]["generator"] == "another tool 2.1"
    expected = (converged & assigned).sum() / assigned.sum()
    assert info["dataset"]["convergence_rate"] == pytest.approx(expected)
    assert info["dataset"]["robots_by_neighbour_count"] == {"3": 6, "4": 6, "6": 7}
    assert len(info["provenance"]["datasets"]["data"]["sha256"]) == 64


def _metric_block_layout(block):
    assert set(block) == {"pooled", "mean", "std", "by_neighbour_count"}
    for part in ("pooled", "mean", "std"):
        assert set(METRIC_NAMES) <= set(block[part])
    for group in block["by_neighbour_count"].values():
        assert set(METRIC_NAMES) <= set(group)


def test_evaluate_matches_reference_and_is_reproducible(tmp_path, capsys):
    data = tmp_path / "d.h5"
    targets, converged, assigned, _ = write_foreign(data)
    argv = [
        "evaluate",
        data,
        "--k",
        "7",
        "--alpha",
        "0.9",
        "--beta",
        "1.1",
        "--q",
        "0.45",
        "--iterations",
        "4",
        "--test-size",
        "10",
        "--seed",
        "5",
        "--float64",
    ]
    code, out, _ = run(capsys, *argv, "--json", tmp_path / "a.json")
    assert code == 0 and "confusion matrix" in out
    first = json.loads((tmp_path / "a.json").read_text())
    _metric_block_layout(first["metrics"])
    provenance = first["provenance"]
    assert {"jaxknn_version", "jax_version", "backend", "arguments", "seed", "datasets"} <= set(
        provenance
    )
    assert provenance["seed"] == 5 and provenance["arguments"]["k"] == 7
    assert run(capsys, *argv, "--json", tmp_path / "b.json")[0] == 0
    second = json.loads((tmp_path / "b.json").read_text())
    assert first["metrics"] == second["metrics"]

    test_rows = np.asarray(make_splits(split_keys(5, 4), N_CONFIGS, 10).test_rows)
    centers = hex_lattice(N_ROBOTS)
    _, y = reference.cross_validate(
        targets, converged, assigned, centers, 25.26, list(test_rows), 7, 0.9, 1.1, 0.45
    )
    counts = confusion_counts(y, converged[test_rows], assigned[test_rows])
    pooled = first["metrics"]["pooled"]
    assert {name: pooled[name] for name in counts} == {k: int(v) for k, v in counts.items()}


def test_baseline_levels(tmp_path, capsys):
    """--baselines cheap (default) leaves out the global distance, all adds it (the same as
    evaluate --global-distance on the same splits), none drops every baseline; the method's own
    numbers never change."""
    data = tmp_path / "d.h5"
    write_foreign(data)
    common = ["evaluate", data, "--k", "5", "--iterations", "3", "--test-size", "8", "--quiet"]
    results = {}
    for level in ("cheap", "all", "none"):
        assert (
            run(capsys, *common, "--baselines", level, "--json", tmp_path / f"{level}.json")[0] == 0
        )
        results[level] = json.loads((tmp_path / f"{level}.json").read_text())
    assert run(capsys, *common, "--json", tmp_path / "default.json")[0] == 0
    default = json.loads((tmp_path / "default.json").read_text())
    assert set(default["baselines"]) == {"always_converges", "training_rate"}
    assert default["baselines"] == results["cheap"]["baselines"]
    assert set(results["all"]["baselines"]) == {
        "always_converges",
        "training_rate",
        "global_distance",
    }
    assert results["none"]["baselines"] == {}
    assert all(r["metrics"] == default["metrics"] for r in results.values())
    assert run(capsys, *common, "--global-distance", "--json", tmp_path / "g.json")[0] == 0
    unlocalised = json.loads((tmp_path / "g.json").read_text())["metrics"]
    assert results["all"]["baselines"]["global_distance"]["metrics"] == unlocalised
    code, out, _ = run(capsys, *common[:-1], "--baselines", "none")
    assert code == 0 and "confusion matrix" in out
    code, _, err = run(capsys, *common, "--baselines", "some")
    assert code == 2 and len(err.strip().splitlines()) == 1


def test_undefined_rates_are_null(tmp_path, capsys):
    data = tmp_path / "d.h5"
    write_foreign(data)
    with h5py.File(data, "r+") as f:
        f["converged"][...] = 1  # no negatives: TNR and FPR are undefined
    code, _, _ = run(
        capsys,
        "evaluate",
        data,
        "--iterations",
        "2",
        "--test-size",
        "5",
        "--quiet",
        "--json",
        tmp_path / "e.json",
    )
    assert code == 0
    pooled = json.loads((tmp_path / "e.json").read_text())["metrics"]["pooled"]
    assert pooled["tnr"] is None and pooled["fpr"] is None and pooled["tpr"] == 1.0


def test_predict_plan(tmp_path, capsys):
    data, plan = tmp_path / "d.h5", tmp_path / "plan.h5"
    write_foreign(data)
    _, _, plan_assigned, plan_priority = write_foreign(plan, n_configs=6, labelled=False, seed=1)
    argv = ["predict", "--history", data, "--plan", plan, "--k", "5", "--q", "0.5"]
    code, out, _ = run(capsys, *argv, "--json", tmp_path / "p.json")
    assert code == 0
    result = json.loads((tmp_path / "p.json").read_text())
    assert "meets_min_rate" not in result and "metrics" not in result
    gamma, y = np.array(result["probability"]), np.array(result["prediction"])
    assert gamma.shape == (6, N_ROBOTS) and y.shape == (6, N_ROBOTS)
    np.testing.assert_array_equal(y, gamma > 0.5)
    counted = plan_assigned
    expected_rate = [(g[c]).mean() for g, c in zip(gamma, counted, strict=True)]
    assert result["expected_rate"] == pytest.approx(expected_rate, abs=1e-6)
    code, _, _ = run(
        capsys,
        *argv,
        "--min-rate",
        "0.6",
        "--min-priority",
        "3",
        "--quiet",
        "--json",
        tmp_path / "q.json",
    )
    gated = json.loads((tmp_path / "q.json").read_text())
    counted = plan_assigned & (plan_priority >= 3)
    rates = [yi[c].mean() for yi, c in zip(y, counted, strict=True)]
    assert gated["predicted_rate"] == pytest.approx(rates)
    assert gated["meets_min_rate"] == [r >= 0.6 for r in rates]


def test_predict_on_labelled_plan_scores_itself(tmp_path, capsys):
    data, plan = tmp_path / "d.h5", tmp_path / "plan.h5"
    write_foreign(data)
    write_foreign(plan, n_configs=8, seed=2)
    code, _, _ = run(
        capsys,
        "predict",
        "--history",
        data,
        "--plan",
        plan,
        "--quiet",
        "--json",
        tmp_path / "p.json",
    )
    assert code == 0
    result = json.loads((tmp_path / "p.json").read_text())
    _metric_block_layout(result["metrics"])


def test_merge(tmp_path, capsys):
    a, b, out = tmp_path / "a.h5", tmp_path / "b.h5", tmp_path / "m.h5"
    ta, *_ = write_foreign(a, n_configs=10)
    tb, *_ = write_foreign(b, n_configs=7, seed=3)
    assert run(capsys, "merge", a, b, "-o", out, "--quiet")[0] == 0
    with h5py.File(out) as f:
        np.testing.assert_allclose(f["targets"][()], np.concatenate([ta, tb]))
    code, _, _ = run(capsys, "info", out, "--quiet", "--json", tmp_path / "i.json")
    assert json.loads((tmp_path / "i.json").read_text())["dataset"]["configurations"] == 17


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["evaluate", "{data}", "--k", "71", "--test-size", "10"], "larger than the training set"),
        (["evaluate", "{data}", "--test-size", "80"], "leaves no training set"),
        (["evaluate", "{data}", "--alpha", "0"], "--alpha"),
        (["evaluate", "{data}", "--beta", "-1"], "--beta"),
        (["evaluate", "{data}", "--alpha", "nan"], "--alpha"),
        (["evaluate", "{data}", "--beta", "inf"], "--beta"),
        (["evaluate", "{data}", "--q", "1.5"], "--q"),
        (["evaluate", "{data}", "--q", "-0.1"], "--q"),
        (["evaluate", "{garbage}"], "not an HDF5 file"),
        (["info", "{missing}"], "no such file"),
        (["evaluate", "{plan}"], "/converged"),
        (["predict", "--history", "{data}", "--plan", "{other_layout}"], "layout differs"),
        (["predict", "--history", "{data}", "--plan", "{plan}", "--k", "81"], "larger than"),
        (["merge", "{data}", "{other_layout}", "-o", "{out}"], "layout"),
        (["merge", "{data}", "{data}", "-o", "{nowhere}"], "no such folder"),
        (["evaluate", "{data}", "--test-size", "10", "--json", "{nowhere}"], "cannot write"),
        (["sweep", "{data}", "--k", "3", "--test-size", "10", "--out", "{nowhere}"], "nowhere"),
        (["sweep", "{data}", "--alpha-equals-beta", "--beta", "0.9"], "drop --beta"),
        (["tune", "{data}", "--holdout", "1"], "(0, 1)"),
    ],
)
def test_refusals_are_one_line_and_exit_2(tmp_path, capsys, argv, needle):
    paths = {
        "data": tmp_path / "d.h5",
        "plan": tmp_path / "plan.h5",
        "other_layout": tmp_path / "other.h5",
        "garbage": tmp_path / "garbage.h5",
        "missing": tmp_path / "missing.h5",
        "out": tmp_path / "out.h5",
        "nowhere": tmp_path / "nowhere" / "x.h5",
    }
    write_foreign(paths["data"])
    write_foreign(paths["plan"], n_configs=3, labelled=False)
    write_foreign(paths["other_layout"], centers=hex_lattice(N_ROBOTS) + 1.0)
    paths["garbage"].write_text("not hdf5\n")
    code, out, err = run(capsys, *[a.format(**paths) for a in argv])
    assert code == 2
    assert needle in err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not paths["out"].exists()


PROCESS_SETUP = """
import sys
if sys.argv[1] == "numpy first":
    import numpy
from jaxknn.cli import main
before = "numpy" in sys.modules
assert main(["info", "--quiet"]) == 0
import numpy
flags = getattr(numpy, "_core", None) or numpy.core
print(before, flags.multiarray._get_madvise_hugepage())
"""


@pytest.mark.parametrize(
    ("user_values", "order", "expected"),
    [
        ({}, "jaxknn first", "False False"),
        ({}, "numpy first", "True False"),  # NumPy's own switch, turned after its import
        ({"NUMPY_MADVISE_HUGEPAGE": "1"}, "jaxknn first", "False True"),
    ],
)
def test_the_command_sets_numpy_up_before_it_loads_unless_told(user_values, order, expected):
    """``jaxknn`` loads NumPy only in ``main``, after asking for small pages
    (NUMPY_MADVISE_HUGEPAGE=0), or turns NumPy's switch where NumPy came first; a value the
    user set wins."""
    env = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"} | user_values
    done = subprocess.run(
        [sys.executable, "-c", PROCESS_SETUP, order],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    )
    assert done.stdout.strip().splitlines()[-1] == expected
