"""Env API shared by every task: one pure, single-instance env; batch it with vmap.

The shape follows brax's ``brax.envs.base.Env`` (``reset(rng)``, ``step(state,
action)``, a State with ``obs``, ``reward``, ``done``, ``metrics``, ``info``) plus the
goal-conditioned fields a HER/GoAL learner needs (``achieved_goal``, ``desired_goal``,
``success``) and the episode's initial physics state, from which a demonstrator can
replay the same episode.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class State:
    physics: Any  # backend physics state (pytree)
    init_physics: Any  # physics state at the episode's start (for expert replays)
    obs: jax.Array  # (observation_size,) float32, goal NOT included
    achieved_goal: jax.Array  # (goal_size,)
    desired_goal: jax.Array  # (goal_size,)
    reward: jax.Array  # () sparse reward of the last transition (0 at reset)
    success: jax.Array  # () 1.0 if ||achieved - desired|| < threshold
    done: jax.Array  # () 1.0 once the episode reached episode_length steps
    t: jax.Array  # () int32 steps taken in this episode
    metrics: dict = struct.field(default_factory=dict)
    info: dict = struct.field(default_factory=dict)


class GoalEnv:
    """Base class: subclasses set the sizes and implement reset/step/compute_reward."""

    name: str
    physics: str  # "native" | "mjx" | "jax"
    model: str  # "reference" | "pruned" | "analytic"
    action_size: int
    observation_size: int
    goal_size: int
    episode_length: int
    distance_threshold: float

    def reset(self, key: jax.Array) -> State:
        raise NotImplementedError

    def step(self, state: State, action: jax.Array) -> State:
        raise NotImplementedError

    def reset_to(self, physics: Any, goal: jax.Array) -> State:
        """Start an episode from a physics state (another episode's ``State.init_physics``)
        toward ``goal``: how a demonstrator replays a failed episode (GoAL's queries)."""
        raise NotImplementedError

    def goal_distance(self, achieved_goal: jax.Array, goal: jax.Array) -> jax.Array:
        return jnp.linalg.norm(achieved_goal - goal, axis=-1)

    def is_success(self, achieved_goal: jax.Array, goal: jax.Array) -> jax.Array:
        return (self.goal_distance(achieved_goal, goal) < self.distance_threshold).astype(jnp.float32)

    def compute_reward(self, achieved_goal: jax.Array, goal: jax.Array) -> jax.Array:
        """Sparse reward −1[d > threshold] (gymnasium-robotics; note d == threshold → 0)."""
        return -(self.goal_distance(achieved_goal, goal) > self.distance_threshold).astype(jnp.float32)

    def _check_action(self, action: jax.Array) -> jax.Array:
        action = jnp.asarray(action)
        if action.shape != (self.action_size,):
            raise ValueError(
                f"{self.name}: action must have shape ({self.action_size},) for one env "
                f"(vmap env.step to batch), got {action.shape}"
            )
        # robot_env.step clips to the action space [-1, 1] before applying it.
        return jnp.clip(action.astype(jnp.float32), -1.0, 1.0)

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name} physics={self.physics} model={self.model}>"
