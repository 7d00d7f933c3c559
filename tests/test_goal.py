"""GoAL pieces against NumPy references and hand-computed values; budget under vmap; point2d end to end."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from goaljax.trainer import SEED_AXIS
from goaljax import demos as dm
from goaljax import imitator as im
from goaljax import replay


# ----- confidence --------------------------------------------------------------------------
def _np_forward(params, x, masks):
    p = params["params"]
    n = len(p)
    for i in range(n):
        x = x * masks[i]
        x = x @ np.asarray(p[f"Dense_{i}"]["kernel"]) + np.asarray(p[f"Dense_{i}"]["bias"])
        if i < n - 1:
            x = np.maximum(x, 0)
    return np.tanh(x)


def test_bayesian_confidence_matches_numpy():
    imi = im.Net(hidden=8, layers=2, action_size=2)
    o, g = np.random.default_rng(0).normal(size=(6, 3)), np.random.default_rng(1).normal(size=(6, 2))
    params = imi.init(jax.random.PRNGKey(0), jnp.zeros((1, 3)), jnp.zeros((1, 2)))
    D = 7
    masks = im.dropout_masks(jax.random.PRNGKey(5), im.layer_widths(imi, 5), (D, 6), 0.3)
    assert [m.shape for m in masks] == [(D, 6, 5), (D, 6, 8), (D, 6, 8)]
    vals = np.unique(np.concatenate([np.asarray(m).ravel() for m in masks]))
    np.testing.assert_allclose(vals, [0.0, 1 / 0.7], rtol=1e-6)  # inverted dropout
    got = np.asarray(im.bayesian_confidence(imi, params, jnp.asarray(o, jnp.float32), jnp.asarray(g, jnp.float32), masks))
    x = np.concatenate([o, g], -1).astype(np.float32)
    outs = np.stack([_np_forward(params, x, [np.asarray(m[j]) for m in masks]) for j in range(D)])  # (D, 6, 2)
    want = ((outs - outs.mean(0)) ** 2).mean(0).mean(-1)  # Eq. 6, then the mean over action dims
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-7)
    assert np.all(want > 0)
    # D networks shared by every input (the trainer's use): masks (D, 1, width)
    shared = [m[:, :1] for m in masks]
    got_s = np.asarray(im.bayesian_confidence(imi, params, jnp.asarray(o, jnp.float32), jnp.asarray(g, jnp.float32), shared))
    outs_s = np.stack([_np_forward(params, x, [np.asarray(m[j, 0]) for m in masks]) for j in range(D)])
    np.testing.assert_allclose(got_s, ((outs_s - outs_s.mean(0)) ** 2).mean(0).mean(-1), rtol=1e-4, atol=1e-7)


def test_quantile_confidence_and_crossing():
    q = np.array([[[-0.2, 0.1], [0.0, 0.2], [0.5, 0.3]],     # ordered: widths 0.7, 0.2
                  [[0.4, 0.0], [0.1, 0.0], [0.2, 0.0]]])     # dim 0 crosses (0.4 > 0.1); widths 0.2, 0
    np.testing.assert_allclose(np.asarray(im.quantile_confidence(jnp.asarray(q))), [0.45, 0.1], atol=1e-6)
    assert float(im.crossing_rate(jnp.asarray(q))) == pytest.approx(1 / 4)


def test_pinball_hand_values():
    # Eq. 5: rho(e, q) = q e (e >= 0), (q - 1) e (e < 0)
    assert float(im.pinball(jnp.asarray(2.0), 0.3)) == pytest.approx(0.6)
    assert float(im.pinball(jnp.asarray(-2.0), 0.3)) == pytest.approx(1.4)
    # minimizing E rho(a - f, q) over f gives the q-quantile of a
    a = jnp.asarray(np.random.default_rng(0).normal(size=4001), jnp.float32)
    fs = jnp.linspace(-2, 2, 801)
    best = fs[jnp.argmin(jax.vmap(lambda f: jnp.mean(im.pinball(a - f, 0.8)))(fs))]
    assert float(best) == pytest.approx(float(np.quantile(np.asarray(a), 0.8)), abs=0.02)


# ----- relabeling window and Ω ----------------------------------------------------------------
def _demo(H=4):
    obs = np.arange(H + 1, dtype=np.float32)[:, None] * np.ones((1, 2), np.float32)  # obs_t = (t, t)
    ag = 100 + np.arange(H + 1, dtype=np.float32)[:, None]  # achieved goal at t: 100 + t
    u = 10 + np.arange(H, dtype=np.float32)[:, None]  # action at t: 10 + t
    return replay.Episodes(obs=jnp.asarray(obs)[None], ag=jnp.asarray(ag)[None],
                           g=jnp.asarray([[-1.0]]), u=jnp.asarray(u)[None])


def test_relabel_window_grid():
    v = np.asarray(dm.window_valid(4, 2, 1.0))
    # rows i = 0..3; cols k = 0 (own goal), 1, 2 (goals s_{i+1}, s_{i+2}, within i+k <= H)
    np.testing.assert_array_equal(v, [[1, 1, 1], [1, 1, 1], [1, 1, 1], [1, 1, 0]])
    np.testing.assert_array_equal(np.asarray(dm.window_valid(4, 2, 0.0))[:, 0], 0)


@pytest.mark.parametrize("ok", [1.0, 0.0])
def test_demo_sample_covers_exactly_the_window(ok):
    H, N = 4, 2
    om = dm.demo_init(3, H, 2, 1, 1)
    om = dm.demo_add(om, _demo(H), jnp.asarray([ok]), jnp.asarray([True]))
    assert int(om.size) == 1
    o, g, u = map(np.asarray, jax.jit(dm.demo_sample, static_argnums=(2, 3))(om, jax.random.PRNGKey(0), 22000, N))
    triples = {(int(a[0]), int(b[0]), int(c[0])) for a, b, c in zip(o, g, u)}
    want = {(i, 100 + i + k, 10 + i) for i in range(H) for k in range(1, N + 1) if i + k <= H}
    if ok:
        want |= {(i, -1, 10 + i) for i in range(H)}  # the demo's own goal
    assert triples == want
    assert float(dm.demo_entries(om, N)) == len(want)
    _, counts = np.unique(np.stack([o[:, 0], g[:, 0]], 1), axis=0, return_counts=True)
    assert counts.min() > 0.8 * 22000 / len(want) and counts.max() < 1.2 * 22000 / len(want)  # uniform


def _two_demos(cap, H=5):
    d = _demo(H)
    two = jax.tree.map(lambda x: jnp.concatenate([x, x + 1]), d)
    return dm.demo_add(dm.demo_init(cap, H, 2, 1, 1), two, jnp.asarray([1.0, 0.0]), jnp.asarray([True, True]))


def test_demo_sample_with_a_batched_window_draws_what_the_static_window_draws():
    """A batched grid's window (traced, under the grid's largest as the static bound)
    picks the same cells for the same key as a program built for that window alone."""
    H, big = 5, 4
    om = _two_demos(3, H)
    key = jax.random.PRNGKey(3)
    traced = jax.jit(lambda w: dm.demo_sample(om, key, 512, big, w))
    for n in range(1, big + 1):
        alone = dm.demo_sample(om, key, 512, n)
        for x, y in zip(alone, traced(jnp.float32(n))):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        assert float(dm.demo_entries(om, big, jnp.float32(n))) == float(dm.demo_entries(om, n))


def test_demo_sample_does_not_depend_on_unfilled_capacity():
    """Ω sized for a batched grid's largest budget draws what a smaller Ω with the same
    demos draws (so a budget can be batched)."""
    key = jax.random.PRNGKey(1)
    a, b = (dm.demo_sample(_two_demos(cap), key, 256, 2) for cap in (2, 9))
    for x, y in zip(a, b):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert {int(x) for x in np.asarray(a[2])[:, 0]} >= {10, 11}  # both demos are drawn


def test_demo_add_masked_and_capped():
    om = dm.demo_init(2, 4, 2, 1, 1)
    d = _demo()
    two = jax.tree.map(lambda x: jnp.concatenate([x, x + 1]), d)
    om = dm.demo_add(om, two, jnp.asarray([1.0, 0.0]), jnp.asarray([False, True]))
    assert int(om.size) == 1 and float(om.data.g[0, 0]) == 0.0 and float(om.ok[0]) == 0.0
    om = dm.demo_add(om, two, jnp.ones(2), jnp.asarray([True, True]))  # one slot left: the second is dropped
    assert int(om.size) == 2 and float(om.data.g[1, 0]) == -1.0


# ----- Q-filter, PGS -------------------------------------------------------------------------
def test_q_filter_both_sides_of_margin():
    q_pi = jnp.asarray([-10.0, -10.0, -10.0, 0.0, -2.0, -10.0, -10.0])
    q_demo = jnp.asarray([-9.0, -9.9, -9.8, 0.1, -2.0, -10.1, -10.2])
    # eta = 0.015: margin 0.15 at Q = -10: -9 passes, -9.9 does not (only 0.1 better), -9.8 passes (0.2)
    np.testing.assert_array_equal(np.asarray(dm.q_filter_mask(q_demo, q_pi, 0.015, "text")), [1, 0, 1, 1, 0, 0, 0])
    np.testing.assert_array_equal(np.asarray(dm.q_filter_mask(q_demo, q_pi, 0.0, "text")), [1, 1, 1, 1, 0, 0, 0])
    # the printed formula: Q_D > Q_pi - 0.15 at Q = -10, so a demo 0.1 worse (-10.1) passes and 0.2 worse
    # (-10.2) does not; at Q = 0 the margin is 0; -2.0 passes, within 0.03 of -2
    np.testing.assert_array_equal(np.asarray(dm.q_filter_mask(q_demo, q_pi, 0.015, "printed")), [1, 1, 1, 1, 1, 1, 0])
    np.testing.assert_array_equal(np.asarray(dm.q_filter_mask(q_demo, q_pi, 0.0, "printed")),
                                  np.asarray(dm.q_filter_mask(q_demo, q_pi, 0.0, "text")))
    from goaljax.config import number_or_off

    assert number_or_off("off", "q_filter_eta") is None and number_or_off("0.03", "q_filter_eta") == 0.03


def test_goal_imitation_loss_filters_by_the_chosen_form():
    """--q_filter_form reaches GoAL's L_e: the rows it keeps are q_filter_mask's on the critic."""
    tr_text, tr_printed = _trainer(q_filter_eta="0.5", q_filter_form="text"), _trainer(q_filter_eta="0.5", q_filter_form="printed")
    c = jax.jit(tr_text.init)(jax.random.PRNGKey(0))
    k = jax.random.split(jax.random.PRNGKey(1), 4)
    o, g = jax.random.normal(k[0], (64, 2)), jax.random.normal(k[1], (64, 2))
    f, pi = jax.random.uniform(k[2], (64, 2), minval=-1, maxval=1), jax.random.uniform(k[3], (64, 2), minval=-1, maxval=1)
    critic = c.base.params.critic
    q = lambda u: tr_text.base.nets.critic.apply(critic, o, g, u)
    aux = {"critic": critic, "f": f, "has_demo": jnp.asarray(True), "lambda2": 1.0}
    passed = {}
    for name, tr in (("text", tr_text), ("printed", tr_printed)):
        _, m = tr.extra_loss(c.base.params.actor, pi, o, g, aux)
        keep = np.asarray(dm.q_filter_mask(q(f), q(pi), 0.5, name))
        per = np.sum((np.asarray(pi) - np.asarray(f)) ** 2, -1)
        np.testing.assert_allclose(float(m["q_filter_pass"]), keep.mean())
        np.testing.assert_allclose(float(m["imitation_loss"]), per[keep].sum() / max(keep.sum(), 1), rtol=1e-5)
        passed[name] = keep.mean()
    assert passed["printed"] > passed["text"]  # the margin added vs subtracted: a real difference here


def test_pgs_probabilities_and_sampling():
    H = 5
    prio = jnp.asarray([[9.0, 1.0, 2.0, 3.0, 4.0, 10.0]])
    for t in range(H):
        p = np.asarray(replay.pgs_probabilities(prio[0], t))
        assert p.sum() == pytest.approx(1.0) and np.all(p[: t + 1] == 0)
    p1 = np.asarray(replay.pgs_probabilities(prio[0], 1))
    np.testing.assert_allclose(p1, [0, 0, 2 / 19, 3 / 19, 4 / 19, 10 / 19], rtol=1e-6)
    # sampling: with every goal relabeled, the future index frequencies follow Eq. 7
    eps = replay.Episodes(obs=jnp.zeros((1, H + 1, 1)), ag=jnp.arange(H + 1, dtype=jnp.float32)[None, :, None],
                          g=jnp.zeros((1, 1)), u=jnp.zeros((1, H, 1)))
    buf = replay.Buffer(eps, jnp.asarray(1), jnp.asarray(0))
    tr = replay.sample(buf, jax.random.PRNGKey(0), 40000, 1.0, lambda a, g: jnp.zeros(()), prio=prio)
    # transitions at t = 1 are those with o2 ... use ag (= ag[t+1]) to find t, g to find t'
    t = np.asarray(tr.ag[:, 0]).astype(int) - 1
    fut = np.asarray(tr.g[:, 0]).astype(int)
    sel = fut[t == 1]
    freq = np.bincount(sel, minlength=H + 1) / len(sel)
    np.testing.assert_allclose(freq, p1, atol=0.02)


# ----- the trainer ----------------------------------------------------------------------------
SMALL = dict(task="point2d", num_envs=8, hidden=32, n_batches=4, buffer_episodes=200, eval_every=3,
             eval_episodes=16, imitator_hidden=32, num_dropout_masks=20, imitator_steps=4)


def _trainer(**kw):
    from goaljax.cli import parse
    from goaljax.envs import make
    from goaljax.algos import build_trainer

    args = {**SMALL, "expert": "scripted", **kw}
    flag = lambda k, v: (f"--{k}" if v else f"--no-{k}") if isinstance(v, bool) else f"--{k}={v}"
    cfg, _ = parse([flag(k, v) for k, v in args.items()])
    env = make(cfg.env.task)
    return build_trainer(cfg, env)


@pytest.mark.parametrize("confidence", ["bayesian", "quantile", "none"])
def test_budget_never_exceeded_under_vmap(confidence):
    # bayesian: 1 epoch per demo, so the owed steps are paid at once and the imitator's
    # skip branch (no seed owes) runs in the later iterations
    extra = {"imitator_epochs": 1, "imitator_steps": 8} if confidence == "bayesian" else {}
    tr = _trainer(confidence=confidence, query_budget=3, query_threshold=0.0 if confidence != "none" else 0.5,
                  max_queries_per_iter=2, **extra)
    keys = jnp.stack([jax.random.PRNGKey(s) for s in range(3)])
    c = jax.jit(jax.vmap(tr.init))(keys)
    chunk = jax.jit(jax.vmap(tr.chunk, axis_name=SEED_AXIS))  # as goaljax.train runs it
    plain = jax.jit(jax.vmap(tr.chunk)) if confidence == "bayesian" else None
    c_plain = c
    used, per_iter = [], []
    for _ in range(2):  # 6 iterations, up to 2 queries each (12 by the cap), budget 3
        c, m = chunk(c)
        if plain is not None:  # the seed-axis cond skips work, never changes a result
            c_plain, _ = plain(c_plain)
            for a, b in zip(jax.tree.leaves(c), jax.tree.leaves(c_plain)):
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        used.append(np.asarray(m["queries_used"]))
        per_iter.append(np.asarray(m["queries"]))
    q = np.concatenate(per_iter, 1)  # (seeds, 6)
    assert q.max() == 2  # the per-iteration cap was reached: the budget, not the cap, stopped them
    np.testing.assert_array_equal(q.sum(1), 3)  # exactly the budget, never more
    assert np.all(used[-1] == 3) and np.all(np.asarray(c.budget_left) == 0)
    if plain is not None:
        assert np.all(np.asarray(c.owed) == 0)
    assert np.all(np.asarray(c.omega.size) == 3)
    assert np.all(np.asarray(c.omega.ok) == 1.0)  # the scripted point2d expert reaches every goal
    assert np.all(np.isfinite(np.asarray(m["actor_loss"])))


def test_threshold_gates_queries_once_the_imitator_is_trained():
    """Before the first demo C = +inf (every failure may be queried); after it only C >= t_qry."""
    def used(thr):
        tr = _trainer(confidence="quantile", query_budget=5, query_threshold=thr)
        c, m = jax.jit(tr.chunk)(jax.jit(tr.init)(jax.random.PRNGKey(0)))
        return np.asarray(m["queries"])

    high, zero = used(1e9), used(0.0)
    np.testing.assert_array_equal(high, [1, 0, 0])  # the untrained imitator's query, then none
    np.testing.assert_array_equal(zero, [1, 1, 1])  # C >= 0 always: one query per iteration


def test_expert_replays_the_failed_episode_from_its_initial_state():
    tr = _trainer(query_budget=5)
    c = jax.jit(tr.init)(jax.random.PRNGKey(0))
    eps, s_T = tr.base.collect_states(c.base, jax.random.PRNGKey(1))
    s0 = jax.vmap(tr.base.env.reset_to)(s_T.init_physics, s_T.desired_goal)
    np.testing.assert_array_equal(np.asarray(s0.obs), np.asarray(eps.obs[:, 0]))
    demo, ok = tr.demo_rollout(s0, jax.random.PRNGKey(2))
    np.testing.assert_array_equal(np.asarray(demo.obs[:, 0]), np.asarray(eps.obs[:, 0]))
    assert np.all(np.asarray(ok) == 1.0)


@pytest.mark.parametrize("in_batch", [True, False])
def test_ddpg_demo_collects_demos_up_front(in_batch):
    tr = _trainer(algo="ddpg_demo", num_demos=6, demo_batch=16, demo_in_batch=in_batch)
    assert tr.gc.demo_in_batch is in_batch and tr.eta == 0.0  # Nair's filter: no margin
    c = jax.jit(tr.init)(jax.random.PRNGKey(0))
    assert int(c.omega.size) == 6 and not hasattr(c, "budget_left")  # no queries, no imitator
    # baselines normalizes on the demos up front (6 demos x H transitions) in demo mode
    assert float(c.base.o_norm.count) == (6 * tr.base.env.episode_length if in_batch else 0)
    c, m = jax.jit(tr.chunk)(c)
    assert int(m["queries_used"]) == 0 and np.isfinite(np.asarray(m["imitation_loss"])).all()
    assert np.all(np.asarray(m["q_filter_pass"]) > 0)  # the BC term acts on some demo rows


def test_update_puts_demo_rows_last_in_every_minibatch():
    """baselines' demo mode: a minibatch is batch_size - n_demo rows of R, then n_demo demo rows."""
    from goaljax.replay import Transition

    tr = _trainer(algo="her", batch_size=24)  # the plain DDPG+HER Trainer
    c = jax.jit(tr.init)(jax.random.PRNGKey(0))
    eps, _ = tr.collect(c, jax.random.PRNGKey(1))
    c = tr.store(c, eps, jax.random.PRNGKey(2))
    n, e = 5, tr.env
    row = lambda w, k: jnp.full((n, w), k, jnp.float32)
    demo = Transition(row(e.observation_size, 7.0), row(e.observation_size, 7.0), row(e.goal_size, 0.0),
                      row(e.goal_size, 0.0), row(e.action_size, 0.5), jnp.zeros(n))

    def extra(actor_params, pi, o, g, aux):
        u, rows = aux["u"], aux["rows"]
        others = jnp.ones(u.shape[0], bool).at[rows].set(False)
        return 0.0, {"rows": jnp.asarray(u.shape[0], jnp.float32), "demo_u": u[rows].mean(),
                     "n_demo": jnp.asarray(u[rows].shape[0], jnp.float32),
                     "r_is_demo": jnp.sum(jnp.where(others, jnp.all(u == 0.5, -1), False))}

    upd = lambda c, k: tr.update(c, k, aux_fn=lambda p, k, b, rows: {"u": b.u, "rows": rows},
                                 extra_actor_loss=extra, demo_fn=lambda k: demo, n_demo=n)
    _, m = jax.jit(upd)(c, jax.random.PRNGKey(3))
    assert float(m["rows"]) == 24 and float(m["n_demo"]) == n and float(m["demo_u"]) == 0.5
    assert float(m["r_is_demo"]) == 0.0  # the slice handed to the loss holds exactly the demo rows
    bad = Transition(*(x[:-1] for x in demo))  # one row short of n_demo: caught at trace time
    with pytest.raises(ValueError, match="demo rows"):
        jax.jit(lambda c, k: tr.update(c, k, extra_actor_loss=extra, demo_fn=lambda k: bad, n_demo=n))(
            c, jax.random.PRNGKey(3))


