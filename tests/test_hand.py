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
    ours_g = np.asarray(jax.jit(jax.vmap(env.sample_goal))(jax.random.split(jax.random.PRNGKey(0), 2000)))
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

    with pytest.raises(ValueError, match="MJX cannot load the reference model"):
        make("hand_block", "mjx", model="reference")


MANIP = ["hand_block", "hand_egg", "hand_pen"]


@pytest.mark.timeout(300)
@pytest.mark.parametrize("task", MANIP)
def test_hand_manipulate_matches_reference(task, native_envs):
    env = native_envs(task)
    ref = gymref.make(task)
    o, _ = ref.reset(seed=4)
    st = jax.jit(env.reset_to)(env.backend.from_state_row(gymref.state_row(ref)), jnp.asarray(ref.goal))
    np.testing.assert_allclose(st.obs, o["observation"], atol=OBS_TOL)
    rng = np.random.default_rng(9)
    step = jax.jit(env.step)
    for i in range(50):
        a = rng.uniform(-1.3, 1.3, 20).astype(np.float32)
        o, r, *_, info = ref.step(a)
        st = step(st, jnp.asarray(a))
        np.testing.assert_allclose(st.obs, o["observation"], atol=OBS_TOL, err_msg=f"step {i}")
        np.testing.assert_allclose(st.achieved_goal, o["achieved_goal"], atol=OBS_TOL)
        assert float(st.reward) == r and float(st.success) == info["is_success"]
    assert np.array_equal(env.backend.to_state_row(st.physics), gymref.state_row(ref))  # bit-identical
    assert env.observation_size == 61 and env.episode_length == 100


def _goal_pairs(rng, n, near):
    """Random (achieved, desired) pairs: near ones straddle the thresholds, some with q → −q."""
    def quat(k):
        q = rng.normal(size=(k, 4))
        return q / np.linalg.norm(q, axis=1, keepdims=True)
    pos = rng.uniform(0.9, 1.1, (n, 3))
    qa = quat(n)
    if near:
        qb = qa + rng.normal(0, 0.03, (n, 4))
        qb /= np.linalg.norm(qb, axis=1, keepdims=True)
        qb[::3] *= -1  # the same rotation, the other sign
        pb = pos + rng.normal(0, 0.01, (n, 3))
    else:
        qb, pb = quat(n), rng.uniform(0.9, 1.1, (n, 3))
    return np.concatenate([pos, qa], 1), np.concatenate([pb, qb], 1)


@pytest.mark.parametrize("task", MANIP)
def test_manipulate_reward_per_sample_and_symmetric_option(task, native_envs):
    env = native_envs(task)
    ref = gymref.make(task)
    rng = np.random.default_rng(2)
    for near in (True, False):
        ag, g = _goal_pairs(rng, 300, near)
        ours = np.asarray(env.compute_reward(jnp.asarray(ag, jnp.float32), jnp.asarray(g, jnp.float32)))
        # per sample: the reference's batched Pen path overwrites a row instead of the z angle
        theirs = np.array([ref.compute_reward(ag[i], g[i], {}) for i in range(len(ag))])
        d_pos, d_rot = (np.array(x) for x in zip(*[ref._goal_distance(ag[i], g[i]) for i in range(len(ag))]))
        clear = (np.abs(d_pos - env.distance_threshold) > 1e-5) & (np.abs(d_rot - 0.1) > 1e-3)
        assert np.array_equal(ours[clear], theirs[clear])
        ours_pos, ours_rot = (np.asarray(x) for x in env.goal_distances(jnp.asarray(ag, jnp.float32),
                                                                       jnp.asarray(g, jnp.float32)))
        np.testing.assert_allclose(ours_pos, d_pos, atol=1e-5)
        np.testing.assert_allclose(ours_rot, d_rot, atol=2e-3)
    # q and −q: different rotations by default (as the reference), the same with the option
    from goaljax.envs import make

    a = jnp.asarray([1.0, 0.9, 0.2, 0.5, 0.5, 0.5, 0.5])
    b = a.at[3:].multiply(-1.0)
    assert float(env.is_success(a, b)) == 0.0 and float(env.goal_distances(a, b)[1]) == pytest.approx(2 * np.pi, abs=1e-3)
    sym = make(task, "native", rotation_symmetric=True)
    assert float(sym.compute_reward(a, b)) == 0.0 and float(env.compute_reward(a, b)) == -1.0
    assert float(sym.is_success(a, b)) == 1.0 and float(sym.goal_distances(a, b)[1]) < 1e-3
    assert float(sym.is_success(a, a)) == 1.0


@pytest.mark.timeout(300)
def test_manipulate_reset_batch_stays_finite(native_envs):
    """64 envs: resets on the palm, random actions for a full episode, nothing explodes."""
    # measured after the episode (seed 2): block within 6.5 cm of the palm's xy, z 0.141-0.187
    # (none falls); pen within 9.8 cm, z down to -0.192 (the floor: most fall)
    after = {"hand_block": (0.15, 0.04), "hand_pen": (0.2, -0.21)}
    for task, (lo, hi) in {"hand_block": (0.155, 0.19), "hand_pen": (0.135, 0.16)}.items():
        env = native_envs(task)
        s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(1), 64))
        z = np.asarray(s.achieved_goal[:, 2])
        assert lo < z.min() and z.max() < hi, (task, z.min(), z.max())  # the reference's settled heights (docs/envs.md)
        g = np.asarray(s.desired_goal)
        np.testing.assert_allclose(np.linalg.norm(g[:, 3:], axis=1), 1.0, atol=1e-5)
        step = jax.jit(jax.vmap(env.step))

        def run(s, k):
            return step(s, jax.random.uniform(k, (64, 20), minval=-1, maxval=1)), None

        s, _ = jax.lax.scan(run, s, jax.random.split(jax.random.PRNGKey(2), env.episode_length))
        obs = np.asarray(s.obs)
        assert np.isfinite(obs).all() and bool(np.asarray(s.info["physics_ok"]).all())
        ag = np.asarray(s.achieved_goal[:, :3])
        xy, z_min = after[task]
        assert np.abs(ag[:, :2] - np.array([1.0, 0.87])).max() < xy and z_min < ag[:, 2].min() and ag[:, 2].max() < 0.3


