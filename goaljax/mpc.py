"""A model-predictive demonstrator for the ShadowHand manipulation tasks (MuJoCo C).

Predictive sampling, as in MuJoCo MPC (Howell et al. 2022): at every env step, from the
episode's exact physics state, ``samples`` control sequences over ``horizon`` env steps
are rolled out with ``mujoco.rollout`` on the planning model (the nominal plan kept as
sample 0, the others the nominal plus N(0, sigma²) in action space); the cheapest one's
first env step is executed on the env's own model and the plan is shifted by one step.
Each sample's perturbation is drawn at ``noise_knots`` knots over the plan and linear
between them (smooth; with 0 they are independent per step, and the executed actions are
a bounded random walk that a fitted network predicts no better than their mean).
Cost per planned env step t, on the object's pose against the goal::

    min(d_pos / pos_scale + d_rot / rot_scale, cap) + drop · 1[object below 8 cm]

(``cost quadratic``: the terms squared; ``cost max``: the larger term), summed over the plan; success is read at the
episode's last step only, so with ``to_end`` the plans stop there (the horizon shrinks
over the last steps) and that step's cost is weighted ``end_weight``. The planning model
may integrate with a coarser physics timestep (``plan_timestep``: the same 0.04 s env
step in fewer physics steps), which buys horizon; executed steps always use the env's.

This module's defaults are the best setting measured on the reference models
(experiments/results/hand_mpc_probe); it is slow (tens of seconds per 100-step episode
on one core), so it serves where demos are few: a demo file recorded once
(``python -m goaljax.mpc``, read by ``--demos FILE``), or GoAL's queries answered
between chunks (``--expert mpc``, the host-query path goaljax.teach uses).

    python -m goaljax.mpc --task hand_block --goals 400 --out demos/hand_block_mpc.npz
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from typing import Optional

import numpy as np

from goaljax.config import MPC_TASKS, _f  # _f: a field with its --help
from goaljax.hostq import HostAnswers, Query, fresh_line, new_queries

TASKS = MPC_TASKS
COSTS = ("linear", "quadratic", "max")
DROPPED_Z = 0.08  # the object rests at z 0.14-0.18 m on the palm; below 8 cm it fell


# Planner settings added after demo files were first recorded, with the value every file
# recorded before them was planned with (a file's meta lacks them); a later change of
# their default does not change what those files hold.
PREDATES = {"exact_last": 0, "noise_knots": 0}


class MPCError(ValueError):
    pass


@dataclass(frozen=True)
class MPCConfig:
    """The planner's settings (defaults: the best measured on hand_block and hand_egg)."""

    samples: int = _f(32, "control sequences rolled out per env step (the nominal plan is one of them)")
    horizon: int = _f(24, "planned env steps")
    knots: int = _f(0, "spline knots over the horizon, linear between them (0: one action per env step)")
    noise_knots: int = _f(4, "draw each sample's perturbation at this many knots over the planned steps (at "
                             "most one per planned step) and interpolate linearly between them: smooth "
                             "perturbations of a per-step plan (0: independent noise at every env step)")
    sigma: float = _f(0.25, "sample std in action space ([-1, 1])")
    pos_scale: float = _f(0.0, "metres per unit of position cost (0: the task's success threshold)")
    rot_scale: float = _f(0.1, "radians per unit of rotation cost")
    cost: str = _f("linear", "cost shape: linear (d_pos/pos_scale + d_rot/rot_scale), quadratic (their squares) "
                             "or max (the larger of the two: below 1 where both thresholds are met)")
    cap: float = _f(1e9, "cap on a step's pose cost")
    drop: float = _f(1e4, "cost per planned step with the object below 8 cm (dropped)")
    terminal: float = _f(3.0, "weight of a plan's last step when it is not the episode's last")
    to_end: bool = _f(True, "plan no further than the episode's last step, where success is read")
    end_weight: float = _f(30.0, "weight of the episode's last step once a plan reaches it (to_end)")
    plan_timestep: float = _f(0.008, "physics timestep of the planning model (0: the env's own)")
    exact_last: int = _f(0, "plan the episode's last this many env steps on the env's own model instead of the "
                            "coarser planning model (its 24-step predictions of the object are off by about the "
                            "success thresholds; 0: the planning model throughout)")
    temperature: float = _f(0.0, "MPPI: the next plan is the samples' mean weighted by exp(-cost / (T * SD of "
                                 "the costs)) (0: the best sample)")
    switch: int = _f(0, "env step before which the position term is scaled by pos_early")
    pos_early: float = _f(1.0, "the position term's scale before switch")
    vel: float = _f(0.0, "cost per planned step per 0.1 m/s of object speed")
    tries: int = _f(1, "plan the episode again from its start until it meets the goal, at most this often")
    threads: int = _f(1, "rollout threads")