def test_goal_demo_rows_come_from_omega_once_it_holds_a_demo():
    """--goal_demo_rows: the demo rows are Ω's (HER-relabeled) transitions; R's while Ω is empty."""
    tr = _trainer(goal_demo_rows=6, pgs=False)
    fn0, n0 = _trainer().demo_rows(None, None)
    assert (fn0, n0) == (None, 0)  # the paper's GoAL: no demo rows
    c = jax.jit(tr.init)(jax.random.PRNGKey(0))
    eps, _ = tr.base.collect(c.base, jax.random.PRNGKey(1))
    c = c.replace(base=tr.base.store(c.base, eps, jax.random.PRNGKey(2)))
    fn, n = tr.demo_rows(c, None)
    rows = jax.jit(fn)(jax.random.PRNGKey(3))
    assert n == 6 and rows.u.shape == (6, tr.base.env.action_size)
    stored = np.asarray(eps.u).reshape(-1, eps.u.shape[-1])
    assert all(np.any(np.all(stored == u, -1)) for u in np.asarray(rows.u))  # Ω empty: rows of R
    demo = jax.tree.map(lambda x: x[:1], eps)
    demo = demo.replace(u=jnp.full_like(demo.u, 0.123))  # a marked demo
    c = c.replace(omega=dm.demo_add(c.omega, demo, jnp.ones(1), jnp.ones(1, bool)))
    rows = jax.jit(tr.demo_rows(c, None)[0])(jax.random.PRNGKey(3))
    np.testing.assert_allclose(np.asarray(rows.u), 0.123)
    c, m = jax.jit(tr.chunk)(c)  # and a chunk with the rows in every update runs
    assert np.isfinite(np.asarray(m["critic_loss"])).all()


