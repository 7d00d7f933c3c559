"""Episode replay buffer as pure functions over a fixed-capacity pytree, and HER sampling.

Whole episodes are stored (obs and achieved goals at t = 0..H, the desired goal, the
H actions), each leaf with its own dtype. Transitions are drawn at sample time with
HER's "future" strategy (Andrychowicz et al. 2017; baselines her_sampler.py): with
probability ``future_p`` the goal is replaced by the achieved goal at a uniformly
drawn later step t' ∈ {t+1, ..., H} of the same episode, and the reward is recomputed
with the env's ``compute_reward``.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Episodes:
    obs: jax.Array  # (..., H+1, obs_size)
    ag: jax.Array  # (..., H+1, goal_size)
    g: jax.Array  # (..., goal_size)
    u: jax.Array  # (..., H, action_size)


@struct.dataclass
class Buffer:
    data: Episodes  # leading axis: capacity
    size: jax.Array  # () int32, episodes stored
    ptr: jax.Array  # () int32, next slot


class Transition(NamedTuple):
    o: jax.Array
    o2: jax.Array
    ag: jax.Array  # achieved goal after the action (ag at t+1)
    g: jax.Array
    u: jax.Array
    r: jax.Array


def init(capacity: int, horizon: int, obs_size: int, goal_size: int, action_size: int) -> Buffer:
    z = lambda *s: jnp.zeros((capacity, *s), jnp.float32)
    data = Episodes(z(horizon + 1, obs_size), z(horizon + 1, goal_size), z(goal_size), z(horizon, action_size))
    return Buffer(data, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))


def slots(buf: Buffer, n: int) -> jax.Array:
    """The buffer slots the next ``add`` of ``n`` episodes writes (oldest overwritten
    first): anything kept per slot beside the buffer (GoAL's PGS priorities) is written
    at these indices."""
    cap = buf.data.g.shape[0]
    if n > cap:
        raise ValueError(f"adding {n} episodes to a buffer of capacity {cap}")
    return (buf.ptr + jnp.arange(n)) % cap


def add(buf: Buffer, eps: Episodes) -> Buffer:
    cap = buf.data.g.shape[0]
    n = eps.g.shape[0]
    for a, b in zip(jax.tree.leaves(buf.data), jax.tree.leaves(eps)):
        if a.shape[1:] != b.shape[1:] or a.dtype != b.dtype:
            raise ValueError(f"episode leaf {b.shape}/{b.dtype} does not fit buffer leaf {a.shape}/{a.dtype}")
    idx = slots(buf, n)
    data = jax.tree.map(lambda a, b: a.at[idx].set(b), buf.data, eps)
    return Buffer(data, jnp.minimum(buf.size + n, cap), (buf.ptr + n) % cap)


def sample_transition(buf: Buffer, key: jax.Array, future_p: float,
                      compute_reward: Callable, prio=None) -> Transition:
    """One transition (single example; vmap over keys for a batch).

    ``prio`` (capacity, H+1): GoAL's prioritized goal sampling (Eq. 7): the future step
    t' ∈ {t+1, ..., H} is drawn with probability prio[ep, t'] / Σ_{j>t} prio[ep, j]
    instead of uniformly."""
    horizon = buf.data.u.shape[1]
    k_ep, k_t, k_her, k_fut = jax.random.split(key, 4)
    ep = jax.random.randint(k_ep, (), 0, jnp.maximum(buf.size, 1))
    t = jax.random.randint(k_t, (), 0, horizon)
    d = jax.tree.map(lambda x: x[ep], buf.data)
    # t' = t + 1 + floor(U · (H − t)) ∈ {t+1, ..., H}
    if prio is None:
        future_t = t + 1 + jnp.floor(jax.random.uniform(k_fut) * (horizon - t)).astype(jnp.int32)
    else:
        j = jnp.arange(horizon + 1)
        future_t = jax.random.categorical(k_fut, jnp.where(j > t, jnp.log(prio[ep]), -jnp.inf))
    relabel = jax.random.uniform(k_her) < future_p
    g = jnp.where(relabel, d.ag[future_t], d.g)
    ag2 = d.ag[t + 1]
    return Transition(d.obs[t], d.obs[t + 1], ag2, g, d.u[t], compute_reward(ag2, g))


def sample(buf: Buffer, key: jax.Array, batch_size: int, future_p: float, compute_reward,
           prio=None) -> Transition:
    keys = jax.random.split(key, batch_size)
    return jax.vmap(lambda k: sample_transition(buf, k, future_p, compute_reward, prio))(keys)


def pgs_probabilities(prio_row, t: int):
    """Eq. 7 for one episode: P(t' = j | t) over j = 0..H (zero for j ≤ t)."""
    j = jnp.arange(prio_row.shape[0])
    w = jnp.where(j > t, prio_row, 0.0)
    return w / w.sum()