def check(cfg: MPCConfig, env) -> None:
    """MPCError (one line) for settings the planner cannot use on ``env``."""
    if env.name not in TASKS:
        raise MPCError(f"the MPC demonstrator plans {', '.join(TASKS)}, not {env.name}")
    for name in ("samples", "horizon", "tries", "threads"):
        if getattr(cfg, name) < 1:
            raise MPCError(f"--{name} must be at least 1, got {getattr(cfg, name)}")
    if cfg.knots and not 2 <= cfg.knots <= cfg.horizon:
        raise MPCError(f"--knots must be 0 or 2 to --horizon ({cfg.horizon}), got {cfg.knots}")
    if cfg.noise_knots == 1 or cfg.noise_knots < 0:
        raise MPCError(f"--noise_knots must be 0 or at least 2, got {cfg.noise_knots}")
    if cfg.to_end and cfg.knots:
        raise MPCError("--to_end plans one action per env step: use it with --knots 0 (or --no-to_end)")
    if cfg.cost not in COSTS:
        raise MPCError(f"unknown --cost {cfg.cost!r}; valid: {', '.join(COSTS)}")
    for name in ("sigma", "rot_scale", "cap"):
        if not getattr(cfg, name) > 0:
            raise MPCError(f"--{name} must be positive, got {getattr(cfg, name):g}")
    if cfg.pos_scale < 0 or cfg.plan_timestep < 0 or cfg.temperature < 0 or cfg.exact_last < 0:
        raise MPCError("--pos_scale, --plan_timestep, --temperature and --exact_last must be >= 0")
    plan_substeps(cfg, env)


def plan_substeps(cfg: MPCConfig, env) -> int:
    """Physics steps of the planning model per env step."""
    step = env.n_substeps * env.mj_model.opt.timestep
    if not cfg.plan_timestep:
        return env.n_substeps
    n = int(round(step / cfg.plan_timestep))
    if n < 1 or abs(n * cfg.plan_timestep - step) > 1e-9:
        raise MPCError(f"--plan_timestep {cfg.plan_timestep:g} must divide the env step ({step:g} s)")
    return n


def between_knots(knots, steps: int):
    """(S, K, nu) values at K evenly spaced knots -> (S, steps, nu), linear between them."""
    K = knots.shape[1]
    t = np.linspace(0, K - 1, steps)
    i0 = np.floor(t).astype(int).clip(0, K - 2)
    w = (t - i0)[None, :, None]
    return knots[:, i0] * (1 - w) + knots[:, i0 + 1] * w


def quat_angle(qa, qb):
    """Rotation angle 2·arccos(w of qa·conj(qb)) as the reference computes it (no abs)."""
    w = np.sum(np.asarray(qa) * np.asarray(qb), axis=-1)
    return 2.0 * np.arccos(np.clip(w, -1.0, 1.0))