def test_algorithm_dependent_defaults_and_legacy_configs():
    from goaljax.config import Config, GoalConfig, RunConfig, resolve_defaults

    demo = resolve_defaults(Config(run=RunConfig(algo="ddpg_demo")))
    assert (demo.ddpg.random_eps, demo.ddpg.noise_eps, demo.goal.q_filter_eta) == (0.1, 0.1, "0")
    assert demo.goal.demo_in_batch is True
    goal = resolve_defaults(Config())
    assert (goal.ddpg.random_eps, goal.ddpg.noise_eps, goal.goal.q_filter_eta) == (0.3, 0.2, "0.015")
    mine = resolve_defaults(Config(run=RunConfig(algo="ddpg_demo"), goal=GoalConfig(q_filter_eta="off")))
    assert mine.goal.q_filter_eta == "off" and resolve_defaults(mine) == mine  # given values kept; idempotent
    old = goal.to_dict()
    del old["goal"]["demo_in_batch"], old["goal"]["q_filter_form"]  # a config.json written before they existed
    legacy = Config.from_dict(old).goal
    assert legacy.demo_in_batch is False and legacy.q_filter_form == "text"  # what that run did
    assert goal.goal.q_filter_form == "printed"  # today's default


@pytest.mark.timeout(600)
def test_point2d_goal_end_to_end_spends_queries_and_succeeds(tmp_path, capsys):
    """GoAL with the scripted point2d demonstrator, strong imitation (λ2 = 1, no Q-filter):
    measured 0.98 success at 8,000 env steps and 1.00 at 10,000 (seed 0); DDPG+HER alone,
    same seed and settings, is below 0.1 there (experiments/results/point2d_her: 0.00-0.06
    per seed at 4k-12k)."""
    import json
    import os

    from goaljax import train

    d = str(tmp_path / "p2d")
    args = ["--task", "point2d", "--expert", "scripted", "--confidence", "quantile", "--lambda2", "1",
            "--q_filter_eta", "off", "--total_env_steps", "10000", "--eval_every", "5", "--logdir", d]
    assert train.main(args) == 0
    rows = [json.loads(line) for line in open(os.path.join(d, "metrics.jsonl"))]
    assert rows[-1]["queries_used"] == 20
    assert all(r["demo_success"] in (None, 1.0) for r in rows)
    assert rows[-1]["imitator_loss"] < rows[0]["imitator_loss"]
    assert max(r["success_rate"] for r in rows[-2:]) >= 0.9 - 1e-6, [r["success_rate"] for r in rows]  # float32 k/n
    q = [json.loads(line) for line in open(os.path.join(d, "queries.jsonl"))]
    assert len(q) == 20 and all(-1 <= x <= 1 for r in q for x in r["goal"])
    from goaljax import plot

    out = str(tmp_path / "cov.png")
    assert plot.main([d, "--coverage", "-o", out]) == 0 and open(out, "rb").read(4) == b"\x89PNG"
    # the same run without the demonstrator: DDPG+HER has not learned point2d by 10k steps
    h = str(tmp_path / "her")
    assert train.main(["--task", "point2d", "--algo", "her", "--total_env_steps", "10000", "--eval_every", "5",
                       "--logdir", h]) == 0
    her = [json.loads(line)["success_rate"] for line in open(os.path.join(h, "metrics.jsonl"))]
    assert max(her[-2:]) < 0.5 <= max(r["success_rate"] for r in rows[-2:]), her


