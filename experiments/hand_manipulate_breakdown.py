"""What a hand-manipulation expert gets right: position, rotation, or neither.

HandManipulate success (manipulate.py:87-138, envs/hand.py) needs both the object's
position within the task's threshold (1 cm block/egg, 5 cm pen) and its rotation angle
to the goal below 0.1 rad. With success rates near zero, the two halves say what the
expert learned. This rolls out, deterministically on the same fresh goals, the shipped
expert and a do-nothing baseline (zero action: the actuators held at their range
centres) and prints one row each: success, how often each half is met, median final
errors, and how often the object ends below the palm (dropped).

    python -m experiments.hand_manipulate_breakdown hand_block [--episodes 1000] [--seed 123]
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from goaljax import expert as ex
from goaljax.envs import make
from goaljax.envs.hand import MANIPULATE, ROTATION_THRESHOLD

# The object settles at z 0.14-0.18 m on the palm (docs/envs.md; the palm body's
# centre is at 0.14 m, the floor at -0.2 m): below 8 cm it has fallen off the hand.
DROPPED_Z = 0.08


def halves(env, achieved_goal, goal) -> dict:
    """Per-episode final (pos, quat) achieved vs goal -> the fractions and medians of a row."""
    d_pos, d_rot = map(np.asarray, env.goal_distances(jnp.asarray(achieved_goal), jnp.asarray(goal)))
    pos_ok, rot_ok = d_pos < env.distance_threshold, d_rot < ROTATION_THRESHOLD
    return {"pos_ok": float(pos_ok.mean()), "rot_ok": float(rot_ok.mean()), "both": float((pos_ok & rot_ok).mean()),
            "d_pos_cm": float(np.median(d_pos) * 100), "d_rot": float(np.median(d_rot)),
            "dropped": float((np.asarray(achieved_goal)[:, 2] < DROPPED_Z).mean())}


def breakdown(env, policy, key, episodes: int) -> dict:
    s = jax.jit(lambda k: ex.final_states(env, policy, k, episodes))(key)
    return {"success": float(np.asarray(s.success).mean()), **halves(env, s.achieved_goal, s.desired_goal)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("task", choices=sorted(MANIPULATE))
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--seed", type=int, default=123)
    a = p.parse_args(argv)
    if a.episodes <= 0:
        p.error(f"--episodes must be positive, got {a.episodes}")
    env = make(a.task)
    pol = ex.load(a.task, env=env)  # a task without a shipped expert fails here, naming the options
    zero = lambda obs, goal: jnp.zeros(env.action_size)
    key = jax.random.PRNGKey(a.seed)
    print(f"{a.task}, {a.episodes} fresh goals (seed {a.seed}), physics {env.physics}; success needs position "
          f"< {env.distance_threshold * 100:g} cm and rotation < {ROTATION_THRESHOLD} rad\n")
    print("| policy | success | position met | rotation met | median position error (cm) | "
          "median rotation error (rad) | dropped (object z < 8 cm) |\n|---|---|---|---|---|---|---|")
    for name, pi in [("shipped expert", pol), ("zero action (baseline)", zero)]:
        r = breakdown(env, pi, key, a.episodes)
        print(f"| {name} | {r['success']:.3f} | {r['pos_ok']:.3f} | {r['rot_ok']:.3f} | {r['d_pos_cm']:.2f} | "
              f"{r['d_rot']:.2f} | {r['dropped']:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
