"""Where a hand_reach demonstrator fails: success and fingertip errors per goal type.

HandReach goals (reach.py) ask the thumb and one random finger (ff, mf, rf, lf) to meet
above the palm, or (p = 0.1) all fingertips to return to their initial positions. This
rolls the shipped expert out deterministically on fresh goals and splits the result by
the finger the goal pairs with the thumb (the initial-pose goals counted apart).

    python -m experiments.hand_reach_breakdown [--episodes 1000] [--seed 123] [--expert shipped|scripted|PATH]
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

from goaljax import expert as ex
from experiments.hand_reach_reachability import FINGERS, goal_types
from goaljax.envs import make


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--seed", type=int, default=123)
    p.add_argument("--expert", default="shipped", help="shipped (default), scripted, or a PATH")
    a = p.parse_args(argv)
    env = make("hand_reach")
    pol = ex.resolve("hand_reach", a.expert, env=env)

    run = jax.jit(lambda key: ex.final_states(env, pol, key, a.episodes))
    s = run(jax.random.PRNGKey(a.seed))
    g, ag, ok = map(np.asarray, (s.desired_goal, s.achieved_goal, s.success))
    G, A = g.reshape(-1, 5, 3), ag.reshape(-1, 5, 3)
    finger = goal_types(env, g)  # -1: all back to initial, else the finger the thumb meets
    err = np.linalg.norm(G - A, axis=-1) * 100  # cm per fingertip
    d = np.linalg.norm(g - ag, axis=-1) * 100
    print(f"hand_reach {a.expert} expert, {a.episodes} fresh goals (seed {a.seed}), physics {env.physics}: "
          f"success {ok.mean():.3f}; goal distance percentiles 50/75/90 %: "
          f"{np.percentile(d, 50):.2f} / {np.percentile(d, 75):.2f} / {np.percentile(d, 90):.2f} cm\n")
    print("| goal | episodes | success | median fingertip error ff / mf / rf / lf / th (cm) |\n|---|---|---|---|")
    for i, name in [(-1, "all back to initial")] + [(i, f"thumb meets {f}") for i, f in enumerate(FINGERS)]:
        sel = finger == i
        med = " / ".join(f"{v:.2f}" for v in np.median(err[sel], 0)) if sel.any() else "—"
        print(f"| {name} | {sel.sum()} | {ok[sel].mean() if sel.any() else float('nan'):.3f} | {med} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
