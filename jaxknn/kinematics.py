"""Kinematics of a two-joint (alpha/beta, "theta/phi") fibre positioner.

Convention (the one of ``dataset-format.md``): a robot with base centre ``c``, first arm of
length ``l1`` and second arm of length ``l2``, joint angles ``a`` (first) and ``b`` (second)::

    e(t)   = (cos t, sin t)
    s      = a + b + pi                       (direction of the second arm, elbow -> tip)
    elbow  = c + l1 e(a)
    tip    = elbow + l2 e(s)  =  c + l1 e(a) - l2 e(a + b)
    mid    = tip - (l2 / 2) e(s)              (middle of the second arm)

At ``a = b = 0`` the robot is folded: both arms parallel, the tip ``l2 - l1`` from the centre on
the ``-x`` side.  ``|tip - c|^2 = l1^2 + l2^2 - 2 l1 l2 cos b``, so the reach is the annulus
``[|l2 - l1|, l1 + l2]``.  The inverse has two solutions, the *parity*: ``+1`` right-armed
(``b <= 0``), ``-1`` left-armed (``b > 0``).

Every function is a pure ``jnp`` function of broadcastable arrays; points are ``(..., 2)``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

__all__ = [
    "e",
    "elbow",
    "forward",
    "mid_arm",
    "arm_points",
    "inverse",
    "reach_annulus",
    "in_reach",
    "critical_reach",
    "parity_allowed",
    "tip_jacobian",
    "tip_jacobian_columns",
    "TipJacobian",
    "random_targets",
    "folded_tip",
    "wrap_angle",
]


def e(t: ArrayLike) -> Array:
    """Unit vector ``e(t) = (cos t, sin t)``, shape ``(..., 2)``."""
    t = jnp.asarray(t)
    return jnp.stack([jnp.cos(t), jnp.sin(t)], axis=-1)


def wrap_angle(t: ArrayLike) -> Array:
    """Wrap an angle to ``(-pi, pi]``."""
    t = jnp.asarray(t)
    w = jnp.mod(t + jnp.pi, 2 * jnp.pi) - jnp.pi
    return jnp.where(w == -jnp.pi, jnp.pi, w)


def elbow(center: ArrayLike, a: ArrayLike, l1: float) -> Array:
    """Elbow (end of the first arm): ``c + l1 e(a)``."""
    return jnp.asarray(center) + l1 * e(a)


def forward(center: ArrayLike, a: ArrayLike, b: ArrayLike, l1: float, l2: float) -> Array:
    """Fibre tip: ``c + l1 e(a) + l2 e(a + b + pi)``."""
    a = jnp.asarray(a)
    b = jnp.asarray(b)
    return jnp.asarray(center) + l1 * e(a) + l2 * e(a + b + jnp.pi)


def mid_arm(center: ArrayLike, a: ArrayLike, b: ArrayLike, l1: float, l2: float) -> Array:
    """Middle of the second arm: ``tip - (l2/2) e(a + b + pi)``."""
    a = jnp.asarray(a)
    b = jnp.asarray(b)
    return jnp.asarray(center) + l1 * e(a) + 0.5 * l2 * e(a + b + jnp.pi)


def arm_points(
    center: ArrayLike, a: ArrayLike, b: ArrayLike, l1: float, l2: float
) -> tuple[Array, Array]:
    """The two collision points of a robot: ``(tip, mid)``, each ``(..., 2)``."""
    return forward(center, a, b, l1, l2), mid_arm(center, a, b, l1, l2)


def reach_annulus(l1: float, l2: float) -> tuple[float, float]:
    """Inner and outer radius of the reach annulus: ``(|l2 - l1|, l1 + l2)``."""
    return abs(l2 - l1), l1 + l2


def in_reach(center: ArrayLike, tip: ArrayLike, l1: float, l2: float, tol: float = 1e-6) -> Array:
    """True where ``tip`` lies in the robot's reach annulus (with a small tolerance, in mm)."""
    r = jnp.linalg.norm(jnp.asarray(tip) - jnp.asarray(center), axis=-1)
    rmin, rmax = reach_annulus(l1, l2)
    return (r >= rmin - tol) & (r <= rmax + tol)


def critical_reach(l1: float, l2: float, b_max: float) -> float:
    """The reach beyond which only the right-armed parity is accepted (the original's
    ``lengthcrit``): ``sqrt(l1^2 + l2^2 - 2 l1 l2 cos b_max)``, with ``b_max`` the second joint's
    upper limit (24.26 mm for arms 8 / 17 mm and 150 degrees)."""
    return math.sqrt(l1 * l1 + l2 * l2 - 2.0 * l1 * l2 * math.cos(b_max))