def test_recent_quantile_rule_against_numpy():
    """The ring of recent scores and its threshold, on a hand-made stream of scores."""
    from goaljax import goal as gl

    rng = np.random.default_rng(0)
    r = gl.recent_init(20)
    assert float(gl.recent_threshold(r, 0.8)) == np.inf  # nothing known: no query decided
    seen = []
    for step in range(9):  # 9 batches of 4 scores, some masked out: the ring wraps
        s = rng.exponential(size=4).astype(np.float32)
        mask = rng.random(4) < 0.7
        r = jax.jit(gl.recent_push)(r, jnp.asarray(s), jnp.asarray(mask))
        seen += list(s[mask])
        window = np.asarray(seen[-20:], np.float32)
        got = float(gl.recent_threshold(r, 0.8))
        if len(window) < gl.MIN_RECENT:
            assert got == np.inf
        else:
            assert got == pytest.approx(float(np.quantile(window, 0.8)), rel=1e-5)
        np.testing.assert_array_equal(np.sort(np.asarray(r.c)[np.isfinite(np.asarray(r.c))]), np.sort(window))


@pytest.mark.timeout(300)
def test_recent_quantile_queries_are_logged_with_their_c_and_threshold(tmp_path):
    import json
    import os

    from goaljax import train

    d = str(tmp_path / "rq")
    assert train.main(["--task", "point2d", "--expert", "scripted", "--query_rule", "recent_quantile",
                       "--query_candidates", "0", "--query_quantile", "0.9", "--total_env_steps", "4000",
                       "--eval_every", "5", "--eval_episodes", "20", "--num_dropout_masks", "20",
                       "--imitator_steps", "8", "--logdir", d]) == 0
    q = [json.loads(line) for line in open(os.path.join(d, "queries.jsonl"))]
    assert q[0]["c"] is None and q[0]["threshold"] is None  # the first: C = inf, nothing known yet
    later = [r for r in q if r["c"] is not None]
    assert later and all(r["c"] >= r["threshold"] - 1e-6 for r in later)  # the rule decided each
    assert len(q) < 10  # not one per iteration: 10 iterations of 8 envs x 50 steps ran, most with failures
    rows = [json.loads(line) for line in open(os.path.join(d, "metrics.jsonl"))]
    assert rows[-1]["query_threshold"] is not None and rows[-1]["queries_used"] == len(q)
    from goaljax import plot

    assert plot.main([d, "--queries", "-o", str(tmp_path / "q.png")]) == 0


