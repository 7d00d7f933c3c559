"""A network hand expert behaviour-cloned from a planner's demo file, with hindsight goals.

The model-predictive demonstrator (``goaljax.mpc``) is slow (tens of seconds a demo) and
answers GoAL's queries from outside the graph. A network fitted to its demos would run
inside the graph like the other shipped experts. This fits one and measures it:

* data: every (o_t, g, a_t) of the file's demos with g the demo's own goal (``--goals
  own``), its final achieved pose (``final``: a demo that missed its goal is a
  demonstration of reaching where it ended, success being read at the last step; the
  relabeling GoAL's imitator does within its window, Eq. 4, taken to the episode's end),
  or both;
* the policy: the shipped experts' shape (``goaljax.expert.Expert``: an MLP 3 x 256, tanh
  output, inputs normalized by the data's mean and std, clipped at 5), fitted by Adam on
  the squared action error; a tenth of the demos held out, and the parameters kept from
  the 1,000-step mark with the lowest loss on them (early stopping);
* its success on ``--episodes`` fresh goals (native env, reference model; the
  deterministic evaluation ``python -m goaljax.expert eval`` runs), beside the planner's
  success on the file's goals.

With ``--out DIR`` the policy is saved as an expert folder (``goaljax.expert.load(task,
DIR)``, ``--expert DIR``), its manifest holding this command and the measured success.

    python -m experiments.hand_bc_expert experiments/results/hand_mpc_demos/hand_block.npz --task hand_block
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from goaljax import demofile
from goaljax.config import DDPGConfig
from goaljax.expert import Expert
from goaljax.mpc import DROPPED_Z

_D = DDPGConfig()  # the input clipping and normalizer floor the shipped experts are trained with
CLIP_OBS, NORM_CLIP, NORM_EPS = _D.clip_obs, _D.norm_clip, _D.norm_eps


def dataset(arrays: dict, goals: str, start=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(obs (M, o), goal (M, g), action (M, a)) of every demo step, per ``goals``; with
    ``start`` (n,), only episode i's steps from start[i] on (a hand_dagger file's planner steps)."""
    obs, u, ag, g = (np.asarray(arrays[k], np.float32) for k in ("obs", "u", "ag", "g"))
    n, H = u.shape[:2]
    keep = np.ones(n * H, bool) if start is None else (np.arange(H)[None] >= np.asarray(start)[:, None]).reshape(-1)
    o = obs[:, :H].reshape(n * H, -1)[keep]
    a = u.reshape(n * H, -1)[keep]
    own = np.repeat(g, H, axis=0)[keep]
    final = np.repeat(ag[:, -1], H, axis=0)[keep]  # the pose each demo ended in: met at its last step
    if goals == "own":
        return o, own, a
    if goals == "final":
        return o, final, a
    return np.concatenate([o, o]), np.concatenate([own, final]), np.concatenate([a, a])


