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
