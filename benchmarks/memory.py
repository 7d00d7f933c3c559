"""Memory over a long run: the resident set size of ``python -m goaljax.train`` per chunk.

Runs the real command (metrics, snapshots, checkpoints every chunk) as a child process and
reads its RSS from /proc after each chunk it logs. The replay buffer is allocated up front,
so after the first chunks (compilation, first checkpoint) RSS should stay flat; a leak shows
as steady growth per chunk.

    python -m benchmarks.memory [--chunks 100] [-- extra train flags]

Prints RSS at chunk 1, 10, 50 and the last, the growth per chunk fitted over the second
half, and writes one JSON line per chunk with ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from goaljax.cli import parse
from goaljax.envs import TASKS

DEFAULT = ["--task", "fetch_reach", "--algo", "her", "--num_envs", "8", "--eval_every", "2", "--eval_episodes", "10",
           "--n_batches", "10", "--checkpoint_every", "1"]


def rss_mib(pid: int) -> float:
    for ln in open(f"/proc/{pid}/status"):
        if ln.startswith("VmRSS:"):
            return int(ln.split()[1]) / 1024
    raise RuntimeError("no VmRSS")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--chunks", type=int, default=100)
    p.add_argument("--out", default=None, help="one JSON line per chunk")
    p.add_argument("extra", nargs="*", help="train flags after --, replacing the defaults")
    a = p.parse_args(argv)
    flags = a.extra or DEFAULT
    d = tempfile.mkdtemp(prefix="goaljax-mem-")
    cmd = [sys.executable, "-m", "goaljax.train", *flags, "--logdir", os.path.join(d, "run")]
    cfg, _ = parse(flags)  # --total_env_steps counts iterations per chunk x envs x H
    per_chunk = cfg.run.eval_every * cfg.env.num_envs * TASKS[cfg.env.task].episode_length
    cmd += ["--total_env_steps", str(a.chunks * per_chunk)]
    print(" ".join(cmd), flush=True)
    proc = subprocess.Popen(cmd, stderr=subprocess.DEVNULL)
    metrics = os.path.join(d, "run", "metrics.jsonl")
    seen, samples, t0 = 0, [], time.time()
    while proc.poll() is None:
        n = open(metrics).read().count("\n") if os.path.exists(metrics) else 0
        if n > seen:
            seen = n
            try:
                samples.append((n, rss_mib(proc.pid), time.time() - t0))
            except (OSError, RuntimeError):
                break
        time.sleep(0.05)
    proc.wait()
    if proc.returncode != 0 or not samples:
        sys.exit(f"error: the run exited with {proc.returncode} after {seen} chunks")
    c, r, _ = map(np.asarray, zip(*samples))
    half = c >= c.max() / 2
    slope = np.polyfit(c[half], r[half], 1)[0] if half.sum() > 2 else float("nan")
    at = lambda k: r[np.argmin(np.abs(c - k))]
    print(f"RSS (MiB) at chunk 1: {at(1):.0f}, 10: {at(10):.0f}, 50: {at(50):.0f}, {int(c[-1])}: {r[-1]:.0f}; "
          f"max {r.max():.0f}; growth over the second half {slope * 1024:.1f} KiB per chunk "
          f"({len(samples)} samples, {time.time() - t0:.0f} s)")
    if a.out:
        with open(a.out, "w") as f:
            for ci, ri, ti in samples:
                f.write(json.dumps({"chunk": int(ci), "rss_mib": round(float(ri), 1), "t_s": round(float(ti), 1)}) + "\n")


if __name__ == "__main__":
    main()