def stats(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = np.clip(x, -CLIP_OBS, CLIP_OBS).astype(np.float64)
    return x.mean(0).astype(np.float32), np.sqrt(np.maximum(NORM_EPS**2, x.var(0))).astype(np.float32)


def fit(env, train: tuple, val: tuple, steps: int, batch: int, lr: float, seed: int,
        hidden: int = 256, layers: int = 3, say=print) -> tuple[Expert, dict]:
    """Adam on ||pi(o, g) - a||²: (the policy as an Expert, {train_loss, val_loss})."""
    import optax

    from goaljax.nets import Actor

    o, g, a = (jnp.asarray(x) for x in train)
    om, osd = stats(train[0])
    gm, gsd = stats(train[1])
    template = Expert(env.name, None, hidden, layers, env.action_size, CLIP_OBS, NORM_CLIP, {}, "")
    actor = Actor(hidden, layers, env.action_size)
    k_init, k_fit = jax.random.split(jax.random.PRNGKey(seed))
    params = {"actor": actor.init(k_init, jnp.zeros((1, o.shape[1])), jnp.zeros((1, g.shape[1]))),
              "o_mean": jnp.asarray(om), "o_std": jnp.asarray(osd), "g_mean": jnp.asarray(gm), "g_std": jnp.asarray(gsd)}
    opt = optax.adam(lr)

    def loss(actor_p, oo, gg, aa):
        return jnp.mean(jnp.sum((template.apply({**params, "actor": actor_p}, oo, gg) - aa) ** 2, -1))

    @jax.jit
    def run(actor_p, st, key):  # 1,000 steps per call
        def one(c, k):
            p, s = c
            i = jax.random.randint(k, (batch,), 0, o.shape[0])
            v, grad = jax.value_and_grad(loss)(p, o[i], g[i], a[i])
            upd, s = opt.update(grad, s, p)
            return (optax.apply_updates(p, upd), s), v
        (actor_p, st), v = jax.lax.scan(one, (actor_p, st), jax.random.split(key, 1000))
        return actor_p, st, v.mean()

    actor_p, st = params["actor"], opt.init(params["actor"])
    vo, vg, va = (jnp.asarray(x) for x in val)
    val_loss = jax.jit(loss)
    out, best, curve = {}, None, []
    for i in range(-(-steps // 1000)):
        actor_p, st, tl = run(actor_p, st, jax.random.fold_in(k_fit, i))
        now = {"train_loss": float(tl), "val_loss": float(val_loss(actor_p, vo, vg, va)), "steps": (i + 1) * 1000}
        curve.append(now["val_loss"])
        if best is None or now["val_loss"] < out["val_loss"]:  # early stopping on the held-out demos
            out, best = now, actor_p
        if (i + 1) % 5 == 0 or i == 0:
            say(f"bc: {now['steps']:,} steps: train {now['train_loss']:.4f}, held-out demos {now['val_loss']:.4f}")
    say(f"bc: kept the parameters after {out['steps']:,} steps (lowest held-out loss, {out['val_loss']:.4f})")
    return dataclasses.replace(template, params={**params, "actor": best}), {**out, "val_curve": curve}


def goal_use(pol, o, g, seed: int = 0) -> float:
    """Mean squared change of the policy's action when each row's goal is swapped for
    another row's (how much the fitted policy uses the goal; compare the actions' variance)."""
    perm = np.random.default_rng(seed).permutation(len(g))
    f = jax.jit(jax.vmap(pol))
    return float(np.mean(np.sum((np.asarray(f(o, g)) - np.asarray(f(o, g[perm]))) ** 2, -1)))


def final_errors(env, pol, episodes: int, seed: int, chunk: int = 1000) -> dict:
    """Success and the last step's errors on ``episodes`` fresh goals: the goals and numbers
    of ``goaljax.expert.success_rate(env, pol, episodes, seed)``."""
    from goaljax.expert import final_states, per_episode

    chunk = min(chunk, episodes)

    @jax.jit
    def run(k):
        s = final_states(env, pol, k, chunk)
        d_pos, d_rot = env.goal_distances(s.achieved_goal, s.desired_goal)
        return jnp.stack([s.success, d_pos, d_rot, (s.achieved_goal[:, 2] < DROPPED_Z).astype(jnp.float32)], 1)

    x = per_episode(run, episodes, seed, chunk)
    return {"rate": float(x[:, 0].mean()), "position_met": float(np.mean(x[:, 1] < env.distance_threshold)),
            "rotation_met": float(np.mean(x[:, 2] < 0.1)), "median_d_pos_cm": float(np.median(x[:, 1]) * 100),
            "median_d_rot": float(np.median(x[:, 2])), "dropped": float(x[:, 3].mean())}  # DROPPED_Z: below 8 cm, fallen


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("file", help="a demo file (python -m goaljax.mpc)")
    p.add_argument("--task", required=True, choices=["hand_block", "hand_egg", "hand_pen"])
    p.add_argument("--goals", default="both", choices=["own", "final", "both"],
                   help="the goal each demo step is fitted toward (default both)")
    p.add_argument("--steps", type=int, default=20000, help="Adam steps (rounded up to a multiple of 1000)")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--episodes", type=int, default=1000, help="fresh goals the policy is measured on")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--more", nargs="+", default=[], metavar="FILE",
                   help="experiments/hand_dagger.py files: their planner steps are fitted too")
    p.add_argument("--out", default=None, help="save the policy as an expert folder here")
    a = p.parse_args(argv)
    if a.steps < 1000 or a.batch < 1 or a.lr <= 0 or a.episodes < 1:
        raise SystemExit("error: --steps must be at least 1000, --batch and --episodes positive, --lr > 0")
    from goaljax.envs import make

    env = make(a.task, physics="native", model="reference")
    try:
        arrays, meta = demofile.load(a.file, env)
    except demofile.DemoFileError as e:
        raise SystemExit(f"error: {e}")
    n = len(arrays["ok"])
    perm = np.random.default_rng(a.seed).permutation(n)
    n_val = max(1, n // 10)
    pick = lambda idx: {k: np.asarray(v)[idx] for k, v in arrays.items()}
    train, val = dataset(pick(perm[n_val:]), a.goals), dataset(pick(perm[:n_val]), a.goals)
    more = []
    for f in a.more:
        try:
            extra, extra_meta = demofile.load(f, env)
        except demofile.DemoFileError as e:
            raise SystemExit(f"error: {e}")
        if "t0" not in extra_meta:
            raise SystemExit(f"error: --more {f} is not an experiments/hand_dagger.py file (its meta has no t0)")
        part = dataset(extra, a.goals, extra_meta["t0"])
        train = tuple(np.concatenate([x, y]) for x, y in zip(train, part))
        more.append({"file": f, "n": len(extra["ok"]), "steps": len(part[0]), "met": int(extra["ok"].sum())})
        print(f"bc: --more {f}: {len(extra['ok'])} episodes, {len(part[0]):,} planner steps fitted", file=sys.stderr)
    u = np.asarray(arrays["u"], np.float64)
    mean_loss = float(np.mean(np.sum((val[2] - train[2].mean(0)) ** 2, -1)))
    jitter = float(np.mean(np.sum((u[:, 1:] - u[:, :-1]) ** 2, -1)))
    print(f"bc: {a.file}: {n} demos ({int(arrays['ok'].sum())} met their goal), {n - n_val} fitted "
          f"({len(train[0]):,} steps, goals {a.goals}), {n_val} held out; held-out loss of the mean action "
          f"{mean_loss:.4f}; squared change of the action from one step to the next {jitter:.2f} "
          f"(two independent draws of the demos' actions: {2 * float(np.sum(u.reshape(-1, u.shape[-1]).var(0))):.2f})",
          file=sys.stderr)
    t0 = time.time()
    pol, losses = fit(env, train, val, a.steps, a.batch, a.lr, a.seed, say=lambda s: print(s, file=sys.stderr))
    fit_s = time.time() - t0
    t0 = time.time()
    uses = goal_use(pol, val[0], val[1], a.seed)
    print(f"bc: swapping the held-out rows' goals changes the action by {uses:.3f} (squared; the demos' action "
          f"variance is {float(np.sum(val[2].var(0))):.2f}, the fit's held-out error {losses['val_loss']:.2f})",
          file=sys.stderr)
    ev = final_errors(env, pol, a.episodes, seed=20_000)
    rate = ev["rate"]
    print(f"bc: on {a.episodes} fresh goals: position met {ev['position_met']:.3f}, rotation met "
          f"{ev['rotation_met']:.3f}, median final error {ev['median_d_pos_cm']:.1f} cm and {ev['median_d_rot']:.2f} "
          f"rad, dropped {ev['dropped']:.3f}", file=sys.stderr)
    print(f"bc: success {rate:.4f} on {a.episodes} fresh goals ({time.time() - t0:.0f} s); fit {fit_s:.0f} s; "
          f"planner's own success on the file's goals {float(arrays['ok'].mean()):.3f}")
    if a.out:
        from goaljax.rundir import save

        cmd = "python -m experiments.hand_bc_expert " + " ".join(argv if argv is not None else sys.argv[1:])
        man = {"task": a.task, "algo": "bc", "trained_env_steps": 0, "seed": a.seed, "checkpoint": "bc",
               "train_wall_s": round(fit_s, 1), "physics": env.physics, "model": env.model, "command": cmd,
               "demos": {"file": a.file, "n": n, "met": int(arrays["ok"].sum()), "goals": a.goals,
                         "planner": meta.get("planner"), "more": more},
               "bc": {"steps": a.steps, "batch": a.batch, "lr": a.lr, "mean_action_val_loss": mean_loss,
                      **{k: v for k, v in losses.items() if k != "steps"}, "kept_after_steps": losses["steps"]},
               "obs_size": env.observation_size, "goal_size": env.goal_size, "action_size": env.action_size,
               "architecture": {"hidden": pol.hidden, "layers": pol.layers, "output": "tanh"},
               "clip_obs": CLIP_OBS, "norm_clip": NORM_CLIP, "jax": jax.__version__,
               "goal_use": uses, "final_errors": ev,
               "success": {"rate": rate, "episodes": a.episodes, "physics": env.physics, "model": env.model,
                           "goals": "fresh resets from PRNGKey(20000)"},
               "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        save(os.path.abspath(a.out), pol.params, man)
        print(f"bc: saved -> {a.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
