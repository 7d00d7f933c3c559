"""Trainer pieces against NumPy references and hand-computed values."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from goaljax import ddpg, normalizer as nz, replay
from goaljax.envs import make


def tiny_buffer(n_eps=3, H=5):
    """Episodes whose obs encode (episode, t) so a sample can be traced back."""
    buf = replay.init(8, H, 2, 2, 2)
    e = np.arange(n_eps)[:, None, None]
    t = np.arange(H + 1)[None, :, None]
    obs = np.concatenate([np.broadcast_to(e, (n_eps, H + 1, 1)), np.broadcast_to(t, (n_eps, H + 1, 1))], -1)
    ag = np.random.default_rng(0).uniform(-1, 1, (n_eps, H + 1, 2))
    g = np.random.default_rng(1).uniform(-1, 1, (n_eps, 2))
    u = np.random.default_rng(2).uniform(-1, 1, (n_eps, H, 2))
    obs, ag, g, u = (np.asarray(x, np.float32) for x in (obs, ag, g, u))
    return replay.add(buf, replay.Episodes(*map(jnp.asarray, (obs, ag, g, u)))), (obs, ag, g, u)


def np_reward(ag, g, thr=0.05):
    return -(np.linalg.norm(ag - g, axis=-1) > thr).astype(np.float32)


def test_buffer_add_wraps_and_keeps_dtypes():
    buf, (obs, *_ ) = tiny_buffer(3)
    assert int(buf.size) == 3 and int(buf.ptr) == 3
    buf2, _ = tiny_buffer(3)
    more = jax.tree.map(lambda x: x[:3], buf2.data)
    buf = replay.add(replay.add(buf, more), more)  # 9 episodes into capacity 8
    assert int(buf.size) == 8 and int(buf.ptr) == 1
    np.testing.assert_array_equal(buf.data.obs[0], obs[2])  # slot 0 overwritten by the 9th
    assert all(x.dtype == jnp.float32 for x in jax.tree.leaves(buf.data))
    with pytest.raises(ValueError, match="does not fit"):
        replay.add(buf, jax.tree.map(lambda x: x[..., :1], more))


def test_her_future_relabeling_matches_numpy_reference():
    env = make("point2d")
    buf, (obs, ag, g, u) = tiny_buffer(3, H=5)
    n = 20_000
    tr = jax.jit(lambda k: replay.sample(buf, k, n, 0.8, env.compute_reward))(jax.random.PRNGKey(0))
    o, o2, ag2, gs, us, r = (np.asarray(x) for x in tr)
    ep, t = o[:, 0].astype(int), o[:, 1].astype(int)
    np.testing.assert_array_equal(o2, obs[ep, t + 1])
    np.testing.assert_array_equal(us, u[ep, t])
    np.testing.assert_array_equal(ag2, ag[ep, t + 1])
    # the goal is the episode's own or the achieved goal at some t' in {t+1, ..., H}
    own = np.all(gs == g[ep], -1)
    match = np.all(gs[:, None] == ag[ep], -1)  # (n, H+1)
    tprime = np.where(own, -1, match.argmax(-1))
    assert np.all(own | match.any(-1))
    assert np.all(tprime[~own] >= t[~own] + 1) and np.all(tprime[~own] <= 5)
    assert abs((~own).mean() - 0.8) < 0.01  # future_p = 1 - 1/(1+4)
    # t' uniform over {t+1..H}: for t = 0, each of the 5 steps ~ 1/5
    sel = (~own) & (t == 0)
    counts = np.bincount(tprime[sel], minlength=6)[1:]
    assert np.abs(counts / sel.sum() - 0.2).max() < 0.03
    np.testing.assert_array_equal(r, np_reward(ag2, gs))
    assert (ep.min(), ep.max(), t.min(), t.max()) == (0, 2, 0, 4)


def test_no_relabeling_for_plain_ddpg():
    env = make("point2d")
    buf, (_, _, g, _) = tiny_buffer(3)
    tr = replay.sample(buf, jax.random.PRNGKey(1), 500, 0.0, env.compute_reward)
    ep = np.asarray(tr.o)[:, 0].astype(int)
    np.testing.assert_array_equal(np.asarray(tr.g), g[ep])


def test_normalizer_matches_numpy():
    x = np.random.default_rng(0).normal(3.0, 2.0, (500, 4)).astype(np.float32)
    n = nz.update(nz.update(nz.init(4), jnp.asarray(x[:200]), 0.01), jnp.asarray(x[200:]), 0.01)
    np.testing.assert_allclose(n.mean, x.mean(0), rtol=1e-4)
    np.testing.assert_allclose(n.std, x.std(0), rtol=1e-3)
    const = nz.update(nz.init(1), jnp.ones((10, 1)), 0.01)
    assert float(const.std[0]) == pytest.approx(0.01)  # std floor eps
    z = nz.normalize(n, jnp.asarray([[1e6, 3.0, 3.0, -1e6]]), 5.0)
    assert float(z[0, 0]) == 5.0 and float(z[0, 3]) == -5.0


def linear_nets():
    """layers=0: actor = tanh(W[o,g] + b), critic = w·[o,g,u] + c — easy to compute by hand."""
    return ddpg.make_nets(action_size=1, hidden=1, layers=0, actor_lr=1e-3, critic_lr=1e-3)


def set_dense(params, w, b):
    return {"params": {"MLP_0": {"Dense_0": {"kernel": jnp.asarray(w, jnp.float32),
                                             "bias": jnp.asarray(b, jnp.float32)}}}}


def test_td_target_clipping():
    gamma = 0.98
    y = ddpg.td_target(jnp.array([-1.0, 0.0, -1.0]), jnp.array([-10.0, 5.0, -100.0]), gamma)
    np.testing.assert_allclose(y, [-1 - 9.8, 0.0, -50.0], rtol=1e-6)  # clip to [-1/(1-γ), 0]


def test_critic_and_actor_losses_by_hand():
    nets = linear_nets()
    o = jnp.array([[1.0], [2.0]])
    g = jnp.array([[0.5], [-1.0]])
    u = jnp.array([[0.2], [-0.4]])
    y = jnp.array([-1.0, -2.0])
    cp = set_dense(None, [[0.5], [-1.0], [2.0]], [0.1])  # Q = .5 o - g + 2u + .1
    q = np.array([0.5 * 1 - 0.5 + 0.4 + 0.1, 0.5 * 2 + 1.0 - 0.8 + 0.1])
    assert float(ddpg.critic_loss(cp, nets, o, g, u, y)) == pytest.approx(np.mean((np.array([-1, -2]) - q) ** 2), rel=1e-6)
    ap = set_dense(None, [[1.0], [1.0]], [0.0])  # pi = tanh(o + g)
    pi = np.tanh(np.array([1.5, 1.0]))
    qpi = 0.5 * np.array([1, 2]) - np.array([0.5, -1.0]) + 2 * pi + 0.1
    want = -qpi.mean() + 1.0 * (pi ** 2).mean()
    assert float(ddpg.actor_loss(ap, cp, nets, o, g, 1.0)) == pytest.approx(want, rel=1e-6)
    extra = lambda params, p, o, g, aux: 10.0 * jnp.mean(p)
    assert float(ddpg.actor_loss(ap, cp, nets, o, g, 1.0, extra)) == pytest.approx(want + 10 * pi.mean(), rel=1e-6)


def test_polyak():
    nets = linear_nets()
    p = ddpg.init_params(nets, jax.random.PRNGKey(0), 1, 1, 1)
    p = p.replace(actor=jax.tree.map(lambda x: x + 1.0, p.actor))
    q = ddpg.polyak_update(p, 0.95)
    for t, old, m in zip(jax.tree.leaves(q.target_actor), jax.tree.leaves(p.target_actor), jax.tree.leaves(p.actor)):
        np.testing.assert_allclose(t, 0.95 * old + 0.05 * m, rtol=1e-6)


def test_lr_decay_schedules_both_adam_rates():
    """--lr_decay_steps: with constant gradients Adam's step is ~lr, so the k-th update's size
    reads the schedule: lr at 0, falling linearly to lr_final·lr at the last decay update
    (env steps / (num_envs·H) iterations × n_batches), then flat. 0 keeps the rates constant."""
    from goaljax.cli import parse
    from goaljax.trainer import make_trainer

    env = make("point2d")
    H = env.episode_length
    cfg, _ = parse(["--task", "point2d", "--num_envs", "2", "--n_batches", "4", "--actor_lr", "1e-3",
                    "--critic_lr", "2e-3", "--lr_decay_steps", str(3 * 2 * H), "--lr_final", "0.1"])
    tr = make_trainer(cfg, env)  # 3 iterations × 4 updates = 12 decay updates

    def steps(tx, lr, n=16):
        x = {"w": jnp.zeros(3)}
        s, out = tx.init(x), []
        for _ in range(n):
            u, s = tx.update({"w": jnp.ones(3)}, s, x)
            out.append(-float(u["w"][0]))
        return np.array(out) / lr

    want = np.interp(np.arange(16), [0, 12], [1.0, 0.1])
    np.testing.assert_allclose(steps(tr.nets.actor_tx, 1e-3), want, rtol=1e-4)
    np.testing.assert_allclose(steps(tr.nets.critic_tx, 2e-3), want, rtol=1e-4)
    flat, _ = parse(["--task", "point2d", "--num_envs", "2"])
    np.testing.assert_allclose(steps(make_trainer(flat, env).nets.actor_tx, 1e-3), 1.0, rtol=1e-4)


@pytest.mark.parametrize("flag,value", [("lr_final", "0"), ("lr_final", "1.5"), ("lr_decay_steps", "-1")])
def test_lr_decay_bad_values_are_one_line_errors(flag, value):
    from goaljax.cli import parse
    from goaljax.config import ConfigError, validate

    cfg, _ = parse(["--task", "point2d", f"--{flag}", value])
    with pytest.raises(ConfigError, match=f"--{flag} must be"):
        validate(cfg)


def test_goal_errors_of_evaluation_episodes_by_hand(native_envs):
    """Where episodes end: one distance for a one-threshold task; for a hand manipulation
    task the position and rotation errors and how often each threshold is met (NumPy)."""
    from types import SimpleNamespace

    from goaljax.trainer import goal_errors

    g = np.array([[1.0, 0.5, 0.4], [1.0, 0.5, 0.4]], np.float32)
    ag = g + np.array([[0.03, 0.0, 0.04], [0.0, 0.0, 0.0]], np.float32)  # 5 cm off, on the goal
    e = goal_errors(native_envs("fetch_push"), SimpleNamespace(achieved_goal=jnp.asarray(ag), desired_goal=jnp.asarray(g)))
    assert set(e) == {"eval_distance"} and float(e["eval_distance"]) == pytest.approx(0.025, rel=1e-5)
    hand = native_envs("hand_block")
    half = lambda a: [np.cos(a / 2), np.sin(a / 2), 0.0, 0.0]  # a turn of a rad about x
    g7 = np.array([[1.0, 0.9, 0.2, 1.0, 0.0, 0.0, 0.0]] * 3, np.float32)
    ag7 = np.array([[1.0, 0.9, 0.2, *half(0.05)],   # both met
                    [1.02, 0.9, 0.2, *half(0.3)],   # 2 cm, 0.3 rad: neither
                    [1.0, 0.905, 0.2, *half(0.2)]], np.float32)  # 0.5 cm, 0.2 rad: position only
    e = goal_errors(hand, SimpleNamespace(achieved_goal=jnp.asarray(ag7), desired_goal=jnp.asarray(g7)))
    assert set(e) == {"eval_d_pos", "eval_d_rot", "eval_pos_met", "eval_rot_met"}
    assert float(e["eval_d_pos"]) == pytest.approx(0.025 / 3, rel=1e-4)
    assert float(e["eval_d_rot"]) == pytest.approx(0.55 / 3, rel=1e-3)
    assert float(e["eval_pos_met"]) == pytest.approx(2 / 3) and float(e["eval_rot_met"]) == pytest.approx(1 / 3)
    assert float(hand.is_success(jnp.asarray(ag7), jnp.asarray(g7)).mean()) == pytest.approx(1 / 3)