def test_paced_level_passes_the_same_expected_count_for_any_number_of_failures():
    """With n scores drawn from the distribution the ring remembers, ``rate`` are expected
    to clear the paced level's quantile whether 4 or 200 failures are scored."""
    from goaljax import goal as gl

    # eps = 0.5/4: the k = (1 - eps)(m + 1) = 8.75th of m = 9 scores, linear position 7.75 of 8
    assert float(gl.paced_level(0.5, 4, 9)) == pytest.approx(7.75 / 8)
    assert float(gl.paced_level(3.0, 2, 9)) == 0.0 and float(gl.paced_level(0.01, 50, 9)) == 1.0  # clipped
    rng = np.random.default_rng(1)
    w = 1024

    @jax.jit
    def thresholds(scores, n):  # one ring per row of remembered Exp(1) scores
        ring = lambda s: gl.recent_push(gl.recent_init(w), s, jnp.ones(w, bool))
        return jax.vmap(lambda s: gl.recent_threshold(ring(s), gl.paced_level(0.25, n, w)))(scores)

    for n in (4, 40, 200):
        thr = np.asarray(thresholds(jnp.asarray(rng.exponential(size=(400, w)), jnp.float32), n))
        expected = n * np.exp(-thr)  # failures expected to clear it: n · P(Exp(1) ≥ t)
        assert expected.mean() == pytest.approx(0.25, rel=0.15), n


