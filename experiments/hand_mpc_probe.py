"""Probe: sampling-based MPC (predictive sampling) as a hand manipulation demonstrator.

The planner is ``goaljax.mpc.Planner``; this script's defaults are the first probe's
settings (the library's are the best measured), and every row it writes names them all.
From each episode's exact physics state (the native env's reset, reference model), plan
every env step with ``mujoco.rollout`` on the same model: ``--samples`` control
sequences over ``--horizon`` env steps (the nominal plan kept as sample 0, the others
the nominal plus N(0, sigma^2) in action space, piecewise constant per env step or
linear between ``--knots`` spline knots), pick the cheapest, execute its first env
step and shift the plan. Cost per planned env step t (object pose vs goal)::

    min((d_pos / pos_scale)^2 + (d_rot / rot_scale)^2, cap) + drop · 1[z < 0.08 m] + vel · |v| / (0.1 m/s)

(``--cost linear``: d_pos / pos_scale + d_rot / rot_scale instead of the squares) summed
over t, the last step weighted ``--terminal``. Success is read at the episode's last
step only; ``--to_end`` stops the plans there (the horizon shrinks over the last steps) and
weights that step ``--end_weight``. ``--temperature T > 0`` makes it MPPI:
the next plan is the samples' mean weighted by exp(−cost / (T · SD of the costs)). The executed actions are then
replayed through the jitted env (``env.step``, the same code training uses) and success
is read from it, so the number reported is the env's own, not the planner's; ``ever`` and
``last10`` are the goals met at any step, and at any of the last 10.

    python -m experiments.hand_mpc_probe hand_block --goals 20 --horizon 8 --samples 32 --threads 1
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from goaljax.envs import make
from goaljax.mpc import DROPPED_Z, MPCConfig, MPCError, Planner


def replay(env, s0, actions):
    """The env's own success after the planned actions (jitted, as in training)."""
    def step(s, u):
        s = jax.vmap(env.step)(s, u)
        return s, s.success

    return jax.jit(lambda s, u: jax.lax.scan(step, s, u))(s0, jnp.asarray(np.swapaxes(actions, 0, 1), jnp.float32))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("task", choices=["hand_block", "hand_egg", "hand_pen"])
    p.add_argument("--goals", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--samples", type=int, default=32)
    p.add_argument("--horizon", type=int, default=8, help="planned env steps")
    p.add_argument("--knots", type=int, default=0, help="spline knots over the horizon (0: one per env step)")
    p.add_argument("--sigma", type=float, default=0.25, help="sample std in action space ([-1, 1])")
    p.add_argument("--pos_scale", type=float, default=0.01)
    p.add_argument("--rot_scale", type=float, default=0.1)
    p.add_argument("--cap", type=float, default=400.0)
    p.add_argument("--drop", type=float, default=0.0, help="cost per planned step with the object below 8 cm")
    p.add_argument("--terminal", type=float, default=3.0)
    p.add_argument("--switch", type=int, default=0, help="env step before which the position term is scaled")
    p.add_argument("--pos_early", type=float, default=1.0, help="the position term's scale before --switch")
    p.add_argument("--vel", type=float, default=0.0, help="cost per planned step per 0.1 m/s of object speed")
    p.add_argument("--cost", choices=["quadratic", "linear", "max"], default="quadratic")
    p.add_argument("--temperature", type=float, default=0.0,
                   help="MPPI temperature in units of the samples' cost SD (0: take the best sample)")
    p.add_argument("--to_end", action="store_true",
                   help="plan no further than the episode's last step, where success is read (needs --knots 0)")
    p.add_argument("--end_weight", type=float, default=30.0,
                   help="with --to_end: the weight of the episode's last step once the plan reaches it")
    p.add_argument("--plan_timestep", type=float, default=0.0,
                   help="plan on a copy of the model with this physics timestep (0: the env's 0.002 s); "
                        "the executed steps always use the env's model")
    p.add_argument("--tries", type=int, default=1,
                   help="plan the whole episode again from the same state until it meets the goal, at most this often")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=None, help="append one JSON line of results here")
    a = p.parse_args(argv)
    env = make(a.task, "native", model="reference", num_threads=1)
    s0 = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(a.seed), a.goals))
    rows = env.backend.to_state_row(s0.physics)
    goals = np.asarray(s0.desired_goal, np.float64)
    fields = {f: getattr(a, f) for f in MPCConfig.__dataclass_fields__}
    try:
        planner = Planner(env, MPCConfig(**fields), a.seed)
    except MPCError as e:
        p.error(str(e))
    acts, secs = [], []
    tries, oks = [], []
    for i in range(a.goals):
        t0 = time.time()
        # a simulated demonstrator may plan the whole episode again (fresh samples) until the
        # executed episode meets the goal, up to --tries times; the last attempt is kept
        ep, ok, k = planner.episode(rows[i], goals[i])
        acts.append(ep)
        tries.append(k)
        oks.append(ok)
        secs.append(time.time() - t0)
        print(f"goal {i}: {secs[-1]:.1f} s, {k} tries, met {ok}", flush=True)
    s, per_step = replay(env, s0, np.stack(acts))
    per_step = np.asarray(per_step, bool)  # (H, goals): success after each env step
    d_pos, d_rot = map(np.asarray, env.goal_distances(s.achieved_goal, s.desired_goal))
    err = np.asarray(s.desired_goal)[:, :3] - np.asarray(s.achieved_goal)[:, :3]
    dz, dxy = err[:, 2], np.linalg.norm(err[:, :2], axis=-1)  # dz > 0: the object ended below its goal
    res = {"task": a.task, **{k: v for k, v in vars(a).items() if k not in ("task", "out")},
           "success": float(np.asarray(s.success).mean()), "per_goal": [int(x) for x in np.asarray(s.success)],
           "d_pos_cm_median": float(np.median(d_pos) * 100), "d_rot_median": float(np.median(d_rot)),
           "pos_met": float((d_pos < env.distance_threshold).mean()), "rot_met": float((d_rot < 0.1).mean()),
           "dropped": float((np.asarray(s.achieved_goal)[:, 2] < DROPPED_Z).mean()),
           # where the position error lies: height (the goal is 0-6 cm above the start) vs along the palm
           "dz_cm_median": float(np.median(dz) * 100), "dxy_cm_median": float(np.median(dxy) * 100),
           # success at any step, not only the last: how much is reaching vs ending there
           "ever": float(per_step.any(0).mean()), "last10": float(per_step[-10:].any(0).mean()),
           "tries_mean": float(np.mean(tries)),
           # the planner's own check on the executed episode vs the jitted env's replay
           "check_agrees": float(np.mean(np.asarray(oks) == np.asarray(s.success, bool))), "s_per_episode": float(np.mean(secs))}
    print(json.dumps(res), flush=True)
    if a.out:
        with open(a.out, "a") as f:
            f.write(json.dumps(res) + "\n")


if __name__ == "__main__":
    main()
