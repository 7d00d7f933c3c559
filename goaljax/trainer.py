"""The jit-compiled DDPG(+HER) trainer: one iteration = collect → store → update.

``make_trainer(cfg, env)`` returns pure functions:

* ``init(key) -> Carry``: networks, optimizers, normalizers, an empty replay buffer;
* ``chunk(carry) -> (carry, metrics)``: ``eval_every`` iterations in a ``lax.scan``
  followed by one deterministic evaluation;

and a seed sweep is ``jax.vmap`` of both over seed keys (one program). Stages are
methods of the trainer; the algorithms with demonstrations (``goaljax.goal``,
``goaljax.ddpg_demo``) wrap it and reuse its stages, adding theirs between ``collect``
and ``store`` and an actor-loss term inside ``update``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Optional

import jax
import jax.numpy as jnp
from flax import struct

from goaljax import ddpg, normalizer as nz, replay
from goaljax.config import Config, resolve_defaults

TRACE_COUNT = {"iteration": 0}  # incremented each time an iteration is traced (tests guard it)
SEED_AXIS = "seed"  # axis name of the vmap over seeds in goaljax.train


def check_shape(what: str, x, shape: tuple) -> None:
    """Trace-time check where two stages meet: ``x`` has ``shape`` (None: any size)."""
    if len(x.shape) != len(shape) or any(s is not None and s != t for s, t in zip(shape, x.shape)):
        raise ValueError(f"{what}: expected shape {shape}, got {tuple(x.shape)}")


def check_episodes(eps: replay.Episodes, n, env) -> None:
    H, o, g, a = env.episode_length, env.observation_size, env.goal_size, env.action_size
    check_shape("episodes.obs", eps.obs, (n, H + 1, o))
    check_shape("episodes.ag", eps.ag, (n, H + 1, g))
    check_shape("episodes.g", eps.g, (n, g))
    check_shape("episodes.u", eps.u, (n, H, a))


PHYSICS_FAULTS = "physics_faults"  # rollout_from adds it to the final states' info: (n,) int32


def collect_metrics(s_T) -> dict:
    """Per-iteration metrics of the collected episodes (final states ``s_T``): their
    success, and how many of them had a physics fault (a step MuJoCo reset or that went
    non-finite: the rest of that episode starts over from qpos0)."""
    return {"train_success": s_T.success.mean(),
            PHYSICS_FAULTS: (s_T.info[PHYSICS_FAULTS] > 0).sum().astype(jnp.int32)}


def scan_mean(step, init, keys):
    """``lax.scan`` of ``step(carry, key) -> (carry, metrics)`` over ``keys``, the metrics
    averaged over the steps; with no keys, zeros shaped like one step's metrics."""
    out, m = jax.lax.scan(step, init, keys)
    if keys.shape[0]:
        return out, jax.tree.map(jnp.mean, m)
    shapes = jax.eval_shape(step, init, jax.random.PRNGKey(0))[1]
    return out, jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), shapes)


def knob(c, name: str, default):
    """Setting ``name`` for this carry's member: its batched-grid value (a traced scalar)
    when the run batches it, else ``default`` (the config's, a Python constant)."""
    return c.knobs.get(name, default)


