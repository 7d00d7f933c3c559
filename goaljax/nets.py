"""Actor and critic MLPs (baselines HER's ActorCritic; the paper's 4 weight layers)."""

from __future__ import annotations

import flax.linen as nn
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
