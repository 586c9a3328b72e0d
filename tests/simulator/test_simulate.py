"""Tests of the DNF simulator and its resumable HDF5 writer (small swarms, few configurations)."""

import h5py
import numpy as np
import pytest

from jaxknn import kinematics as kin
from jaxknn.layout import hex_lattice
from jaxknn.simulator import controller as sim
from jaxknn.simulator.options import SimulationOptions

L1, L2, PITCH = 8.0, 17.0, 25.26


@pytest.fixture(scope="module")
def swarm7():
    c = hex_lattice(7)
    tg = sim.random_configurations(0, 0, 4, c, L1, L2)
    return c, tg, sim.simulate_batch(tg, c, L1, L2)


def test_interaction_slots_lattice_and_irregular():
    c = hex_lattice(37)
    idx, mask = sim.interaction_slots(c, sim.neighbour_radius(L1, L2))
    assert sim.neighbour_radius(L1, L2) == pytest.approx(57.5)
    assert mask[0].sum() == 18 and idx.shape[1] == 18  # centre robot: 6 + 6 + 6
    lonely = np.array([[0.0, 0.0], [30.0, 5.0], [500.0, 500.0]])
    idx, mask = sim.interaction_slots(lonely, 57.5)
    assert mask.shape == (3, 1) and mask[:2, 0].all() and not mask[2].any()


def test_interaction_slots_are_the_layout_adjacency_without_margin():
    from jaxknn.layout import adjacency_lists

    c = np.random.default_rng(2).uniform(0.0, 200.0, (60, 2))
    idx, mask = sim.interaction_slots(c, 57.5)
    d = np.sqrt(((c[:, None] - c[None]) ** 2).sum(-1))
    for i in range(len(c)):
        assert idx[i][mask[i]].tolist() == [j for j in range(len(c)) if j != i and d[i, j] < 57.5]
    # a distance just below the radius: inside the simulator's radius, outside the margin of
    # the neighbourhoods (algorithm.md), which keeps lattice distances equal to it out
    two = np.array([[0.0, 0.0], [57.5 * (1 - 1e-12), 0.0]])
    assert sim.interaction_slots(two, 57.5)[1][0, 0]
    assert adjacency_lists(two, 57.5)[0].size == 0


def test_labels_are_the_joint_criterion(swarm7):
    c, tg, r = swarm7
    a_t, b_t = kin.inverse(c[None], tg, L1, L2, 1)
    fa = np.asarray(r.final_angles)
    crit = (np.abs(fa[..., 0] - np.asarray(a_t)) < sim.LABEL_TOL) & (
        np.abs(fa[..., 1] - np.asarray(b_t)) < sim.LABEL_TOL
    )
    np.testing.assert_array_equal(np.asarray(r.converged), crit)
    steps = np.asarray(r.steps_to_converge)
    assert np.all((steps > 0) == np.asarray(r.converged))
    assert np.all(steps <= sim.N_STEPS)


def test_converged_tips_within_implied_tolerance(swarm7):
    c, tg, r = swarm7
    fa = np.asarray(r.final_angles)
    tip = np.asarray(kin.forward(c[None], fa[..., 0], fa[..., 1], L1, L2))
    err = np.linalg.norm(tip - tg, axis=-1)
    conv = np.asarray(r.converged)
    assert conv.any()
    # |d tip| <= l1 |da| + l2 |da + db| <= tol (l1 + 2 l2)
    assert np.all(err[conv] <= sim.LABEL_TOL * (L1 + 2 * L2) + 1e-3)
    assert np.all(np.isfinite(fa))
    assert np.asarray(r.min_distance).shape == (4,) and np.asarray(r.guard_hits).shape == (4,)


def test_isolated_robot_converges_both_parities():
    c = np.zeros((1, 2))
    rng = np.random.default_rng(0)
    r_ = np.sqrt(rng.uniform(10.0**2, 24.5**2, 6))
    t = rng.uniform(-np.pi, np.pi, 6)
    tg = np.stack([r_ * np.cos(t), r_ * np.sin(t)], -1)[:, None, :]
    for parity in (1, -1):
        par = np.full((6, 1), parity)
        a_t, b_t = kin.inverse(c[None], tg, L1, L2, par)
        ok = np.asarray(b_t) <= np.radians(150)  # left-armed beyond the beta stop is unreachable
        res = sim.simulate_batch(tg, c, L1, L2, parity=par)
        conv = np.asarray(res.converged)[:, 0]
        assert conv[ok[:, 0]].all()
        assert np.all(np.asarray(res.min_distance) == np.inf)  # nobody to approach


def test_irregular_layout_unassigned_and_layer_off():
    c = np.array([[0.0, 0.0], [26.0, 3.0], [11.0, 23.0], [300.0, 0.0]])
    tg = sim.random_configurations(5, 0, 3, c, L1, L2)
    assigned = np.ones((3, 4), bool)
    assigned[:, 1] = False
    for layer in (True, False):
        r = sim.simulate_batch(
            tg, c, L1, L2, assigned=assigned, options=SimulationOptions(priority_layer=layer)
        )
        fa = np.asarray(r.final_angles)
        np.testing.assert_array_equal(fa[:, 1], 0.0)  # stays folded
        assert np.asarray(r.converged)[:, 3].all()  # the lonely one always arrives
        assert np.all(np.isfinite(fa))


