"""jaxknn simulate and show through the command line (small swarms, few configurations)."""

from __future__ import annotations

import json

import h5py
import numpy as np

from jaxknn.cli import main
from jaxknn.io.dataset import read_swarm
from jaxknn.layout import hex_lattice
from jaxknn.simulator.options import SimulationOptions


def test_simulate_info_show_and_refusals(tmp_path, capsys):
    out = tmp_path / "sim.h5"
    argv = [
        "simulate",
        "--swarm",
        "7",
        "--configs",
        "6",
        "--seed",
        "2",
        "--chunk",
        "4",
        "-o",
        str(out),
        "--quiet",
        "--json",
        str(tmp_path / "s.json"),
    ]
    assert main(argv) == 0
    swarm = read_swarm(out, require_labels=True)
    assert swarm.n_configs == 6 and swarm.n_robots == 7 and swarm.seed == 2
    with h5py.File(out) as f:
        assert "jaxknn simulate --swarm 7 --configs 6" in f.attrs["command"]
        assert f["meta/final_angles"].shape == (6, 7, 2)
    report = json.loads((tmp_path / "s.json").read_text())
    assert report["convergence_rate"] == swarm.converged.mean()
    assert len(report["provenance"]["datasets"]["output"]["sha256"]) == 64

    figure = tmp_path / "f.png"
    assert main(["show", str(out), "--config", "5", "-o", str(figure)]) == 0
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["show", str(out), "--config", "6", "-o", str(figure)]) == 2
    assert "configurations 0..5" in capsys.readouterr().err

    # an unfinished file made with other arguments is refused, not mixed in
    partial = tmp_path / "other.h5.partial"
    assert (
        main(
            [
                "simulate",
                "--swarm",
                "7",
                "--configs",
                "6",
                "--seed",
                "2",
                "-o",
                str(tmp_path / "other.h5"),
                "--quiet",
            ]
        )
        == 0
    )
    (tmp_path / "other.h5").rename(partial)
    with h5py.File(partial, "r+") as f:
        f.attrs["completed_configs"] = 2
    code = main(
        [
            "simulate",
            "--swarm",
            "7",
            "--configs",
            "6",
            "--seed",
            "3",
            "-o",
            str(tmp_path / "other.h5"),
            "--quiet",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and "seed" in err and err.count("\n") == 1
    # the same arguments resume it, and give the file an uninterrupted run gives
    assert (
        main(
            [
                "simulate",
                "--swarm",
                "7",
                "--configs",
                "6",
                "--seed",
                "2",
                "-o",
                str(tmp_path / "other.h5"),
                "--quiet",
            ]
        )
        == 0
    )
    np.testing.assert_array_equal(read_swarm(tmp_path / "other.h5").converged, swarm.converged)


def test_simulate_plan_honours_assigned_and_layout(tmp_path):
    centers = hex_lattice(7) + np.array([[0.3, -0.2]])  # not a perfect lattice position
    rng = np.random.default_rng(0)
    radius = np.sqrt(rng.uniform(81, 625, (3, 7)))
    angle = rng.uniform(0, 2 * np.pi, (3, 7))
    targets = centers[None] + np.stack([radius * np.cos(angle), radius * np.sin(angle)], -1)
    assigned = np.ones((3, 7), bool)
    assigned[1, 2] = False
    targets[1, 2] = centers[2] + np.array([-9.0, 0.0])  # its folded tip
    plan = tmp_path / "plan.h5"
    with h5py.File(plan, "w") as f:
        f.attrs.update(schema="jaxknn.swarm/1", pitch_mm=25.26, alpha_arm_mm=8.0, beta_arm_mm=17.0)
        f["layout/centers"] = centers
        f["targets"] = targets
        f["assigned"] = assigned
        f["priority"] = np.full((3, 7), 2, np.int8)
    out = tmp_path / "out.h5"
    assert main(["simulate", "--plan", str(plan), "-o", str(out), "--quiet"]) == 0
    done = read_swarm(out, require_labels=True)
    np.testing.assert_allclose(done.centers, centers)
    np.testing.assert_allclose(done.targets, targets, atol=1e-4)
    np.testing.assert_array_equal(done.assigned, assigned)
    np.testing.assert_array_equal(done.priority, 2)
    with h5py.File(out) as f:
        np.testing.assert_allclose(f["meta/final_angles"][1, 2], 0.0, atol=1e-6)  # stayed folded


def test_simulate_order_and_precision(tmp_path, capsys):
    """--order picks the update order (the labels of simulate_batch in that order); float64
    needs the sequential order."""
    from jaxknn.simulator import controller as sim

    base = ["simulate", "--swarm", "7", "--configs", "3", "--seed", "4", "--quiet"]
    for order in ("sequential", "synchronous"):
        out = tmp_path / f"{order}.h5"
        assert main([*base, "--order", order, "-o", str(out)]) == 0
        swarm = read_swarm(out, require_labels=True)
        assert f"{order} order" in swarm.generator
        direct = sim.simulate_batch(
            swarm.targets, swarm.centers, 8.0, 17.0, options=SimulationOptions(order=order)
        )
        assert np.array_equal(np.asarray(direct.converged), swarm.converged)
    refused = [
        *base,
        "--order",
        "synchronous",
        "--precision",
        "float64",
        "-o",
        str(tmp_path / "x.h5"),
    ]
    assert main(refused) == 2
    assert "--precision float64: needs the sequential order" in capsys.readouterr().err
    assert not (tmp_path / "x.h5").exists()
