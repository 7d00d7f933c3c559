"""MJX env stepping at scale, beside MuJoCo C on the same machine, in one run.

For each task: the native backend (MuJoCo C through the jitted graph, pinned to the
host CPU) and raw ``mujoco.batch`` on the same work, at ``--native_envs``; then MJX on the
default device (a GPU where there is one) at each size of ``--envs``, doubling the work
until a size runs out of memory or its compile plus run would pass ``--budget_s``. Each
row: compile seconds, env steps/s of one episode of ``jit(scan(vmap(env.step)))`` under
uniform random actions (best of ``--repeats``), and the ratio to the native backend and
to raw MuJoCo C measured a moment before. The pruned model throughout (the one MJX
loads).

    python -m benchmarks.mjx_scale [--tasks fetch_push,hand_block] [--envs 1024,4096,16384,65536]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax
import numpy as np

from benchmarks.env_throughput import ours, raw_limit, reset_batch, rollout
from goaljax.envs import make


def mjx_rate(env, n, repeats):
    """(compile seconds, env steps/s) of env_throughput's rollout of n MJX envs on the
    default device (one episode; compile = the first call minus the best timed one)."""
    H = env.episode_length
    run, s = rollout(env, n), reset_batch(env, n)
    t = time.perf_counter()
    jax.block_until_ready(run(s, jax.random.PRNGKey(1)))  # compile and a first run
    first = time.perf_counter() - t
    best = np.inf
    for i in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(run(s, jax.random.PRNGKey(2 + i)))
        best = min(best, time.perf_counter() - t)
    return max(first - best, 0.0), n * H / best


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default="fetch_push,hand_block")
    p.add_argument("--envs", default="1024,4096,16384,65536", help="MJX batch sizes, in increasing order")
    p.add_argument("--native_envs", type=int, default=512, help="batch of the native and raw MuJoCo C baselines")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--budget_s", type=float, default=120.0,
                   help="per task: skip a size once the previous size's compile time plus its run time scaled "
                        "by the size (the estimate for this one) passes this")
    p.add_argument("--jsonl", default=None, help="also append one JSON line per row here")
    a = p.parse_args(argv)
    sizes = [int(x) for x in a.envs.split(",")]
    if sizes != sorted(sizes) or min(sizes) < 1:
        p.error(f"--envs must be increasing positive sizes, got {a.envs}")
    cpu = jax.devices("cpu")[0]
    dev = jax.devices()[0]
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; jax {jax.__version__}, "
          f"MJX on {dev.device_kind} ({dev.platform}); native on the CPU with {os.cpu_count()} threads\n")
    print("| task | backend | envs | compile (s) | env steps/s | / native | / raw MuJoCo C |")
    print("|---|---|---|---|---|---|---|")

    def emit(row):
        nat, lim = row.get("native"), row.get("raw")
        sps = row.get("steps_per_s")
        cell = lambda v, f: "—" if v is None else f.format(v)
        print(f"| {row['task']} | {row['backend']} | {row['envs']:,} | {cell(row.get('compile_s'), '{:.1f}')} | "
              f"{cell(sps, '{:,.0f}') if 'error' not in row else row['error']} | "
              f"{cell(sps / nat if sps and nat else None, '{:.2f}')} | {cell(sps / lim if sps and lim else None, '{:.2f}')} |",
              flush=True)
        if a.jsonl:
            with open(a.jsonl, "a") as f:
                f.write(json.dumps(row) + "\n")

    for task in a.tasks.split(","):
        with jax.default_device(cpu):
            nat_env = make(task, "native", model="pruned")
            nat, rows = ours(nat_env, a.native_envs)
            lim = raw_limit(nat_env, rows, 0)
        emit({"task": task, "backend": "native (MuJoCo C in the graph)", "envs": a.native_envs, "steps_per_s": nat,
              "native": nat, "raw": lim})
        emit({"task": task, "backend": "raw mujoco.batch", "envs": a.native_envs, "steps_per_s": lim,
              "native": nat, "raw": lim})
        env = make(task, "mjx", model="pruned")
        prev = None  # (n, compile seconds, seconds of one timed episode) of the last size run
        for n in sizes:
            row = {"task": task, "backend": f"mjx ({dev.platform})", "envs": n, "native": nat, "raw": lim}
            est = None if prev is None else prev[1] + (1 + a.repeats) * prev[2] * n / prev[0]
            if est is not None and est > a.budget_s:
                emit({**row, "error": f"skipped (~{est:.0f} s > --budget_s)"})
                continue
            try:
                comp, sps = mjx_rate(env, n, a.repeats)
            except Exception as e:  # out of device memory, most likely: report it and stop growing
                emit({**row, "error": f"failed: {type(e).__name__}: {str(e).splitlines()[0][:80]}"})
                break
            emit({**row, "compile_s": comp, "steps_per_s": sps})
            prev = (n, comp, n * env.episode_length / sps)


if __name__ == "__main__":
    main()
