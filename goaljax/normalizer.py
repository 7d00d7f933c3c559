"""Running mean/std normalizer (baselines her/normalizer.py), a pure pytree."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Normalizer:
    sum: jax.Array
    sumsq: jax.Array
    count: jax.Array
    mean: jax.Array
    std: jax.Array


def init(size: int) -> Normalizer:
    z = jnp.zeros(size, jnp.float32)
    return Normalizer(z, z, jnp.zeros((), jnp.float32), z, jnp.ones(size, jnp.float32))


def update(n: Normalizer, x: jax.Array, eps: float) -> Normalizer:
    """Add the rows of x (..., size); recompute mean and std = sqrt(max(eps², var))."""
    x = x.reshape(-1, x.shape[-1])
    s, ss, c = n.sum + x.sum(0), n.sumsq + (x * x).sum(0), n.count + x.shape[0]
    mean = s / c
    std = jnp.sqrt(jnp.maximum(eps**2, ss / c - mean**2))
    return Normalizer(s, ss, c, mean, std)


def normalize(n: Normalizer, x: jax.Array, clip: float) -> jax.Array:
    return jnp.clip((x - n.mean) / n.std, -clip, clip)
