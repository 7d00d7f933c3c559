"""goalGAIL and DQfD (DDPG): their losses against NumPy references, the n-step return on a
hand-made episode, the prioritized sampler, DQfD's pre-training, and both learning
fetch_reach through the CLI."""

import json
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from goaljax import train
from goaljax.dqfd import is_weights, nstep_row, per_sample
from goaljax.goalgail import Discriminator, gan_loss, gail_reward, gradient_penalty, shaped_reward, target_range
from goaljax.replay import Episodes


def _np_disc(params, x):
    """The discriminator's forward pass and its input gradient, by hand (NumPy)."""
    p = params["params"]
    W1, b1 = np.asarray(p["Dense_0"]["kernel"]), np.asarray(p["Dense_0"]["bias"])
    W2, b2 = np.asarray(p["Dense_1"]["kernel"]), np.asarray(p["Dense_1"]["bias"])
    w3, b3 = np.asarray(p["Dense_2"]["kernel"])[:, 0], float(np.asarray(p["Dense_2"]["bias"])[0])
    h1 = np.tanh(x @ W1 + b1)
    h2 = np.tanh(h1 @ W2 + b2)
    d = h2 @ w3 + b3
    # dD/dx = W1 diag(1 - h1^2) W2 diag(1 - h2^2) w3, row by row
    grad = (((1 - h2 ** 2) * w3) @ W2.T * (1 - h1 ** 2)) @ W1.T
    return d, grad


def test_discriminator_loss_and_gradient_penalty_match_numpy():
    disc = Discriminator(hidden=5)
    rng = np.random.default_rng(0)
    real, fake = rng.normal(size=(7, 4)).astype(np.float32), rng.normal(size=(7, 4)).astype(np.float32)
    alpha = rng.uniform(size=(7, 1)).astype(np.float32)
    params = disc.init(jax.random.PRNGKey(3), jnp.zeros((1, 4)))
    apply = lambda x: disc.apply(params, x)

    d_real, _ = _np_disc(params, real)
    d_fake, _ = _np_disc(params, fake)
    sig = lambda z: 1 / (1 + np.exp(-z))
    want = -np.mean(np.log(sig(d_real))) - np.mean(np.log(1 - sig(d_fake)))
    np.testing.assert_allclose(float(gan_loss(apply(real), apply(fake))), want, rtol=1e-5)

    x = alpha * fake + (1 - alpha) * real
    _, grad = _np_disc(params, x)
    want_gp = np.mean((np.linalg.norm(grad, axis=-1) - 1) ** 2)
    np.testing.assert_allclose(float(gradient_penalty(apply, real, fake, alpha)), want_gp, rtol=1e-4)
    assert want_gp > 1e-3  # the check is not vacuous: the gradient norm is not 1


def test_gail_reward_on_hand_computed_logits():
    z = jnp.asarray([0.0, math.log(3.0)])  # sigmoid: 0.5, 0.75
    np.testing.assert_allclose(gail_reward(z, "negative"), [math.log(0.5), math.log(0.75)], rtol=1e-6)
    np.testing.assert_allclose(gail_reward(z, "gail"), [-math.log(0.5), -math.log(0.25)], rtol=1e-6)
    np.testing.assert_allclose(gail_reward(z, "airl"), [0.0, math.log(3.0)], rtol=1e-6)
    np.testing.assert_allclose(gail_reward(z, "normalized"), [0.5, 0.75], rtol=1e-6)
    assert float(gail_reward(jnp.asarray(-100.0), "negative")) == pytest.approx(math.log(1e-8), rel=1e-6)
    # TD-target range for r = r_env + 0.1 D-reward, gamma = 0.98: negative log sigmoid in [log 1e-8, 0]
    lo, hi = target_range("negative", None, 0.1, 1.0, 0.98)
    assert lo == pytest.approx((-1 + 0.1 * math.log(1e-8)) / 0.02) and hi == 0.0
    assert target_range("airl", 2.0, 0.1, 1.0, 0.98) == pytest.approx(((-1 - 0.2) / 0.02, 0.2 / 0.02))
    # without the env reward (--gail_env_weight 0, their gail_her): only D's share is left
    assert target_range("negative", None, 0.1, 0.0, 0.98) == pytest.approx((0.1 * math.log(1e-8) / 0.02, 0.0))