@pytest.mark.timeout(900)
@pytest.mark.parametrize("task", ["hand_block", "hand_egg"])
def test_pruned_mjx_tracks_native_full_episode(task):
    """Same pruned model, same start states and actions: MJX (float32) vs native (float64).
    Measured object-position gap over the first 5 steps: block 0.5-0.9 mm, egg (its mesh
    stand-in) 1.9 mm (contact-rich, so it grows later); both stay finite and inside the
    workspace for a full episode."""
    from goaljax.envs import make

    n = 4
    nat, mj = make(task, "native", model="pruned"), make(task, "mjx", model="pruned")
    s = jax.jit(jax.vmap(nat.reset))(jax.random.split(jax.random.PRNGKey(0), n))
    sm = jax.jit(jax.vmap(mj.reset_to))(mj.backend.from_state_row(np.asarray(nat.backend.to_state_row(s.physics))),
                                        s.desired_goal)
    np.testing.assert_allclose(np.asarray(sm.obs), np.asarray(s.obs), atol=1e-5)
    acts = jax.random.uniform(jax.random.PRNGKey(1), (nat.episode_length, n, 20), minval=-1, maxval=1)

    def roll(env, s):
        def body(s, a):
            s = jax.vmap(env.step)(s, a)
            return s, s.achieved_goal

        return jax.jit(lambda s: jax.lax.scan(body, s, acts))(s)

    (_, ag_n), (_, ag_m) = roll(nat, s), roll(mj, sm)
    ag_n, ag_m = np.asarray(ag_n), np.asarray(ag_m)
    assert np.isfinite(ag_m).all() and np.isfinite(ag_n).all()
    gap = np.abs(ag_n[:5, :, :3] - ag_m[:5, :, :3]).max()
    print(task, "object position gap over 5 steps (m):", gap)
    assert gap < 3e-3, gap
    for ag in (ag_n, ag_m):  # on the palm the whole episode (measured: xy within 4.5 cm, z 0.133-0.195)
        assert np.abs(ag[..., :2] - np.array([1.0, 0.87])).max() < 0.1
        assert 0.04 < ag[..., 2].min() and ag[..., 2].max() < 0.3


@pytest.mark.timeout(600)
def test_pruned_hand_holds_and_drops(native_envs):
    """The pruned model keeps the task physical: with the actuators at their centres the
    block rests on the palm for a whole episode; random actions turn it (and, as in the
    reference, do not drop it within 100 steps); they drop the pen (all 16 in both the
    reference and the pruned model, measured)."""
    from goaljax.envs import make

    env = make("hand_block", "native", model="pruned")
    n = 32
    s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(3), n))
    step = jax.jit(jax.vmap(env.step))

    def run(s, act):
        def body(s, a):
            return step(s, a), None

        return jax.jit(lambda s: jax.lax.scan(body, s, act)[0])(s)

    still = run(s, jnp.zeros((env.episode_length, n, 20)))
    z = np.asarray(still.achieved_goal[:, 2])
    assert (z > 0.04).all(), z
    rand = jax.random.uniform(jax.random.PRNGKey(4), (env.episode_length, n, 20), minval=-1, maxval=1)
    wild = run(s, rand)
    assert np.isfinite(np.asarray(wild.obs)).all()
    moved = np.abs(np.asarray(wild.achieved_goal[:, 3:]) - np.asarray(s.achieved_goal[:, 3:])).max(1)
    assert (moved > 0.1).mean() > 0.5  # the fingers turn the block
    pen = make("hand_pen", "native", model="pruned")
    sp = jax.jit(jax.vmap(pen.reset))(jax.random.split(jax.random.PRNGKey(3), n))
    step = jax.jit(jax.vmap(pen.step))
    dropped = run(sp, rand)
    assert (np.asarray(dropped.achieved_goal[:, 2]) < 0.04).mean() > 0.5


def test_pruned_egg_mesh_stand_in():
    """MJX has no ellipsoid collisions with boxes/capsules: the pruned egg collides as a
    convex UV ellipsoid of the same volume, with the reference body's mass and inertia."""
    import mujoco
    from mujoco import mjx

    from goaljax.envs.hand import MANIPULATE, load_spec
    from goaljax.envs.hand_pruned import _hull_volume, egg_hull, prune

    ref = load_spec(MANIPULATE["hand_egg"][0]).compile()
    spec = load_spec(MANIPULATE["hand_egg"][0])
    prune(spec)
    m = spec.compile()
    for f in ("body_mass", "body_inertia", "body_ipos"):
        np.testing.assert_allclose(getattr(m, f)[m.body("object").id], getattr(ref, f)[ref.body("object").id])
    assert m.geom("object").type[0] == mujoco.mjtGeom.mjGEOM_MESH
    radii = ref.geom("object").size
    v = egg_hull(radii)
    assert v.shape == (52, 3)
    np.testing.assert_allclose(_hull_volume(v), 4 / 3 * np.pi * np.prod(radii), rtol=1e-6)
    k = np.linalg.norm(v / radii, axis=1)  # all vertices on one scaled copy of the ellipsoid
    np.testing.assert_allclose(k, k[0], rtol=1e-9)
    assert 1.0 < k[0] < 1.06
    mjx.put_model(m)  # loads (the reference egg does not)