def test_priorities_are_accepted():
    c = hex_lattice(7)
    tg = sim.random_configurations(1, 0, 4, c, L1, L2)
    pri = np.random.default_rng(0).integers(1, 5, (4, 7))
    r = sim.simulate_batch(tg, c, L1, L2, priority=pri)
    assert np.asarray(r.converged).shape == (4, 7)


def _read(path):
    with h5py.File(path, "r") as f:
        out = {k: f[k][()] for k in ("targets", "converged", "parity", "priority", "assigned")}
        for k in ("steps_to_converge", "final_angles", "min_distance", "guard_hits"):
            out[k] = f["meta"][k][()]
        out["attrs"] = dict(f.attrs)
        out["centers"] = f["layout/centers"][()]
    return out


def test_chunk_size_does_not_change_labels(tmp_path):
    c = hex_lattice(7)
    a = sim.simulate_to_file(
        tmp_path / "a.h5", sim.SwarmInput(c, L1, L2, PITCH, n_configs=5, seed=3), chunk=5, batch=4
    )
    b = sim.simulate_to_file(
        tmp_path / "b.h5", sim.SwarmInput(c, L1, L2, PITCH, n_configs=5, seed=3), chunk=3, batch=4
    )
    da, db = _read(a), _read(b)
    for k in ("targets", "converged", "final_angles", "steps_to_converge", "min_distance"):
        np.testing.assert_array_equal(da[k], db[k])
    # and the same as one direct batch of the first four
    r = sim.simulate_batch(da["targets"][:4], c, L1, L2)
    np.testing.assert_array_equal(np.asarray(r.converged), da["converged"][:4])
    stored = da["final_angles"].dtype  # float32 in the file; float64 from the native engine
    np.testing.assert_array_equal(np.asarray(r.final_angles, stored), da["final_angles"][:4])
    attrs = da["attrs"]
    assert attrs["schema"] == "jaxknn.swarm/1"
    assert attrs["pitch_mm"] == PITCH and attrs["alpha_arm_mm"] == L1
    assert attrs["beta_arm_mm"] == L2 and attrs["seed"] == 3
    assert "priority layer on" in attrs["generator"]
    assert attrs["completed_configs"] == 5 and "command" in attrs
    assert da["targets"].dtype == np.float32 and da["converged"].dtype == bool
    assert da["targets"].shape == (5, 7, 2) and da["centers"].shape == (7, 2)
    assert np.all(da["parity"] == 1) and np.all(da["priority"] == 1) and da["assigned"].all()


def test_resume_after_interruption_gives_same_file(tmp_path):
    c = hex_lattice(7)
    swarm, kw = sim.SwarmInput(c, L1, L2, PITCH, n_configs=6, seed=11), dict(chunk=2, batch=4)
    full = _read(sim.simulate_to_file(tmp_path / "full.h5", swarm, **kw))

    class Stop(Exception):
        pass

    def interrupt(done, total):
        if done >= 2:
            raise Stop

    out = tmp_path / "out.h5"
    with pytest.raises(Stop):
        sim.simulate_to_file(out, swarm, on_chunk=interrupt, **kw)
    assert not out.exists() and (tmp_path / "out.h5.partial").exists()
    with h5py.File(tmp_path / "out.h5.partial", "r") as f:
        assert f.attrs["completed_configs"] == 2
    seen = []
    sim.simulate_to_file(out, swarm, on_chunk=lambda d, t: seen.append((d, t)), **kw)
    assert seen[0] == (2, 6) and seen[-1] == (6, 6)
    assert out.exists() and not (tmp_path / "out.h5.partial").exists()
    res = _read(out)
    for k in ("targets", "converged", "final_angles", "steps_to_converge", "min_distance"):
        np.testing.assert_array_equal(res[k], full[k])


def test_mismatched_arguments_are_refused(tmp_path):
    c = hex_lattice(7)
    out = tmp_path / "x.h5"

    def interrupt(done, total):
        if done >= 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        sim.simulate_to_file(
            out,
            sim.SwarmInput(c, L1, L2, PITCH, n_configs=4, seed=1),
            chunk=2,
            batch=4,
            on_chunk=interrupt,
        )
    with pytest.raises(sim.PartialFileMismatchError, match="seed") as e:
        sim.simulate_to_file(
            out, sim.SwarmInput(c, L1, L2, PITCH, n_configs=4, seed=2), chunk=2, batch=4
        )
    assert isinstance(e.value, ValueError)
    with pytest.raises(ValueError, match="n_configs"):
        sim.simulate_to_file(
            out, sim.SwarmInput(c, L1, L2, PITCH, n_configs=5, seed=1), chunk=2, batch=4
        )


def test_plan_targets_with_unassigned(tmp_path):
    c = hex_lattice(7)
    tg = sim.random_configurations(2, 0, 3, c, L1, L2)
    asg = np.ones((3, 7), bool)
    asg[0, 3] = False
    p = sim.simulate_to_file(
        tmp_path / "p.h5", sim.SwarmInput(c, L1, L2, PITCH, targets=tg, assigned=asg), batch=4
    )
    d = _read(p)
    np.testing.assert_allclose(d["targets"][0, 3], c[3] + [L1 - L2, 0.0], atol=1e-5)
    np.testing.assert_array_equal(d["final_angles"][0, 3], 0.0)
    assert not d["assigned"][0, 3] and "seed" not in d["attrs"]