def test_shaped_reward_weighs_the_env_reward_and_the_clipped_discriminator_reward():
    r_env = jnp.asarray([-1.0, 0.0, -1.0])
    z = jnp.asarray([0.0, math.log(3.0), 10.0])  # airl: D itself
    np.testing.assert_allclose(shaped_reward(r_env, z, "airl", None, 0.1, 1.0), [-1.0, 0.1 * math.log(3.0), 0.0],
                               rtol=1e-6, atol=1e-6)
    # clipped to +-2 before weighing; the env reward at half weight
    np.testing.assert_allclose(shaped_reward(r_env, z, "airl", 2.0, 0.1, 0.5), [-0.5, 0.1 * math.log(3.0), -0.3],
                               rtol=1e-6)
    # their gail_her: the discriminator's reward alone
    np.testing.assert_allclose(shaped_reward(r_env, z, "negative", None, 0.1, 0.0), 0.1 * gail_reward(z, "negative"),
                               rtol=1e-6)


def _episode():
    """H = 5, 1-d goals; the achieved goal walks 0, 1, 2, 3, 4, 5; the episode's goal is 4."""
    H = 5
    ag = np.arange(H + 1, dtype=np.float32)[None, :, None]
    obs = 10 + np.arange(H + 1, dtype=np.float32)[None, :, None]
    u = np.arange(H, dtype=np.float32)[None, :, None] / 10
    return Episodes(jnp.asarray(obs), jnp.asarray(ag), jnp.asarray([[4.0]]), jnp.asarray(u))


def test_nstep_return_on_a_hand_made_episode():
    data = _episode()
    reward = lambda ag, g: -(jnp.abs(ag - g)[..., 0] > 0.5).astype(jnp.float32)  # 0 at the goal, else -1
    gamma = 0.5
    # t = 1, n = 3, own goal 4: r_1 = r(ag_2) = -1, r_2 = r(ag_3) = -1, r_3 = r(ag_4) = 0
    row = nstep_row(data, 0, 1, 5, False, 3, gamma, reward)
    assert float(row.r) == -1.0 and float(row.rn) == pytest.approx(-1 - 0.5 + 0.0)
    assert float(row.disc) == pytest.approx(0.125) and float(row.on[0]) == 14.0 and float(row.o2[0]) == 12.0
    assert float(row.u[0]) == pytest.approx(0.1) and float(row.g[0]) == 4.0
    # t = 3, n = 4: only m = H - t = 2 steps remain (r(ag_4) = 0, r(ag_5) = -1), bootstrap from o_5
    row = nstep_row(data, 0, 3, 5, False, 4, gamma, reward)
    assert float(row.rn) == pytest.approx(0.0 - 0.5) and float(row.disc) == pytest.approx(0.25)
    assert float(row.on[0]) == 15.0
    # relabeled to ag_5 = 5, the same two steps: r(ag_4) = -1, r(ag_5) = 0
    row = nstep_row(data, 0, 3, 5, True, 4, gamma, reward)
    assert float(row.g[0]) == 5.0 and float(row.rn) == pytest.approx(-1.0 + 0.0)


def test_prioritized_sampler_follows_the_weights():
    w = jnp.asarray([0.0, 1.0, 3.0, 0.0, 4.0])
    j, p = jax.jit(per_sample, static_argnums=2)(jax.random.PRNGKey(0), w, 8000)
    j = np.asarray(j)
    assert not np.isin(j, [0, 3]).any()  # zero weight (an empty slot): never drawn
    freq = np.bincount(j, minlength=5) / j.size
    np.testing.assert_allclose(freq, [0, 0.125, 0.375, 0, 0.5], atol=0.002)  # stratified: near exact
    np.testing.assert_allclose(np.asarray(p), np.asarray(w)[j] / 8.0, rtol=1e-6)
    iw = np.asarray(is_weights(jnp.asarray([0.125, 0.5]), 3, 0.5))
    np.testing.assert_allclose(iw, [1.0, (3 * 0.5) ** -0.5 / (3 * 0.125) ** -0.5], rtol=1e-6)


def _dqfd(pretrain):
    from goaljax.algos import build_trainer
    from goaljax.config import BaselinesConfig, Config, DDPGConfig, EnvConfig, GoalConfig, RunConfig
    from goaljax.envs import make

    cfg = Config(EnvConfig(task="point2d", num_envs=4), DDPGConfig(buffer_episodes=64, n_batches=4, hidden=32,
                                                                   batch_size=64),
                 RunConfig(algo="dqfd", eval_every=2, eval_episodes=16, total_env_steps=2000),
                 GoalConfig(expert="scripted", num_demos=8), BaselinesConfig(pretrain_updates=200))
    if not pretrain:
        cfg = Config(cfg.env, cfg.ddpg, cfg.run, cfg.goal, BaselinesConfig(pretrain_updates=0))
    return build_trainer(cfg, make("point2d", "native"))


