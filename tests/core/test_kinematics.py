"""Property tests of jaxknn.kinematics."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxknn import kinematics as kin

L1, L2 = 8.0, 17.0


def _targets(n, seed=0):
    return np.asarray(kin.random_targets(jax.random.PRNGKey(seed), np.zeros((n, 2)), L1, L2))


@pytest.mark.parametrize("parity", [1, -1])
def test_fk_of_ik_is_identity(parity):
    c = np.array([[3.0, -2.0]])
    x = c + _targets(2000)
    a, b = kin.inverse(c, x, L1, L2, parity)
    if parity == 1:
        assert np.all(np.asarray(b) <= 0)
    else:
        assert np.all(np.asarray(b) >= 0)
    assert np.all(np.abs(np.asarray(a)) <= np.pi + 1e-6)
    np.testing.assert_allclose(np.asarray(kin.forward(c, a, b, L1, L2)), x, atol=2e-4)


def test_both_parities_differ_and_reach_same_tip():
    c = np.zeros(2)
    x = np.array([12.0, 5.0])
    a1, b1 = kin.inverse(c, x, L1, L2, 1)
    a2, b2 = kin.inverse(c, x, L1, L2, -1)
    assert float(b1) < 0 < float(b2)
    np.testing.assert_allclose(kin.forward(c, a1, b1, L1, L2), x, atol=1e-4)
    np.testing.assert_allclose(kin.forward(c, a2, b2, L1, L2), x, atol=1e-4)


def test_folded_pose():
    c = np.array([[1.0, 2.0], [-5.0, 0.0]])
    np.testing.assert_allclose(kin.forward(c, 0.0, 0.0, L1, L2), c + [L1 - L2, 0.0], atol=1e-6)
    np.testing.assert_allclose(kin.folded_tip(c, L1, L2), c + [-9.0, 0.0], atol=1e-6)
    a, b = kin.inverse(c, kin.folded_tip(c, L1, L2), L1, L2, 1)
    np.testing.assert_allclose(np.asarray(a), 0.0, atol=1e-3)
    np.testing.assert_allclose(np.asarray(b), 0.0, atol=1e-3)


def test_mid_arm_point():
    a, b = 0.3, -1.1
    c = np.zeros(2)
    tip = kin.forward(c, a, b, L1, L2)
    elb = kin.elbow(c, a, L1)
    np.testing.assert_allclose(kin.mid_arm(c, a, b, L1, L2), (tip + elb) / 2, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(tip - elb), L2, atol=1e-4)


def test_jacobian_matches_jacfwd():
    rng = np.random.default_rng(1)
    c = jnp.array([2.0, 1.0])
    for a, b in rng.uniform(-np.pi, np.pi, (20, 2)):
        q = jnp.array([a, b])
        ref = jax.jacfwd(lambda q: kin.forward(c, q[0], q[1], L1, L2))(q)
        np.testing.assert_allclose(kin.tip_jacobian(q[0], q[1], L1, L2), ref, atol=1e-5)


def test_random_targets_in_annulus_and_area_uniform():
    c = np.array([[0.0, 0.0], [25.26, 0.0], [12.63, 21.876]])
    x = np.asarray(kin.random_targets(jax.random.PRNGKey(3), c, L1, L2, (4000,)))
    assert x.shape == (4000, 3, 2) and x.dtype == np.float32
    r = np.linalg.norm(x - c, axis=-1)
    r0, r1 = kin.reach_annulus(L1, L2)
    assert r.min() >= r0 - 1e-4 and r.max() <= r1 + 1e-4
    assert bool(np.all(kin.in_reach(c, x, L1, L2, tol=1e-4)))
    # area-uniform: (r^2 - r0^2) / (r1^2 - r0^2) is U(0, 1)
    u = np.sort(((r**2 - r0**2) / (r1**2 - r0**2)).ravel())
    ks = np.max(np.abs(u - np.arange(1, u.size + 1) / u.size))
    assert ks < 0.03
    # angles uniform too: mean resultant length small
    t = np.arctan2((x - c)[..., 1], (x - c)[..., 0])
    assert abs(np.mean(np.cos(t))) < 0.05 and abs(np.mean(np.sin(t))) < 0.05


def test_random_targets_deterministic():
    c = np.zeros((5, 2))
    k = jax.random.PRNGKey(7)
    np.testing.assert_array_equal(
        kin.random_targets(k, c, L1, L2), kin.random_targets(k, c, L1, L2)
    )


def test_wrap_angle():
    t = np.array([-3 * np.pi, -np.pi, 0.0, np.pi, 2.5 * np.pi])
    w = np.asarray(kin.wrap_angle(t))
    assert np.all(w > -np.pi - 1e-6) and np.all(w <= np.pi + 1e-6)
    np.testing.assert_allclose(np.cos(w), np.cos(t), atol=1e-6)


def test_jacobian_columns_are_the_stacked_jacobian():
    a, b = jnp.asarray([0.3, -1.2]), jnp.asarray([-0.4, 2.0])
    cols = kin.tip_jacobian_columns(a, b, 8.0, 17.0)
    jac = kin.tip_jacobian(a, b, 8.0, 17.0)
    np.testing.assert_array_equal(jac[..., 0, 0], cols.ax)
    np.testing.assert_array_equal(jac[..., 1, 0], cols.ay)
    np.testing.assert_array_equal(jac[..., 0, 1], cols.bx)
    np.testing.assert_array_equal(jac[..., 1, 1], cols.by)
    fx, fy = jnp.asarray([1.0, 2.0]), jnp.asarray([-0.5, 0.25])
    ra, rb = cols.transpose_times(fx, fy)
    want = jnp.einsum("nij,ni->nj", jac, jnp.stack([fx, fy], -1))
    np.testing.assert_allclose(np.stack([ra, rb], -1), want, rtol=1e-6)
