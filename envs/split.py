"""Disjoint train / test goals: an env whose resets draw goals from one half of the goal
space only (the paper's Sec. 5.4.5, Table 5: train on some goals, evaluate on others
without further queries).

The split is along the goal's first coordinate (x: across the table for Fetch, the board's
width for point2d) at the median of the task's own goal distribution, measured once from
``CENTER_SAMPLES`` resets: ``train`` goals lie below it, ``test`` goals at or above it, so
each half holds half the goals and the two never overlap. A reset draws from the task's
distribution conditioned on the half (rejection: fresh resets until the goal falls in it,
two on average); everything else is the wrapped env's.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

SIDES = ("train", "test")
CENTER_SAMPLES = 4096
MAX_DRAWS = 64  # 2^-64 chance that a reset never lands on its half; then the last draw is kept


def goal_median(env, axis: int = 0, n: int = CENTER_SAMPLES, seed: int = 12345) -> float:
    """The median of the task's goal distribution along ``axis`` (from ``n`` resets)."""
    g = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(seed), n)).desired_goal
    return float(np.median(np.asarray(g)[:, axis]))


def in_side(goal, side: str, center: float, axis: int = 0):
    x = goal[..., axis]
    return x < center if side == "train" else x >= center


class GoalSplit:
    """``env`` with its goals restricted to one side of ``center`` along ``axis``."""

    def __init__(self, env, side: str, center: float, axis: int = 0):
        if side not in SIDES:
            raise ValueError(f"side must be one of {SIDES}, got {side!r}")
        self.env, self.side, self.center, self.axis = env, side, float(center), axis

    def __getattr__(self, name):  # everything but reset is the wrapped env's
        return getattr(self.env, name)

    def reset(self, key: jax.Array):
        def draw(carry):
            k, _, i = carry
            k, sub = jax.random.split(k)
            return k, self.env.reset(sub), i + 1

        def wrong(carry):
            _, s, i = carry
            return ~in_side(s.desired_goal, self.side, self.center, self.axis) & (i < MAX_DRAWS)

        k, sub = jax.random.split(key)
        _, s, _ = jax.lax.while_loop(wrong, draw, (k, self.env.reset(sub), jnp.ones((), jnp.int32)))
        return s


def split_pair(env, axis: int = 0):
    """(train env, test env, the center) of ``env``'s goals."""
    c = goal_median(env, axis)
    return GoalSplit(env, "train", c, axis), GoalSplit(env, "test", c, axis), c
