"""Run brax's training agents (PPO, SAC, ...) on goaljax tasks.

``BraxGoalEnv`` exposes a goal env as a ``brax.envs.base.Env`` whose observation is
``[obs, desired_goal]``; the goal env's own State rides along as ``pipeline_state``.
brax's ``AutoResetWrapper`` restores the *first* state of an episode, so goals would
never change; :class:`GoalAutoResetWrapper` instead draws a fresh reset (new goal, new
object position) for finished episodes. Use :func:`wrap_for_brax_training` as the
agents' ``wrap_env_fn``::

    from brax.training.agents.ppo import train as ppo
    with brax_training_compat():  # brax 0.14 calls a function jax 0.10 removed
        ppo.train(BraxGoalEnv(make("fetch_reach")), ..., wrap_env_fn=wrap_for_brax_training)
"""

from __future__ import annotations

import contextlib

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper
from brax.envs.wrappers.training import EpisodeWrapper, VmapWrapper

from goaljax.envs.base import GoalEnv


@contextlib.contextmanager
def brax_training_compat():
    """Run brax 0.14.2's training agents under jax 0.10 (``with brax_training_compat(): ppo.train(...)``).

    brax's agents call ``jax.device_put_replicated``, which jax 0.10 removed. Inside the
    block it exists again, as JAX's migration notes give it (a leading device axis);
    on leaving, jax is as it was. Nothing is changed where the function still exists.
    """
    if hasattr(jax, "device_put_replicated"):
        yield
        return

    def device_put_replicated(x, devices):
        n = len(devices)
        return jax.tree.map(lambda a: jax.device_put(jnp.stack([jnp.asarray(a)] * n), devices[0]), x)

    jax.device_put_replicated = device_put_replicated
    try:
        yield
    finally:
        del jax.device_put_replicated


class BraxGoalEnv(Env):
    def __init__(self, env: GoalEnv):
        self.goal_env = env

    def _wrap(self, s, reward, info=None, metrics=None) -> State:
        return State(
            pipeline_state=s,
            obs=jnp.concatenate([s.obs, s.desired_goal]),
            reward=reward,
            done=s.done,
            metrics={**(metrics or {}), "success": s.success},
            info={**(info or {}), "truncation": s.done},  # keep the wrappers' keys
        )

    def reset(self, rng: jax.Array) -> State:
        return self._wrap(self.goal_env.reset(rng), jnp.zeros(()))

    def step(self, state: State, action: jax.Array) -> State:
        s = self.goal_env.step(state.pipeline_state, action)
        return self._wrap(s, s.reward, state.info, state.metrics)

    @property
    def observation_size(self) -> int:
        return self.goal_env.observation_size + self.goal_env.goal_size

    @property
    def action_size(self) -> int:
        return self.goal_env.action_size

    @property
    def backend(self) -> str:
        return self.goal_env.physics


class GoalAutoResetWrapper(Wrapper):
    """Batched auto-reset that resamples the episode (goal included) when it ends."""

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        state.info["reset_rng"] = rng
        return state

    def step(self, state: State, action: jax.Array) -> State:
        if "steps" in state.info:  # EpisodeWrapper's counter restarts with the episode
            state.info["steps"] = jnp.where(state.done, 0, state.info["steps"])
        state = state.replace(done=jnp.zeros_like(state.done))
        state = self.env.step(state, action)
        keys = jax.vmap(jax.random.split)(state.info["reset_rng"])  # (n, 2, key)
        nxt, sub = keys[:, 0], keys[:, 1]

        def fresh(_):
            new = self.env.reset(sub)
            pick = lambda a, b: jnp.where(
                jnp.reshape(state.done, state.done.shape + (1,) * (a.ndim - state.done.ndim)) > 0, a, b)
            ps = jax.tree.map(pick, new.pipeline_state, state.pipeline_state)
            return ps, pick(new.obs, state.obs)

        # reset only when some episode ended (the reset is a physics call of its own)
        ps, obs = jax.lax.cond(
            jnp.any(state.done > 0), fresh, lambda _: (state.pipeline_state, state.obs), None)
        state.info["reset_rng"] = nxt
        return state.replace(pipeline_state=ps, obs=obs)


def wrap_for_brax_training(env: Env, episode_length: int = 50, action_repeat: int = 1,
                           randomization_fn=None) -> Wrapper:
    """brax's ``envs.training.wrap`` with the goal-aware auto-reset."""
    if randomization_fn is not None:
        raise ValueError("goaljax envs do not support brax domain randomization (randomization_fn)")
    env = VmapWrapper(env)
    env = EpisodeWrapper(env, episode_length, action_repeat)
    return GoalAutoResetWrapper(env)
