"""Sweeps: ranges, one search for the grid, exact equality with evaluate at every point tried."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from jaxknn.cli import main
from jaxknn.experiments.sweep import parse_range
from tests.helpers import write_foreign


@pytest.mark.parametrize(
    "text,integer,expected",
    [
        ("1:5", True, [1, 2, 3, 4, 5]),
        ("3", True, [3]),
        ("0.8:1.2:0.1", False, [0.8, 0.9, 1.0, 1.1, 1.2]),
        ("0.4:0.6:0.01", False, [float(f"0.{40 + i}") for i in range(21)]),
        ("1:64:21", True, [1, 22, 43, 64]),
        ("0.5:0.7:0.15", False, [0.5, 0.65]),
    ],
)
def test_parse_range(text, integer, expected):
    assert parse_range(text, integer) == expected


@pytest.mark.parametrize("text", ["a:b", "1:0", "1:2:0", "1:2:-1", "1:2:3:4", "nan", "1:inf"])
def test_parse_range_refuses(text):
    with pytest.raises(ValueError):
        parse_range(text)


def _evaluate(tmp_path, data, k, alpha, beta, q, name):
    out = tmp_path / f"{name}.json"
    argv = [
        "evaluate",
        str(data),
        "--k",
        str(k),
        "--alpha",
        str(alpha),
        "--beta",
        str(beta),
        "--q",
        str(q),
        "--iterations",
        "3",
        "--test-size",
        "9",
        "--seed",
        "4",
        "--quiet",
        "--json",
        str(out),
    ]
    assert main(argv) == 0
    return json.loads(out.read_text())["metrics"]


def test_grid_points_equal_evaluate_exactly(tmp_path):
    data = tmp_path / "d.h5"
    write_foreign(data)
    out = tmp_path / "s.json"
    argv = [
        "sweep",
        str(data),
        "--k",
        "1:12",
        "--alpha",
        "0.8:1.2:0.1",
        "--beta",
        "0.9:1.1:0.1",
        "--q",
        "0.4:0.6:0.1",
        "--iterations",
        "3",
        "--test-size",
        "9",
        "--seed",
        "4",
        "--quiet",
        "--json",
        str(out),
        "--out",
        str(tmp_path / "s.h5"),
    ]
    assert main(argv) == 0
    sweep = json.loads(out.read_text())
    assert len(sweep["records"]) == 12 * 5 * 3 * 3
    records = {(r["k"], r["alpha"], r["beta"], r["q"]): r["metrics"] for r in sweep["records"]}
    for i, (k, alpha, beta, q) in enumerate(
        [(7, 1.0, 1.0, 0.5), (1, 0.8, 1.1, 0.4), (12, 1.2, 0.9, 0.6), (4, 0.9, 1.0, 0.5)]
    ):
        evaluated = _evaluate(tmp_path, data, k, alpha, beta, q, f"e{i}")
        swept = records[(k, alpha, beta, q)]
        for part in ("pooled", "mean", "std"):
            for name, value in evaluated[part].items():
                assert swept[part][name] == pytest.approx(value, abs=1e-12), (part, name)
        for count, group in evaluated["by_neighbour_count"].items():
            for name in ("tp", "fp", "tn", "fn", "tpr", "tnr", "balanced_accuracy"):
                assert swept["by_neighbour_count"][count][name] == pytest.approx(group[name])
    with h5py.File(tmp_path / "s.h5") as f:
        assert list(f.attrs["axes"]) == ["k", "alpha", "beta", "q"]
        assert f["pooled/balanced_accuracy"].shape == (12, 5, 3, 3)
        assert f["mean/tpr"].shape == (12, 5, 3, 3)
        best = sweep["best"]["balanced_accuracy"]
        assert best["metrics"]["pooled"]["balanced_accuracy"] == pytest.approx(
            np.nanmax(f["pooled/balanced_accuracy"][()])
        )


def test_alpha_equals_beta_grid(tmp_path):
    data = tmp_path / "d.h5"
    write_foreign(data)
    out = tmp_path / "s.json"
    argv = [
        "sweep",
        str(data),
        "--k",
        "5",
        "--alpha",
        "0.8:1.2:0.2",
        "--alpha-equals-beta",
        "--q",
        "0.5",
        "--iterations",
        "3",
        "--test-size",
        "9",
        "--seed",
        "4",
        "--quiet",
        "--json",
        str(out),
    ]
    assert main(argv) == 0
    records = json.loads(out.read_text())["records"]
    assert [(r["alpha"], r["beta"]) for r in records] == [(0.8, 0.8), (1.0, 1.0), (1.2, 1.2)]
    evaluated = _evaluate(tmp_path, data, 5, 1.2, 1.2, 0.5, "e")
    assert records[2]["metrics"]["pooled"] == evaluated["pooled"]


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["--k", "0:3"], "k must be >= 1"),
        (["--alpha", "0:1:0.5"], "--alpha"),
        (["--q", "0.5:1.5:0.5"], "--q"),
        (["--k", "1:80"], "larger than the training set"),
        (["--beta", "x"], "not a number"),
    ],
)
def test_sweep_refusals(tmp_path, capsys, argv, needle):
    data = tmp_path / "d.h5"
    write_foreign(data)
    assert main(["sweep", str(data), "--test-size", "9", *argv]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err


def test_figures_are_written(tmp_path):
    data = tmp_path / "d.h5"
    write_foreign(data)
    common = ["--iterations", "2", "--test-size", "9", "--quiet"]
    assert main(["evaluate", str(data), *common, "--plots", str(tmp_path / "e")]) == 0
    assert (
        main(
            [
                "sweep",
                str(data),
                "--k",
                "1:9:2",
                "--alpha",
                "0.9:1.1:0.1",
                "--beta",
                "0.9:1.1:0.1",
                "--q",
                "0.3:0.7:0.1",
                *common,
                "--plots",
                str(tmp_path / "s"),
                "--json",
                str(tmp_path / "s.json"),
            ]
        )
        == 0
    )
    plan = tmp_path / "plan.h5"
    write_foreign(plan, n_configs=2, labelled=False, seed=5)
    assert (
        main(
            [
                "predict",
                "--history",
                str(data),
                "--plan",
                str(plan),
                "--quiet",
                "--plot",
                str(tmp_path / "p.png"),
            ]
        )
        == 0
    )
    expected = {
        "e": {
            "confusion.png",
            "by_neighbour_count.png",
            "focal_plane_balanced_accuracy.png",
            "observation.png",
            "calibration.png",
            "roc_q.png",
        },
        "s": {
            "rates_vs_k.png",
            "precision_recall_f1_vs_k.png",
            "rates_vs_alpha_beta.png",
            "roc.png",
        },
    }
    for folder, names in expected.items():
        assert {p.name for p in (tmp_path / folder).iterdir()} == names
        for name in names:
            assert (tmp_path / folder / name).read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "p.png").read_bytes()[:4] == b"\x89PNG"
    aucs = json.loads((tmp_path / "s.json").read_text())["auc"]
    assert set(aucs) == {"varying alpha = beta", "varying q"}
    assert all(0.0 <= v <= 1.0 for v in aucs.values())


@pytest.mark.parametrize("q_text", ["0.4:0.6:0.01", "0:1:0.05", "0.3:0.7:0.1"])
def test_threshold_bins_count_exactly_the_q_below(q_text):
    import jax.numpy as jnp

    from jaxknn.experiments.sweep import is_uniform, threshold_bins

    q = jnp.asarray(parse_range(q_text), jnp.float32)
    rng = np.random.default_rng(0)
    gamma = np.concatenate(
        [
            rng.random(5000),
            np.asarray(q),
            np.nextafter(np.asarray(q), 2),
            np.nextafter(np.asarray(q), -1),
            [0.0, 1.0],
        ]
    ).astype(np.float32)
    gamma = gamma[(gamma == 0) | (np.abs(gamma) > 1e-30)]  # XLA on CPU flushes subnormals
    expected = (gamma[:, None] > np.asarray(q)[None, :]).sum(axis=1)
    assert is_uniform(np.asarray(q))
    for uniform in (True, False):
        got = np.asarray(threshold_bins(jnp.asarray(gamma), q, uniform))
        np.testing.assert_array_equal(got, expected)


def test_sweep_reports_baselines_on_the_same_splits(tmp_path):
    data = tmp_path / "d.h5"
    write_foreign(data)
    out = tmp_path / "s.json"
    argv = [
        "sweep",
        str(data),
        "--k",
        "3:7:2",
        "--q",
        "0.5",
        "--iterations",
        "3",
        "--test-size",
        "9",
        "--seed",
        "4",
        "--baselines",
        "all",
        "--quiet",
        "--json",
        str(out),
    ]
    assert main(argv) == 0
    sweep = json.loads(out.read_text())
    baselines = sweep["baselines"]
    always = baselines["always_converges"]["metrics"]["pooled"]
    assert always["tpr"] == 1.0 and always["tnr"] == 0.0
    assert 0.0 <= baselines["training_rate"]["q"] <= 1.0
    best = sweep["best"]["balanced_accuracy"]
    assert baselines["global_distance"]["setting"]["k"] == best["k"]
    evaluated = tmp_path / "g.json"
    assert main(["evaluate", str(data), "--k", str(best["k"]), "--q", "0.5", "--iterations", "3",
                 "--test-size", "9", "--seed", "4", "--quiet", "--global-distance",
                 "--json", str(evaluated)]) == 0  # fmt: skip
    unlocalised = json.loads(evaluated.read_text())
    assert baselines["global_distance"]["metrics"]["pooled"] == unlocalised["metrics"]["pooled"]
    assert baselines["always_converges"] == unlocalised["baselines"]["always_converges"]
    assert baselines["training_rate"] == unlocalised["baselines"]["training_rate"]
    for group in sweep["records"][0]["metrics"]["by_neighbour_count"].values():
        assert group["robots"] > 0


def _foreign_counts(tmp_path, grid, seed: int, iterations: int):
    """(sweep counts, groups) of ``grid`` on a small foreign file, 80 training rows, 9 tests."""
    from jaxknn.experiments.cv import make_splits, split_keys
    from jaxknn.experiments.sweep import make_groups, sweep_counts
    from jaxknn.io.dataset import read_swarm
    from jaxknn.layout import neighbourhoods
    from jaxknn.search import history_from_arrays, neighbour_arrays

    data = tmp_path / "d.h5"
    write_foreign(data)
    swarm = read_swarm(data)
    nb = neighbourhoods(swarm.centers, swarm.pitch_mm)
    history = history_from_arrays(swarm.targets, swarm.converged, swarm.assigned)
    groups = make_groups(nb.neighbour_count, nb.total)
    splits = make_splits(split_keys(seed, iterations), 80, 9)
    return sweep_counts(history, neighbour_arrays(nb), groups, swarm, splits, grid), groups


def test_best_records_without_grid_spread_arrays_are_the_same(tmp_path):
    from jaxknn.experiments.sweep import Grid, sweep_summary

    grid = Grid(np.arange(1, 8), np.array([0.8, 1.0, 1.2]), np.array([0.9, 1.1]),
                np.array([0.4, 0.5, 0.6]))  # fmt: skip
    counts, groups = _foreign_counts(tmp_path, grid, seed=0, iterations=4)
    full = sweep_summary(counts, grid, groups, 0.8, records=False, spread=True)
    lean = sweep_summary(counts, grid, groups, 0.8, records=False, spread=False)
    assert "mean" not in lean.arrays
    for key, record in full.best.items():
        other = lean.best[key]
        assert other["metrics"]["pooled"] == record["metrics"]["pooled"]
        for part in ("mean", "std"):
            for name, value in record["metrics"][part].items():
                assert other["metrics"][part][name] == pytest.approx(value, rel=1e-12), name


def test_sweep_file_holds_the_summary_arrays_exactly(tmp_path):
    """Every array of the summary (pooled, mean, std, each group's) reads back from the file
    equal, NaN where undefined, in the grid's shape; the groups' metrics equal the rates of
    their own counts (they are computed on one part's grid and broadcast)."""
    from jaxknn.experiments.sweep import Grid, sweep_summary
    from jaxknn.io.sweep_file import write_sweep
    from jaxknn.metrics import rates

    grid = Grid(np.arange(1, 5), np.array([0.8, 1.0, 1.2]), np.array([0.9, 1.1]),
                np.array([0.4, 0.6]))  # fmt: skip
    counts, groups = _foreign_counts(tmp_path, grid, seed=1, iterations=3)
    summary = sweep_summary(counts, grid, groups, 0.8, records=False, spread=True)
    write_sweep(tmp_path / "s.h5", summary)
    expected = {f"{part}/{m}": a for part in ("pooled", "mean", "std")
                for m, a in summary.arrays[part].items()}  # fmt: skip
    for count, group in summary.by_neighbour_count.items():
        expected.update({f"by_neighbour_count/{count}/{m}": a for m, a in group.items()})
        point = (3, 2, 1, 0)
        tp, fp, tn, fn = (int(group[name][point]) for name in ("tp", "fp", "tn", "fn"))
        for name, value in rates(tp, fp, tn, fn).items():
            assert (np.isnan(group[name][point]) if value is None
                    else group[name][point] == pytest.approx(value, rel=1e-15))  # fmt: skip
    with h5py.File(tmp_path / "s.h5") as f:
        assert len(summary.by_neighbour_count) >= 2
        for name, array in expected.items():
            assert f[name].shape == grid.shape, name
            np.testing.assert_array_equal(f[name][()], np.asarray(array), err_msg=name)


@pytest.mark.parametrize("axes", [(2,), (1,), (0, 2), ()])
def test_repeated_chunks_read_back_as_the_broadcast_array(tmp_path, monkeypatch, axes):
    """A broadcast view written by compressing each distinct chunk once reads back equal
    (NaN included) through HDF5's own filters, with edge chunks along every axis chunked."""
    from jaxknn.io import sweep_file

    shape = (5, 4, 3, 5)
    monkeypatch.setattr(sweep_file, "REPEATS", 2)  # 4 and 3 copies: edge chunks along them
    row = np.prod([2 if axis in axes else n for axis, n in enumerate(shape)][1:]) * 8
    monkeypatch.setattr(sweep_file, "CHUNK_BYTES", int(2 * row))  # 2 of 5 k: an edge chunk
    base_shape = tuple(1 if axis in axes else n for axis, n in enumerate(shape))
    base = np.random.default_rng(2).uniform(size=base_shape)
    base.flat[::7] = np.nan
    view = np.broadcast_to(base, shape)
    with h5py.File(tmp_path / "r.h5", "w") as f:
        sweep_file._write_repeated(f, "a", view)
    with h5py.File(tmp_path / "r.h5") as f:
        assert (f["a"].compression, f["a"].shuffle) == ("gzip", True)
        np.testing.assert_array_equal(f["a"][()], view)
