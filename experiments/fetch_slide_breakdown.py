"""Where the shipped fetch_slide expert fails: success by how far the puck must slide.

FetchSlide (slide.py) starts the puck within 0.1 m (per axis) of the gripper and puts the
goal on the table within 0.3 m (per axis) of a point 0.4 m beyond the gripper, so the
puck must slide from a few cm to ~0.9 m. This rolls the shipped expert out
deterministically on fresh goals and splits the result by the puck's initial distance to
the goal; for failures it says whether the puck stopped short of the goal or slid past
it (its travel along the start-to-goal line against that distance), how far it ended off
that line, and whether it passed within 5 cm of the goal on the way.

    python -m experiments.fetch_slide_breakdown [--episodes 1000] [--seed 123] [--expert PATH]
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

from goaljax import expert as ex
from goaljax.envs import make

BINS = (0.0, 0.3, 0.4, 0.5, 0.6, 0.7, 2.0)  # initial puck-goal distance (m)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--seed", type=int, default=123)
    p.add_argument("--expert", default=None, help="shipped (default) or a PATH")
    a = p.parse_args(argv)
    env = make("fetch_slide")
    pol = ex.resolve("fetch_slide", a.expert, env=env)

    def rollout(key):
        s0 = jax.vmap(env.reset)(jax.random.split(key, a.episodes))

        def step(s, _):
            s = jax.vmap(env.step)(s, jax.vmap(pol)(s.obs, s.desired_goal))
            return s, s.achieved_goal

        sT, path = jax.lax.scan(step, s0, None, env.episode_length)
        return s0.achieved_goal, s0.desired_goal, path, sT.success

    a0, g, path, ok = map(np.asarray, jax.jit(rollout)(jax.random.PRNGKey(a.seed)))
    ok = ok.astype(bool)
    d0 = np.linalg.norm(g - a0, axis=-1)
    u = (g - a0) / np.maximum(d0[:, None], 1e-9)  # start-to-goal direction
    travel = path[-1] - a0
    along = (travel * u).sum(-1)
    lateral = np.linalg.norm(travel - along[:, None] * u, axis=-1)
    near = (np.linalg.norm(path - g[None], axis=-1) < 0.05).any(0)
    fail = ~ok
    short, past = fail & (along <= d0), fail & (along > d0)
    print(f"fetch_slide expert ({a.expert or 'shipped'}), {a.episodes} fresh goals (seed {a.seed}), physics "
          f"{env.physics}: success {ok.mean():.3f}; failures {fail.sum()}: stopped short {short.sum()}, "
          f"slid past {past.sum()}, passed within 5 cm first {(fail & near).sum()}\n")
    print("| puck-goal distance at reset (m) | goals | success | failures: short / past | "
          "median miss along / off the line (cm) |")
    print("|---|---|---|---|---|")
    for lo, hi in zip(BINS[:-1], BINS[1:]):
        m = (d0 >= lo) & (d0 < hi)
        if not m.any():
            continue
        f = m & fail
        miss = (f"{100 * np.median(np.abs(along[f] - d0[f])):.1f} / {100 * np.median(lateral[f]):.1f}"
                if f.any() else "–")
        print(f"| {lo:.1f}–{min(hi, d0.max()):.2f} | {m.sum()} | {ok[m].mean():.3f} | "
              f"{(m & short).sum()} / {(m & past).sum()} | {miss} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
