"""DAgger-style data for a cloned hand expert: the planner takes over where the clone went.

A network behaviour-cloned from planner demos (``experiments/hand_bc_expert.py``) drifts
into states no demo visited, and its errors compound there. DAgger (Ross et al. 2011)
asks the expert to label the states the learner reaches. Our planner warm-starts along an
episode (its plan is refined over up to ``horizon`` env steps), so it is asked for the
rest of an episode rather than for a single state's action:

* episode i draws its goal from ``fold_in(PRNGKey(seed), i)`` and a start step t0
  uniformly from 0 .. H-1 (``numpy.random.default_rng([seed, i])``);
* the clone acts deterministically for t0 env steps; the planner (``goaljax.mpc``) then
  plans from the exact state reached to the episode's last step;
* the mixed episode is replayed through the jitted env and written as a demo file (obs,
  ag, g, u, ok: a real episode of the env), its meta holding ``t0`` per episode, the
  clone's own success on each goal, the planner settings and the clone's parameter hash.

``python -m experiments.hand_bc_expert DEMOS --more FILE`` fits the planner's steps of
such a file (steps t0 .. H-1 only) beside the demos. The file is rewritten atomically
after each episode; a rerun with the same settings continues it, one with other settings
is refused.

    python -m experiments.hand_dagger dagger1.npz --task hand_block --expert CLONE_DIR --goals 100 --noise_knots 4
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from goaljax import demofile, mpc


def params_sha(params) -> str:
    """A short hash of a policy's parameters (what identifies the clone a file continued)."""
    h = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(params):
        h.update(np.ascontiguousarray(np.asarray(leaf, np.float32)).tobytes())
    return h.hexdigest()[:16]


def clone_episode(env, policy):
    """jit(key) -> (the H+1 states of the policy's deterministic episode, stacked; its H actions)."""

    def run(key):
        s0 = env.reset(key)

        def step(s, _):
            a = policy(s.obs, s.desired_goal)
            s = env.step(s, a)
            return s, (s, a)

        _, (ss, aa) = jax.lax.scan(step, s0, None, env.episode_length)
        return jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), s0, ss), aa

    return jax.jit(run)


def take_over(planner: mpc.Planner, replay, states, clone_u, t0: int, rng) -> dict:
    """The episode of ``states`` (the clone's) up to env step ``t0``, then the planner's to
    the end, as the env replays it: a demo-file episode (obs, ag, g, u, ok)."""
    env = planner.env
    H = env.episode_length
    s_t = jax.tree_util.tree_map(lambda x: x[t0], states)
    row = env.backend.to_state_row(s_t.physics)
    goal = np.asarray(s_t.desired_goal, np.float64)
    u_plan, _, _ = planner.episode(row, goal, rng, start=t0)
    pad = np.zeros((H, env.action_size), np.float32)  # one replay shape for every t0
    pad[: H - t0] = u_plan
    obs, ag, _ = replay(s_t, jnp.asarray(pad))
    obs = np.concatenate([np.asarray(states.obs[:t0]), np.asarray(obs[: H - t0 + 1])])
    ag = np.concatenate([np.asarray(states.achieved_goal[:t0]), np.asarray(ag[: H - t0 + 1])])
    u = np.concatenate([np.asarray(clone_u[:t0], np.float32), u_plan])
    ok = float(env.is_success(jnp.asarray(ag[-1]), jnp.asarray(s_t.desired_goal)))
    return {"obs": obs, "ag": ag, "g": np.asarray(s_t.desired_goal), "u": u, "ok": ok}


def main(argv=None) -> int:
    from goaljax.cli import add_flags

    p = argparse.ArgumentParser(prog="python -m experiments.hand_dagger", allow_abbrev=False,
                                description=__doc__.split("\n")[0])
    p.add_argument("out", help="the file to write (a demo file whose meta holds t0); continued if it exists")
    p.add_argument("--task", required=True, choices=list(mpc.TASKS))
    p.add_argument("--expert", required=True, help="the cloned expert's folder (experiments/hand_bc_expert.py --out)")
    p.add_argument("--goals", type=int, default=100, help="episodes (a rerun with more extends the file)")
    p.add_argument("--seed", type=int, default=1, help="seed of the goals and start steps (the demo files use 0)")
    p.add_argument("--model", default="reference")
    add_flags(p.add_argument_group("planner"), mpc.MPCConfig)
    ns = vars(p.parse_args(argv))
    cfg = mpc.MPCConfig(**{f.name: ns[f.name] for f in dataclasses.fields(mpc.MPCConfig)})
    a = argparse.Namespace(**ns)
    if a.goals < 1:
        raise SystemExit(f"error: --goals must be at least 1, got {a.goals}")
    from goaljax import expert
    from goaljax.envs import make

    env = make(a.task, "native", model=a.model, num_threads=1)
    try:
        mpc.check(cfg, env)
        pol = expert.load(a.task, a.expert, env=env)
    except (mpc.MPCError, expert.ExpertError) as e:
        raise SystemExit(f"error: {e}")
    want = {"task": a.task, "by": "dagger", "seed": a.seed, "model": a.model,
            "planner": {k: v for k, v in dataclasses.asdict(cfg).items() if k != "threads"},
            "expert": {"path": a.expert, "sha": params_sha(pol.params)}}
    eps, t0s, clone_ok, secs = [], [], [], []
    if os.path.exists(a.out):
        try:
            arrays, meta = demofile.load(a.out, env)
        except demofile.DemoFileError as e:
            raise SystemExit(f"error: {a.out} exists and is not this task's demo file ({e}); nothing is overwritten")
        same = lambda m: {**{k: m.get(k) for k in want}, "expert": (m.get("expert") or {}).get("sha")}
        diff = sorted(k for k in want if same(meta)[k] != same(want)[k])  # the clone by its parameters, not its path
        if diff:
            raise SystemExit(f"error: {a.out} was recorded with other settings ({', '.join(diff)}); "
                             f"pass another file (nothing is overwritten)")
        eps = demofile.episodes(arrays)
        t0s, clone_ok, secs = list(meta["t0"]), list(meta["clone_ok"]), list(meta["seconds"])
    planner = mpc.Planner(env, cfg, a.seed)
    replay = mpc.replayer(env)
    run = clone_episode(env, pol)
    base = jax.random.PRNGKey(a.seed)
    H = env.episode_length
    for i in range(len(eps), a.goals):
        t_start = time.time()
        rng = np.random.default_rng([a.seed, i])
        t0 = int(rng.integers(0, H))
        states, u = run(jax.random.fold_in(base, i))
        eps.append(take_over(planner, replay, states, u, t0, rng))
        t0s.append(t0)
        clone_ok.append(float(states.success[-1]))
        secs.append(round(time.time() - t_start, 2))
        ok = [e["ok"] > 0.5 for e in eps]
        meta = {**want, "n": len(eps), "success": float(np.mean(ok)), "t0": t0s, "clone_ok": clone_ok,
                "seconds": secs}
        demofile.save_episodes(a.out, eps, meta)
        print(f"dagger: {i + 1}/{a.goals}: planner from step {t0}, {secs[-1]:.1f} s, "
              f"{'met' if ok[-1] else 'missed'} (clone alone: {'met' if clone_ok[-1] else 'missed'}); "
              f"{sum(ok)} of {len(ok)} met, the clone alone {int(sum(clone_ok))}", file=sys.stderr, flush=True)
    print(json.dumps({"n": len(eps), "success": float(np.mean([e["ok"] > 0.5 for e in eps])),
                      "clone_success": float(np.mean(clone_ok))}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
