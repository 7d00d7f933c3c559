"""How two pick & place demonstrators' episodes differ, on the same goals.

GoAL learns from a demonstrator's episodes (the BC term on Ω, the imitator, PGS), not
from its success rate alone. This rolls out each expert deterministically from the same
``--episodes`` fresh initial states and goals (native physics, reference model) and
describes each episode from its observations and actions (Fetch layout: gripper
position 0:3, object position 3:6; actions dx, dy, dz, gripper):

- ``success``: at the last step (as evaluation); ``at_goal``: the share of steps with
  the object within 5 cm of the goal (the sparse reward's zeros, what HER relabeling
  and the Q-filter see); ``t_goal``: the first such step;
- ``t_lift``: the first step with the object more than 1 cm above its start (among the
  episodes that lift it); ``lifted``: the share of episodes that lift it (on table
  goals, goal z at most ``--lifted``, a lift the goal does not need); ``drops``:
  the share of episodes in which the object, once lifted, comes back to within 5 mm of
  its start height (on a lifted goal a drop, on a table goal mostly a put-down);
- ``jerk``: mean |a_t - a_{t-1}| over the move dims; ``grip_flips``: sign changes of the
  gripper action per episode; ``|a|``: mean |action|; ``path``: gripper path length (m).

Printed per expert, split by goal kind (table / lifted), as means over episodes.

    python -m experiments.expert_demo_compare \
        goaljax/experts/fetch_pick_place experiments/results/fetch_pick_place_expert_0947 \
        --episodes 500 --out experiments/results/fetch_pick_place_expert_compare.md
"""

from __future__ import annotations

import argparse
import sys

import jax
import jax.numpy as jnp
import numpy as np

from goaljax import expert as expert_mod
from goaljax.envs import make

TASK = "fetch_pick_place"


def rollouts(env, policy, key, n):
    """(obs (T+1, n, O), actions (T, n, A), achieved (T+1, n, G), goal (n, G), success (n,))."""
    s = jax.vmap(env.reset)(jax.random.split(key, n))

    def step(s, _):
        a = jax.vmap(policy)(s.obs, s.desired_goal)
        s2 = jax.vmap(env.step)(s, a)
        return s2, (s2.obs, a, s2.achieved_goal)

    s_end, (obs, act, ag) = jax.lax.scan(step, s, None, env.episode_length)
    obs = jnp.concatenate([s.obs[None], obs])
    ag = jnp.concatenate([s.achieved_goal[None], ag])
    return obs, act, ag, s.desired_goal, s_end.success


def describe(obs, act, ag, goal, success, lifted_z):
    """Per-episode features (numpy arrays over episodes), see the module doc."""
    obs, act, ag, goal, success = map(np.asarray, (obs, act, ag, goal, success))
    d = np.linalg.norm(ag[1:] - goal[None], axis=-1)            # (T, n): after each step
    near = d < 0.05
    T = d.shape[0]
    z0 = obs[0, :, 5]
    z = obs[:, :, 5]                                            # object height (T+1, n)
    up = z > z0[None] + 0.01
    t_lift = np.where(up.any(0), up.argmax(0), T + 1).astype(float)
    ever_up = up.any(0)
    after = np.cumsum(up, axis=0) > 0
    fell = (after & (z < z0[None] + 0.005)).any(0) & ever_up
    lifted_goal = goal[:, 2] > lifted_z
    grip = act[:, :, 3]
    flips = (np.sign(grip[1:]) != np.sign(grip[:-1])).sum(0)
    return {
        "lifted_goal": lifted_goal,
        "success": success.astype(float),
        "at_goal": near.mean(0),
        "t_goal": np.where(near.any(0), near.argmax(0) + 1, np.nan),
        "t_lift": np.where(ever_up, t_lift, np.nan),
        "ever_up": ever_up.astype(float),
        "drop": fell.astype(float),
        "jerk": np.abs(np.diff(act[:, :, :3], axis=0)).mean((0, 2)),
        "grip_flips": flips.astype(float),
        "abs_a": np.abs(act).mean((0, 2)),
        "path": np.linalg.norm(np.diff(obs[:, :, 0:3], axis=0), axis=-1).sum(0),
    }


def table(names, feats) -> str:
    cols = [("success", "success"), ("at_goal", "at_goal"), ("t_goal", "t_goal"), ("t_lift", "t_lift"),
            ("ever_up", "lifted"), ("drop", "drops"), ("jerk", "jerk"), ("grip_flips", "grip_flips"),
            ("abs_a", "|a|"), ("path", "path")]
    lines = ["| expert | goals | n | " + " | ".join(c[1] for c in cols) + " |",
             "|---|---|---|" + "---|" * len(cols)]
    for name, f in zip(names, feats):
        for kind, m in (("table", ~f["lifted_goal"]), ("lifted", f["lifted_goal"])):
            vals = []
            for k, _ in cols:
                v = f[k][m]
                vals.append(f"{np.nanmean(v):.3f}" if np.isfinite(v).any() else "-")
            lines.append(f"| {name} | {kind} | {int(m.sum())} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("experts", nargs="+", help="expert folders (a manifest.json and params each)")
    p.add_argument("--episodes", type=int, default=500)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--lifted", type=float, default=0.435, help="goal height above which a goal is lifted")
    p.add_argument("--out", default=None, help="also write the table (markdown) here")
    a = p.parse_args(argv)
    if a.episodes < 1:
        p.error(f"--episodes must be >= 1 (got {a.episodes})")
    env = make(TASK, physics="native")
    experts = []
    for path in a.experts:
        try:
            experts.append(expert_mod.load(TASK, path, env))
        except expert_mod.ExpertError as e:
            p.error(str(e))
    key = jax.random.PRNGKey(a.seed)
    feats, names = [], []
    for ex, path in zip(experts, a.experts):
        run = jax.jit(lambda k, ex=ex: rollouts(env, ex, k, a.episodes))
        feats.append(describe(*run(key), a.lifted))
        rate = ex.manifest.get("success", {}).get("rate")
        names.append(f"{path} ({rate:.3f})" if rate is not None else path)
        print(f"{path}: done", file=sys.stderr, flush=True)
    out = table(names, feats)
    out += (f"\n\n{a.episodes} episodes per expert, the same initial states and goals (seed {a.seed}), "
            f"native physics; goals above z = {a.lifted} count as lifted.\n")
    print(out)
    if a.out:
        with open(a.out, "w") as fh:
            fh.write(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