@pytest.mark.timeout(300)
def test_dqfd_pretrains_on_the_demos_before_the_first_collect():
    tr0, tr = _dqfd(False), _dqfd(True)
    c0, c = jax.jit(tr0.init)(jax.random.PRNGKey(0)), jax.jit(tr.init)(jax.random.PRNGKey(0))
    assert int(c.pretrained) == 200 and int(c0.pretrained) == 0
    assert int(c.base.env_steps) == 0 and int(c.base.buffer.size) == 0 and int(c.omega.size) == 8  # nothing collected
    om = c.omega.data
    o, g, u = om.obs[:, :-1].reshape(-1, om.obs.shape[-1]), jnp.repeat(om.g, om.u.shape[1], 0), om.u.reshape(-1, om.u.shape[-1])
    bc = lambda t, c: float(jnp.mean(jnp.sum((t.base.act(c.base, o, g) - u) ** 2, -1)))
    assert bc(tr, c) < 0.5 * bc(tr0, c0)  # the actor imitates the demos before any interaction
    assert float(tr.base.evaluate(c.base, jax.random.PRNGKey(1))) > float(tr0.base.evaluate(c0.base, jax.random.PRNGKey(1)))
    # only demo slots were drawn (R is empty): their priorities moved off the initial 1.0
    assert np.all(np.asarray(c.prio[:64]) == 1.0) and np.any(np.asarray(c.prio[64:]) != 1.0)
    c, m = jax.jit(tr.chunk)(c)
    assert 0 < float(np.mean(m["demo_share"])) < 1  # after the first collect both buffers are drawn from


def _rows(d):
    return [json.loads(line) for line in open(os.path.join(d, "metrics.jsonl"))]


@pytest.mark.parametrize("algo, steps, extra", [
    ("dqfd", 6000, ["demo_share", "nstep_loss", "td_loss"]),
    ("goalgail", 12000, ["disc_loss", "grad_penalty", "d_expert", "d_agent", "gail_reward"]),
])
@pytest.mark.timeout(900)
def test_learns_fetch_reach(algo, steps, extra, tmp_path, capsys):
    d = str(tmp_path / algo)
    assert train.main(["--task", "fetch_reach", "--algo", algo, "--total_env_steps", str(steps), "--eval_episodes", "50",
                       "--logdir", d]) == 0
    rows = _rows(d)
    assert set(extra) <= set(rows[-1]) and rows[-1]["queries_used"] == 0
    assert max(r["success_rate"] for r in rows) >= 0.9 - 1e-6, [r["success_rate"] for r in rows]  # float32 k/n


def _small(algo):
    from goaljax.algos import build_trainer
    from goaljax.config import BaselinesConfig, Config, DDPGConfig, EnvConfig, GoalConfig, RunConfig
    from goaljax.envs import make

    cfg = Config(EnvConfig(task="point2d", num_envs=4), DDPGConfig(buffer_episodes=64, n_batches=2, hidden=32,
                                                                   batch_size=32),
                 RunConfig(algo=algo, eval_every=1, eval_episodes=4, total_env_steps=400),
                 GoalConfig(expert="scripted", num_demos=4, demo_batch=8, query_budget=2, imitator_hidden=32,
                            num_dropout_masks=8), BaselinesConfig(pretrain_updates=2, disc_updates=2))
    return build_trainer(cfg, make("point2d", "native"))


def test_orthogonal_init_is_orthonormal_without_lapack():
    from goaljax.nets import gram_schmidt_orthogonal

    init = gram_schmidt_orthogonal(2.0)
    for shape in [(7, 32), (32, 32), (32, 1)]:
        w = np.asarray(init(jax.random.PRNGKey(3), shape))
        m = w @ w.T if shape[0] < shape[1] else w.T @ w
        np.testing.assert_allclose(m, 4.0 * np.eye(m.shape[0]), atol=1e-5)
    w1, w2 = (np.asarray(init(jax.random.PRNGKey(k), (32, 32))) for k in (0, 1))
    assert not np.allclose(w1, w2)  # a random orthogonal matrix, not a fixed one


@pytest.mark.timeout(300)
@pytest.mark.parametrize("algo", ["goalgail", "dqfd", "goal", "ddpg_demo", "her"])
def test_seed_vmapped_programs_make_no_lapack_call(algo):
    """jaxlib's batched LAPACK kernels split their batch over XLA's CPU pool from inside it
    and can wait on it forever (a 3-seed goalGAIL run hung so, in its discriminator's
    orthogonal init): the seed-vmapped init and chunk must not call them."""
    tr = _small(algo)
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    init = jax.jit(jax.vmap(tr.init)).lower(keys)
    carry = jax.eval_shape(jax.vmap(tr.init), keys)
    chunk = jax.jit(jax.vmap(tr.chunk)).lower(carry)
    for name, low in (("init", init), ("chunk", chunk)):
        text = low.as_text()
        assert "lapack" not in text.lower(), f"{algo} {name} calls LAPACK"
