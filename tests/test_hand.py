"""hand_reach on the native backend vs HandReach-v3; goal sampling; batching; bad input."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks import gymref

OBS_TOL = 1e-6  # float32 observations of float64 physics (joint velocities reach ~10 rad/s)


@pytest.fixture(scope="module")
def reach(native_envs):
    return native_envs("hand_reach")


@pytest.mark.timeout(300)
def test_hand_reach_matches_reference(reach):
    env = reach
    ref = gymref.make("hand_reach")
    np.testing.assert_array_equal(env.initial_goal, ref.initial_goal)
    np.testing.assert_array_equal(env.palm_xpos, ref.palm_xpos)
    o, _ = ref.reset(seed=3)
    np.testing.assert_array_equal(gymref.state_row(ref), env.reset_row)  # the reset state
    st = jax.jit(env.reset_to)(env.backend.from_state_row(gymref.state_row(ref)), jnp.asarray(ref.goal))
    np.testing.assert_allclose(st.obs, o["observation"], atol=OBS_TOL)
    rng = np.random.default_rng(7)
    step = jax.jit(env.step)
    for i in range(50):
        a = rng.uniform(-1.3, 1.3, 20).astype(np.float32)  # beyond [-1, 1]: clipping checked
        o, r, *_, info = ref.step(a)
        st = step(st, jnp.asarray(a))
        np.testing.assert_allclose(st.obs, o["observation"], atol=OBS_TOL, err_msg=f"step {i}")
        np.testing.assert_allclose(st.achieved_goal, o["achieved_goal"], atol=OBS_TOL)
        assert float(st.reward) == r and float(st.success) == info["is_success"]
    assert np.array_equal(env.backend.to_state_row(st.physics), gymref.state_row(ref))  # bit-identical
    assert env.observation_size == 63 and int(st.t) == 50 and float(st.done) == 1.0


def test_hand_reach_reward_and_goals(reach):
    env = reach
    ref = gymref.make("hand_reach")
    ref.reset(seed=0)
    rng = np.random.default_rng(1)
    ag = np.tile(env.initial_goal, (400, 1)) + rng.normal(0, 0.004, (400, 15))
    g = ag + rng.normal(0, 0.003, (400, 15))
    ours = np.asarray(env.compute_reward(jnp.asarray(ag, jnp.float32), jnp.asarray(g, jnp.float32)))
    theirs = ref.compute_reward(ag, g, {})
    clear = np.abs(np.linalg.norm(ag - g, axis=-1) - 0.01) > 1e-6
    assert np.array_equal(ours[clear], theirs[clear]) and 0 < (ours == 0).mean() < 1
    # goals: same construction as the reference's _sample_goal, compared as distributions
    ours_g = np.asarray(jax.jit(jax.vmap(env._sample_goal))(jax.random.split(jax.random.PRNGKey(0), 2000)))
    theirs_g = np.stack([ref._sample_goal() for _ in range(2000)])
    same_as_init = lambda G: np.all(np.abs(G - env.initial_goal) < 1e-5, axis=1).mean()
    assert abs(same_as_init(ours_g) - same_as_init(theirs_g)) < 0.04 and 0.05 < same_as_init(ours_g) < 0.15
    thumb_o, thumb_t = ours_g[:, 12:15], theirs_g[:, 12:15]
    np.testing.assert_allclose(thumb_o.mean(0), thumb_t.mean(0), atol=1e-3)
    np.testing.assert_allclose(thumb_o.std(0), thumb_t.std(0), atol=1e-3)


def test_hand_reach_vmap_64_deterministic_and_bad_input(reach):
    env = reach
    keys = jax.random.split(jax.random.PRNGKey(2), 64)
    s = jax.jit(jax.vmap(env.reset))(keys)
    a = jax.random.uniform(jax.random.PRNGKey(3), (64, 20), minval=-1, maxval=1)
    step = jax.jit(jax.vmap(env.step))
    s1, s2 = step(s, a), step(s, a)
    np.testing.assert_array_equal(np.asarray(s1.obs), np.asarray(s2.obs))
    assert np.isfinite(np.asarray(s1.obs)).all() and bool(np.asarray(s1.info["physics_ok"]).all())
    with pytest.raises(ValueError, match=r"action must have shape \(20,\)"):
        env.step(jax.tree.map(lambda x: x[0], s), jnp.zeros(4))
    from goaljax.envs import make

    with pytest.raises(ValueError, match="pruned hand model .* not built yet"):
        make("hand_reach", "mjx")
