"""Scaling over devices: trainer env steps/s with the seeds sharded over 1..N devices.

Each device count runs in its own process (on CPU, ``XLA_FLAGS=
--xla_force_host_platform_device_count=N`` splits the host into N devices; on a GPU box
the real ones are used), the same task, seeds and settings; after a compile and one
warm-up chunk it times ``--chunks`` chunks. Ratios are against 1 device in the same run.
On CPU the ratio is bounded by the cores: the one-device program already uses them
through XLA's and MuJoCo's thread pools.

    python -m benchmarks.devices [--task fetch_reach] [--num_seeds 4] [--max_devices 4]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

CHILD = """
import json, sys, time
import jax
from goaljax import sharding
from goaljax.algos import build_trainer
from goaljax.config import Config, DDPGConfig, EnvConfig, RunConfig, validate
from goaljax.envs import make
a = json.loads(sys.argv[1])
cfg = validate(Config(EnvConfig(task=a["task"], num_envs=a["num_envs"]), DDPGConfig(n_batches=a["n_batches"]),
                      RunConfig(algo="her", eval_every=a["eval_every"], eval_episodes=10, num_seeds=a["num_seeds"])))
env = make(a["task"], "auto")
tr = build_trainer(cfg, env)
n = a["devices"]
init, chunk = sharding.seed_parallel(tr.init, n), sharding.seed_parallel(tr.chunk, n)
c = init(sharding.place(jax.numpy.stack([jax.random.PRNGKey(s) for s in range(a["num_seeds"])]), n))
t = time.perf_counter(); c, m = chunk(c); jax.block_until_ready(m); compile_s = time.perf_counter() - t
c, m = chunk(c); jax.block_until_ready(m)
t = time.perf_counter()
for _ in range(a["chunks"]):
    c, m = chunk(c)
jax.block_until_ready(m)
dt = time.perf_counter() - t
steps = a["chunks"] * a["eval_every"] * a["num_envs"] * env.episode_length * a["num_seeds"]
print(json.dumps({"devices": n, "platform": jax.local_devices()[0].platform, "compile_s": compile_s,
                  "env_steps_per_s": steps / dt, "seconds": dt}))
"""


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="fetch_reach")
    p.add_argument("--num_envs", type=int, default=8)
    p.add_argument("--num_seeds", type=int, default=4)
    p.add_argument("--n_batches", type=int, default=40)
    p.add_argument("--eval_every", type=int, default=5)
    p.add_argument("--chunks", type=int, default=3)
    p.add_argument("--max_devices", type=int, default=4)
    a = p.parse_args(argv)
    counts = [n for n in (1, 2, 4, 8, 16, 32) if n <= a.max_devices and a.num_seeds % n == 0]
    out = []
    for n in counts:
        env = dict(os.environ)  # the flag splits only the CPU platform: a GPU box uses its GPUs
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={n}").strip()
        args = {**vars(a), "devices": n}
        r = subprocess.run([sys.executable, "-c", CHILD, json.dumps(args)], capture_output=True, text=True, env=env)
        if r.returncode != 0:
            sys.exit(f"error: {n} devices: {r.stderr.strip().splitlines()[-1]}")
        out.append(json.loads(r.stdout.strip().splitlines()[-1]))
        base = out[0]["env_steps_per_s"]
        o = out[-1]
        print(f"{o['devices']:>2} {o['platform']} device(s): {o['env_steps_per_s']:>9,.0f} env steps/s "
              f"({o['env_steps_per_s'] / base:.2f}x of 1), compile {o['compile_s']:.1f} s", flush=True)
    print(f"{a.task}, {a.num_seeds} seeds x {a.num_envs} envs, {a.n_batches} updates per iteration, "
          f"{a.chunks} chunks of {a.eval_every} iterations timed, on {os.cpu_count()} CPU cores")


if __name__ == "__main__":
    main()
