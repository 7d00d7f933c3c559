"""How much slack does each HandReach goal type leave? A kinematic lower bound per goal.

For goals drawn by the env's own sampler (meeting-point jitter included), solve inverse
kinematics for the 5 fingertip sites over the 24 robot joints within their joint ranges,
with the hand's coupling tendons (J0/J1 of each finger, wrist and thumb tendons) kept
inside their limits as heavy residuals; contacts, gravity and servo error ignored. The
best distance found (from the initial pose, the previous solution of the same goal type
and ``--restarts`` random poses) bounds from below what any controller can reach: a goal
whose bound is ≥ 1 cm (the success threshold on the 15-dim distance) is unreachable.

    python -m experiments.hand_reach_reachability [--goals 400] [--restarts 2] [--seed 7]
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from scipy.optimize import least_squares

from goaljax.envs import make
from goaljax.envs.hand import FINGERTIPS, reach_goal_family
from goaljax.envs.physics.base import STATE_SPEC

FINGERS = ("ff", "mf", "rf", "lf")
TENDON_WEIGHT = 100.0  # residual per metre of tendon-limit violation
MAX_VIOLATION = 2e-3  # m: a solution beyond this is discarded


class Kinematics:
    def __init__(self, env):
        self.m = m = env.mj_model
        self.d = mujoco.MjData(m)
        self.sites = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, s) for s in FINGERTIPS]
        self.lo, self.hi = m.jnt_range[:, 0].copy(), m.jnt_range[:, 1].copy()
        mujoco.mj_setState(m, self.d, env.reset_row, STATE_SPEC)
        mujoco.mj_forward(m, self.d)
        self.q0 = self.d.qpos.copy()
        assert m.nq == m.njnt, "hinge joints only"

    def residual(self, q, goal):
        d, m = self.d, self.m
        d.qpos[:] = q
        mujoco.mj_fwdPosition(m, d)
        tips = d.site_xpos[self.sites].reshape(-1)
        L, r = d.ten_length, m.tendon_range
        viol = np.maximum(L - r[:, 1], 0) + np.maximum(r[:, 0] - L, 0)
        return np.concatenate([tips - goal, TENDON_WEIGHT * viol])

    def solve(self, goal, starts):
        """Best (distance, per-tip error, q) over the starts that keep the tendons in range."""
        best = (np.inf, None, None)
        for q in starts:
            sol = least_squares(self.residual, q, bounds=(self.lo, self.hi), args=(goal,))
            q, r = sol.x, sol.fun  # fun: the residual at x
            dist = float(np.linalg.norm(r[:15]))
            if np.abs(r[15:]).max() / TENDON_WEIGHT < MAX_VIOLATION and dist < best[0]:
                best = (dist, np.linalg.norm(r[:15].reshape(5, 3), axis=1), q)
        return best


def goal_types(env, goals):
    """-1 for the all-back-to-initial goals, else the finger index the thumb meets
    (``reach_goal_family`` over a batch)."""
    return np.asarray(jax.vmap(reach_goal_family, (0, None))(jnp.asarray(goals, jnp.float32), env.initial_goal))


def sample_goals(env, seed: int, n: int):
    """(goals (n, 15) float64, their families) of ``n`` env resets' goal draws from ``seed``."""
    goals = np.asarray(jax.vmap(env.sample_goal)(jax.random.split(jax.random.PRNGKey(seed), n)), np.float64)
    return goals, goal_types(env, goals)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--goals", type=int, default=400)
    p.add_argument("--restarts", type=int, default=2, help="random starting poses per goal, besides the initial pose and the previous solution of its type")
    p.add_argument("--seed", type=int, default=7)
    a = p.parse_args(argv)
    env = make("hand_reach")
    kin = Kinematics(env)
    goals, kind = sample_goals(env, a.seed, a.goals)
    rng = np.random.default_rng(a.seed)
    warm: dict[int, np.ndarray] = {}
    res: dict[int, list] = {f: [] for f in range(4)}
    for g, f in zip(goals, kind):
        if f < 0:
            continue
        starts = [kin.q0] + ([warm[f]] if f in warm else [])
        starts += [kin.lo + rng.uniform(size=kin.lo.size) * (kin.hi - kin.lo) for _ in range(a.restarts)]
        dist, per_tip, q = kin.solve(g, starts)
        if q is not None:
            warm[f] = q
        res[f].append((dist, per_tip))
    n_init = int(np.sum(kind < 0))
    print(f"hand_reach, {a.goals} goals from the env's sampler (seed {a.seed}; {n_init} all-back-to-initial, "
          f"bound 0 by construction); coupled-IK lower bound on the 15-dim goal distance, "
          f"started from the initial pose, the previous solution of the type and {a.restarts} random poses; success needs < 1 cm\n")
    print("| goal | goals | median bound (cm) | 90th pct (cm) | reachable (< 1 cm) | < 0.8 cm | "
          "median tip error at the bound ff / mf / rf / lf / th (cm) |\n|---|---|---|---|---|---|---|")
    for f, name in enumerate(FINGERS):
        if not res[f]:
            continue
        d = np.array([r[0] for r in res[f]]) * 100
        tips = np.median(np.array([r[1] for r in res[f]]), 0) * 100
        print(f"| thumb meets {name} | {d.size} | {np.median(d):.2f} | {np.percentile(d, 90):.2f} | "
              f"{np.mean(d < 1):.3f} | {np.mean(d < 0.8):.3f} | {' / '.join(f'{v:.2f}' for v in tips)} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
