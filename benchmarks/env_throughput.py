"""Env stepping throughput: ours (jitted, batched) vs gymnasium-robotics vs raw mujoco.batch.

For each task × backend/model × num_envs, in ONE run so that the ratios are fair on a
shared, noisy machine:

* ours: env steps/s of ``jit(scan(vmap(env.step)))`` under uniform random actions
  (compile excluded; the scan is one episode of H steps);
* gym: the gymnasium-robotics env (one env, Python loop, reset every H steps);
* limit: raw ``mujoco.batch`` stepping of the same compiled model, ``nstep=20`` per env
  step, same number of simulations and threads, no JAX at all: the physics ceiling.

    python -m benchmarks.env_throughput [--tasks ...] [--envs 1,64,512] [--threads 0]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import jax
import mujoco
import mujoco.batch
import numpy as np

from goaljax.envs import make

TASKS = ["fetch_reach", "fetch_push", "fetch_pick_place", "fetch_slide"]


def ours(env, n, repeats=2):
    H = env.episode_length

    @jax.jit
    def run(s, key):
        def body(s, k):
            a = jax.random.uniform(k, (n, env.action_size), minval=-1.0, maxval=1.0)
            s = jax.vmap(env.step)(s, a)
            return s, s.success

        return jax.lax.scan(body, s, jax.random.split(key, H))

    s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n))
    jax.block_until_ready(run(s, jax.random.PRNGKey(1)))  # compile
    best = np.inf
    for r in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(run(s, jax.random.PRNGKey(2 + r)))
        best = min(best, time.perf_counter() - t)
    return n * H / best


def raw_limit(model, n, threads, n_substeps=20, steps=50):
    b = mujoco.batch.Batch(model, n, nthread=threads)
    b.forward()
    b.step(nstep=n_substeps)
    t = time.perf_counter()
    for _ in range(steps):
        b.step(nstep=n_substeps)
    return n * steps / (time.perf_counter() - t)


def gym_loop(task, steps=2000):
    from benchmarks import gymref

    env = gymref.make(task)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (steps, 4))
    t = time.perf_counter()
    for i in range(steps):
        env.step(acts[i])
        if (i + 1) % 50 == 0:
            env.reset()
    return steps / (time.perf_counter() - t)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default=",".join(TASKS))
    p.add_argument("--envs", default="1,64,512")
    p.add_argument("--threads", type=int, default=0, help="native thread pool (0: all CPUs)")
    p.add_argument("--variants", default="native/reference,native/pruned,mjx/pruned")
    args = p.parse_args(argv)
    threads = args.threads or os.cpu_count()
    sizes = [int(x) for x in args.envs.split(",")]
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; "
          f"jax {jax.__version__} ({jax.default_backend()}), mujoco {mujoco.__version__}, threads {threads}\n")
    print("| task | physics / model | envs | ours (env steps/s) | raw mujoco.batch limit | ours / limit | gymnasium 1-env loop | ours / gym |")
    print("|---|---|---|---|---|---|---|---|")
    for task in args.tasks.split(","):
        g = gym_loop(task)
        for variant in args.variants.split(","):
            physics, model = variant.split("/")
            env = make(task, physics, model=model, num_threads=threads) if physics == "native" else make(task, physics, model=model)
            for n in sizes:
                o = ours(env, n, repeats=1 if physics == "mjx" else 2)
                lim = raw_limit(env.mj_model, n, threads)
                print(f"| {task} | {physics} / {model} | {n} | {o:,.0f} | {lim:,.0f} | {o / lim:.2f} | {g:,.0f} | {o / g:.2f} |", flush=True)


if __name__ == "__main__":
    main()
