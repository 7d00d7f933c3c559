"""Frozen demonstrators: ``load(task) -> policy``, a pure jittable ``policy(obs, goal) -> action``.

Experts ship inside the package (``goaljax/experts/<task>/``): an orbax checkpoint of the
actor's parameters and the normalizer statistics it was trained with, and
``manifest.json`` saying how it was trained (command, algorithm, env steps, seed, wall
time, backend, model) and its measured success. They are DDPG+HER actors trained by our
own trainer (``experiments/expert.sh TASK`` trains and exports one).

The paper's imperfect demonstrator (Sec. 5.4.4) is ``noisy(policy, prob, std)``: with
probability ρ an action gets N(0, σ²) noise (per action vector, then clipped to [−1, 1]).

Command line::

    python -m goaljax.expert list
    python -m goaljax.expert eval fetch_push [--expert scripted|PATH] [--episodes 1000]
    python -m goaljax.expert export RUN_DIR --out DIR [--seed S] [--command CMD]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from goaljax import rundir
from goaljax.rundir import MANIFEST, PARAMS, POLICY_KEYS, read_json, read_params, save

EXPERT_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "experts")
SCRIPTED = "scripted"
MPC = "mpc"  # the model-predictive hand demonstrator (goaljax.mpc), which plans outside the graph
SCRIPTED_TASKS = ("point2d", "fetch_reach", "fetch_push", "fetch_pick_place", "fetch_slide", "hand_reach")


class ExpertError(ValueError):
    """A missing, corrupt or incompatible expert; one line naming the task and the file."""


@dataclasses.dataclass(frozen=True)
class Expert:
    """A frozen DDPG actor with its normalizer: ``expert(obs, goal) -> action`` (pure)."""

    task: str
    params: Any  # {"actor": flax params, "o_mean", "o_std", "g_mean", "g_std"}
    hidden: int
    layers: int
    action_size: int
    clip_obs: float
    norm_clip: float
    manifest: dict
    path: str

    def apply(self, params, obs, goal):
        """The policy as a function of its parameters (to carry them through a scan)."""
        from goaljax.nets import Actor

        no = jnp.clip((jnp.clip(obs, -self.clip_obs, self.clip_obs) - params["o_mean"]) / params["o_std"],
                      -self.norm_clip, self.norm_clip)
        ng = jnp.clip((jnp.clip(goal, -self.clip_obs, self.clip_obs) - params["g_mean"]) / params["g_std"],
                      -self.norm_clip, self.norm_clip)
        return Actor(self.hidden, self.layers, self.action_size).apply(params["actor"], no, ng)

    def __call__(self, obs, goal):
        return self.apply(self.params, obs, goal)


def available() -> list[str]:
    """Tasks with a shipped expert."""
    if not os.path.isdir(EXPERT_DIR):
        return []
    return sorted(t for t in os.listdir(EXPERT_DIR) if os.path.isfile(os.path.join(EXPERT_DIR, t, MANIFEST)))


def shipped_path(task: str) -> str:
    return os.path.join(EXPERT_DIR, task)


def options_for(task: str) -> str:
    from goaljax.config import MPC_TASKS

    opts = ["--expert PATH", "--algo her"]
    if task in SCRIPTED_TASKS:
        opts.insert(0, "--expert scripted")
    if task in MPC_TASKS:
        opts.insert(0, "--expert mpc (GoAL)")
    return ", ".join(opts)


def load(task: str, path: str | None = None, env=None) -> Expert:
    """The shipped expert for ``task`` (or the one saved in ``path``).

    With ``env`` given, the expert's observation/goal/action sizes are checked against it.
    """
    d = path or shipped_path(task)
    man_path = os.path.join(d, MANIFEST)
    if not os.path.isfile(man_path):
        if path is None:
            have = ", ".join(available()) or "none"
            raise ExpertError(f"no expert shipped for task {task!r} (shipped: {have}); "
                              f"options: {options_for(task)}")
        raise ExpertError(f"{task}: no expert at {d} ({MANIFEST} missing)")
    try:
        man = read_json(man_path)
        sizes = (int(man["obs_size"]), int(man["goal_size"]), int(man["action_size"]))
        arch = man["architecture"]
    except (ValueError, KeyError, TypeError) as e:
        raise ExpertError(f"{task}: expert manifest {man_path} is corrupt ({type(e).__name__}: {e})")
    if man.get("task") != task:
        raise ExpertError(f"{task}: the expert at {d} was trained for {man.get('task')!r}, not {task!r}")
    if env is not None and sizes != (env.observation_size, env.goal_size, env.action_size):
        raise ExpertError(f"{task}: expert at {d} has obs/goal/action sizes {sizes}, the env has "
                          f"{(env.observation_size, env.goal_size, env.action_size)}")
    params_dir = os.path.join(os.path.abspath(d), PARAMS)
    try:
        params = jax.tree.map(jnp.asarray, read_params(params_dir))
        for k in POLICY_KEYS:
            params[k]
    except Exception as e:  # noqa: BLE001 - any orbax/IO failure is one line
        raise ExpertError(f"{task}: expert checkpoint {params_dir} is unreadable or corrupt ({rundir.error_line(e)})")
    if params["o_mean"].shape != (sizes[0],) or params["g_mean"].shape != (sizes[1],):
        raise ExpertError(f"{task}: expert checkpoint {params_dir} does not match its manifest's sizes")
    return Expert(task, params, int(arch["hidden"]), int(arch["layers"]), sizes[2],
                  float(man["clip_obs"]), float(man["norm_clip"]), man, d)


def outside_graph(task: str) -> Callable:
    """``--expert mpc``'s stand-in inside the graph: the planner answers GoAL's queries
    between chunks (goaljax.mpc.QueryPlanner), so a traced call is a bug, said in one line."""
    from goaljax.config import MPC_TASKS as TASKS

    if task not in TASKS:
        raise ExpertError(f"{task}: the MPC demonstrator plans {', '.join(TASKS)}; use the shipped expert, "
                          "--expert scripted or --expert PATH")

    def f(o, g, key=None):
        raise TypeError("--expert mpc plans outside the graph: it answers GoAL's queries only "
                        "(record demos for the other algorithms with python -m goaljax.mpc, then --demos FILE)")

    return f


def scripted(task: str) -> Callable:
    if task not in SCRIPTED_TASKS:
        raise ExpertError(f"{task}: no scripted controller (scripted: {', '.join(SCRIPTED_TASKS)}); "
                          "use --expert PATH or the shipped expert")
    from goaljax.envs.scripted import controller

    return controller(task)


def resolve(task: str, spec: str | None, env=None) -> Callable:
    """``--expert`` values: None/'shipped' → the shipped expert, 'scripted', 'mpc', or a PATH."""
    if spec == SCRIPTED:
        return scripted(task)
    if spec == MPC:
        return outside_graph(task)
    if spec in (None, "", "shipped"):
        return load(task, env=env)
    return load(task, spec, env=env)


def noisy(policy: Callable, prob: float, std: float) -> Callable:
    """Sec. 5.4.4's imperfect demonstrator: ``policy(obs, goal, key)``; with probability
    ``prob`` an action gets N(0, std²) noise on every dimension, then is clipped to [−1, 1]."""
    if not 0.0 <= prob <= 1.0:
        raise ValueError(f"demo noise probability must be in [0, 1], got {prob}")
    if std < 0:
        raise ValueError(f"demo noise std must be >= 0, got {std}")

    def f(obs, goal, key):
        u = policy(obs, goal)
        if prob == 0.0 or std == 0.0:
            return u
        return add_noise(u, key, prob, std)

    return f


def add_noise(u, key, prob, std):
    """``noisy``'s noise on actions ``u`` (``prob`` and ``std`` may be traced: a batched grid)."""
    k_b, k_n = jax.random.split(key)
    hit = jax.random.uniform(k_b, u.shape[:-1] + (1,)) < prob
    return jnp.clip(jnp.where(hit, u + std * jax.random.normal(k_n, u.shape), u), -1.0, 1.0)