def test_paced_threshold_follows_the_schedule_and_the_newest_scores():
    from goaljax import goal as gl

    r = gl.recent_init(1024)
    old, new = np.full(512, 10.0, np.float32), np.linspace(0, 1, 512).astype(np.float32)
    for part in (old, new):  # 512 high scores, then 512 low ones: the imitator learned
        r = gl.recent_push(r, jnp.asarray(part), jnp.ones(512, bool))
    np.testing.assert_array_equal(np.asarray(gl.recent_age(r))[[1023, 0, 512]], [0, 1023, 511])
    assert float(gl.paced_threshold(r, 0.0, 8)) == np.inf and float(gl.paced_threshold(r, -1.0, 8)) == np.inf
    # due 0.25 of 8 failures: eps 1/32, span 4 / eps = 128 newest scores, the k = (1 - eps)(129)th
    t = float(gl.paced_threshold(r, 0.25, 8))
    span = new[-128:]
    want = np.quantile(span, ((1 - 1 / 32) * 129 - 1) / 127)
    assert t == pytest.approx(float(want), rel=1e-5) and t < 1.0  # the old 10s play no part
    assert float(gl.paced_threshold(r, 8.0, 8)) == pytest.approx(float(new[-16:].min()))  # eps 1: all pass


@pytest.mark.timeout(300)
def test_paced_rule_spreads_the_budget_over_the_run():
    from goaljax.config import Config, GoalConfig, RunConfig, resolve_defaults

    g = resolve_defaults(Config(run=RunConfig(total_env_steps=8000), goal=GoalConfig(query_rule="paced"))).goal
    assert (g.query_candidates, g.query_window, g.query_spread, g.query_score) == (16, 1024, 4000, "relative")
    # 24 iterations of 8 envs x 50 steps; budget 20 spread over 32,000 env steps: 0.25 per
    # iteration, ~6 in these 24 besides the first (C = inf before any demo); the absolute
    # rule at t_qry = 0 would spend all 20 in the first 20
    tr = _trainer(confidence="bayesian", query_rule="paced", query_budget=20, query_spread=32000)
    c = jax.jit(tr.init)(jax.random.PRNGKey(0))
    chunk = jax.jit(tr.chunk)
    q, thr = [], []
    for _ in range(8):
        c, m = chunk(c)
        q += list(np.asarray(m["queries"]))
        thr += list(np.asarray(m["query_threshold"]))
    q, thr = np.asarray(q), np.asarray(thr)
    assert 4 <= q.sum() <= 8, q  # on schedule: 0.25 x 24 = 6
    assert np.nonzero(q)[0].max() >= 12  # not all at the start
    assert np.isfinite(thr[1:][q[1:] > 0]).all()  # after the first, each decided on remembered scores
    assert np.isinf(thr).any()  # and none while ahead of schedule


