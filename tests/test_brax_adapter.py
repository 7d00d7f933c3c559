import jax
import jax.numpy as jnp
import numpy as np
import pytest

from goaljax.envs import make
from goaljax.envs.brax_adapter import BraxGoalEnv, brax_training_compat, wrap_for_brax_training


def test_goal_aware_autoreset_resamples_goals():
    env = wrap_for_brax_training(BraxGoalEnv(make("point2d")), episode_length=50)
    s = env.reset(jax.random.split(jax.random.PRNGKey(0), 8))
    g0 = np.asarray(s.pipeline_state.desired_goal)
    assert s.obs.shape == (8, 4) and np.array_equal(s.obs[:, 2:], g0)
    step = jax.jit(env.step)
    for t in range(50):
        s = step(s, jnp.ones((8, 2)))
    assert (np.asarray(s.done) == 1).all()  # the 50th step ends the episode ...
    g1 = np.asarray(s.pipeline_state.desired_goal)
    assert not np.isclose(g0, g1).any()  # ... and the next one has new goals
    np.testing.assert_array_equal(s.pipeline_state.obs, 0.0)  # back at the start
    assert (np.asarray(s.pipeline_state.t) == 0).all()
    s = step(s, jnp.ones((8, 2)))
    assert (np.asarray(s.done) == 0).all() and np.array_equal(s.pipeline_state.desired_goal, g1)
    np.testing.assert_allclose(s.obs[:, :2], 0.05)


@pytest.mark.timeout(600)
def test_brax_ppo_runs_on_our_task():
    from brax.training.agents.ppo import train as ppo

    seen = []
    had = hasattr(jax, "device_put_replicated")
    env = BraxGoalEnv(make("fetch_reach", "native"))
    assert hasattr(jax, "device_put_replicated") == had  # building the adapter patches nothing
    with brax_training_compat():
        _, params, metrics = ppo.train(
            env, num_timesteps=2_000, episode_length=50,
            num_envs=8, num_eval_envs=8, batch_size=8, num_minibatches=2, unroll_length=5,
            num_updates_per_batch=1, num_evals=2, wrap_env_fn=wrap_for_brax_training,
            progress_fn=lambda step, m: seen.append((step, m)), seed=0,
        )
    assert hasattr(jax, "device_put_replicated") == had  # and jax is as it was afterwards
    assert seen and seen[-1][0] >= 2_000
    assert np.isfinite(float(seen[-1][1]["eval/episode_reward"]))
