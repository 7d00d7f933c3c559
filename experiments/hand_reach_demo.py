"""Fit the scripted hand_reach demonstrator: constant actuator targets per goal, contacts included.

A HandReach goal is one of five families: all fingertips back to their initial positions,
or the thumb and one finger (ff, mf, rf, lf) meeting at a point above the palm that
jitters by N(0, 0.005²) per axis (reach.py:99-126). For sampled goals of each family this
finds the constant ctrl that, held for the whole 50-step episode from the reset state in
MuJoCo C (contacts, gravity and the servos' finite gains included), brings the 5
fingertips closest to the goal: start from the coupled-IK pose of
``hand_reach_reachability`` (a few joint-space servo corrections, since the finger servos'
gain of 1 N·m/rad leaves a large steady-state error), then a least-squares search over the
20 ctrls on the simulated outcome. Per family it fits ctrl as a polynomial (``--degree``
1, 2 or 3) of the thumb goal's offset from the family mean;
the result is ``envs/hand_reach_demo.npz`` (model and samples), read by
``envs.scripted.hand_reach``. ``--refine`` then tunes that polynomial's coefficients on the
objective itself: Levenberg–Marquardt on the fingertip error of the held ctrl the
polynomial gives, over fresh goals per family (a fit to per-goal solutions averages
solutions of a redundant 20-ctrl / 15-coordinate problem that need not agree).

    python -m experiments.hand_reach_demo [--goals_per_type 12] [--types=-1,0,1,2,3] [--out F]
    python -m experiments.hand_reach_demo --fit A.npz B.npz ... [--degree 1|2|3]
    python -m experiments.hand_reach_demo --refine [--types=0,1,2,3] [--refine_goals 100] [--iters 8] [--seed S] [--degree D]

Types: -1 all-back-to-initial, 0-3 thumb meets ff/mf/rf/lf. Runs over other ``--types`` or
another ``--seed`` can go in parallel (``--out`` each its own file; each is saved after
every goal, so a stopped run keeps what it solved); ``--fit A.npz B.npz ...`` joins them
and writes the model.
"""

from __future__ import annotations

import argparse
import os
import time

import mujoco
import numpy as np
from scipy.optimize import least_squares

from experiments.hand_reach_reachability import FINGERS, Kinematics, sample_goals
from goaljax.envs import make
from goaljax.envs.hand import THUMB
from goaljax.envs.physics.base import STATE_SPEC
from goaljax.envs.scripted import hand_reach_features

OUT = "envs/hand_reach_demo.npz"


class Hold:
    """The fingertips after an episode of constant ctrl from the reset state (MuJoCo C)."""

    def __init__(self, env):
        self.env, self.m = env, env.mj_model
        self.d = mujoco.MjData(self.m)
        self.lo, self.hi = self.m.actuator_ctrlrange.T.copy()
        assert (self.m.actuator_trntype == mujoco.mjtTrn.mjTRN_JOINT).all(), "joint actuators only"
        self.qa = self.m.jnt_qposadr[self.m.actuator_trnid[:, 0]]
        self.sites = Kinematics(env).sites
        self.steps = env.episode_length * env.n_substeps

    def __call__(self, ctrl):
        m, d = self.m, self.d
        mujoco.mj_setState(m, d, self.env.reset_row, STATE_SPEC)
        mujoco.mj_forward(m, d)
        d.ctrl[:] = np.clip(ctrl, self.lo, self.hi)
        mujoco.mj_step(m, d, nstep=self.steps)
        mujoco.mj_forward(m, d)
        return d.qpos.copy(), d.site_xpos[self.sites].reshape(-1).copy()


def solve_ctrl(hold: Hold, goal, q, servo_iters=3, max_nfev=30):
    """(ctrl, tip distance) for one goal, from the IK pose ``q``."""
    c, best = q[hold.qa].copy(), (np.inf, None)
    for _ in range(servo_iters):  # joint-space servo correction: c += q* − q(steady)
        qs, tips = hold(c)
        e = np.linalg.norm(tips - goal)
        if e < best[0]:
            best = (e, c.copy())
        c = c + (q[hold.qa] - qs[hold.qa])
    x0 = np.clip(best[1], hold.lo + 1e-9, hold.hi - 1e-9)
    sol = least_squares(lambda c: hold(c)[1] - goal, x0, bounds=(hold.lo, hold.hi), diff_step=1e-3, max_nfev=max_nfev)
    return sol.x, float(np.linalg.norm(sol.fun))


SAMPLES = ("finger", "goal", "ctrl", "dist")


