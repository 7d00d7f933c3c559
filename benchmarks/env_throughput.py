"""Env stepping throughput: ours (jitted, batched) vs gymnasium-robotics vs raw mujoco.batch.

For each task × backend/model × num_envs, in ONE run so that the ratios are fair on a
shared, noisy machine:

* ours: env steps/s of ``jit(scan(vmap(env.step)))`` under uniform random actions
  (compile excluded; the scan is one episode of H steps);
* gym: the gymnasium-robotics env (one env, Python loop, reset every H steps);
* limit: raw ``mujoco.batch`` redoing exactly the physics ``ours`` did (the same start
  states, mocap targets and controls per step, read back from the rollout), ``nstep=20``
  per env step, same simulations and threads, no JAX: the physics ceiling.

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
HAND = ["hand_reach", "hand_block", "hand_egg", "hand_pen"]


def rollout(env, n, record=False):
    """The jitted program timed here: one episode (H steps) of n envs under uniform random
    actions, ``jit(scan(vmap(env.step)))``; it returns the per-step physics rows with
    ``record``, else the success flags."""
    @jax.jit
    def run(s, key):
        def body(s, k):
            a = jax.random.uniform(k, (n, env.action_size), minval=-1.0, maxval=1.0)
            s = jax.vmap(env.step)(s, a)
            return s, s.physics.row if record else s.success

        return jax.lax.scan(body, s, jax.random.split(key, env.episode_length))

    return run


def reset_batch(env, n):
    return jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n))


def ours(env, n, repeats=2):
    """env steps/s of the jitted batched rollout; for native, also the per-step state rows
    of the same rollout (recorded by a second, untimed program)."""
    H = env.episode_length
    s = reset_batch(env, n)
    run = rollout(env, n)
    jax.block_until_ready(run(s, jax.random.PRNGKey(1)))  # compile
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(run(s, jax.random.PRNGKey(2)))
        best = min(best, time.perf_counter() - t)
    rows = None
    if env.physics == "native":
        _, r = rollout(env, n, record=True)(s, jax.random.PRNGKey(2))
        first = np.asarray(env.backend.to_state_row(s.physics))[None]
        rows = np.concatenate([first, np.asarray(env.backend.to_state_row(s.physics.replace(row=r)))])
    return n * H / best, rows


def raw_limit(env, rows, threads):
    """mujoco.batch alone on exactly the work ``ours`` did: for each step t, the state row
    the env started from with the mocap target and controls it applied (read back from
    row t+1), then ``n_substeps`` substeps and, for a blocked gripper, the finger pin +
    ``mj_forward``. No JAX, no observations, no Jacobians: the physics ceiling."""
    from goaljax.envs.physics.base import row_fields

    m = env.mj_model
    H, n = rows.shape[0] - 1, rows.shape[1]
    f = row_fields(m)
    inputs = rows[:-1].copy()
    for k in ("mocap_pos", "mocap_quat", "ctrl"):
        a, b_ = f[k]
        inputs[:, :, a:b_] = rows[1:, :, a:b_]
    b = mujoco.batch.Batch(m, n, nthread=threads)
    pin = np.asarray(env.spec.zero_qpos_after_step, np.int64)
    qpos = b.bind("qpos")
    t = time.perf_counter()
    for i in range(H):
        b.state[:] = inputs[i]
        b.step(nstep=env.spec.n_substeps)
        if len(pin):
            qpos[:, pin] = 0.0
            b.forward()
    return n * H / (time.perf_counter() - t)


def gym_loop(task, steps=2000, horizon=50):
    from benchmarks import gymref

    env = gymref.make(task)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (steps, env.action_space.shape[0]))
    t = time.perf_counter()
    for i in range(steps):
        env.step(acts[i])
        if (i + 1) % horizon == 0:
            env.reset()
    return steps / (time.perf_counter() - t)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default=",".join(TASKS))
    p.add_argument("--envs", default="1,64,512")
    p.add_argument("--threads", type=int, default=0, help="native thread pool (0: all CPUs)")
    p.add_argument("--variants", default="native/reference,native/pruned,mjx/pruned")
    p.add_argument("--mjx_envs", default="1,32",
                   help="num_envs for mjx (XLA:CPU deadlocked on 2 cores with 256 MJX envs; see README, Known problems)")
    args = p.parse_args(argv)
    threads = args.threads or os.cpu_count()
    sizes = [int(x) for x in args.envs.split(",")]
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; "
          f"jax {jax.__version__} ({jax.default_backend()}), mujoco {mujoco.__version__}, threads {threads}\n")
    print("| task | physics / model | envs | ours (env steps/s) | raw mujoco.batch limit | ours / limit | gymnasium 1-env loop | ours / gym |")
    print("|---|---|---|---|---|---|---|---|")
    for task in args.tasks.split(","):
        g = gym_loop(task, horizon=100 if task in HAND[1:] else 50)
        native = {}
        variants = args.variants.split(",")
        for variant in variants:
            physics, model = variant.split("/")
            kw = {"num_threads": threads} if physics == "native" else {}
            env = make(task, physics, model=model, **kw)
            for n in ([int(x) for x in args.mjx_envs.split(",")] if physics == "mjx" else sizes):
                o, rows = ours(env, n, repeats=1 if physics == "mjx" else 2)
                if rows is None:  # mjx: the limit of the same model's native run
                    nat = native.get(model) or make(task, "native", model=model, num_threads=threads)
                    native[model] = nat
                    rows, ref_env = ours(nat, n, repeats=1)[1], nat
                else:
                    native[model], ref_env = env, env
                lim = raw_limit(ref_env, rows, threads)
                print(f"| {task} | {physics} / {model} | {n} | {o:,.0f} | {lim:,.0f} | {o / lim:.2f} | {g:,.0f} | {o / g:.2f} |", flush=True)

if __name__ == "__main__":
    main()