class Planner:
    """Predictive sampling on one env's model; ``episode(row, goal, rng)`` plans and
    executes one whole episode from integration-state ``row``."""

    def __init__(self, env, cfg: MPCConfig = MPCConfig(), seed: int = 0):
        import mujoco
        import mujoco.rollout

        check(cfg, env)
        self.env, self.cfg = env, cfg
        m = self.m = env.mj_model
        self.plan_sub = plan_substeps(cfg, env)
        self.plan_m = m
        if cfg.plan_timestep:
            self.plan_m = copy.copy(m)
            self.plan_m.opt.timestep = cfg.plan_timestep
        self.datas = [mujoco.MjData(self.plan_m) for _ in range(cfg.threads)]
        self.exact_datas = [mujoco.MjData(m) for _ in range(cfg.threads)] if cfg.exact_last else None
        self.exec_data = mujoco.MjData(m)
        self.runner = mujoco.rollout.Rollout(nthread=cfg.threads)
        self.obj_q = env._obj_q
        self.obj_vel = 1 + m.nq + env._obj_v  # the object's linear velocity in a full-physics state row
        r = np.asarray(m.actuator_ctrlrange, np.float64)
        self.center, self.half, self.lo, self.hi = (r[:, 1] + r[:, 0]) / 2, (r[:, 1] - r[:, 0]) / 2, r[:, 0], r[:, 1]
        self.nu = m.nu
        self.nfull = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self.pos_scale = cfg.pos_scale or env.distance_threshold
        self.rng = np.random.default_rng(seed)

    def ctrl(self, u):
        return np.clip(self.center + u * self.half, self.lo, self.hi)

    def expand(self, knots):
        """(S, K, nu) knots -> (S, horizon, nu) per-env-step actions (linear between knots)."""
        return knots if self.cfg.knots == 0 else between_knots(knots, self.cfg.horizon)

    def noise(self, rng, k):
        """(samples, k, nu) perturbations of a k-step plan: independent per step, or drawn at
        ``noise_knots`` knots (fewer when the plan is shorter) and linear between them."""
        c = self.cfg
        if not c.noise_knots or k < 2:
            return rng.normal(0.0, c.sigma, (c.samples, k, self.nu))
        return between_knots(rng.normal(0.0, c.sigma, (c.samples, min(c.noise_knots, k), self.nu)), k)

    def cost(self, obj_qpos, goal, end=None, obj_vel=None, t0=0):
        """obj_qpos (S, T, 7) at each planned env step's end -> (S,) cost; ``end``: the last
        step's weight when it is the episode's last step (``to_end``)."""
        import jax.numpy as jnp

        c = self.cfg
        d_pos = np.linalg.norm(obj_qpos[..., :3] - goal[:3], axis=-1)
        if self.env.ignore_z:  # pen: the goal's z Euler angle is copied into the achieved one
            d_rot = np.asarray(self.env.goal_distances(jnp.asarray(obj_qpos, jnp.float32),
                                                       jnp.broadcast_to(jnp.asarray(goal, jnp.float32),
                                                                        obj_qpos.shape)))[1]
        else:
            d_rot = quat_angle(obj_qpos[..., 3:], goal[3:])
        t = t0 + 1 + np.arange(obj_qpos.shape[1])
        d_pos = d_pos * np.where(t < c.switch, c.pos_early, 1.0)
        if c.cost == "linear":  # no quadratic blow-up far from the goal: both terms keep pulling
            j = np.minimum(d_pos / self.pos_scale + d_rot / c.rot_scale, c.cap)
        elif c.cost == "max":  # success's own shape: neither error may be traded for the other
            j = np.minimum(np.maximum(d_pos / self.pos_scale, d_rot / c.rot_scale), c.cap)
        else:
            j = np.minimum((d_pos / self.pos_scale) ** 2 + (d_rot / c.rot_scale) ** 2, c.cap)
        j = j + c.drop * (obj_qpos[..., 2] < DROPPED_Z)
        if c.vel:
            j = j + c.vel * np.linalg.norm(obj_vel, axis=-1) / 0.1
        j[:, -1] *= end if end is not None else c.terminal
        return j.sum(-1)

    def candidates(self, t_env: int, k: int):
        """(L, k, nu) plans to roll out beside the nominal at env step ``t_env`` (L < samples;
        they replace random samples 1..L), or None: random samples only."""
        return None

    def plan_once(self, row, goal, rng, start: int = 0):
        """The episode from env step ``start`` (its state ``row``) toward ``goal``: ((H - start,
        nu) float32 actions, met at the episode's last step)."""
        import mujoco

        from goaljax.envs.physics.base import STATE_SPEC

        c, m, d = self.cfg, self.m, self.exec_data
        H = self.env.episode_length
        K = c.knots if c.knots else c.horizon
        nominal = np.zeros((K, self.nu))
        mujoco.mj_setState(m, d, np.asarray(row, np.float64), STATE_SPEC)
        actions = []
        full = np.empty(self.nfull)
        if not 0 <= start < H:
            raise MPCError(f"a plan starts at env step 0 to {H - 1}, not {start}")
        for t_env in range(start, H):
            mujoco.mj_getState(m, d, full, mujoco.mjtState.mjSTATE_FULLPHYSICS)
            k = min(K, H - t_env) if c.to_end else K
            end = c.end_weight if c.to_end and t_env + k == H else None
            nominal = nominal[:k]
            noise = self.noise(rng, k)
            noise[0] = 0.0
            knots = np.clip(nominal[None] + noise, -1.0, 1.0)
            extra = self.candidates(t_env, k)
            if extra is not None:  # fixed candidates beside the nominal, in place of random samples
                knots[1 : 1 + len(extra)] = extra[: c.samples - 1]
            u = self.expand(knots)  # (S, horizon, nu)
            exact = t_env >= H - c.exact_last  # the end game on the env's own model
            pm, sub, datas = (m, self.env.n_substeps, self.exact_datas) if exact else \
                (self.plan_m, self.plan_sub, self.datas)
            ctrl = np.repeat(self.ctrl(u), sub, axis=1)
            init = np.broadcast_to(full, (c.samples, self.nfull))
            warm = np.broadcast_to(d.qacc_warmstart, (c.samples, m.nv))
            state, _ = self.runner.rollout(pm, datas, init, ctrl, initial_warmstart=warm)
            ends = state[:, sub - 1 :: sub]  # (S, horizon, nfull)
            obj = ends[..., 1 + self.obj_q : 8 + self.obj_q]
            cost = self.cost(obj, goal, end, ends[..., self.obj_vel : self.obj_vel + 3], t_env)
            if c.temperature > 0:  # MPPI: the cost-weighted mean of the samples becomes the plan
                w = np.exp(-(cost - cost.min()) / (c.temperature * max(np.std(cost), 1e-9)))
                plan_knots = np.tensordot(w / w.sum(), knots, axes=1)
                plan_u = self.expand(plan_knots[None])[0]
            else:  # predictive sampling: the best sample
                best = int(np.argmin(cost))
                plan_knots, plan_u = knots[best], u[best]
            act = plan_u[0].astype(np.float32)  # what env.step receives
            actions.append(act)
            d.ctrl[:] = self.ctrl(act.astype(np.float64))
            mujoco.mj_step(m, d, nstep=self.env.n_substeps)
            if c.knots:  # shift the plan by one env step
                t = np.linspace(0, c.knots - 1, c.horizon)
                shifted = np.concatenate([plan_u[1:], plan_u[-1:]])
                nominal = np.stack([shifted[np.argmin(np.abs(t - j))] for j in range(c.knots)])
            else:
                nominal = np.concatenate([plan_knots[1:], plan_knots[-1:]])
        return np.stack(actions), self.met(d.qpos[self.obj_q : self.obj_q + 7], goal)

    def episode(self, row, goal, rng=None, start: int = 0):
        """Plan the episode (from env step ``start``, its state ``row``), again from there
        (fresh samples) while it misses the goal, at most ``tries`` times: ((H - start, nu)
        actions, met, tries used); the last try is kept."""
        rng = self.rng if rng is None else rng
        for k in range(self.cfg.tries):
            u, ok = self.plan_once(row, np.asarray(goal, np.float64), rng, start)
            if ok:
                break
        return u, ok, k + 1

    def met(self, obj_qpos, goal) -> bool:
        """The task's success on the executed state (the planner's own check)."""
        import jax.numpy as jnp

        return bool(self.env.is_success(jnp.asarray(obj_qpos, jnp.float32), jnp.asarray(goal, jnp.float32)))


