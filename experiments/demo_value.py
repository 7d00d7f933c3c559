"""What is one more demonstration worth to the agent, and does C predict it?

GoAL queries the failed episode whose imitator confidence C (Eq. 3) is highest (or
above t_qry), betting that a demo where the imitator is unsure teaches the *agent* most.
This probe measures that bet directly, with the agent in: on point2d (the scripted
demonstrator), per seed

1. train GoAL as usual (absolute rule) until ``--demos`` demos are in Ω and
   ``--warmup`` iterations have passed, then stop querying;
2. roll out ``--candidates`` episodes of the exploring policy from that carry and score
   the failed ones with C, as GoAL scores them (``score_steps`` steps, the same D
   networks or quantile heads);
3. branch the carry: one branch per candidate, with that candidate's demo (the expert
   from the episode's own initial state toward its goal) put in Ω exactly as a query
   would (the imitator owes its epochs), plus one branch with no demo; every branch then
   trains ``--iterations`` more iterations with no further queries, each with
   ``--replicates`` continuation keys (the same keys in every branch: common random
   numbers), all branches in one vmapped program;
4. evaluate every branch on the same ``--eval_episodes`` goals. The value of candidate m
   is its success minus the no-demo branch's, averaged over the replicates.

Reported per seed: Spearman(C, value) over the candidates, the value of the demo
GoAL would pick (highest C), the mean value (what a random pick gets on average), the
best value (an oracle's pick), and the replicate SD of a branch's success (how much of a
value is training noise).

    python -m experiments.demo_value --confidence quantile --train_dropout 0 \
        --out experiments/results/demo_value/results.jsonl
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np


def build(a):
    from goaljax.algos import build_trainer
    from goaljax.config import Config, EnvConfig, GoalConfig, RunConfig
    from goaljax.envs import make

    cfg = Config(EnvConfig(task="point2d", num_envs=8),
                 run=RunConfig(algo="goal", eval_every=1, eval_episodes=a.eval_episodes),
                 goal=GoalConfig(expert="scripted", confidence=a.confidence, imitator_train_dropout=a.train_dropout,
                                 query_budget=a.demos + 1, query_rule="absolute"))
    return build_trainer(cfg, make("point2d", "native"))


def spearman(a, b):
    """Spearman's rho with tied values given their mean rank (NaN if either is constant)."""
    from scipy.stats import spearmanr

    return float(spearmanr(a, b).statistic)


def run(a, tr, fns, seed: int) -> dict:
    warm, score, branch = fns
    c = jax.jit(tr.init)(jax.random.PRNGKey(seed))
    c = c.replace(budget_left=jnp.asarray(a.demos, jnp.int32))  # Ω holds demos + 1: one slot for the branch
    c = warm(c)
    assert int(c.budget_left) == 0 and int(c.omega.size) == a.demos, (int(c.budget_left), int(c.omega.size))
    C, failed, demo, ok = score(c, jax.random.PRNGKey(10_000 + seed))
    C, failed, ok = np.asarray(C), np.asarray(failed), np.asarray(ok)
    idx = np.flatnonzero(failed)[: a.max_branches]
    n = len(idx)
    if n == 0:
        raise SystemExit(f"seed {seed}: none of the {a.candidates} candidate episodes failed; nothing to branch on")
    # branch b < max_branches: candidate idx[b]'s demo (padded with the last one, so that
    # every seed runs the same compiled shape); the last branch: no demo; each × replicates
    nb = a.max_branches
    pad = np.concatenate([idx, np.full(nb - n, idx[-1])])
    mask = np.zeros((nb + 1, a.candidates), bool)
    mask[np.arange(nb), pad] = True
    masks = np.repeat(mask, a.replicates, 0)
    reps = np.tile(np.arange(a.replicates), nb + 1)  # one key index per row of masks
    succ = np.asarray(branch(c, demo, ok, jnp.asarray(masks), jnp.asarray(reps, jnp.int32), seed))  # (B, evals)
    succ = succ.reshape(nb + 1, a.replicates, -1)
    succ = np.concatenate([succ[:n], succ[nb:]])  # the padding dropped: n candidates, then no demo
    value = succ[:n].mean(1) - succ[n].mean(0)  # (n, evals)
    last = value[:, -1]
    cs = C[idx]
    pick = int(np.argmax(cs))
    return {"seed": seed, "n_failed": int(failed.sum()), "n_branches": n, "C": cs.tolist(),
            "demo_ok": ok[idx].tolist(), "success": succ.tolist(),
            "value_final": last.tolist(), "no_demo": float(succ[n, :, -1].mean()),
            "spearman": spearman(cs, last) if n > 2 and np.ptp(last) > 0 else None,
            "picked": float(last[pick]), "mean": float(last.mean()), "best": float(last.max()),
            "picked_rank": int((last > last[pick]).sum()),  # candidates better than GoAL's pick
            "replicate_sd": float(succ[:, :, -1].std(1, ddof=1).mean())}


