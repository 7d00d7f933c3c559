"""Batched stepping, determinism, threads, bad input, point2d, scripted controllers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import FETCH
from goaljax.envs import list_tasks, make
from goaljax.envs.scripted import controller


def rollout(env, key, n, policy=None):
    """vmap over n envs, lax.scan over one episode; returns final states and per-step success."""

    @jax.jit
    def run(key):
        k_reset, k_act = jax.random.split(key)
        s = jax.vmap(env.reset)(jax.random.split(k_reset, n))

        def body(s, k):
            if policy is None:
                a = jax.random.uniform(k, (n, env.action_size), minval=-1.5, maxval=1.5)
            else:
                a = jax.vmap(policy)(s.obs, s.desired_goal)
            s = jax.vmap(env.step)(s, a)
            return s, (s.obs, s.info["physics_ok"])

        return jax.lax.scan(body, s, jax.random.split(k_act, env.episode_length))

    return run(key)


@pytest.mark.timeout(300)
@pytest.mark.parametrize("task", FETCH)
def test_batched_full_episode_finite_and_deterministic(task, native_envs):
    env = native_envs(task)
    s, (obs, ok) = rollout(env, jax.random.PRNGKey(1), 64)
    assert obs.shape == (env.episode_length, 64, env.observation_size)
    assert np.isfinite(obs).all() and bool(ok.all())
    assert (np.asarray(s.done) == 1.0).all() and (np.asarray(s.t) == 50).all()
    s2, (obs2, _) = rollout(env, jax.random.PRNGKey(1), 64)
    assert np.array_equal(obs, obs2)
    assert np.array_equal(s.physics.row, s2.physics.row)


@pytest.mark.timeout(300)
def test_threads_do_not_change_results(native_envs):
    outs = []
    for threads in (1, 2):
        env = native_envs("fetch_pick_place", num_threads=threads)
        s, (obs, _) = rollout(env, jax.random.PRNGKey(3), 16)
        outs.append((np.asarray(obs), np.asarray(s.physics.row)))
    assert np.array_equal(outs[0][0], outs[1][0]) and np.array_equal(outs[0][1], outs[1][1])


@pytest.mark.timeout(300)
def test_nested_vmap_seeds_over_envs(native_envs):
    """vmap over seeds on top of the env vmap: each (seed, env) equals its own 1-D run."""
    env = native_envs("fetch_push")
    keys = jax.random.split(jax.random.PRNGKey(7), 6).reshape(2, 3, 2)
    acts = jax.random.uniform(jax.random.PRNGKey(8), (5, 2, 3, 4), minval=-1, maxval=1)

    def run(keys, acts):
        s = jax.vmap(jax.vmap(env.reset))(keys)
        s, obs = jax.lax.scan(lambda s, a: (jax.vmap(jax.vmap(env.step))(s, a),) * 2, s, acts)
        return obs.obs

    nested = jax.jit(run)(keys, acts)
    flat = jax.jit(lambda k, a: jax.lax.scan(
        lambda s, a: (jax.vmap(env.step)(s, a),) * 2, jax.vmap(env.reset)(k), a)[1].obs)(
        keys.reshape(6, 2), acts.reshape(5, 6, 4))
    assert np.array_equal(np.asarray(nested).reshape(5, 6, -1), np.asarray(flat))


def test_scripted_success_native(native_envs):
    """Measured (seed 2, 128 episodes): reach, push, pick & place 1.00; slide 0.34."""
    rates = {}
    for task, floor in [("fetch_reach", 0.95), ("fetch_push", 0.9), ("fetch_pick_place", 0.9), ("fetch_slide", 0.25)]:
        env = native_envs(task)
        s, _ = rollout(env, jax.random.PRNGKey(2), 128, controller(task))
        rates[task] = float(np.mean(s.success))
        assert rates[task] >= floor, rates
    print("scripted success (128 episodes):", rates)


def test_bad_input():
    with pytest.raises(ValueError, match="valid tasks: .*fetch_push"):
        make("fetch_pusj")
    with pytest.raises(ValueError, match="valid: auto, mjx, native"):
        make("fetch_push", physics="bullet")
    with pytest.raises(ValueError, match="valid: reference, pruned"):
        make("fetch_push", physics="native", model="tiny")
    with pytest.raises(ValueError, match="MJX cannot load the reference model"):
        make("fetch_push", physics="mjx", model="reference")
    assert "point2d" in list_tasks() and set(FETCH) <= set(list_tasks())


def test_wrong_action_shape_raises_at_trace_time(native_envs):
    env = native_envs("fetch_reach")
    s = env.reset(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match=r"action must have shape \(4,\)"):
        jax.jit(env.step)(s, jnp.zeros(3))
    with pytest.raises(ValueError, match=r"action must have shape \(4,\)"):
        env.step(s, jnp.zeros((2, 4)))  # a batch needs vmap


def test_actions_are_clipped(native_envs):
    env = native_envs("fetch_reach")
    s = env.reset(jax.random.PRNGKey(0))
    a = jnp.array([3.0, -7.0, 1.5, 9.0])
    assert np.array_equal(env.step(s, a).obs, env.step(s, jnp.clip(a, -1, 1)).obs)


def test_point2d_dynamics():
    env = make("point2d")
    s = env.reset(jax.random.PRNGKey(0))
    assert np.array_equal(s.obs, [0.0, 0.0]) and np.abs(s.desired_goal).max() <= 1.0
    s = env.step(s, jnp.array([2.0, -0.5]))  # clipped to [1, -0.5]
    np.testing.assert_allclose(s.obs, [0.05, -0.025], atol=1e-7)
    for _ in range(30):
        s = env.step(s, jnp.array([1.0, 0.0]))
    assert float(s.obs[0]) == 1.0  # clipped to the box
    s = env.reset_to(jnp.array([0.5, 0.5]), jnp.array([0.5, 0.54]))
    assert float(s.success) == 1.0 and float(s.reward) == 0.0
    s = env.step(s, jnp.array([0.0, -1.0]))  # 0.09 away
    assert float(s.success) == 0.0 and float(s.reward) == -1.0
    # a greedy policy solves every goal within H = 50 (max distance sqrt(2) / 0.05 ≈ 28 steps)
    pol = lambda o, g: jnp.clip((g - o) / 0.05, -1, 1)
    fin, _ = rollout(env, jax.random.PRNGKey(4), 256, pol)
    assert float(np.mean(fin.success)) == 1.0


def test_assets_from_a_copy(tmp_path, monkeypatch):
    """$GOALJAX_ASSETS: the models load from a copy of the package's assets (a machine
    without gymnasium-robotics), the same models; a wrong folder says what it needs."""
    import os
    import shutil

    from goaljax.envs import assets

    orig = assets.asset_dir()
    ref = assets.load_spec("hand/manipulate_egg.xml").compile()
    for sub in ("fetch", "hand", "stls", "textures"):  # what experiments/device_prep.sh copies
        shutil.copytree(os.path.join(orig, sub), tmp_path / "assets" / sub)
    try:
        monkeypatch.setenv(assets.ASSET_ENV, str(tmp_path / "assets"))
        assets.asset_dir.cache_clear()
        assert assets.asset_dir() == str(tmp_path / "assets")
        m = assets.load_spec("hand/manipulate_egg.xml").compile()
        assert (m.nq, m.nbody, m.ngeom, m.nmesh) == (ref.nq, ref.nbody, ref.ngeom, ref.nmesh)
        np.testing.assert_array_equal(m.mesh_vert, ref.mesh_vert)
        monkeypatch.setenv(assets.ASSET_ENV, str(tmp_path))
        assets.asset_dir.cache_clear()
        with pytest.raises(FileNotFoundError, match=r"GOALJAX_ASSETS=.*needs its fetch/ and hand/ folders"):
            assets.asset_dir()
    finally:
        monkeypatch.delenv(assets.ASSET_ENV)
        assets.asset_dir.cache_clear()
    assert assets.asset_dir() == orig


@pytest.mark.timeout(300)
@pytest.mark.parametrize("task", ["point2d", "fetch_reach", "fetch_push"])
def test_goal_split_halves_never_overlap(task, native_envs):
    """Sampled check: every train-half goal lies below the median of the task's goals along
    x, every test-half goal at or above it, each half spans its side."""
    import jax
    import numpy as np

    from goaljax.envs import make
    from goaljax.envs.split import split_pair

    env = make(task, "auto") if task == "point2d" else native_envs(task)
    train_env, test_env, c = split_pair(env)
    keys = jax.random.split(jax.random.PRNGKey(3), 512)
    xs = {side: np.asarray(jax.jit(jax.vmap(e.reset))(keys).desired_goal)[:, 0]
          for side, e in (("train", train_env), ("test", test_env))}
    assert xs["train"].max() < c <= xs["test"].min()
    full = np.asarray(jax.jit(jax.vmap(env.reset))(keys).desired_goal)[:, 0]
    assert 0.35 < (full < c).mean() < 0.65  # the median: about half the task's goals on each side
    for side, lo, hi in (("train", full.min(), c), ("test", c, full.max())):
        span = (xs[side].max() - xs[side].min()) / (hi - lo)
        assert span > 0.9, (side, span)  # the half's whole range, not a corner of it
    assert train_env.episode_length == env.episode_length and train_env.name == env.name
