"""Does selecting by confidence teach the imitator faster than selecting at random?

GoAL's selection is an active-learning bet: a demo toward the goal of the failed
episode the imitator is least sure about should improve the imitator (and so L_e and
PGS) more than a demo toward a random failure. This probe tests the bet with the RL
agent taken out, on point2d with its scripted expert:

* candidates: each round, ``--candidates`` episodes of the untrained, exploring DDPG
  policy (they all fail: point2d's goals are far from where the agent starts), scored
  as GoAL scores them (C = mean c over ``score_steps`` steps, Eq. 3);
* one demo per round, toward the goal of the highest-C candidate (``max_c``) or of a
  random one (``random``), replayed by the expert from the episode's initial state and
  added to Ω; then ``--steps`` imitator steps on Ω (relabeled within the window N);
* after each round, the imitator's error against the expert on a fixed test set of
  (s, g) drawn from the same kind of episodes: mean ||f(s, g) − a*(s, g)||², and after
  rounds 1, 5, 10 and 20 the Spearman correlation of C with that error per test
  episode (is C informative?).

Both strategies see the same candidates and the same keys in every round of a seed.

    python -m experiments.active_imitator [--confidence bayesian] [--seeds 5] [--rounds 20]
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np


def build(confidence: str, dropout: float, masks: int, train_dropout: float | None):
    from goaljax.algos import build_trainer
    from goaljax.config import Config, DDPGConfig, EnvConfig, GoalConfig, RunConfig
    from goaljax.envs import make

    cfg = Config(EnvConfig(task="point2d", num_envs=8), DDPGConfig(buffer_episodes=64),
                 RunConfig(algo="goal", eval_every=1),
                 GoalConfig(expert="scripted", confidence=confidence, dropout=dropout, num_dropout_masks=masks,
                            imitator_train_dropout=train_dropout, query_budget=64))
    return build_trainer(cfg, make("point2d", "native"))


RHO_ROUNDS = (0, 4, 9, 19)  # rounds after which Spearman(C, error) is measured


def spearman(a, b):
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1])


def run(args, seed: int) -> dict:
    from goaljax.demos import demo_add

    tr = build(args.confidence, args.dropout, args.masks, args.train_dropout)
    e = tr.base.env
    c0 = jax.jit(tr.init)(jax.random.PRNGKey(seed))

    @jax.jit
    def candidates(c, key):  # episodes of the exploring, untrained policy
        eps, s_T = tr.base.rollout_states(c.base, key, args.candidates, lambda o, g, k: tr.base.explore(c.base, o, g, k))
        return eps, s_T

    @jax.jit
    def episode_c(c, eps, key):  # C as GoAL scores it (Eq. 3), on the same steps
        return tr.episode_confidence(c, eps.obs, eps.g, key)[0]

    @jax.jit
    def episode_err(c, eps):  # the imitator's error against the expert, on the same steps
        o, g = tr.score_inputs(eps.obs, eps.g)
        no, ng = tr.base.normalize_inputs(c.base, o, g)
        f = tr.imitator.act(c.imitator, no, ng)
        a = jax.vmap(lambda oi, gi: tr.demonstrator(oi, gi, jax.random.PRNGKey(0)))(o, g)
        return jnp.sum((f - a) ** 2, -1).reshape(eps.g.shape[0], -1).mean(1)

    @jax.jit
    def add_and_fit(c, eps, s_T, i, key):
        s0 = jax.vmap(e.reset_to)(jax.tree.map(lambda x: x[i][None], s_T.init_physics), eps.g[i][None])
        demo, ok = tr.demo_rollout(s0, key)
        om = demo_add(c.omega, demo, ok, jnp.ones(1, bool))
        c = c.replace(omega=om, owed=jnp.asarray(args.steps, jnp.int32))

        def body(c, k):
            return tr.train_imitator(c, k)[0], None

        n_calls = -(-args.steps // tr.gc.imitator_steps)
        c, _ = jax.lax.scan(body, c, jax.random.split(jax.random.fold_in(key, 1), n_calls))
        return c, ok[0]

    test_eps, _ = candidates(c0, jax.random.PRNGKey(10_000 + seed))
    for _ in range(args.test_batches - 1):
        more, _ = candidates(c0, jax.random.PRNGKey(20_000 + seed + _))
        test_eps = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), test_eps, more)
    out = {"seed": seed}
    for strategy in ("max_c", "random"):
        c = c0
        errs, rhos, oks = [], [], []
        for r in range(args.rounds):
            k = jax.random.fold_in(jax.random.PRNGKey(seed), r)
            k_cand, k_conf, k_pick, k_fit, k_test = jax.random.split(k, 5)
            eps, s_T = candidates(c0, k_cand)
            if strategy == "max_c" and r > 0:  # before any demo C is undefined (GoAL: +inf, any)
                i = int(jnp.argmax(episode_c(c, eps, k_conf)))
            else:
                i = int(jax.random.randint(k_pick, (), 0, args.candidates))
            c, ok = add_and_fit(c, eps, s_T, i, k_fit)
            err = np.asarray(episode_err(c, test_eps))
            errs.append(float(err.mean()))
            oks.append(float(ok))
            if r in RHO_ROUNDS:  # scoring every test episode with D networks is the costly part
                rhos.append(spearman(np.asarray(episode_c(c, test_eps, k_test)), err))
        out[strategy] = {"error": errs, "rho_c_error": rhos, "demo_success": float(np.mean(oks))}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--confidence", default="bayesian", choices=["bayesian", "quantile"])
    p.add_argument("--dropout", type=float, default=0.1)
    p.add_argument("--train_dropout", type=float, default=None, help="default: --dropout for bayesian, 0 otherwise")
    p.add_argument("--masks", type=int, default=500)
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--rounds", type=int, default=20)
    p.add_argument("--candidates", type=int, default=16)
    p.add_argument("--steps", type=int, default=400, help="imitator steps after each demo")
    p.add_argument("--test_batches", type=int, default=8, help="test episodes: this many x --candidates")
    p.add_argument("--out", default=None, help="append the result as one JSON line here")
    a = p.parse_args(argv)
    t0 = time.time()
    runs = [run(a, s) for s in range(a.seeds)]
    res = {"args": vars(a), "wall_s": round(time.time() - t0, 1), "runs": runs}
    err = {s: np.asarray([r[s]["error"] for r in runs]) for s in ("max_c", "random")}
    print(f"point2d imitator, {a.confidence} (dropout {a.dropout}, D={a.masks}), {a.seeds} seeds, "
          f"{a.candidates} candidates, {a.steps} steps per demo; mean ||f - a*||^2 on the test episodes:")
    print("| demos | max C | random | max C - random (mean +- SD over seeds) | Spearman(C, error): max C run / random run |")
    print("|---|---|---|---|---|")
    for r in sorted({0, 1, 2, 4, 9, 14, a.rounds - 1}):
        if r >= a.rounds:
            continue
        d = err["max_c"][:, r] - err["random"][:, r]
        rho = "-"
        if r in RHO_ROUNDS:
            j = [x for x in RHO_ROUNDS if x < a.rounds].index(r)
            rho = " / ".join(f"{np.mean([x[s]['rho_c_error'][j] for x in runs]):.2f}" for s in ("max_c", "random"))
        print(f"| {r + 1} | {err['max_c'][:, r].mean():.4f} | {err['random'][:, r].mean():.4f} | "
              f"{d.mean():+.4f} +- {d.std():.4f} | {rho} |")
    print(f"({res['wall_s']} s)")
    if a.out:
        with open(a.out, "a") as f:
            f.write(json.dumps(res) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