# ----- measuring ----------------------------------------------------------------------
def final_states(env, policy: Callable, key, n: int):
    """The last states of ``n`` deterministic episodes of ``policy`` on fresh goals
    (traceable; its ``desired_goal`` is each episode's goal)."""
    s = jax.vmap(env.reset)(jax.random.split(key, n))

    def step(s, _):
        return jax.vmap(env.step)(s, jax.vmap(policy)(s.obs, s.desired_goal)), None

    s, _ = jax.lax.scan(step, s, None, env.episode_length)
    return s


def per_episode(run: Callable, episodes: int, seed: int, chunk: int) -> np.ndarray:
    """``run(key)`` -> (chunk, ...) per-episode values, over ``episodes`` fresh goals drawn
    chunk by chunk from ``seed`` (the goals every success measure here uses)."""
    out, key = [], jax.random.PRNGKey(seed)
    for _ in range(-(-episodes // chunk)):
        key, k = jax.random.split(key)
        out.append(np.asarray(run(k)))
    return np.concatenate(out)[:episodes]


def _rate(run: Callable, episodes: int, seed: int, chunk: int) -> float:
    return float(per_episode(run, episodes, seed, chunk).mean())


def success_rate(env, policy: Callable, episodes: int, seed: int = 0, chunk: int = 1000) -> float:
    """Deterministic success (last step, like evaluation) over ``episodes`` fresh goals."""
    chunk = min(chunk, episodes)
    run = jax.jit(lambda key: final_states(env, policy, key, chunk).success)
    return _rate(run, episodes, seed, chunk)


def scorer(env, template: Expert, chunk: int = 1000) -> Callable:
    """``rate(params, episodes, seed)``: success_rate of ``template`` with other parameters
    (same goals, same numbers), compiled once per episode chunk size, not once per policy."""
    compiled: dict = {}

    def rate(params, episodes: int, seed: int) -> float:
        c = min(chunk, episodes)
        if c not in compiled:
            compiled[c] = jax.jit(lambda p, key: final_states(
                env, lambda o, g: template.apply(p, o, g), key, c).success)
        return _rate(lambda k: compiled[c](params, k), episodes, seed, c)

    return rate


# ----- export from a training run ------------------------------------------------------
def policy_meta(cfg, env) -> dict:
    """The manifest fields ``load`` needs to rebuild a policy of this run's shape."""
    d = cfg.ddpg
    return {"task": cfg.env.task, "obs_size": env.observation_size, "goal_size": env.goal_size,
            "action_size": env.action_size, "architecture": {"hidden": d.hidden, "layers": d.layers, "output": "tanh"},
            "clip_obs": d.clip_obs, "norm_clip": d.norm_clip}


def export(run_dir: str, out: str, seed: int | None = None, episodes: int = 1000,
           command: str | None = None, select_episodes: int = 1000, step: int | None = None,
           force: bool = False) -> dict:
    """Take a run's checkpoint (the last, or ``step``); pick the seed (best success on
    ``select_episodes`` goals, unless given); measure it on ``episodes`` *other* fresh
    goals; save it to ``out`` as an expert, unless an expert already there measured
    better (``force`` overrides). ``step="best"`` scores every kept checkpoint and every
    policy snapshot of the run's best evaluations (``best/``) on the same selection goals,
    and per seed two weight averages (``average_params``): of its kept checkpoints, and of
    all its candidates. Returns the manifest."""
    from goaljax.config import Config, resolve_defaults
    from goaljax.envs import MODELS, PHYSICS, make

    if not os.path.isfile(os.path.join(run_dir, rundir.CONFIG)):
        raise ExpertError(f"{run_dir}: no {rundir.CONFIG} (not a goaljax run directory)")
    raw = rundir.read_config(run_dir)
    cfg = resolve_defaults(Config.from_dict({k: raw[k] for k in ("env", "ddpg", "run", "goal") if k in raw}))
    task, resolved = cfg.env.task, raw.get("resolved", {})
    physics = resolved.get("physics") if resolved.get("physics") in PHYSICS else cfg.env.physics
    model = resolved.get("model") if resolved.get("model") in MODELS else cfg.env.model
    env = make(task, physics, model=model)  # the backend and model it trained on
    seeds = list(range(cfg.run.seed, cfg.run.seed + cfg.run.num_seeds))
    steps = rundir.checkpoint_steps(run_dir)
    if not steps:
        raise ExpertError(f"{run_dir}: no checkpoint in {os.path.join(run_dir, rundir.CKPT)}")
    if step == "best":
        candidates = sorted(steps)
    elif step is None:
        candidates = [max(steps)]
    elif int(step) in steps:
        candidates = [int(step)]
    else:
        raise ExpertError(f"{run_dir}: no checkpoint {step} (kept: {sorted(steps)})")
    if seed is not None and seed not in seeds:
        raise ExpertError(f"{run_dir}: seed {seed} not in the run (seeds {seeds})")
    d = cfg.ddpg
    mk = lambda p: Expert(task, p, d.hidden, d.layers, env.action_size, d.clip_obs, d.norm_clip, {}, out)
    rate_of = scorer(env, mk(None))  # one compile for every candidate
    best, scores = None, {}
    pool: dict = {}  # seed index -> {chunk: (params, host)}, the distinct policies scored (for averages)

    def consider(label, v, st, i, p_, host_st):
        nonlocal best
        scores[label] = v
        pool.setdefault(i, {}).setdefault(int(host_st["chunk"]), (p_, host_st))
        if best is None or (v is not None and v > best[0]):
            best = (v if v is not None else -1.0, st, i, p_, host_st)

    snaps = []  # (seed, chunk) of the best/ snapshots to score, with --step best only
    if step == "best":
        for s_, have in sorted(rundir.snapshots(run_dir).items()):
            if s_ in seeds and seed in (None, s_):
                snaps += [(s_, c) for _, c in sorted(have, key=lambda t: t[1])]
    score = seed is None or len(candidates) + len(snaps) > 1
    ckpt_chunks: dict = {}  # seed index -> chunks of the checkpoints scored
    for st in candidates:  # each checkpoint's seeds on the same selection goals
        params_st, host_st = rundir.restore_policy(run_dir, st)  # (seeds, ...) leaves; no replay buffer
        for i, s_ in enumerate(seeds):
            if seed is not None and s_ != seed:
                continue
            p_ = jax.tree.map(lambda x: x[i], params_st)
            ckpt_chunks.setdefault(i, []).append(int(host_st["chunk"]))
            consider(f"checkpoint {st} seed {s_}",
                     rate_of(p_, select_episodes, 10_000 + i) if score else None,
                     st, i, p_, host_st)
    for s_, c in snaps:  # the best evaluations' policies (rundir.snapshot_if_best)
        sd = os.path.join(os.path.abspath(run_dir), rundir.BEST, rundir.snapshot_name(s_, c))
        info = read_json(os.path.join(sd, MANIFEST))
        p_ = read_params(os.path.join(sd, PARAMS))
        i = seeds.index(s_)
        consider(f"snapshot {c} seed {s_} (eval {info['eval_success']:.2f})",
                 rate_of(p_, select_episodes, 10_000 + i), f"{rundir.BEST}/{rundir.snapshot_name(s_, c)}",
                 i, p_, {"chunk": c, "wall_s": info["wall_s"]})
    if step == "best":  # weight averages of each seed's policies, scored like any candidate
        for i in sorted(pool):
            groups = (("checkpoints", sorted(ckpt_chunks.get(i, []))), ("all candidates", sorted(pool[i])))
            done = set()
            for what, chunks in groups:
                if len(chunks) < 2 or tuple(chunks) in done:
                    continue
                done.add(tuple(chunks))
                p_ = average_params([pool[i][c][0] for c in chunks])
                host_st = pool[i][chunks[-1]][1]  # steps and wall time of the newest member
                listed = ", ".join(map(str, chunks))
                consider(f"average of {what} (chunks {listed}) seed {seeds[i]}",
                         rate_of(p_, select_episodes, 10_000 + i), f"average of chunks {listed}", i, p_, host_st)
    if any(v is not None for v in scores.values()):
        print(f"selection on {select_episodes} goals: " +
              ", ".join(f"{k}: {v:.3f}" for k, v in scores.items()), file=sys.stderr)
    _, step, idx, params, host = best
    t0 = time.time()
    rate = rate_of(params, episodes, 20_000)  # goals disjoint from selection's keys
    per_iter = cfg.env.num_envs * env.episode_length
    man = {
        "task": task,
        "algo": cfg.run.algo,
        "trained_env_steps": int(host["chunk"]) * cfg.run.eval_every * per_iter,
        "seed": seeds[idx],
        # a number, best/s<seed>-c<chunk>, or "average of chunks a, b, ..." (average_params)
        "checkpoint": step if isinstance(step, str) else int(step),
        "train_wall_s": round(float(host["wall_s"]), 1),
        "train_wall_note": f"wall time of the whole run ({len(seeds)} seed(s) in one program)",
        "physics": env.physics,
        "model": env.model,
        "command": command or f"python -m goaljax.train (config below); exported from {run_dir}",
        "config": cfg.to_dict(),
        "jax": jax.__version__,
        **policy_meta(cfg, env),
        "success": {"rate": rate, "episodes": episodes, "physics": env.physics, "model": env.model,
                    "goals": "fresh resets from PRNGKey(20000), not those used to pick the seed",
                    "eval_wall_s": round(time.time() - t0, 1)},
        "seed_selection": {"episodes": select_episodes, "success": scores},
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    old = os.path.join(out, MANIFEST)
    if os.path.isfile(old) and not force:
        prev = read_json(old)["success"]["rate"]
        if prev > rate:
            print(f"kept the expert already in {out}: it measured {prev:.4f}, this one {rate:.4f} "
                  "(pass --force to replace it)", file=sys.stderr)
            return {**man, "kept_previous": prev}
    save(out, params, man)
    return man


def average_params(trees: list) -> dict:
    """The elementwise mean of policies' parameter trees (actor weights and normalizer
    statistics): a weight average of one run's policies (stochastic weight averaging, as
    Nikishin et al. 2018 do for RL), a candidate that ``export --step best`` scores beside
    the policies it averages; members of one run share their initialization and path."""
    return jax.tree.map(lambda *xs: np.mean(np.stack([np.asarray(x, np.float64) for x in xs]), 0)
                        .astype(np.asarray(xs[0]).dtype), *trees)


# ----- CLI ------------------------------------------------------------------------------
def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m goaljax.expert", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("list", help="shipped experts and their measured success")
    pe = sub.add_parser("eval", help="measure an expert's success on fresh goals")
    pe.add_argument("task")
    pe.add_argument("--expert", default=None, help="shipped (default), scripted, or a PATH")
    pe.add_argument("--episodes", type=int, default=1000)
    pe.add_argument("--physics", default="native")
    pe.add_argument("--model", default=None)
    pe.add_argument("--seed", type=int, default=0)
    px = sub.add_parser("export", help="save a training run's policy as an expert")
    px.add_argument("run_dir")
    px.add_argument("--out", required=True)
    px.add_argument("--seed", type=int, default=None, help="default: the best seed on 1000 goals")
    px.add_argument("--episodes", type=int, default=1000, help="fresh goals the exported expert is measured on")
    px.add_argument("--select_episodes", type=int, default=1000, help="goals each candidate is scored on")
    px.add_argument("--command", default=None, help="the command that trained it (for the manifest)")
    px.add_argument("--step", default=None, help="checkpoint to export: a number, or best (each kept checkpoint "
                                                  "and best/ snapshot, and their weight averages, scored on the selection goals); "
                                                  "default: the last")
    px.add_argument("--force", action="store_true", help="replace an existing expert that measured better")
    a = p.parse_args(argv)
    try:
        if a.cmd == "list":
            for t in available():
                m = read_json(os.path.join(shipped_path(t), MANIFEST))
                s = m["success"]
                print(f"{t:18s} success {s['rate']:.3f} over {s['episodes']} goals ({s['physics']}/{s['model']}); "
                      f"{m['algo']} {m['trained_env_steps']:,} env steps, seed {m['seed']}")
            from goaljax.config import MPC_TASKS

            print(f"GoAL on {', '.join(MPC_TASKS)} asks the model-predictive planner instead (--expert mpc; "
                  "its demo files: python -m goaljax.mpc; docs/experts.md)")
            return 0
        if a.cmd == "eval":
            from goaljax.envs import list_tasks, make

            if a.task not in list_tasks():
                raise ExpertError(f"unknown task {a.task!r}; valid: {', '.join(list_tasks())}")
            if a.episodes <= 0:
                raise ExpertError(f"--episodes must be positive, got {a.episodes}")
            env = make(a.task, a.physics, model=a.model)
            pol = resolve(a.task, a.expert, env=env)
            t0 = time.time()
            rate = success_rate(env, pol, a.episodes, seed=a.seed)
            print(f"{a.task} expert={a.expert or 'shipped'} {env.physics}/{env.model}: success {rate:.4f} "
                  f"over {a.episodes} fresh goals ({time.time() - t0:.1f} s)")
            return 0
        if min(a.episodes, a.select_episodes) <= 0:
            raise ExpertError(f"--episodes and --select_episodes must be positive, got {a.episodes}, "
                              f"{a.select_episodes}")
        man = export(a.run_dir, a.out, a.seed, a.episodes, a.command, select_episodes=a.select_episodes,
                     step=a.step, force=a.force)
        dest = (f"not saved, {a.out} keeps its {man['kept_previous']:.4f}" if "kept_previous" in man
                else f"-> {a.out}")
        print(f"{man['task']}: seed {man['seed']}, success {man['success']['rate']:.4f} over "
              f"{man['success']['episodes']} goals {dest}")
        return 0
    except ExpertError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except rundir.SaveError as e:  # disk full, permission: the expert folder is left as it was
        print(f"error: the expert could not be written to {e}; {e.out} is unchanged", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