@struct.dataclass
class Carry:
    params: ddpg.Params
    o_norm: nz.Normalizer
    g_norm: nz.Normalizer
    buffer: replay.Buffer
    key: jax.Array
    iteration: jax.Array  # () int32
    env_steps: jax.Array  # () int32
    episodes: jax.Array  # () int32 episodes collected (GoAL anneals λ2 on it)
    # a batched grid's per-member values of numeric settings (config.BATCHABLE), {} otherwise
    knobs: dict = struct.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class Trainer:
    cfg: Config
    env: Any  # with --goal_split x: the env whose goals are the training half (envs.split)
    nets: ddpg.Nets
    gamma: float
    future_p: float
    unseen_env: Any = None  # --goal_split x: the other half, evaluated as success_unseen

    # ----- setup -------------------------------------------------------------------
    def init(self, key: jax.Array, knobs: Optional[dict] = None) -> Carry:
        """``knobs``: this member's values of a batched grid (``knob`` reads them)."""
        e = self.env
        k_p, k_run = jax.random.split(key)
        params = ddpg.init_params(self.nets, k_p, e.observation_size, e.goal_size, e.action_size)
        buf = replay.init(self.cfg.ddpg.buffer_episodes, e.episode_length, e.observation_size,
                          e.goal_size, e.action_size)
        z = jnp.zeros((), jnp.int32)
        return Carry(params, nz.init(e.observation_size), nz.init(e.goal_size), buf, k_run, z, z, z,
                     dict(knobs or {}))

    # ----- policy ------------------------------------------------------------------
    def normalize_inputs(self, c: Carry, o, g):
        """Raw obs and goals (any batch shape) as the networks see them: clipped to
        ±clip_obs, normalized with the carry's running statistics, clipped to ±norm_clip."""
        d = self.cfg.ddpg
        no = nz.normalize(c.o_norm, jnp.clip(o, -d.clip_obs, d.clip_obs), d.norm_clip)
        ng = nz.normalize(c.g_norm, jnp.clip(g, -d.clip_obs, d.clip_obs), d.norm_clip)
        return no, ng

    def act(self, c: Carry, o, g):
        """Deterministic policy on raw (batched) obs and goals."""
        return self.nets.actor.apply(c.params.actor, *self.normalize_inputs(c, o, g))

    def explore(self, c: Carry, o, g, key):
        """baselines: u = clip(π + noise_eps·N(0,1)); with prob random_eps a uniform action."""
        d = self.cfg.ddpg
        k_n, k_r, k_u = jax.random.split(key, 3)
        u = self.act(c, o, g)
        u = jnp.clip(u + d.noise_eps * jax.random.normal(k_n, u.shape), -1.0, 1.0)
        rand = jax.random.uniform(k_u, u.shape, minval=-1.0, maxval=1.0)
        pick = jax.random.uniform(k_r, u.shape[:-1] + (1,)) < d.random_eps
        return jnp.where(pick, rand, u)

    # ----- stages ------------------------------------------------------------------
    def rollout(self, c: Carry, key, n: int, policy):
        """n episodes of H steps from fresh resets; returns Episodes and final success."""
        eps, s_T = self.rollout_states(c, key, n, policy)
        return eps, s_T.success

    def rollout_states(self, c: Carry, key, n: int, policy, env=None):
        """As ``rollout``, returning the final env states (success, init_physics) instead;
        ``env``: whose resets start the episodes (default the trainer's)."""
        k_reset, k_steps = jax.random.split(key)
        s = jax.vmap((env or self.env).reset)(jax.random.split(k_reset, n))
        return self.rollout_from(s, k_steps, policy)

    def rollout_from(self, s, key, policy):
        """H steps of ``policy(obs, goal, key)`` (batched) from env states ``s``:
        Episodes and the final states."""
        e = self.env

        def step(s, k):
            u = policy(s.obs, s.desired_goal, k)
            s2 = jax.vmap(e.step)(s, u)
            return s2, (s.obs, s.achieved_goal, u, ~s2.info["physics_ok"])

        s_T, (obs, ag, u, bad) = jax.lax.scan(step, s, jax.random.split(key, e.episode_length))
        sw = lambda x: jnp.swapaxes(x, 0, 1)  # (H, n, ...) → (n, H, ...)
        eps = replay.Episodes(
            obs=jnp.concatenate([sw(obs), s_T.obs[:, None]], 1),
            ag=jnp.concatenate([sw(ag), s_T.achieved_goal[:, None]], 1),
            g=s_T.desired_goal, u=sw(u))
        # steps whose physics failed (MuJoCo reset the simulation, or it went non-finite)
        s_T = s_T.replace(info={**s_T.info, PHYSICS_FAULTS: bad.sum(0).astype(jnp.int32)})
        return eps, s_T

    def collect(self, c: Carry, key):
        eps, s_T = self.collect_states(c, key)
        return eps, s_T.success

    def collect_states(self, c: Carry, key):
        return self.rollout_states(c, key, self.cfg.env.num_envs, lambda o, g, k: self.explore(c, o, g, k))

    def normalize_on(self, c: Carry, eps: replay.Episodes, key) -> Carry:
        """Update the normalizers with HER-sampled transitions of ``eps``, as baselines
        does (num_normalizing_transitions = n·H)."""
        d = self.cfg.ddpg
        n, H = eps.g.shape[0], eps.u.shape[1]
        fresh = replay.Buffer(eps, jnp.asarray(n, jnp.int32), jnp.zeros((), jnp.int32))
        tr = replay.sample(fresh, key, n * H, self.future_p, self.env.compute_reward)
        return c.replace(o_norm=nz.update(c.o_norm, jnp.clip(tr.o, -d.clip_obs, d.clip_obs), d.norm_eps),
                         g_norm=nz.update(c.g_norm, jnp.clip(tr.g, -d.clip_obs, d.clip_obs), d.norm_eps))

    def store(self, c: Carry, eps: replay.Episodes, key) -> Carry:
        """Add to the buffer and update the normalizers on the new episodes."""
        n, H = eps.g.shape[0], eps.u.shape[1]
        check_episodes(eps, n, self.env)
        c = self.normalize_on(c, eps, key)
        return c.replace(buffer=replay.add(c.buffer, eps), env_steps=c.env_steps + n * H, episodes=c.episodes + n)

    def update(self, c: Carry, key, prio=None, aux_fn=None, extra_actor_loss=None, demo_fn=None, n_demo=0,
               batch_fn=None, target_clip=None):
        """n_batches DDPG updates on HER minibatches, then one polyak target update.

        GoAL and DDPG+Demo reuse it: ``prio`` (PGS priorities for replay.sample, aligned
        with the buffer's slots), ``demo_fn(key) -> Transition`` of ``n_demo`` rows
        appended to every minibatch (baselines' demo mode: the critic and the Q term see
        them too), ``aux_fn(params, key, batch, demo_rows) -> aux`` (what their actor-loss
        term needs; ``demo_rows`` is the slice of the minibatch that holds the demo rows,
        None without them) and ``extra_actor_loss`` (ddpg.update's seam); goalGAIL's
        ``batch_fn(batch) -> batch`` (its rewards) with ``target_clip`` (their range)."""
        d = self.cfg.ddpg
        e = self.env
        rows = slice(d.batch_size - n_demo, d.batch_size) if demo_fn is not None else None

        def one(p, k):
            batch = replay.sample(c.buffer, k, d.batch_size - n_demo, self.future_p, e.compute_reward, prio=prio)
            if demo_fn is not None:
                demo = demo_fn(jax.random.fold_in(k, 2))
                check_shape("demo rows (u)", demo.u, (n_demo, e.action_size))
                batch = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), batch, demo)
            check_shape("minibatch (o)", batch.o, (d.batch_size, e.observation_size))
            check_shape("minibatch (g)", batch.g, (d.batch_size, e.goal_size))
            if batch_fn is not None:
                batch = batch_fn(batch)
            aux = aux_fn(p, jax.random.fold_in(k, 1), batch, rows) if aux_fn is not None else None
            return ddpg.update(p, self.nets, batch, c.o_norm, c.g_norm, gamma=self.gamma,
                               action_l2=d.action_l2, clip_obs=d.clip_obs, norm_clip=d.norm_clip,
                               extra_actor_loss=extra_actor_loss, aux=aux, target_clip=target_clip)

        p, losses = scan_mean(one, c.params, jax.random.split(key, d.n_batches))
        return c.replace(params=ddpg.polyak_update(p, d.polyak)), losses

    def iteration(self, c: Carry, _=None):
        TRACE_COUNT["iteration"] += 1
        key, k_col, k_store, k_upd = jax.random.split(c.key, 4)
        eps, s_T = self.collect_states(c, k_col)
        c = self.store(c, eps, k_store)
        c, losses = self.update(c, k_upd)
        c = c.replace(key=key, iteration=c.iteration + 1)
        return c, {**collect_metrics(s_T), **losses}

    def evaluate(self, c: Carry, key, env=None):
        return self.evaluate_states(c, key, env).success.mean()

    def evaluate_states(self, c: Carry, key, env=None):
        """The final env states of the deterministic evaluation's episodes."""
        return self.rollout_states(c, key, self.cfg.run.eval_episodes, lambda o, g, k: self.act(c, o, g), env)[1]

    def evaluations(self, c: Carry, key) -> dict:
        """The deterministic evaluation on fresh goals, with where its episodes end
        (``goal_errors``); with a goal split also on the other half's goals
        (``eval_success_unseen``: no demonstrations were asked there)."""
        s_T = self.evaluate_states(c, key)
        out = {"eval_success": s_T.success.mean(), **goal_errors(self.env, s_T)}
        if self.unseen_env is not None:
            out["eval_success_unseen"] = self.evaluate(c, jax.random.fold_in(key, 1), self.unseen_env)
        return out

    def chunk(self, c: Carry):
        c, m = jax.lax.scan(self.iteration, c, None, self.cfg.run.eval_every)
        key, k_eval = jax.random.split(c.key)
        m = {**m, **self.evaluations(c, k_eval)}
        return c.replace(key=key), m