def fit(env, s: dict, degree: int = 1, max_dist: float = 0.012) -> dict:
    """Per family f (0-3): ctrl ≈ features(thumb goal − ref[f]) @ W[f] (a polynomial of
    ``degree`` 1, 2 or 3, ``envs.scripted.hand_reach_features``) by least squares over its
    samples within ``max_dist`` of their goal (the unreachable ones would bend the fit);
    ``c_init``, the all-back-to-initial ctrl. Plus the constants the controller needs."""
    if degree not in (1, 2, 3):
        raise ValueError(f"degree must be 1, 2 or 3, got {degree}")
    m = env.mj_model
    lo, hi = m.actuator_ctrlrange.T
    need = 2 * hand_reach_features(np.zeros(3), degree).size  # samples per family: twice the coefficients
    W, ref = [], []
    for f in range(4):
        sel = (s["finger"] == f) & (s["dist"] < max_dist)
        if sel.sum() < need:
            raise ValueError(f"family {FINGERS[f]}: {sel.sum()} samples within {max_dist} m; "
                             f"a degree-{degree} fit needs {need}")
        th = s["goal"][sel].reshape(-1, 5, 3)[:, THUMB]
        X = hand_reach_features(th - th.mean(0), degree)
        coef, *_ = np.linalg.lstsq(X, s["ctrl"][sel], rcond=None)
        W.append(coef), ref.append(th.mean(0))
    init = s["ctrl"][s["finger"] < 0]
    if not len(init):
        raise ValueError("no all-back-to-initial sample (run with --types=-1,...)")
    return dict(W=np.array(W), ref=np.array(ref), degree=np.asarray(degree), c_init=init[0],
                initial_goal=np.asarray(env.initial_goal), ctrl_lo=lo, ctrl_hi=hi)


def lift(model: dict, degree: int) -> dict:
    """The same controller as a polynomial of higher ``degree``: the new terms' coefficients
    are zero (``hand_reach_features`` appends them), so refine starts where the model is."""
    have = int(model["degree"])
    if degree < have:
        raise ValueError(f"cannot lower a degree-{have} model to degree {degree}")
    p = hand_reach_features(np.zeros(3), degree).size
    W = np.zeros(model["W"].shape[:1] + (p,) + model["W"].shape[2:], model["W"].dtype)
    W[:, : model["W"].shape[1]] = model["W"]
    return {**model, "W": W, "degree": np.asarray(degree)}


def _init_worker():
    global _HOLD
    _HOLD = Hold(make("hand_reach", physics="native"))


def _jac(args):
    """d tips / d ctrl of the held ctrl ``c`` (whose tips are ``tips``), forward differences of ``step``."""
    c, tips, step = args
    J = np.empty((tips.size, c.size))
    for j in range(c.size):
        e = np.zeros_like(c)
        e[j] = step
        J[:, j] = (_HOLD(c + e)[1] - tips) / step
    return J


def _tips(c):
    return _HOLD(c)[1]


def refine(model: dict, goals: np.ndarray, kind: np.ndarray, iters: int = 8, workers: int = 2,
           huber: float = 0.01, step: float = 1e-3, families=range(4), log=print) -> dict:
    """Levenberg–Marquardt per family f on W[f], minimising Σ_goals ρ(‖tips(clip(φ(g) W[f])) − g‖)
    with ρ the Huber loss at ``huber`` m (IRLS weights min(1, huber/d): goals the hand cannot
    reach, 1/4 of the ring family's, would otherwise dominate). The Jacobian of the tips in W
    is J_c(c) ⊗ φ(g), J_c by forward differences of the simulated hold. Returns the model with
    the new W; a step is kept only when it lowers the robust cost. The ``workers`` processes
each build their own native hand_reach env."""
    import multiprocessing as mp

    lo, hi = model["ctrl_lo"], model["ctrl_hi"]
    W = np.array(model["W"], np.float64)
    deg = int(model["degree"])
    with mp.get_context("spawn").Pool(workers, initializer=_init_worker) as pool:
        for f in families:
            g = goals[kind == f]
            Phi = hand_reach_features(g.reshape(-1, 5, 3)[:, THUMB] - model["ref"][f], deg)  # (n, p)
            ctrl = lambda w: np.clip(Phi @ w, lo, hi)

            def cost(tips):
                d = np.linalg.norm(tips - g, axis=1)
                return np.where(d < huber, 0.5 * d ** 2, huber * (d - 0.5 * huber)).sum(), d

            mu = 1e-3
            tips = np.array(pool.map(_tips, list(ctrl(W[f]))))
            c0, d = cost(tips)
            log(f"{FINGERS[f]}: {len(g)} goals, start success {(d < 0.01).mean():.3f}, median {np.median(d) * 100:.2f} cm")
            for it in range(iters):
                raw = Phi @ W[f]
                Jc = np.stack(pool.map(_jac, [(c, t, step) for c, t in zip(np.clip(raw, lo, hi), tips)]))
                Jc *= ((raw > lo) & (raw < hi))[:, None, :]  # clipped ctrls do not move: (n, 15, 20)
                r = tips - g  # (n, 15); ‖r‖ = d
                w = np.minimum(1.0, huber / np.maximum(d, 1e-12))
                A = np.einsum("nkc,np->nkcp", Jc, Phi).reshape(len(g) * 15, -1) * np.repeat(np.sqrt(w), 15)[:, None]
                b = (r * np.sqrt(w)[:, None]).reshape(-1)
                H, grad = A.T @ A, A.T @ b
                for _ in range(6):  # LM: grow the damping until the step helps
                    dW = -np.linalg.solve(H + mu * np.diag(np.diag(H) + 1e-12), grad).reshape(W[f].T.shape).T
                    trial = np.array(pool.map(_tips, list(ctrl(W[f] + dW))))
                    c1, d1 = cost(trial)
                    if c1 < c0:
                        W[f], tips, c0, d, mu = W[f] + dW, trial, c1, d1, mu / 3
                        break
                    mu *= 10
                log(f"  iter {it + 1}: success {(d < 0.01).mean():.3f}, median {np.median(d) * 100:.2f} cm, damping {mu:.1e}")
    return {**model, "W": W}


