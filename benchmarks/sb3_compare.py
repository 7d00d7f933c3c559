"""Training throughput: our jitted DDPG+HER trainer vs Stable-Baselines3 DDPG+HER, same ratio.

    pip install -e '.[sb3]'        # stable-baselines3 + torch (CPU), benchmark-only extra
    python -m benchmarks.sb3_compare [--task fetch_push] [--rounds 2]

Both learners run the same algorithm at the same update ratio and batch: 40 gradient
steps of batch 256 per 400 env steps (the trainer's default: 8 envs × H = 50 per
iteration), actor and critic 3 × 256 ReLU, HER future k = 4, Adam 1e-3. Ours is one
compiled iteration (native MuJoCo physics on a thread pool, 8 envs batched); SB3 steps
the gymnasium-robotics env one step at a time in Python (1 env, train_freq 400 steps,
gradient_steps 40). The rounds alternate ours / SB3 so that machine noise hits both;
the ratio is printed per round. Warm-up (compilation, SB3's learning_starts) is excluded.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


class _Ours:
    def __init__(self, task: str, threads: int):
        import jax

        from goaljax.config import Config, DDPGConfig, EnvConfig, RunConfig
        from goaljax.envs import make
        from goaljax.trainer import make_trainer

        cfg = Config(EnvConfig(task=task, num_envs=8, num_threads=threads), DDPGConfig(buffer_episodes=2000, batch_size=256, n_batches=40),
                     RunConfig(algo="her", eval_every=1))
        self.env = make(task, "native", num_threads=threads)
        tr = make_trainer(cfg, self.env)
        self.it = jax.jit(tr.iteration)
        self.c = jax.jit(tr.init)(jax.random.PRNGKey(0))
        for _ in range(2):  # compile, then one warm iteration
            self.c, _ = self.it(self.c)
        jax.block_until_ready(self.c)

    def rate(self, iters: int) -> float:
        import jax

        t = time.perf_counter()
        for _ in range(iters):
            self.c, _ = self.it(self.c)
        jax.block_until_ready(self.c)
        return iters * 8 * self.env.episode_length / (time.perf_counter() - t)


class _Sb3:
    def __init__(self, task: str, threads: int):
        import torch
        from stable_baselines3 import DDPG, HerReplayBuffer
        from stable_baselines3.common.noise import NormalActionNoise

        from benchmarks import gymref

        torch.set_num_threads(threads)
        import gymnasium

        env = gymref.make(task)
        if not isinstance(env, gymnasium.wrappers.TimeLimit):
            env = gymnasium.wrappers.TimeLimit(env, 50)  # SB3's HER needs episode ends
        n = env.action_space.shape[0]
        self.model = DDPG(
            "MultiInputPolicy", env, learning_rate=1e-3, buffer_size=100_000, learning_starts=400,
            batch_size=256, tau=0.05, gamma=0.98, train_freq=(400, "step"), gradient_steps=40,
            action_noise=NormalActionNoise(np.zeros(n), 0.2 * np.ones(n)),
            replay_buffer_class=HerReplayBuffer,
            replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future"),
            policy_kwargs=dict(net_arch=[256, 256, 256]), verbose=0, seed=0, device="cpu")
        self.model.learn(800)  # warm-up: fills past learning_starts and runs one training round

    def rate(self, steps: int) -> float:
        t = time.perf_counter()
        self.model.learn(steps, reset_num_timesteps=False)
        return steps / (time.perf_counter() - t)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="fetch_push")
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--iters", type=int, default=10, help="our iterations per round (400 env steps each)")
    p.add_argument("--sb3_steps", type=int, default=2000, help="SB3 env steps per round")
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args(argv)
    try:
        sb3 = _Sb3(a.task, a.threads)
    except ImportError as e:
        raise SystemExit(f"error: the SB3 comparison needs the benchmark extra: pip install -e '.[sb3]' ({e})")
    import stable_baselines3
    import torch

    mine = _Ours(a.task, a.threads)
    print(f"task {a.task}; 40 updates × batch 256 per 400 env steps; 3×256 nets; {a.threads} threads; "
          f"stable-baselines3 {stable_baselines3.__version__}, torch {torch.__version__}\n")
    print("| round | ours (env steps/s) | SB3 (env steps/s) | ours / SB3 |\n|---|---|---|---|")
    for r in range(a.rounds):
        o = mine.rate(a.iters)
        s = sb3.rate(a.sb3_steps)
        print(f"| {r + 1} | {o:,.0f} | {s:,.0f} | {o / s:.2f}× |", flush=True)


if __name__ == "__main__":
    main()