def replayer(env):
    """jit(s0, (H, nu) actions) -> (obs (H+1, o), ag (H+1, g), final success): the env's
    own record of an executed plan (the same code training uses)."""
    import jax
    import jax.numpy as jnp

    def run(s0, u):
        def step(s, a):
            s = env.step(s, a)
            return s, (s.obs, s.achieved_goal)

        s_T, (obs, ag) = jax.lax.scan(step, s0, u)
        return (jnp.concatenate([s0.obs[None], obs]), jnp.concatenate([s0.achieved_goal[None], ag]), s_T.success)

    return jax.jit(run)


def demo_from(planner: Planner, replay, s0, rng) -> tuple[dict, float, int]:
    """One demonstration from env state ``s0`` (its physics and goal): (episode dict with
    demofile's fields, seconds, tries)."""
    t0 = time.time()
    row = planner.env.backend.to_state_row(s0.physics)
    u, _, tries = planner.episode(row, np.asarray(s0.desired_goal, np.float64), rng)
    obs, ag, ok = replay(s0, u)
    ep = {"obs": np.asarray(obs), "ag": np.asarray(ag), "g": np.asarray(s0.desired_goal), "u": u,
          "ok": float(ok)}
    return ep, time.time() - t0, tries


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson interval of k successes in n."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


