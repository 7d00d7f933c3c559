"""point2d: the paper's 2-D navigation task (Sec. 5.4.6), pure JAX.

Box [-1, 1]^2, start at the centre, ``p += 0.05 * clip(a, -1, 1)`` clipped to the box,
goal uniform in the box, success ``||p - g|| < 0.05``, H = 50. The observation is the
position; the achieved goal is the position too. The physics state is the position.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from goaljax.envs.base import GoalEnv, State


class Point2D(GoalEnv):
    name = "point2d"
    physics = "jax"
    model = "analytic"
    action_size = 2
    observation_size = 2
    goal_size = 2
    episode_length = 50
    distance_threshold = 0.05
    step_size = 0.05

    def reset(self, key: jax.Array) -> State:
        goal = jax.random.uniform(key, (2,), minval=-1.0, maxval=1.0)
        return self.reset_to(jnp.zeros(2), goal)

    def reset_to(self, physics: jax.Array, goal: jax.Array) -> State:
        p = jnp.asarray(physics, jnp.float32)
        goal = jnp.asarray(goal, jnp.float32)
        zero = jnp.zeros((), jnp.float32)
        success = self.is_success(p, goal)
        return State(
            physics=p, init_physics=p, obs=p, achieved_goal=p, desired_goal=goal,
            reward=zero, success=success, done=zero, t=jnp.zeros((), jnp.int32),
            metrics={"success": success}, info={"truncation": zero, "physics_ok": jnp.array(True)},
        )

    def step(self, state: State, action: jax.Array) -> State:
        a = self._check_action(action)
        p = jnp.clip(state.physics + self.step_size * a, -1.0, 1.0)
        g = state.desired_goal
        t = state.t + 1
        done = (t >= self.episode_length).astype(jnp.float32)
        success = self.is_success(p, g)
        return state.replace(
            physics=p, obs=p, achieved_goal=p, reward=self.compute_reward(p, g), success=success,
            done=done, t=t, metrics={**state.metrics, "success": success},
            info={**state.info, "truncation": done},
        )
