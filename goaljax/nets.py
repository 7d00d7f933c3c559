"""Actor and critic MLPs (baselines HER's ActorCritic; the paper's 4 weight layers)."""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp


class MLP(nn.Module):
    hidden: int
    layers: int
    out: int

    @nn.compact
    def __call__(self, x):
        for _ in range(self.layers):
            x = nn.relu(nn.Dense(self.hidden)(x))
        return nn.Dense(self.out)(x)


class Actor(nn.Module):
    """pi(o, g) = max_u · tanh(MLP([o, g])); inputs already normalized."""

    hidden: int
    layers: int
    action_size: int
    max_u: float = 1.0

    @nn.compact
    def __call__(self, o, g):
        return self.max_u * jnp.tanh(MLP(self.hidden, self.layers, self.action_size)(jnp.concatenate([o, g], -1)))


class Critic(nn.Module):
    """Q(o, g, u) = MLP([o, g, u / max_u]), linear output."""

    hidden: int
    layers: int
    max_u: float = 1.0

    @nn.compact
    def __call__(self, o, g, u):
        x = jnp.concatenate([o, g, u / self.max_u], -1)
        return MLP(self.hidden, self.layers, 1)(x)[..., 0]


def gram_schmidt_orthogonal(scale: float = 1.0):
    """An orthogonal kernel initializer (Saxe et al.'s, as ``nn.initializers.orthogonal``)
    that uses no LAPACK call: classical Gram-Schmidt, applied twice per column, on a
    Gaussian matrix, in plain XLA ops.

    Why not flax's: its QR is jaxlib's LAPACK kernel, which under the seed vmap runs as a
    batched custom call that splits its batch over XLA's CPU thread pool and blocks on it
    from a thread of that same pool; with two such calls in flight on a 2-thread pool
    both wait forever (seen as a goalGAIL run with 3 seeds that never started its first
    chunk: both pool threads in ``ParallelBatchMap`` under ``lapack_sgeqrf_ffi``).

    For a (rows, cols) kernel the result has orthonormal columns when rows ≥ cols, else
    orthonormal rows, times ``scale``; Gram-Schmidt on Gaussian columns is QR with a
    positive diagonal of R, so Q is Haar-distributed, as flax's sign-corrected QR is."""

    def init(key, shape, dtype=jnp.float32):
        if len(shape) != 2:
            raise ValueError(f"gram_schmidt_orthogonal: a 2-D kernel is needed, got shape {shape}")
        rows, cols = shape
        n, k = max(rows, cols), min(rows, cols)
        a = jax.random.normal(key, (n, k), jnp.float32)

        def column(q, j):
            v = a[:, j]
            for _ in range(2):  # once more against float32 loss of orthogonality
                v = v - q @ (q.T @ v)  # columns ≥ j of q are still zero
            return q.at[:, j].set(v / jnp.linalg.norm(v)), None

        q, _ = jax.lax.scan(column, jnp.zeros((n, k), jnp.float32), jnp.arange(k))
        q = q if rows >= cols else q.T
        return (scale * q).astype(dtype)

    return init