# ----- answering GoAL's queries (--expert mpc) ---------------------------------------------
RUN_FILE = "mpc.json"  # the planner settings a run's queries are planned with


def recorded(planner: dict, threads: int = 1) -> MPCConfig:
    """The planner of recorded settings (a demo file's or a run's): a setting newer than the
    record at its PREDATES value."""
    return MPCConfig(**{**PREDATES, **planner, "threads": threads})


def run_planner(logdir: str, threads: int = 1, say=None) -> MPCConfig:
    """The planner of the run in ``logdir``: the settings in its mpc.json; for a run with
    checkpoints but no mpc.json (begun before runs recorded it) the defaults with the
    PREDATES values; for a new run today's defaults. Written to mpc.json if absent, so a
    resumed run plans as it began whatever the defaults have become since."""
    from goaljax import rundir

    names = {f.name for f in dataclasses.fields(MPCConfig)} - {"threads"}
    path = os.path.join(logdir, RUN_FILE)
    if os.path.exists(path):
        have = rundir.read_json(path)
        unknown = sorted(set(have) - names)
        if unknown:
            raise MPCError(f"{path} names planner settings this goaljax does not know ({', '.join(unknown)})")
        cfg = recorded(have, threads)
        how = "as the run recorded"
    elif rundir.latest_checkpoint(logdir) is not None:
        cfg = recorded({}, threads)  # every setting at its PREDATES value
        how = "as planned before runs recorded them"
    else:
        cfg, how = MPCConfig(threads=threads), "the defaults"
    check_fields = {k: v for k, v in dataclasses.asdict(cfg).items() if k != "threads"}
    if not os.path.exists(path):
        os.makedirs(logdir, exist_ok=True)
        rundir.write_json(path, check_fields)
    if say is not None:
        say(f"queries: planner settings {how} ({path})")
    return cfg


def planning_env(env):
    """(the env a query's demo is planned and recorded on, physics state of ``env`` -> its
    state there). On native physics, ``env`` itself. On MJX, a native env of the same task
    and model: the planner's own episode on MuJoCo C is the demo that enters Ω, because an
    MJX replay of its actions, open loop, drifts off (on 40 hand_block goals planned on the
    pruned model, 12 met on MuJoCo C and 4 of those on MJX; experiments/hand_mpc_mjx.py)."""
    import jax

    if env.physics == "native":
        return env, lambda p: jax.tree.map(jax.numpy.asarray, p)
    from goaljax.envs import make

    twin = make(env.name, "native", model=env.model, num_threads=1,
                rotation_symmetric=getattr(env, "rotation_symmetric", False))
    return twin, lambda p: twin.backend.from_state_row(env.backend.to_state_row(p))