def save(path: str, rows: dict) -> None:
    tmp = path + ".tmp.npz"
    np.savez(tmp, **{k: np.asarray(v) for k, v in rows.items()})
    os.replace(tmp, path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--goals_per_type", type=int, default=12)
    p.add_argument("--types", default="-1,0,1,2,3")
    p.add_argument("--seed", type=int, default=11)
    p.add_argument("--out", default=OUT)
    p.add_argument("--fit", nargs="+", default=None, metavar="NPZ", help="join the samples of sampling runs and fit the model")
    p.add_argument("--degree", type=int, default=None, choices=(1, 2, 3),
                   help="polynomial degree in the thumb goal: --fit's (default 1); --refine lifts the model to it first (default: keep)")
    p.add_argument("--refine", action="store_true", help="tune the model in --out on fresh goals (Levenberg–Marquardt)")
    p.add_argument("--refine_goals", type=int, default=100, help="--refine: goals per family")
    p.add_argument("--iters", type=int, default=8, help="--refine: iterations per family")
    p.add_argument("--workers", type=int, default=2, help="--refine: simulation processes")
    a = p.parse_args(argv)
    env = make("hand_reach", physics="native")
    if a.refine:
        fams = [int(t) for t in a.types.split(",") if int(t) >= 0]
        if not fams or not set(fams) <= {0, 1, 2, 3}:
            raise SystemExit(f"--refine: --types must list finger families among 0,1,2,3 (ff, mf, rf, lf), got {a.types!r}")
        if not os.path.exists(a.out):
            raise SystemExit(f"--refine: no model at --out {a.out} (make one with --fit)")
        with np.load(a.out) as z:
            model = dict(z)
        if a.degree is not None:
            have = int(model["degree"])
            if a.degree < have:
                raise SystemExit(f"--refine: --degree {a.degree} is below the model's {have}; accepted: {have}-3")
            model = lift(model, a.degree)
        goals, kind = sample_goals(env, a.seed, 6 * a.refine_goals)
        short = [FINGERS[f] for f in fams if (kind == f).sum() < a.refine_goals]
        if short:
            raise SystemExit(f"--refine: families {short} drew fewer than {a.refine_goals} goals; use another --seed")
        keep = np.concatenate([np.where(kind == f)[0][: a.refine_goals] for f in fams])
        model = refine(model, goals[keep], kind[keep], a.iters, a.workers, families=fams)
        log = f"{a.types}: {a.refine_goals} goals per family, seed {a.seed}, {a.iters} iterations, degree {int(model['degree'])}"
        save(a.out, {**model, "refine_log": np.append(model.get("refine_log", []), log)})
        print(f"{a.out}: refined ({log})")
        return 0
    if a.fit:
        parts = [np.load(f) for f in a.fit]
        samples = {k: np.concatenate([q[k] for q in parts]) for k in SAMPLES}
        np.savez(a.out, **fit(env, samples, a.degree or 1), **{"sample_" + k: v for k, v in samples.items()})
        print(f"{a.out}: model fitted on {len(samples['finger'])} goals from {len(parts)} files")
        return 0
    kin, hold = Kinematics(env), Hold(env)
    want = [int(t) for t in a.types.split(",")]
    goals, kind = sample_goals(env, a.seed, 40 * a.goals_per_type)
    rows = {k: [] for k in SAMPLES}
    t0 = time.time()
    for f in want:
        sel = goals[kind == f][: a.goals_per_type if f >= 0 else 1]
        q_prev = kin.q0
        for g in sel:
            if f < 0:
                q = kin.q0
            else:
                _, _, q = kin.solve(g, [kin.q0, q_prev])
                q = kin.q0 if q is None else q
                q_prev = q
            ctrl, dist = solve_ctrl(hold, g, q)
            for k, v in zip(rows, (f, g, ctrl, dist)):
                rows[k].append(v)
            name = "initial" if f < 0 else FINGERS[f]
            print(f"{name}: {dist * 100:.2f} cm  ({time.time() - t0:.0f} s)", flush=True)
            save(a.out, rows)  # after every goal: a stopped run keeps what it solved
    print(f"{a.out}: {len(rows['finger'])} goals")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