def parity_allowed(
    center: ArrayLike,
    tip: ArrayLike,
    l1: float,
    l2: float,
    parity: ArrayLike,
    b_max: float,
    margin: float = 0.0,
) -> Array:
    """The original's parity rule (``can_move_to``): a left-armed target (``parity < 0``) is
    accepted only within :func:`critical_reach` of the centre (less ``margin`` mm); a
    right-armed one always is."""
    d = jnp.asarray(tip) - jnp.asarray(center)
    r = jnp.sqrt(jnp.sum(d * d, axis=-1))
    return (jnp.asarray(parity) >= 0) | (r <= critical_reach(l1, l2, b_max) - margin)


def inverse(
    center: ArrayLike, tip: ArrayLike, l1: float, l2: float, parity: ArrayLike = 1
) -> tuple[Array, Array]:
    """Joint angles ``(a, b)`` that put the tip at ``tip``.

    ``cos b = (l1^2 + l2^2 - r^2) / (2 l1 l2)`` with ``r = |tip - c|`` (clipped to the annulus),
    ``b = -parity * arccos(.)`` (so ``+1`` gives ``b <= 0``), and since
    ``tip - c = R(a) (l1 - l2 cos b, -l2 sin b)``,
    ``a = atan2(d) - atan2(-l2 sin b, l1 - l2 cos b)``, wrapped to ``(-pi, pi]``.
    """
    d = jnp.asarray(tip) - jnp.asarray(center)
    dtype = d.dtype if jnp.issubdtype(d.dtype, jnp.floating) else jnp.float32
    d = d.astype(dtype)
    r2 = jnp.sum(d * d, axis=-1)
    cb = jnp.clip((l1 * l1 + l2 * l2 - r2) / (2.0 * l1 * l2), -1.0, 1.0)
    b = jnp.where(jnp.asarray(parity) >= 0, -1.0, 1.0).astype(dtype) * jnp.arccos(cb)
    sb = jnp.sin(b)
    a = jnp.arctan2(d[..., 1], d[..., 0]) - jnp.arctan2(-l2 * sb, l1 - l2 * cb)
    return wrap_angle(a), b


class TipJacobian(NamedTuple):
    """The tip Jacobian by columns: ``d tip / d a = (ax, ay)``, ``d tip / d b = (bx, by)``."""

    ax: Array
    ay: Array
    bx: Array
    by: Array

    def transpose_times(self, fx: ArrayLike, fy: ArrayLike) -> tuple[Array, Array]:
        """``J^T F``: the joint rates ``(J_a . F, J_b . F)`` of a tip vector ``F = (fx, fy)``."""
        return fx * self.ax + fy * self.ay, fx * self.bx + fy * self.by


def tip_jacobian_columns(a: ArrayLike, b: ArrayLike, l1: float, l2: float) -> TipJacobian:
    """The columns of ``tip_jacobian`` as separate arrays of the shape of ``a`` and ``b``.

    With ``s = a + b + pi``: ``J_a = (-l1 sin a - l2 sin s, l1 cos a + l2 cos s)``,
    ``J_b = (-l2 sin s, l2 cos s)``.
    """
    a = jnp.asarray(a)
    b = jnp.asarray(b)
    s = a + b + jnp.pi
    sa, ca, ss, cs = jnp.sin(a), jnp.cos(a), jnp.sin(s), jnp.cos(s)
    return TipJacobian(-l1 * sa - l2 * ss, l1 * ca + l2 * cs, -l2 * ss, l2 * cs)


def tip_jacobian(a: ArrayLike, b: ArrayLike, l1: float, l2: float) -> Array:
    """Jacobian of the tip w.r.t. ``(a, b)``, shape ``(..., 2, 2)``; column k is d tip / d q_k
    (``tip_jacobian_columns`` stacked)."""
    j = tip_jacobian_columns(a, b, l1, l2)
    return jnp.stack([jnp.stack([j.ax, j.ay], -1), jnp.stack([j.bx, j.by], -1)], axis=-1)


def folded_tip(centers: ArrayLike, l1: float, l2: float) -> Array:
    """Tip position of folded robots (``a = b = 0``): ``c + (l1 - l2, 0)``."""
    c = jnp.asarray(centers)
    if not jnp.issubdtype(c.dtype, jnp.floating):
        c = c.astype(jnp.float32)
    return c + jnp.asarray([l1 - l2, 0.0], dtype=c.dtype)


def random_targets(
    key: Array, centers: ArrayLike, l1: float, l2: float, shape: tuple[int, ...] = ()
) -> Array:
    """Targets uniform by area over each robot's reach annulus, shape ``(*shape, n, 2)`` float32.

    ``r = sqrt(r0^2 + u (r1^2 - r0^2))`` with ``u ~ U(0, 1)``, angle ``~ U(-pi, pi)``.
    """
    c = jnp.asarray(centers, jnp.float32)
    n = c.shape[0]
    r0, r1 = reach_annulus(l1, l2)
    ku, kt = jax.random.split(key)
    u = jax.random.uniform(ku, (*shape, n), jnp.float32)
    t = jax.random.uniform(kt, (*shape, n), jnp.float32, -jnp.pi, jnp.pi)
    r = jnp.sqrt(r0 * r0 + u * (r1 * r1 - r0 * r0))
    return c + r[..., None] * e(t)
