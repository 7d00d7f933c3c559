"""Trainer throughput: iteration compile time, env steps/s, where the time goes, and the
DDPG update's achieved FLOP/s beside a plain matmul of the same width.

    python -m benchmarks.train_throughput [--task fetch_push] [--num_envs 8] [--batch_size 256]
    python -m benchmarks.train_throughput --algo goal [--confidence bayesian] [--num_dropout_masks 500]

All numbers come from one run; shares are measured by timing each stage as its own
jitted program on the same carry (collect = rollout incl. physics; update = the
n_batches DDPG steps; the rest = store, HER sampling for the normalizer, bookkeeping).
With ``--algo goal`` the GoAL stages are timed too (score+query = confidence of the
candidates, selection, the expert's masked replay and Ω insert; imitator = its masked
fine-tuning steps; store with PGS priorities; the update with the Q-filtered L_e).
The SB3 comparison is ``benchmarks/sb3_compare.py``.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from goaljax import ddpg, replay
from goaljax.config import Config, DDPGConfig, EnvConfig, RunConfig
from goaljax.envs import make
from goaljax.trainer import make_trainer


def timeit(f, *args, repeats=3):
    jax.block_until_ready(f(*args))
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(f(*args))
        best = min(best, time.perf_counter() - t)
    return best


def compiled_trainer(cfg, build):
    """The env, trainer, a carry after 3 iterations (some data in the buffer; for GoAL a
    few demos in Ω), the compiled iteration and its compile time in seconds."""
    env = make(cfg.env.task)
    tr = build(cfg, env)
    c = jax.jit(tr.init)(jax.random.PRNGKey(0))
    t = time.perf_counter()
    compiled = jax.jit(tr.iteration).lower(c).compile()
    compile_s = time.perf_counter() - t
    for _ in range(3):
        c, _ = compiled(c)
    return env, tr, c, compiled, compile_s


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="fetch_push")
    p.add_argument("--num_envs", type=int, default=8)
    p.add_argument("--batch_size", type=int, default=256)
    p.add_argument("--n_batches", type=int, default=40)
    p.add_argument("--algo", default="her", choices=["her", "goal"])
    p.add_argument("--confidence", default="bayesian", choices=["bayesian", "quantile", "none"])
    p.add_argument("--num_dropout_masks", type=int, default=500)
    p.add_argument("--query_candidates", type=int, default=2, help="0: every episode of the iteration")
    p.add_argument("--score_steps", type=int, default=10)
    a = p.parse_args(argv)
    if a.algo == "goal":
        return goal_stages(a)
    cfg = Config(EnvConfig(task=a.task, num_envs=a.num_envs),
                 DDPGConfig(batch_size=a.batch_size, n_batches=a.n_batches, buffer_episodes=2000),
                 RunConfig(eval_every=5))
    env, tr, c, compiled, compile_s = compiled_trainer(cfg, make_trainer)
    t_iter = timeit(lambda c: compiled(c)[0], c)
    t_collect = timeit(jax.jit(lambda c: tr.collect(c, c.key)), c)
    t_update = timeit(jax.jit(lambda c: tr.update(c, c.key)[0]), c)
    steps = a.num_envs * env.episode_length

    # one DDPG update: FLOPs from XLA's cost analysis, time from the clock
    batch = replay.sample(c.buffer, jax.random.PRNGKey(1), a.batch_size, tr.future_p, env.compute_reward)
    d = cfg.ddpg
    upd = jax.jit(lambda p, b: ddpg.update(p, tr.nets, b, c.o_norm, c.g_norm, gamma=tr.gamma, action_l2=d.action_l2,
                                           clip_obs=d.clip_obs, norm_clip=d.norm_clip)[0])
    lowered = upd.lower(c.params, batch).compile()
    flops = (lowered.cost_analysis() or {}).get("flops", float("nan"))
    t_one = timeit(lambda p: lowered(p, batch), c.params, repeats=20)
    # plain matmuls of the hidden width at the same batch
    x = jnp.ones((a.batch_size, d.hidden), jnp.float32)
    w = jnp.ones((d.hidden, d.hidden), jnp.float32) * 0.01
    chain = jax.jit(lambda x: jax.lax.fori_loop(0, 100, lambda i, x: jnp.tanh(x @ w), x))
    t_mm = timeit(chain, x, repeats=5)
    mm_flops = 100 * 2 * a.batch_size * d.hidden * d.hidden

    print(f"task {a.task}, {a.num_envs} envs × H={env.episode_length}, n_batches {a.n_batches}, "
          f"batch {a.batch_size}, physics {env.physics}, jax {jax.__version__}\n")
    print("| what | value |\n|---|---|")
    print(f"| iteration compile time | {compile_s:.1f} s |")
    print(f"| iteration wall time | {1e3 * t_iter:.0f} ms ({steps / t_iter:,.0f} env steps/s) |")
    print(f"| collect (rollout, physics) | {1e3 * t_collect:.0f} ms ({100 * t_collect / t_iter:.0f} %) |")
    print(f"| update (SGD, {a.n_batches} steps) | {1e3 * t_update:.0f} ms ({100 * t_update / t_iter:.0f} %) |")
    rest = t_iter - t_collect - t_update
    print(f"| everything else (store, normalizer, HER, bookkeeping) | {1e3 * rest:.0f} ms ({100 * rest / t_iter:.0f} %) |")
    print(f"| one DDPG update | {1e3 * t_one:.2f} ms, {flops / 1e6:.1f} MFLOP → {flops / t_one / 1e9:.1f} GFLOP/s |")
    print(f"| plain {a.batch_size}×{d.hidden} @ {d.hidden}×{d.hidden} matmul chain | {mm_flops / t_mm / 1e9:.1f} GFLOP/s |")
    print(f"| update / matmul | {(flops / t_one) / (mm_flops / t_mm):.2f} |")


def goal_stages(a):
    from goaljax.config import GoalConfig
    from goaljax.algos import build_trainer

    cfg = Config(EnvConfig(task=a.task, num_envs=a.num_envs),
                 DDPGConfig(batch_size=a.batch_size, n_batches=a.n_batches, buffer_episodes=2000),
                 RunConfig(algo="goal", eval_every=5),
                 GoalConfig(confidence=a.confidence, num_dropout_masks=a.num_dropout_masks,
                            query_candidates=a.query_candidates, score_steps=a.score_steps))
    env, tr, c, compiled, compile_s = compiled_trainer(cfg, build_trainer)
    eps, s_T = jax.jit(lambda c: tr.base.collect_states(c.base, c.base.key))(c)
    k = jax.random.PRNGKey(3)
    stages = {
        "collect (rollout, physics)": jax.jit(lambda c: tr.base.collect_states(c.base, c.base.key)[0]),
        "score + query (confidence, expert replay, Ω)": jax.jit(lambda c: tr.score_and_query(c, eps, s_T, k)[0]),
        f"imitator ({cfg.goal.imitator_steps} masked steps)": jax.jit(lambda c: tr.train_imitator(c, k)[0]),
        "store (+ PGS priorities)": jax.jit(lambda c: tr.store(c, eps, k)),
        f"update ({a.n_batches} steps, + L_e, Q-filter)": jax.jit(lambda c: tr.update(c, k)[0]),
    }
    t_iter = timeit(lambda c: compiled(c)[0], c)
    times = {name: timeit(f, c) for name, f in stages.items()}
    n_cand = a.query_candidates or a.num_envs  # 0: every (failed) episode is scored
    n_steps = a.score_steps or env.episode_length
    conf_only = jax.jit(lambda c: tr.confidence_of(
        c, eps.obs[:n_cand, :n_steps].reshape(-1, env.observation_size),
        jnp.repeat(eps.g[:n_cand], n_steps, 0), k)[0])
    t_conf = timeit(conf_only, c)
    steps = a.num_envs * env.episode_length
    print(f"GoAL ({a.confidence}, D={a.num_dropout_masks}, {n_cand} candidates × "
          f"{a.score_steps or env.episode_length} steps), task {a.task}, {a.num_envs} envs × H={env.episode_length}, "
          f"n_batches {a.n_batches}, batch {a.batch_size}, physics {env.physics}, jax {jax.__version__}\n")
    print("| stage | time | share of iteration |\n|---|---|---|")
    print(f"| iteration (compiled once: {compile_s:.1f} s) | {1e3 * t_iter:.0f} ms ({steps / t_iter:,.0f} env steps/s) | 100 % |")
    for name, tt in times.items():
        print(f"| {name} | {1e3 * tt:.0f} ms | {100 * tt / t_iter:.0f} % |")
    print(f"| of which the confidence c(s, g) alone | {1e3 * t_conf:.0f} ms | {100 * t_conf / t_iter:.1f} % |")


if __name__ == "__main__":
    main()