def test_relative_score_is_c_over_the_imitators_c_on_omega():
    """--query_score relative divides C by the mean c on Ω's examples, scored by the same
    D networks: the queried C times that mean is the raw C of the same episode."""
    kw = dict(confidence="bayesian", query_rule="paced", query_budget=5, max_queries_per_iter=4, query_spread=10)
    from goaljax.demos import demo_add

    rel, raw = _trainer(query_score="relative", **kw), _trainer(query_score="raw", **kw)
    c = jax.jit(rel.init)(jax.random.PRNGKey(0))
    eps, s_T = rel.base.collect_states(c.base, jax.random.PRNGKey(1))
    s0 = jax.vmap(rel.base.env.reset_to)(s_T.init_physics, s_T.desired_goal)
    demo, ok = rel.demo_rollout(s0, jax.random.PRNGKey(3))  # Ω holds 3 demos, the imitator is untrained
    c = c.replace(omega=demo_add(c.omega, demo, ok, jnp.arange(ok.shape[0]) < 3))
    assert int(c.omega.size) == 3
    k = jax.random.PRNGKey(2)
    _, m_rel = jax.jit(rel.score_and_query)(c, eps, s_T, k)
    _, m_raw = jax.jit(raw.score_and_query)(c, eps, s_T, k)
    c_om = float(m_rel["conf_omega"])
    assert 0 < c_om < np.inf and np.isnan(float(m_raw["conf_omega"]))
    a, b = np.asarray(m_rel["query_c"]), np.asarray(m_raw["query_c"])
    ok = np.isfinite(a)
    assert ok.any()
    np.testing.assert_allclose(a[ok] * c_om, b[ok], rtol=1e-5)  # the same episodes, the same order


def test_imitator_train_dropout_default_and_effect():
    """MC dropout fits the imitator with its dropout on; quantile and none fit it plainly,
    unless --imitator_train_dropout says otherwise (to compare selection alone)."""
    from goaljax.config import Config, GoalConfig, resolve_defaults
    from goaljax.imitator import Imitator

    for conf, want in (("bayesian", 0.1), ("quantile", 0.0), ("none", 0.0)):
        assert resolve_defaults(Config(goal=GoalConfig(confidence=conf))).goal.imitator_train_dropout == want
    assert resolve_defaults(Config(goal=GoalConfig(confidence="none", imitator_train_dropout=0.3))) \
        .goal.imitator_train_dropout == 0.3
    o, g = jnp.ones((64, 3)), jnp.ones((64, 2))
    a = jnp.zeros((64, 2))
    for p_train in (0.0, 0.5):
        imi = Imitator.make("none", 16, 2, 2, 1e-3, 0.1, 8, p_train)
        params = imi.init(jax.random.PRNGKey(0), 3, 2)
        l1, l2 = (float(imi.loss(params, o, g, a, jax.random.PRNGKey(k))) for k in (1, 2))
        assert (l1 != l2) == (p_train > 0)  # the loss sees dropout masks only when asked