class QueryPlanner(HostAnswers):
    """goaljax.train's hook for ``--expert mpc``: GoAL's queries trigger inside the graph as
    usual, but their demos are planned here, at the chunk's end, from each query's initial
    physics state and goal (the host-query path goaljax.teach uses: the query's place in
    the budget is reserved until its demo enters Ω through ``GoalTrainer.answer``, before
    the chunk's checkpoint is written). So a demo enters Ω at the end of the chunk it was
    asked in, not in the same iteration as with an in-graph expert. On MJX the demo is
    planned and recorded on MuJoCo C with the same model (``planning_env``). Each query is a line of
    the run's queries.jsonl (answered_by "mpc", its seconds and whether it met its goal);
    its samples are drawn from (seed, iteration, slot): a resumed run plans the same."""

    prog = "python -m goaljax.train"

    def __init__(self, cfg: MPCConfig, logdir: str, say=None):
        self.cfg, self.logdir = cfg, logdir
        self.say = say or (lambda s: print(s, file=sys.stderr, flush=True))
        self.asked = 0

    def start(self, tr, env, carry, seeds, per_iter):
        import jax

        carry = super().start(tr, env, carry, seeds, per_iter)
        twin, self.carry_over = planning_env(env)
        self.planner = Planner(twin, self.cfg)
        self.replay = replayer(twin)
        self.reset_to = jax.jit(twin.reset_to)
        c = self.cfg
        noise = f"{c.noise_knots} knots" if c.noise_knots else "every step"
        self.say(f"queries: planned by the MPC demonstrator at each chunk's end ({c.samples} samples x {c.horizon} "
                 f"env steps, {c.cost} cost, noise at {noise}, {c.threads} threads; tens of seconds a query, "
                 f"training waits)")
        return carry

    def after_chunk(self, carry, m, ci, steps):
        import jax

        answers = []
        for (_, _, j), kw in new_queries(m, self.seeds, ci, self.eval_every, self.per_iter):
            self.asked += 1
            q = Query(id=self.asked, **kw)
            s0 = self.reset_to(self.carry_over(q.physics), jax.numpy.asarray(q.goal))
            ep, secs, _ = demo_from(self.planner, self.replay, s0, np.random.default_rng([q.seed, q.iteration, j]))
            answers.append((q, ep, "mpc", secs))
            self.say(f"{fresh_line()}mpc: seed {q.seed}, query at iteration {q.iteration}: planned in {secs:.1f} s, "
                     f"{'met' if ep['ok'] > 0.5 else 'missed'} its goal")
        return self.apply(carry, answers, ci + 1)  # into Ω, each a line of queries.jsonl


# ----- recording a demo file ------------------------------------------------------------------
@dataclass(frozen=True)
class RecordConfig:
    task: str = _f("hand_block", f"task: {', '.join(TASKS)}")
    goals: int = _f(400, "demonstrations toward sampled goals (a rerun with more goals extends the file)")
    out: Optional[str] = _f(None, "demo file to write (required); rewritten atomically after each demo, and an "
                                  "existing one with the same settings is continued")
    seed: int = _f(0, "seed of the sampled goals (goal i: fold_in(PRNGKey(seed), i)) and of the planner's samples")
    model: str = _f("reference", "the env's model (the planner plans on it)")


def _meta(rc: RecordConfig, cfg: MPCConfig) -> dict:
    """What identifies a demo file's demos (the rollout threads do not change a bit of them)."""
    planner = {k: v for k, v in dataclasses.asdict(cfg).items() if k != "threads"}
    return {"task": rc.task, "by": "mpc", "seed": rc.seed, "model": rc.model, "planner": planner}


