"""Rotation helpers matching gymnasium_robotics.utils.rotations on one example."""

from __future__ import annotations

import jax.numpy as jnp

_EPS4 = 4 * float(jnp.finfo(jnp.float64).eps)  # rotations.py uses 4 * eps of float64


def mat2euler(mat9):
    """rotations.mat2euler for one row-major 3×3 matrix given as 9 numbers."""
    m = jnp.reshape(mat9, (3, 3))
    cy = jnp.sqrt(m[2, 2] ** 2 + m[1, 2] ** 2)
    cond = cy > _EPS4
    z = jnp.where(cond, -jnp.arctan2(m[0, 1], m[0, 0]), -jnp.arctan2(-m[1, 0], m[1, 1]))
    y = -jnp.arctan2(-m[0, 2], cy)
    x = jnp.where(cond, -jnp.arctan2(m[1, 2], m[2, 2]), 0.0)
    # rotations.py returns [..., 2] = z, [..., 1] = y, [..., 0] = x
    return jnp.stack([x, y, z])


def quat2mat(q):
    """rotations.quat2mat for one wxyz quaternion → 9 numbers (row-major)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    nq = jnp.sum(q * q)
    s = 2.0 / nq
    X, Y, Z = x * s, y * s, z * s
    wX, wY, wZ = w * X, w * Y, w * Z
    xX, xY, xZ = x * X, x * Y, x * Z
    yY, yZ, zZ = y * Y, y * Z, z * Z
    m = jnp.stack([1.0 - (yY + zZ), xY - wZ, xZ + wY,
                   xY + wZ, 1.0 - (xX + zZ), yZ - wX,
                   xZ - wY, yZ + wX, 1.0 - (xX + yY)])
    return jnp.where(nq > float(jnp.finfo(jnp.float64).eps), m, jnp.eye(3).reshape(9))  # _FLOAT_EPS


def quat2euler(q):
    return mat2euler(quat2mat(q))


def euler2quat(e):
    """rotations.euler2quat for one (x, y, z) Euler triple (the reference's 'rxyz')."""
    ai, aj, ak = e[2] / 2, -e[1] / 2, e[0] / 2
    si, sj, sk = jnp.sin(ai), jnp.sin(aj), jnp.sin(ak)
    ci, cj, ck = jnp.cos(ai), jnp.cos(aj), jnp.cos(ak)
    cc, cs, sc, ss = ci * ck, ci * sk, si * ck, si * sk
    return jnp.stack([cj * cc + sj * ss, cj * cs - sj * sc, -(cj * ss + sj * cc), cj * sc - sj * cs])


def quat_mul(a, b):
    w0, x0, y0, z0 = a[0], a[1], a[2], a[3]
    w1, x1, y1, z1 = b[0], b[1], b[2], b[3]
    return jnp.stack([w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1,
                      w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1,
                      w0 * y1 + y0 * w1 + z0 * x1 - x0 * z1,
                      w0 * z1 + z0 * w1 + x0 * y1 - y0 * x1])


def quat_conjugate(q):
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], q.dtype)


def quat_from_angle_and_axis(angle, axis):
    """manipulate.py:10-15."""
    axis = axis / jnp.linalg.norm(axis)
    q = jnp.concatenate([jnp.cos(angle / 2.0)[None], jnp.sin(angle / 2.0) * axis])
    return q / jnp.linalg.norm(q)