EVAL_ERRORS = ("eval_distance", "eval_d_pos", "eval_d_rot", "eval_pos_met", "eval_rot_met")


def goal_errors(env, s_T) -> dict:
    """Where episodes end against their goals, means over the episodes: the final goal
    distance for tasks with one threshold (``eval_distance``); for the hand manipulation
    tasks, whose success needs both, the position and rotation errors and how often each
    threshold is met (``eval_d_pos``, ``eval_d_rot``, ``eval_pos_met``, ``eval_rot_met``),
    which move while success is still 0."""
    ag, g = s_T.achieved_goal, s_T.desired_goal
    if hasattr(env, "goal_distances"):
        from goaljax.envs.hand import ROTATION_THRESHOLD

        d_pos, d_rot = env.goal_distances(ag, g)
        return {"eval_d_pos": d_pos.mean(), "eval_d_rot": d_rot.mean(),
                "eval_pos_met": (d_pos < env.distance_threshold).mean(),
                "eval_rot_met": (d_rot < ROTATION_THRESHOLD).mean()}
    return {"eval_distance": env.goal_distance(ag, g).mean()}


def make_trainer(cfg: Config, env) -> Trainer:
    """The DDPG(+HER) trainer; ``cfg``'s unset defaults are resolved (config.resolve_defaults)."""
    cfg = resolve_defaults(cfg)
    d = cfg.ddpg
    if env.name != cfg.env.task:
        raise ValueError(f"the config's task is {cfg.env.task!r}, the env is {env.name!r}")
    gamma = d.gamma
    future_p = 1.0 - 1.0 / (1.0 + d.replay_k) if cfg.run.algo != "ddpg" else 0.0  # HER in every algo but ddpg
    # --lr_decay_steps counts env steps per seed; each iteration (num_envs episodes) makes n_batches updates
    decay = math.ceil(d.lr_decay_steps / (cfg.env.num_envs * env.episode_length)) * d.n_batches
    nets = ddpg.make_nets(env.action_size, d.hidden, d.layers, d.actor_lr, d.critic_lr, decay, d.lr_final)
    unseen = None
    if cfg.env.goal_split != "none":  # train on one half of the goals; evaluate on both
        from goaljax.envs.split import split_pair

        env, unseen, _ = split_pair(env)
    return Trainer(cfg, env, nets, gamma, future_p, unseen)
