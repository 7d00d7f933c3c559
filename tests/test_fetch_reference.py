"""Native backend vs gymnasium-robotics: same state and goal, same 50 actions."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks import gymref
from conftest import FETCH

OBS_TOL = 1e-6  # float32 observations of float64 physics: rounding only


@pytest.mark.timeout(300)
@pytest.mark.parametrize("task", FETCH)
def test_native_matches_reference(task, native_envs):
    env = native_envs(task)
    ref = gymref.make(task)
    assert np.array_equal(env.setup.initial_gripper_xpos, ref.initial_gripper_xpos)
    if env.task.has_object:
        assert env.setup.height_offset == ref.height_offset
    o, _ = ref.reset(seed=11)
    st = jax.jit(env.reset_to)(env.backend.from_state_row(gymref.state_row(ref)), jnp.asarray(ref.goal))
    np.testing.assert_allclose(st.obs, o["observation"], atol=OBS_TOL)
    rng = np.random.default_rng(5)
    step = jax.jit(env.step)
    for i in range(50):
        # actions beyond [-1, 1] check the clipping; float32-exact so both see the same input
        a = rng.uniform(-1.3, 1.3, 4).astype(np.float32)
        o, r, *_ , info = ref.step(a.astype(np.float64))
        st = step(st, jnp.asarray(a))
        np.testing.assert_allclose(st.obs, o["observation"], atol=OBS_TOL, err_msg=f"step {i}")
        np.testing.assert_allclose(st.achieved_goal, o["achieved_goal"], atol=OBS_TOL)
        assert float(st.reward) == r and float(st.success) == info["is_success"]
    # the integration state itself is bit-identical after 50 steps
    assert np.array_equal(env.backend.to_state_row(st.physics), gymref.state_row(ref))
    assert int(st.t) == 50 and float(st.done) == 1.0


@pytest.mark.parametrize("task", FETCH)
def test_reward_matches_reference(task, native_envs):
    env = native_envs(task)
    ref = gymref.make(task)
    rng = np.random.default_rng(0)
    ag = rng.uniform(1.0, 1.5, (500, 3))
    g = ag + rng.normal(0, 0.04, (500, 3))
    ours = np.asarray(env.compute_reward(jnp.asarray(ag, jnp.float32), jnp.asarray(g, jnp.float32)))
    theirs = ref.compute_reward(ag, g, {})
    # float32 rounding may flip a pair lying within 1e-6 of the threshold
    d = np.linalg.norm(ag - g, axis=-1)
    clear = np.abs(d - 0.05) > 1e-6
    assert np.array_equal(ours[clear], theirs[clear]) and set(np.unique(ours)) <= {0.0, -1.0}


def test_reset_distribution(native_envs):
    """Object at least 0.1 from the gripper in xy; goals in the reference's ranges."""
    for task in ("fetch_push", "fetch_pick_place", "fetch_slide"):
        env = native_envs(task)
        s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 256))
        igx = np.asarray(env.setup.initial_gripper_xpos)
        obj = np.asarray(s.obs[:, 3:6])
        dxy = obj[:, :2] - igx[:2]
        assert np.linalg.norm(dxy, axis=-1).min() >= 0.1 - 1e-6
        assert np.abs(dxy).max() <= env.task.obj_range + 1e-6
        g = np.asarray(s.desired_goal)
        c = igx + np.asarray(env.task.target_offset)
        assert np.abs(g[:, :2] - c[:2]).max() <= env.task.target_range + 1e-6
        above = g[:, 2] > env.setup.height_offset + 1e-6
        if env.task.target_in_the_air:
            assert 0.35 < above.mean() < 0.65 and g[:, 2].max() < env.setup.height_offset + 0.45
        else:
            assert not above.any()