def compile_fns(a, tr):
    from goaljax.demos import demo_add
    from goaljax.trainer import SEED_AXIS

    @jax.jit
    def warm(c):
        return jax.lax.scan(tr.iteration, c, None, a.warmup)[0]

    @jax.jit
    def score(c, key):
        k_col, k_conf, k_demo = jax.random.split(key, 3)
        eps, s_T = tr.base.rollout_states(c.base, k_col, a.candidates,
                                          lambda o, g, k: tr.base.explore(c.base, o, g, k))
        C = tr.episode_confidence(c, eps.obs, eps.g, k_conf)[0]  # Eq. 3
        s0 = jax.vmap(tr.base.env.reset_to)(s_T.init_physics, eps.g)
        demo, ok = tr.demo_rollout(s0, k_demo)  # every candidate's demo, from its own start
        return C, s_T.success < 0.5, demo, ok

    def one_branch(c, demo, ok, mask, rep, seed):
        om = demo_add(c.omega, demo, ok, mask)
        c = c.replace(omega=om, owed=c.owed + tr.owed_for(om, mask.sum().astype(jnp.int32)))
        key = jax.random.fold_in(jax.random.PRNGKey(20_000 + seed), rep)
        c = c.replace(base=c.base.replace(key=key))
        k_eval = jax.random.PRNGKey(30_000 + seed)  # the same goals for every branch

        def step(c, _):
            c = jax.lax.scan(tr.iteration, c, None, a.eval_every)[0]
            return c, tr.base.evaluate(c.base, k_eval)

        _, s = jax.lax.scan(step, c, None, a.iterations // a.eval_every)
        return s

    @jax.jit
    def branch(c, demo, ok, masks, reps, seed):
        return jax.vmap(one_branch, in_axes=(None, None, None, 0, 0, None), axis_name=SEED_AXIS)(
            c, demo, ok, masks, reps, seed)

    return warm, score, branch


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--confidence", default="bayesian", choices=["bayesian", "quantile"])
    p.add_argument("--train_dropout", type=float, default=0.1,
                   help="the imitator's training dropout (0.1: bayesian's; quantile's own default is 0)")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--demos", type=int, default=4, help="demos in Ω before the branch")
    p.add_argument("--warmup", type=int, default=8, help="iterations before the branch (>= --demos)")
    p.add_argument("--candidates", type=int, default=32, help="episodes rolled out; the failed ones branch")
    p.add_argument("--max_branches", type=int, default=12)
    p.add_argument("--replicates", type=int, default=3)
    p.add_argument("--iterations", type=int, default=10, help="iterations after the branch")
    p.add_argument("--eval_every", type=int, default=5)
    p.add_argument("--eval_episodes", type=int, default=400)
    p.add_argument("--out", default=None, help="append the result as one JSON line here")
    a = p.parse_args(argv)
    if a.warmup < a.demos:
        p.error(f"--warmup {a.warmup} < --demos {a.demos}: the absolute rule queries once per iteration")
    t0 = time.time()
    tr = build(a)
    fns = compile_fns(a, tr)
    runs = []
    for s in range(a.seeds):
        r = run(a, tr, fns, s)
        runs.append(r)
        print(f"seed {s}: {r['n_branches']} branches, no demo {r['no_demo']:.3f}; value of GoAL's pick "
              f"{r['picked']:+.3f}, mean {r['mean']:+.3f}, best {r['best']:+.3f}; Spearman(C, value) "
              f"{r['spearman'] if r['spearman'] is not None else float('nan'):+.2f}; replicate SD {r['replicate_sd']:.3f} ({time.time() - t0:.0f} s)", flush=True)
    res = {"args": vars(a), "wall_s": round(time.time() - t0, 1), "runs": runs}
    f = lambda k: np.asarray([np.nan if r[k] is None else r[k] for r in runs], float)
    print(f"point2d, {a.confidence}, {a.demos} demos in Ω, {a.warmup} iterations, then {a.iterations} "
          f"iterations per branch, {a.seeds} seeds: value of GoAL's pick {f('picked').mean():+.3f} +- "
          f"{f('picked').std():.3f}, random pick {f('mean').mean():+.3f} +- {f('mean').std():.3f}, oracle "
          f"{f('best').mean():+.3f}; Spearman(C, value) {np.nanmean(f('spearman')):+.2f} +- {np.nanstd(f('spearman')):.2f}; "
          f"({res['wall_s']} s)")
    if a.out:
        with open(a.out, "a") as fh:
            fh.write(json.dumps(res) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