def record(rc: RecordConfig, cfg: MPCConfig, say=print) -> dict:
    """Plan ``rc.goals`` demos into ``rc.out`` (continuing a file with the same settings);
    returns the file's meta. MPCError (one line) on bad settings or a file that differs."""
    import jax

    from goaljax import demofile
    from goaljax.envs import MODELS, make

    if rc.out is None:
        raise MPCError("--out FILE is required (the demo file to write)")
    if rc.task not in TASKS:
        raise MPCError(f"unknown --task {rc.task!r}; the MPC demonstrator plans {', '.join(TASKS)}")
    if rc.goals < 1:
        raise MPCError(f"--goals must be at least 1, got {rc.goals}")
    if rc.model not in MODELS:
        raise MPCError(f"unknown --model {rc.model!r}; valid: {', '.join(MODELS)}")
    env = make(rc.task, "native", model=rc.model, num_threads=1)
    check(cfg, env)
    want = _meta(rc, cfg)
    eps, secs, tries = [], [], []
    if os.path.exists(rc.out):
        try:
            arrays, meta = demofile.load(rc.out, env)
        except demofile.DemoFileError as e:
            raise MPCError(f"--out {rc.out} exists and is not this task's demo file ({e}); nothing is overwritten")
        have = {k: meta.get(k) for k in want}
        if isinstance(have["planner"], dict):  # a setting newer than the file: planned as before it existed
            have["planner"] = {**{k: v for k, v in have["planner"].items() if k != "threads"},
                               **{k: PREDATES[k] for k in want["planner"] if k not in have["planner"] and k in PREDATES}}
        if have != want:
            diff = sorted(k for k in want if have[k] != want[k])
            raise MPCError(f"--out {rc.out} holds demos recorded with other settings ({', '.join(diff)}); "
                           f"pass another --out (nothing is overwritten)")
        n = arrays["ok"].shape[0]
        eps = demofile.episodes(arrays)
        secs, tries = list(meta.get("seconds", [])), list(meta.get("tries", []))
        if n >= rc.goals:
            say(f"mpc: {rc.out} already holds {n} demos (>= --goals {rc.goals}): nothing to do")
            return meta
        say(f"mpc: {rc.out} holds {n} demos with these settings; continuing to {rc.goals}")
    planner = Planner(env, cfg, rc.seed)
    replay = replayer(env)
    reset = jax.jit(env.reset)
    base = jax.random.PRNGKey(rc.seed)
    for i in range(len(eps), rc.goals):
        s0 = reset(jax.random.fold_in(base, i))
        ep, s, k = demo_from(planner, replay, s0, np.random.default_rng([rc.seed, i]))
        eps.append(ep)
        secs.append(round(s, 2))
        tries.append(k)
        ok = [e["ok"] > 0.5 for e in eps]
        meta = {**want, "n": len(eps), "success": float(np.mean(ok)), "seconds": secs, "tries": tries,
                "seconds_per_demo": round(float(np.mean(secs)), 2)}
        demofile.save_episodes(rc.out, eps, meta)
        lo, hi = wilson(sum(ok), len(ok))
        say(f"mpc: demo {i + 1}/{rc.goals}: {s:.1f} s, {k} {'try' if k == 1 else 'tries'}, "
            f"{'met' if ok[-1] else 'missed'}; {sum(ok)} of {len(ok)} met ({sum(ok) / len(ok):.3f}, 95 % "
            f"{lo:.2f}-{hi:.2f})")
    return meta


def main(argv=None) -> int:
    from goaljax.cli import add_flags

    p = argparse.ArgumentParser(prog="python -m goaljax.mpc", allow_abbrev=False,
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                                description="Record model-predictive demonstrations of a ShadowHand manipulation "
                                            "task into a demo file (goaljax.train --demos FILE reads it).")
    g = p.add_argument_group("record")
    add_flags(g, RecordConfig)
    g = p.add_argument_group("planner")
    add_flags(g, MPCConfig)
    ns = vars(p.parse_args(argv))
    rc = RecordConfig(**{f.name: ns[f.name] for f in dataclasses.fields(RecordConfig)})
    cfg = MPCConfig(**{f.name: ns[f.name] for f in dataclasses.fields(MPCConfig)})
    try:
        meta = record(rc, cfg, say=lambda s: print(s, file=sys.stderr, flush=True))
    except MPCError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps({k: meta[k] for k in ("task", "n", "success", "seconds_per_demo") if k in meta}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
