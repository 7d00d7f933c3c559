"""Probe: sampling-based MPC (predictive sampling) as a hand manipulation demonstrator.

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
import copy
import json
import time

import jax
import jax.numpy as jnp
import mujoco
import mujoco.rollout
import numpy as np

from goaljax.envs import make
from goaljax.envs.physics.base import STATE_SPEC

DROPPED_Z = 0.08  # the object rests at z 0.14-0.18 m on the palm; below 8 cm it fell


def quat_angle(qa, qb):
    """Rotation angle 2·arccos(w of qa·conj(qb)) as the reference computes it (no abs)."""
    w = (qa[..., 0] * qb[..., 0] + qa[..., 1] * qb[..., 1] + qa[..., 2] * qb[..., 2] + qa[..., 3] * qb[..., 3])
    return 2.0 * np.arccos(np.clip(w, -1.0, 1.0))


class Planner:
    def __init__(self, env, a):
        self.env, self.a = env, a
        m = env.mj_model
        self.m = m
        # the planning model: the env's, or a copy integrated with a coarser timestep
        # (--plan_timestep; the same 0.04 s per env step in fewer, longer physics steps)
        self.plan_m, self.plan_sub = m, env.n_substeps
        if a.plan_timestep:
            self.plan_sub = int(round(env.n_substeps * m.opt.timestep / a.plan_timestep))
            if self.plan_sub < 1 or abs(self.plan_sub * a.plan_timestep - env.n_substeps * m.opt.timestep) > 1e-9:
                raise SystemExit(f"--plan_timestep {a.plan_timestep} must divide the env step "
                                 f"({env.n_substeps * m.opt.timestep:g} s)")
            self.plan_m = copy.copy(m)
            self.plan_m.opt.timestep = a.plan_timestep
        self.datas = [mujoco.MjData(self.plan_m) for _ in range(max(a.threads, 1))]
        self.exec_data = mujoco.MjData(m)
        self.runner = mujoco.rollout.Rollout(nthread=a.threads)
        self.obj_q = env._obj_q
        self.obj_vel = 1 + m.nq + env._obj_v  # the object's linear velocity in a full-physics state row
        r = np.asarray(m.actuator_ctrlrange, np.float64)
        self.center, self.half, self.lo, self.hi = (r[:, 1] + r[:, 0]) / 2, (r[:, 1] - r[:, 0]) / 2, r[:, 0], r[:, 1]
        self.nfull = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self.rng = np.random.default_rng(a.seed)

    def ctrl(self, u):
        return np.clip(self.center + u * self.half, self.lo, self.hi)

    def expand(self, knots):
        """(S, K, 20) knots -> (S, H, 20) per-env-step actions (linear between knots)."""
        a = self.a
        if a.knots == 0:
            return knots
        t = np.linspace(0, a.knots - 1, a.horizon)
        i0 = np.floor(t).astype(int).clip(0, a.knots - 2)
        w = (t - i0)[None, :, None]
        return knots[:, i0] * (1 - w) + knots[:, i0 + 1] * w

    def cost(self, obj_qpos, goal, end=None, obj_vel=None, t0=0):
        """obj_qpos (S, H, 7) at each planned env step's end -> (S,) cost; ``end``: the last
        step's weight when it is the episode's last step (``--to_end``)."""
        a = self.a
        d_pos = np.linalg.norm(obj_qpos[..., :3] - goal[:3], axis=-1)
        if self.env.ignore_z:  # pen: the goal's z Euler angle is copied into the achieved one
            d_rot = np.asarray(self.env.goal_distances(jnp.asarray(obj_qpos, jnp.float32),
                                                       jnp.broadcast_to(jnp.asarray(goal, jnp.float32),
                                                                        obj_qpos.shape)))[1]
        else:
            d_rot = quat_angle(obj_qpos[..., 3:], goal[3:])
        # rotate first, then place: before env step --switch the position term is scaled by --pos_early
        t = t0 + 1 + np.arange(obj_qpos.shape[1])
        d_pos = d_pos * np.where(t < a.switch, a.pos_early, 1.0)
        if a.cost == "linear":  # no quadratic blow-up far from the goal: both terms keep pulling
            c = np.minimum(d_pos / a.pos_scale + d_rot / a.rot_scale, a.cap)
        else:
            c = np.minimum((d_pos / a.pos_scale) ** 2 + (d_rot / a.rot_scale) ** 2, a.cap)
        c = c + a.drop * (obj_qpos[..., 2] < DROPPED_Z)
        if a.vel:  # the object's linear speed, in units of 0.1 m/s: plans that keep it still
            c = c + a.vel * np.linalg.norm(obj_vel, axis=-1) / 0.1
        c[:, -1] *= end if end is not None else a.terminal
        return c.sum(-1)

    def episode(self, row, goal):
        """One episode from integration-state ``row`` toward ``goal``: (H_env, 20) actions."""
        a, m, d = self.a, self.m, self.exec_data
        H = self.env.episode_length
        K = a.knots if a.knots else a.horizon
        nominal = np.zeros((K, 20))
        mujoco.mj_setState(m, d, row, STATE_SPEC)
        actions = []
        full = np.empty(self.nfull)
        for t_env in range(H):
            mujoco.mj_getState(m, d, full, mujoco.mjtState.mjSTATE_FULLPHYSICS)
            # success is read at the episode's last step only: with --to_end the plan stops
            # there (the horizon shrinks) and that step's error is weighted --end_weight
            k = min(K, H - t_env) if a.to_end else K
            end = a.end_weight if a.to_end and t_env + k == H else None
            nominal = nominal[:k]
            noise = self.rng.normal(0.0, a.sigma, (a.samples, k, 20))
            noise[0] = 0.0
            knots = np.clip(nominal[None] + noise, -1.0, 1.0)
            u = self.expand(knots)  # (S, horizon, 20)
            ctrl = np.repeat(self.ctrl(u), self.plan_sub, axis=1)  # (S, horizon*substeps, nu)
            init = np.broadcast_to(full, (a.samples, self.nfull))
            warm = np.broadcast_to(d.qacc_warmstart, (a.samples, m.nv))
            state, _ = self.runner.rollout(self.plan_m, self.datas, init, ctrl, initial_warmstart=warm)
            ends = state[:, self.plan_sub - 1 :: self.plan_sub]  # (S, horizon, nfull)
            obj = ends[..., 1 + self.obj_q : 8 + self.obj_q]
            cost = self.cost(obj, goal, end, ends[..., self.obj_vel : self.obj_vel + 3], t_env)
            best = int(np.argmin(cost))
            if a.temperature > 0:  # MPPI: the cost-weighted mean of the samples becomes the plan
                w = np.exp(-(cost - cost.min()) / (a.temperature * max(np.std(cost), 1e-9)))
                plan_knots = np.tensordot(w / w.sum(), knots, axes=1)  # (K, 20)
                plan_u = self.expand(plan_knots[None])[0]
            else:  # predictive sampling: the best sample
                plan_knots, plan_u = knots[best], u[best]
            act = plan_u[0].astype(np.float32).astype(np.float64)  # what env.step receives
            actions.append(act)
            d.ctrl[:] = self.ctrl(act)
            mujoco.mj_step(m, d, nstep=self.env.n_substeps)
            # shift the plan: the best sample's knots, advanced by one env step
            if a.knots:
                t = np.linspace(0, a.knots - 1, a.horizon)
                shifted = np.concatenate([plan_u[1:], plan_u[-1:]])
                nominal = np.stack([shifted[np.argmin(np.abs(t - k))] for k in range(a.knots)])
            else:
                nominal = np.concatenate([plan_knots[1:], plan_knots[-1:]])
        return np.stack(actions), self.met(d.qpos[self.obj_q : self.obj_q + 7], goal)

    def met(self, obj_qpos, goal):
        """Whether the executed episode ended within the task's thresholds (the planner's own
        check, on the env's model; the replay through the jitted env is what is reported)."""
        return bool(self.env.is_success(jnp.asarray(obj_qpos, jnp.float32), jnp.asarray(goal, jnp.float32)))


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
    p.add_argument("--cost", choices=["quadratic", "linear"], default="quadratic")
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
    if a.tries < 1:
        p.error(f"--tries must be at least 1, got {a.tries}")
    if a.to_end and a.knots:
        p.error("--to_end plans one action per env step: use it with --knots 0")
    env = make(a.task, "native", model="reference", num_threads=1)
    s0 = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(a.seed), a.goals))
    rows = env.backend.to_state_row(s0.physics)
    goals = np.asarray(s0.desired_goal, np.float64)
    planner = Planner(env, a)
    acts, secs = [], []
    tries, oks = [], []
    for i in range(a.goals):
        t0 = time.time()
        # a simulated demonstrator may plan the whole episode again (fresh samples) until the
        # executed episode meets the goal, up to --tries times; the last attempt is kept
        for k in range(a.tries):
            ep, ok = planner.episode(rows[i], goals[i])
            if ok:
                break
        acts.append(ep)
        tries.append(k + 1)
        oks.append(ok)
        secs.append(time.time() - t0)
        print(f"goal {i}: {secs[-1]:.1f} s, {k + 1} tries, met {ok}", flush=True)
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
